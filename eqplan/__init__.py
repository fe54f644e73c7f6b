"""eqplan: trajectories for cable-driven segmented hyper-redundant arms.

The flow: a problem file (:func:`load_problem`) -> the arm model
(:class:`Arm`: the 2Nn-axis chain and the exact equivalent arm) -> a planner
(:func:`solve`: ``rr``, ``qp`` or ``nlp``) -> a :class:`Trajectory` verified on
the 2Nn-axis chain -> result files (:mod:`eqplan.results`).
"""

from .kinematics import Arm, active_to_equivalent, equivalent_to_active
from .planners import PLANNERS, Status, Trajectory, solve
from .problem import Problem, ProblemError, Targets, load_problem

__version__ = "0.1.0"

__all__ = [
    "PLANNERS",
    "Arm",
    "Problem",
    "ProblemError",
    "Status",
    "Targets",
    "Trajectory",
    "active_to_equivalent",
    "equivalent_to_active",
    "load_problem",
    "solve",
]
