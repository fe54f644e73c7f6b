"""The value types and tables of problem files, on pydantic (v2), with eqplan's one-line messages.

A problem file is validated in two layers.  This module and
:mod:`eqplan.problem_tables` are the first: every table, key and value type
and range, checked by pydantic models (:class:`Table`: unknown keys refused,
with the keys that are allowed).  :mod:`eqplan.problem` is the second: what
ties keys together (a list with one entry per segment, a start inside the
box, a start clear of the obstacles) and the targets.

Why pydantic rather than msgspec: both are fast enough (200,000 waypoints are
validated in 0.2 s here, against 1.6 s for TOML's own parse of them), but
problem files must fail with messages that name the key and say
what was expected in words a user reads (``expected an integer >= 1 and <=
200, found 2.5``).  pydantic's validators raise errors whose message, type
and location we choose (:class:`pydantic_core.PydanticCustomError`), its
discriminated unions dispatch the task and obstacle kinds from a registry,
and its error locations give the key; msgspec's errors are fixed strings
(``Expected `int`, got `float` - at `$.arm.segments```).

The value types (each an ``Annotated`` type with its own validator, so that
no value reaches pydantic's own coercion: ``"1"`` is not a number, ``true``
is not an integer):

* :func:`number` (finite, at most :data:`MAX_MAGNITUDE`, optionally bounded),
* :func:`integer` (bounded: the caps that keep allocations small),
* :func:`vector` (a list of ``length`` numbers, optionally non-zero),
* :func:`choice` (one of some strings), :data:`Flag` (true or false).

:func:`first_error` turns a :class:`pydantic.ValidationError` into the key
and message of a :class:`eqplan.problem.ProblemError`.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, PlainValidator, ValidationError, model_validator
from pydantic_core import PydanticCustomError

#: Largest magnitude of any number in a problem file: far beyond any arm (lengths in m,
#: angles in deg), small enough that no sum or product of them overflows to inf.
MAX_MAGNITUDE = 1e9

#: Tags of the discriminated unions are written ``<kind>``: they are dropped from error locations.
TAG = "<{}>"


def fail(message: str, key: str | None = None):
    """Raise a validation error with ``message`` (and, where the location does not name it, ``key``)."""
    raise PydanticCustomError("eqplan", "{message}", {"message": message, "key": key})


def check_number(v, minimum=None, maximum=None, strict=True) -> float:
    """``v`` as a float when it is a finite number within the bounds, else :func:`fail`."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        fail(f"expected a number, found {v!r}")
    v = float(v)
    if not math.isfinite(v):
        fail(f"expected a finite number, found {v!r}")
    if abs(v) > MAX_MAGNITUDE:
        fail(f"expected a number of magnitude at most {MAX_MAGNITUDE:g}, found {v:g}")
    if minimum is not None and (v <= minimum if strict else v < minimum):
        fail(f"expected a number {'>' if strict else '>='} {minimum:g}, found {v:g}")
    if maximum is not None and (v >= maximum if strict else v > maximum):
        fail(f"expected a number {'<' if strict else '<='} {maximum:g}, found {v:g}")
    return v


def number(minimum=None, maximum=None, strict=True):
    """A finite number [the key's unit], ``> minimum`` (``>=`` unless ``strict``) and ``< maximum``."""
    return Annotated[float, PlainValidator(lambda v: check_number(v, minimum, maximum, strict))]


def numbers(minimum=None, maximum=None, strict=True):
    """One number, or a list of them (one per segment: the count is the problem's to check)."""

    def check(v):
        if isinstance(v, list):
            return tuple(check_number(x, minimum, maximum, strict) for x in v)
        return check_number(v, minimum, maximum, strict)

    return Annotated[Any, PlainValidator(check)]


def integer(minimum: int, maximum: int | None = None):
    """An integer in ``[minimum, maximum]`` (a float, even 2.0, is not one)."""
    expected = f"an integer >= {minimum}" + ("" if maximum is None else f" and <= {maximum}")

    def check(v):
        if isinstance(v, bool) or not isinstance(v, int):
            fail(f"expected {expected}, found {v!r}")
        if v < minimum or (maximum is not None and v > maximum):
            fail(f"expected {expected}, found {v}")
        return v

    return Annotated[int, PlainValidator(check)]


def check_vector(v, length: int = 3, nonzero: bool = False) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != length:
        fail(f"expected a list of {length} numbers, found {v!r}")
    out = tuple(check_number(x) for x in v)
    if nonzero and not max(abs(x) for x in out) > 0:
        fail(f"expected a non-zero vector, found {v!r}")
    return out


def vector(length: int = 3, nonzero: bool = False):
    """A list of ``length`` finite numbers (not all zero with ``nonzero``)."""
    return Annotated[tuple, PlainValidator(lambda v: check_vector(v, length, nonzero))]


def vectors(nonempty: bool = True, most: int | None = None, nonzero: bool = False, what: str = "[x, y, z] points"):
    """A list of 3-vectors (at most ``most``), each as :func:`vector`."""

    def check(v):
        if not isinstance(v, list) or (nonempty and not v):
            fail(f"expected a {'non-empty ' if nonempty else ''}list of {what}, found {v!r}")
        if most is not None and len(v) > most:
            fail(f"expected at most {most} {what.split()[-1]}, found {len(v)}")
        return tuple(check_vector(x, 3, nonzero) for x in v)

    return Annotated[tuple, PlainValidator(check)]


def choice(options):
    """One of the strings ``options`` (a list or a table is refused like any other wrong value)."""
    options = tuple(options)

    def check(v):
        if not isinstance(v, str) or v not in options:
            fail(f"expected one of {', '.join(map(repr, options))}, found {v!r}")
        return v

    return Annotated[str, PlainValidator(check)]


def _flag(v):
    if not isinstance(v, bool):
        fail(f"expected true or false, found {v!r}")
    return v


#: ``true`` or ``false``.
Flag = Annotated[bool, PlainValidator(_flag)]


class Table(BaseModel):
    """A TOML table: its keys are the fields; an unknown key is refused, naming the keys allowed."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data):
        if isinstance(data, dict):
            unknown = sorted(set(data) - set(cls.model_fields))
            if unknown:
                allowed = ", ".join(sorted(cls.model_fields))
                raise PydanticCustomError(
                    "eqplan_unknown", "unknown key; expected one of: {allowed}", {"allowed": allowed, "key": unknown[0]}
                )
        return data

    def given(self, name: str) -> bool:
        """Whether the file gave ``name`` (not its default)."""
        return name in self.model_fields_set


def key_of(loc: tuple, last: str | None = None) -> str:
    """The key of an error location, as eqplan's messages name keys: ``[arm] segments`` in a table,
    ``scene.obstacles[2].radius`` in an array of tables, ``[task]`` for a table itself; ``last``: a key
    below ``loc`` (an unknown key: ``arm.segmnets``)."""
    parts = [p for p in loc if not (isinstance(p, str) and p.startswith("<") and p.endswith(">"))]
    if not parts:
        return last or ""
    if any(isinstance(p, int) for p in parts):  # an entry of an array of tables
        out = ""
        for p in parts:
            out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
        return f"{out}.{last}" if last else out
    if last:
        return ".".join(map(str, parts)) + f".{last}"
    if len(parts) == 1:
        return f"[{parts[0]}]"
    return f"[{parts[0]}] " + ".".join(map(str, parts[1:]))


def first_error(exc: ValidationError, where: tuple = ()) -> tuple[str, str]:
    """``(key, message)`` of the first error of a validation, in eqplan's words (``where``: the location
    of the validated table in its file)."""
    err = exc.errors(include_url=False)[0]
    loc, ctx, kind = where + tuple(err["loc"]), err.get("ctx") or {}, err["type"]
    if kind == "eqplan":
        return (ctx.get("key") or key_of(loc)), ctx["message"]
    if kind == "eqplan_unknown":
        return key_of(loc, ctx["key"]), err["msg"]
    if kind == "missing":
        return key_of(loc), "missing table; it is required" if len(loc) == 1 else "missing; it is required"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        found = err.get("input")
        what = "a table with a kind" if any(isinstance(p, int) for p in loc) else "a table"
        return key_of(loc), f"expected {what}, found {found!r}"
    if kind in ("list_type", "tuple_type"):
        return key_of(loc), f"expected a list, found {err.get('input')!r}"
    return key_of(loc), err["msg"]
