"""The planners' registry: every planner by name, where it lives and what it is, without importing it.

The command line reads its ``--planner`` choices from :data:`REGISTERED`
(cheap: this module imports nothing, so that the command line installs its
signal handlers before the heavy imports); :mod:`eqplan.planners`
loads each entry into a :class:`~eqplan.planners.PlannerSpec` (its plan
function, options dataclass and set-up).  A new planner is a module with a
``plan_<name>(problem, opts)``, an options dataclass and an optional
``prepare_<name>(problem, opts)``, and one line here.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Entry:
    """A planner's module and the names of its parts in it."""

    name: str
    module: str
    """The module, relative to :mod:`eqplan.planners`."""
    options: str
    """The options dataclass."""
    summary: str
    """One line for ``eqplan --help`` and the docs."""

    @property
    def plan(self) -> str:
        return f"plan_{self.name}"

    @property
    def prepare(self) -> str:
        return f"prepare_{self.name}"


#: Every planner, in the order of the comparison.
REGISTERED: dict[str, Entry] = {
    e.name: e
    for e in (
        Entry("rr", ".rr", "RROptions", "the paper's resolved-rate method (pseudo-inverse)"),
        Entry("qp", ".qp", "QPOptions", "QP differential IK, hardware box held exactly"),
        Entry("nlp", ".nlp", "NLPOptions", "whole-trajectory NLP (IPOPT), smoothest motion"),
    )
}
