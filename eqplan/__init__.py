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

import importlib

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


def __getattr__(name: str):
    if name not in _EXPORTS:  # a submodule (eqplan.cli, eqplan.results, ...), as after a full import
        try:
            return importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module 'eqplan' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
