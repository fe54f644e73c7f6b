"""Ctrl-C and SIGTERM that reach the user as what they are, never as a failed plan.

CasADi's IPOPT interface checks for signals during a solve: it runs Python's
signal handler, catches the :class:`KeyboardInterrupt` it raises, and ends
the solve as ``NonIpopt_Exception_Thrown``, which would read as an IPOPT
failure (and the next initial guess would run).  :func:`interruptible`
counts the signals that arrive while a block runs and raises them again when
the block returns.

:class:`Terminated` is SIGTERM as an exception (a :class:`KeyboardInterrupt`,
so every clean-up that runs on Ctrl-C runs on it too); the command line
installs :func:`install_handlers` so that both end a run the same way.
"""

from __future__ import annotations

import contextlib
import signal
import threading


class Terminated(KeyboardInterrupt):
    """The process received SIGTERM."""


_received: list[int] = []


def _handler(signum, frame):
    _received.append(signum)
    raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt


def settle() -> None:
    """Ignore every later SIGINT and SIGTERM: the run is ending after the first one (a second Ctrl-C
    during the last words or the interpreter's exit would otherwise raise where nothing catches it)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)


def install_handlers() -> None:
    """SIGINT -> KeyboardInterrupt and SIGTERM -> :class:`Terminated`, both counted (main thread only)."""
    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)


@contextlib.contextmanager
def interruptible():
    """Raise again, after the block, a SIGINT or SIGTERM that a library swallowed during it.

    In the main thread, and only where SIGINT has Python's default handler
    or :func:`install_handlers`'s: elsewhere no signal reaches Python code.
    """
    main = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGINT) if main else None
    ours = main and previous in (signal.default_int_handler, _handler)
    if ours and previous is not _handler:
        signal.signal(signal.SIGINT, _handler)
    before = len(_received)
    try:
        yield
    finally:
        if ours and previous is not _handler:
            signal.signal(signal.SIGINT, previous)
    if len(_received) > before:
        raise Terminated if _received[-1] == signal.SIGTERM else KeyboardInterrupt


class Polled:
    """The SIGINT and SIGTERM received in a :func:`polled` block; :meth:`check` raises the last one."""

    def __init__(self):
        self.signals: list[int] = []

    def check(self) -> None:
        """Raise :class:`Terminated` or :class:`KeyboardInterrupt` for a signal received, at this safe point."""
        if self.signals:
            raise Terminated if self.signals[-1] == signal.SIGTERM else KeyboardInterrupt


@contextlib.contextmanager
def polled():
    """SIGINT (and, under the command line's handlers, SIGTERM) only recorded while the block runs; the
    block raises them at points it chooses (:meth:`Polled.check`).

    For code that waits on other threads or processes (a Dask cluster): raised from a signal handler,
    a ``KeyboardInterrupt`` lands wherever the main thread is, a garbage-collection callback or a
    ``__del__`` included, where it is printed as "Exception ignored" and lost.  Main thread only, and
    only where the handlers are Python's default or :func:`install_handlers`' (elsewhere the block runs
    as it is, and ``check`` raises nothing).
    """
    poll = Polled()
    if threading.current_thread() is not threading.main_thread():
        yield poll
        return

    def record(signum, frame):
        _received.append(signum)
        poll.signals.append(signum)

    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    ours = {signal.SIGINT: (signal.default_int_handler, _handler), signal.SIGTERM: (_handler,)}
    taken = [sig for sig, h in previous.items() if h in ours[sig]]
    for sig in taken:
        signal.signal(sig, record)
    try:
        yield poll
    finally:
        for sig in taken:
            signal.signal(sig, previous[sig])


@contextlib.contextmanager
def deferred():
    """Hold SIGINT and SIGTERM while the block runs (a few renames that must happen together).

    Main thread only (elsewhere the block just runs); the held signals are
    delivered when the block ends.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
