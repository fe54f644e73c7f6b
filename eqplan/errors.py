"""eqplan's exceptions: one root, so that callers can catch everything eqplan raises for bad input.

* :class:`EqplanError`: the root; every error that eqplan raises on purpose.
* :class:`ProblemError` (in :mod:`eqplan.problem`): a problem file that cannot be used.
* :class:`OptionsError`: a planner option (or a command-line value) out of its range or of the wrong type.
* :class:`InputError`: any other value given to the Python API that cannot be used.
* :class:`CompileError`: the C compiler is missing or failed (the models then run in CasADi's
  virtual machine, with a log line: callers see it only where they ask for compiled code).

The input errors are also :class:`ValueError`, as they were before the root existed.
"""

from __future__ import annotations


class EqplanError(Exception):
    """Root of the errors eqplan raises on purpose (bad input, unusable paths)."""


class InputError(EqplanError, ValueError):
    """A value given to eqplan's Python API that cannot be used (an arm of no segments, a motion setting
    that is not a positive number, angles of the wrong shape): the message says which and why."""


class OptionsError(EqplanError, ValueError):
    """An option that cannot be used: the message names the option, the value and what is expected.

    Attributes: ``option`` (its name) and ``value`` (what was given).
    """

    def __init__(self, option: str, value, expected: str, message: str | None = None):
        self.option, self.value = option, value
        super().__init__(message or f"option {option}={value!r}: expected {expected}")


class CompileError(EqplanError, RuntimeError):
    """No C compiler, or the compiler failed on generated code: the message says which and its output."""
