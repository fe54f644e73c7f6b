"""Chunks of work in parallel on Dask (``dask.distributed``), from one machine to a cluster.

:func:`run_chunks` maps a function over descriptions of work (plain data:
problem descriptions, never compiled objects) and returns the results in the
order of the descriptions:

* ``workers = 1`` and no scheduler: in this process, one chunk after the
  other (small jobs need no cluster);
* otherwise on a ``LocalCluster`` of ``workers`` processes with one thread
  each (OpenMP held to one thread per worker, so that workers do not fight
  for the cores), or on an existing cluster at ``scheduler``.

Each worker process builds (and compiles) its models once, on its first
chunk: the model caches live per process.  A worker that dies mid-run costs
no results: Dask runs its chunks again elsewhere (``retries`` more times
for a chunk whose own code failed).  The results do not depend on where a
chunk ran.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

from .errors import EqplanError
from .interrupt import polled

log = logging.getLogger(__name__)

#: Environment of each worker process: one OpenMP thread, idle threads asleep.
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE", "OPENBLAS_NUM_THREADS": "1"}


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


#: Seconds to reach an existing scheduler before giving up (Dask's own default waits 30 s).
CONNECT_TIMEOUT = 5.0
#: Schemes of Dask's communication layer that a scheduler address may use.
SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")


class SchedulerError(EqplanError):
    """A scheduler address that is malformed or that does not answer (the CLI exits 2)."""


def check_scheduler(address: str) -> str:
    """``address`` when it reads ``scheme://host:port`` (a known scheme, a port in 1..65535), else a
    :class:`SchedulerError` saying what is expected."""
    expected = f"expected scheme://host:port with a scheme of {', '.join(SCHEMES)} (e.g. tcp://10.0.0.5:8786)"
    scheme, sep, rest = str(address).partition("://")
    host, colon, port = rest.rpartition(":")
    if not sep or scheme not in SCHEMES or not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SchedulerError(f"--scheduler {address!r}: {expected}")
    return address


def run_chunks(
    fn: Callable[[Any], Any],
    chunks: Sequence[Any],
    workers: int = 1,
    scheduler: str | None = None,
    on_done: Callable[[int], None] | None = None,
    retries: int = 2,
    client=None,
) -> list[Any]:
    """``[fn(c) for c in chunks]``, in parallel as described in the module docstring.

    on_done(i): called in this process after chunk ``i`` is back (progress);
    client: an open ``distributed.Client`` to use (kept open), instead of a
    new cluster.
    """
    if client is not None:
        return _map(client, fn, chunks, on_done, retries)
    if scheduler is None and workers <= 1:
        out = []
        for i, c in enumerate(chunks):
            out.append(fn(c))
            if on_done is not None:
                on_done(i)
        return out
    from distributed import Client, LocalCluster

    cluster = None
    # Dask's own INFO lines (workers starting, connections closing) are not this run's output
    quiet = logging.getLogger("distributed")
    if quiet.getEffectiveLevel() < logging.ERROR and not log.isEnabledFor(logging.DEBUG):
        quiet.setLevel(logging.CRITICAL)
    client = None
    with polled() as poll:  # a Ctrl-C is raised here, between waits, never inside Dask's callbacks
        try:
            if scheduler is None:
                with _children_ignore_interrupts():  # only until the worker processes exist
                    cluster = LocalCluster(
                        n_workers=0,
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address=":0",  # any free port: never a clash with another run
                        silence_logs=logging.ERROR,
                        env=WORKER_ENV,  # passed on to each worker's nanny
                    )
                    cluster.scale(workers)
                    _wait_spawned(workers)
                poll.check()
                client = Client(cluster)
                _wait_workers(client, workers, poll)
            else:
                check_scheduler(scheduler)
                try:
                    client = Client(scheduler, timeout=CONNECT_TIMEOUT)
                except Exception as exc:  # refused, unreachable, no answer in time, or not a Dask scheduler
                    raise SchedulerError(
                        f"--scheduler {scheduler}: cannot connect to a Dask scheduler there within "
                        f"{CONNECT_TIMEOUT:g} s: {exc}"
                    ) from exc
            return _map(client, fn, chunks, on_done, retries, poll.check)
        finally:  # a second Ctrl-C meanwhile is only recorded
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()


#: How often a wait on the cluster looks for a Ctrl-C [s].
POLL = 0.1


def _wait_workers(client, count: int, poll) -> None:
    """Until ``count`` workers are up, looking for a Ctrl-C every :data:`POLL` seconds."""
    while True:
        try:
            client.wait_for_workers(count, timeout=POLL)
            return
        except TimeoutError:
            poll.check()


#: Longest wait for the local workers' processes to be spawned [s] (they start within a second here).
SPAWN_TIMEOUT = 60.0


def _wait_spawned(count: int) -> None:
    """Until ``count`` worker processes of this process exist (spawned by the nannies in the background)."""
    import multiprocessing

    deadline = time.monotonic() + SPAWN_TIMEOUT
    while len(multiprocessing.active_children()) < count and time.monotonic() < deadline:
        time.sleep(0.01)


@contextlib.contextmanager
def _children_ignore_interrupts():
    """SIGINT ignored while the local workers start, so that they start ignoring it.

    A Ctrl-C at a terminal reaches every process of its group: the workers would each die with a
    ``KeyboardInterrupt`` trace (asyncio's), while this process ends the run itself, closing the
    cluster.  An ignored signal stays ignored in a child process (across ``exec``), and Python and
    asyncio then install no handler of their own.  (A blocked signal would be held for this process
    instead of lost, but the workers were measured to start with it unblocked.)  It is held only while
    the worker processes are spawned (:func:`_wait_spawned`), a fraction of a second: a Ctrl-C then is
    lost, and one while they start up is this process's.  Main thread only.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _map(client, fn, chunks, on_done, retries, check=lambda: None) -> list[Any]:
    """Every chunk through ``fn`` on the cluster, in order; ``check()`` between waits of :data:`POLL` s."""
    from distributed import wait

    with warnings.catch_warnings():  # the chunks are the data (points and seeds): a large graph on purpose
        warnings.filterwarnings("ignore", message="Sending large graph", category=UserWarning)
        futures = client.map(fn, list(chunks), pure=False, retries=retries)
    index = {f.key: i for i, f in enumerate(futures)}
    out: list[Any] = [None] * len(futures)
    pending = list(futures)
    while pending:
        check()
        try:
            done, rest = wait(pending, timeout=POLL, return_when="FIRST_COMPLETED")
        except TimeoutError:
            continue
        for fut in done:
            i = index[fut.key]
            out[i] = fut.result()
            if on_done is not None:
                on_done(i)
        pending = list(rest)
    return out
