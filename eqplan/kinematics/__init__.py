"""Arm models: the 2*N*n-axis chain and the exact equivalent arm, with Jacobians."""

from .arm import Arm
from .coordinates import active_to_equivalent, equivalent_to_active, relaxed_alpha_max
from .limits import BoxLimit, RelaxedLimit

__all__ = [
    "Arm",
    "BoxLimit",
    "RelaxedLimit",
    "active_to_equivalent",
    "equivalent_to_active",
    "relaxed_alpha_max",
]
