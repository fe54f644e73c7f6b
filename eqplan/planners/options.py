"""Checks shared by the planners' options dataclasses.

Every field is checked against its type hint when an options object is built:
a ``float`` must be a finite number (not a bool), an ``int`` a whole number
(not a bool, not 2.5), a ``bool`` True or False, a ``str`` a string; ``None``
only where the hint allows it.  Ranges are checked by the helpers below.
Each failure is an :class:`eqplan.errors.OptionsError` naming the option.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import typing

from ..errors import OptionsError


def _base(hint):
    """``(type, allows_none)`` of a field's hint."""
    args = typing.get_args(hint)
    if not args:
        return hint, False
    kinds = [a for a in args if a is not type(None)]
    return kinds[0], len(kinds) < len(args)


@functools.cache
def field_kinds(cls) -> dict[str, tuple[type, bool]]:
    """``{name: (type, allows_none)}`` of an options dataclass (once per class: resolving the hints
    costs a third of a millisecond)."""
    hints = typing.get_type_hints(cls)
    return {f.name: _base(hints[f.name]) for f in dataclasses.fields(cls)}


def check_types(opts) -> None:
    """Check every field of ``opts`` against its type hint (see the module docstring)."""
    for name, (kind, allows_none) in field_kinds(type(opts)).items():
        v = getattr(opts, name)
        if v is None:
            if not allows_none:
                raise OptionsError(name, v, f"a {kind.__name__}")
            continue
        if kind is bool:
            if not isinstance(v, bool):
                raise OptionsError(name, v, "true or false")
        elif kind is int:
            if isinstance(v, bool) or not isinstance(v, numbers.Integral):
                raise OptionsError(name, v, "a whole number")
        elif kind is float:
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(float(v)):
                raise OptionsError(name, v, "a finite number")
        elif kind is str and not isinstance(v, str):
            raise OptionsError(name, v, "a string")


def positive(opts, *names: str) -> None:
    """Each named field is > 0 (or None, where allowed)."""
    for name in names:
        v = getattr(opts, name)
        if v is not None and not v > 0:
            raise OptionsError(name, v, "a number > 0")


def at_least(opts, name: str, minimum) -> None:
    v = getattr(opts, name)
    if not v >= minimum:
        raise OptionsError(name, v, f"a number >= {minimum}")


def one_of(opts, name: str, choices) -> None:
    v = getattr(opts, name)
    if v not in choices:
        raise OptionsError(name, v, f"one of {', '.join(map(str, choices))}")
