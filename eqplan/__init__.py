"""eqplan: trajectories for cable-driven segmented hyper-redundant arms.

The flow: a problem file (:func:`load_problem`) -> the arm model
(:class:`Arm`: the 2Nn-axis chain and the exact equivalent arm) -> a planner
(:func:`solve`: ``rr``, ``qp`` or ``nlp``) -> a :class:`Trajectory` verified on
the 2Nn-axis chain -> result files (:mod:`eqplan.results`).

The names below are imported on first use (PEP 562), so that ``import
eqplan`` is quick and the command line can handle Ctrl-C during the heavy
imports (CasADi, numpy) like at any other moment.
"""

from __future__ import annotations

from .lazy import lazy_exports

__version__ = "0.1.0"

_EXPORTS = {
    "Arm": ".kinematics",
    "active_to_equivalent": ".kinematics",
    "equivalent_to_active": ".kinematics",
    "PLANNERS": ".planners",
    "Status": ".planners",
    "Trajectory": ".planners",
    "solve": ".planners",
    "retime": ".planners",
    "Problem": ".problem",
    "ProblemError": ".problem",
    "Targets": ".problem",
    "load_problem": ".problem",
    "EqplanError": ".errors",
    "OptionsError": ".errors",
    "InputError": ".errors",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals(), submodules=True)
