#!/usr/bin/env python3
"""Where 2 threads lose throughput on short plans: the compiled call, the planner's Python, the pool.

``bench_node_loop.py`` measures 64 single targets on 1 and 2 threads. This script splits the result
to show what limits it. It uses the same 64 targets (``numpy.random.default_rng(2026)``), sorted into
two groups: those the compiled loop finishes in one C call, and those that need a search.

Each case runs on 1 and 2 threads, interleaved over ``--rounds`` rounds. The ratio is the median of
each round's (1 thread) / (2 threads) wall time. The cases:

* ``plan_qp`` through ``ThreadPoolExecutor.map`` (the issue's measurement), for each group and for all;
* the compiled call alone (a fresh ``LoopState`` and ``CompiledLoop.run``, the C code of a one-call
  plan with about 15 us of Python around it), through the pool and through two plain threads that
  each take half of the targets;
* ``plan_qp`` through the same plain threads;
* a reference: ``hashlib.sha256`` of a buffer sized to take as long as the median compiled call. It
  is C code that releases the GIL and allocates nothing, through the pool.

For the compiled call it also gives the thread CPU time (``time.thread_time``) and the wall time per
call, on 1 and on 2 threads. When the CPU time stays the same and the wall time grows, the call spends
the difference waiting for the GIL, not computing.

Writes ``results/bench_thread_scaling.json`` and prints a table. Usage:
``python scripts/bench_thread_scaling.py [--rounds 25]``.
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from benchlib import machine, table, write_json

import eqplan
from eqplan.planners import compiled_loop
from eqplan.planners.node_solver import NodeSolver
from eqplan.planners.qp import LOOP_LIMITS, PREDICTORS, QPOptions, plan_qp

ROOT = Path(__file__).resolve().parent.parent


def targets(count: int = 64) -> list:
    """The single-target problems of ``bench_node_loop.py`` (the hardening test's construction)."""
    sys.path.insert(0, str(ROOT))
    from tests.conftest import random_active
    from tests.test_hardening import waypoints

    rng = np.random.default_rng(2026)
    arm = eqplan.load_problem().arm
    frames = arm.fk_chain(random_active(rng, arm, count))
    return [waypoints(f[None, :3, 3], f[None, :3, 2]) for f in frames]


def plain_threads(job, items: list, n: int) -> None:
    """``job`` of every item on ``n`` plain threads, each taking every n-th item (no futures, no queue)."""
    parts = [items[k::n] for k in range(n)]
    threads = [threading.Thread(target=lambda part=part: [job(i) for i in part]) for part in parts]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def ratio(run, rounds: int) -> dict:
    """``run(n)`` for n = 1 and 2, interleaved over ``rounds`` rounds after a warm-up of each."""
    run(1), run(2)
    times = {1: [], 2: []}
    for _ in range(rounds):
        for n in (1, 2):
            t0 = time.perf_counter()
            run(n)
            times[n].append(time.perf_counter() - t0)
    per_round = sorted(a / b for a, b in zip(times[1], times[2], strict=True))
    q = statistics.quantiles(per_round, n=4)
    return {
        "one_thread_s": statistics.median(times[1]),
        "two_threads_s": statistics.median(times[2]),
        "median_round_ratio": statistics.median(per_round),
        "round_ratio_quartiles": [q[0], q[2]],
    }


class CompiledCall:
    """The compiled loop's call for one problem with the least Python around it: a fresh
    :class:`~eqplan.planners.compiled_loop.LoopState` and :meth:`~.compiled_loop.CompiledLoop.run`, as
    :func:`~eqplan.planners.qp.plan_qp` makes them. The answers are compared with ``plan_qp``'s."""

    def __init__(self, problems: list, opts: QPOptions):
        self.problems, self.opts = problems, opts
        solver = NodeSolver(problems[0], opts)
        self.loop = solver.box_loop()
        if self.loop is None:
            raise SystemExit("the compiled node loop is not available (EQPLAN_NO_JIT or no compiler)")
        self.lb, self.ub = solver.limits.lb, solver.limits.ub
        self.q0 = solver.limits.project(problems[0].start.reshape(-1).astype(float))
        self.tol = dict(pos_tol=opts.pos_tol * 0.5, dir_tol=solver.dir_tol * 0.5)
        self.degree = PREDICTORS[opts.predictor]
        self.dof = problems[0].arm.dof

    def __call__(self, i: int) -> tuple[np.ndarray, float, float]:
        """The planned node of problem ``i``, and the call's thread CPU time and wall time [s]."""
        tg = self.problems[i].targets
        out = np.zeros((tg.nodes, self.dof))
        solves = np.zeros(1, dtype=np.intc)
        state = compiled_loop.LoopState(tg.positions, tg.directions, {}, out, self.q0, self.degree, solves)
        c0, w0 = time.thread_time(), time.perf_counter()
        self.loop.run(0, state, self.lb, self.ub, self.tol, self.opts, LOOP_LIMITS)
        return out, time.thread_time() - c0, time.perf_counter() - w0


def cpu_and_wall(call: CompiledCall, items: list, rounds: int) -> dict:
    """The median thread CPU time and wall time of one compiled call, on 1 and on 2 threads (the pool)."""
    out = {}
    for n in (1, 2):
        with ThreadPoolExecutor(n) as pool:
            list(pool.map(call, items))
            got = [r for _ in range(rounds) for r in pool.map(call, items)]
        out[f"{n}_thread"] = {
            "cpu_s": statistics.median(r[1] for r in got),
            "wall_s": statistics.median(r[2] for r in got),
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=25, help="rounds of 1 then 2 threads per case")
    args = ap.parse_args()
    problems = targets()
    opts = QPOptions()
    plans = [plan_qp(p, opts) for p in problems]
    single = [i for i, p in enumerate(plans) if p.info["node_strategies"]["search"] == 0]
    searched = [i for i in range(len(problems)) if i not in single]
    call = CompiledCall(problems, opts)
    for i in single:  # the call alone plans what plan_qp plans
        if not np.array_equal(call(i)[0], plans[i].active.reshape(1, -1)):
            raise SystemExit(f"target {i}: the compiled call alone differs from plan_qp")
    job = lambda i: plan_qp(problems[i], opts).active  # noqa: E731
    pools = {n: ThreadPoolExecutor(n) for n in (1, 2)}
    # a C reference of the compiled call's length: sha256 releases the GIL on buffers over 2 kB
    call_s = statistics.median(call(i)[2] for i in single for _ in range(5))
    per_byte = min(timeit_sha(1 << 20) for _ in range(5)) / (1 << 20)
    buffer = bytes(max(4096, int(call_s / per_byte)))
    cases = {
        "plan_qp, pool: all 64": lambda n: list(pools[n].map(job, range(len(problems)))),
        f"plan_qp, pool: {len(single)} in one C call": lambda n: list(pools[n].map(job, single)),
        f"plan_qp, pool: {len(searched)} searched": lambda n: list(pools[n].map(job, searched)),
        "plan_qp, plain threads: one-call targets": lambda n: plain_threads(job, single, n),
        "compiled call alone, pool": lambda n: list(pools[n].map(call, single)),
        "compiled call alone, plain threads": lambda n: plain_threads(call, single, n),
        "sha256 of the call's length, pool": lambda n: list(
            pools[n].map(lambda _: hashlib.sha256(buffer).digest(), single)
        ),
    }
    data = {
        "machine": machine(),
        "targets": len(problems),
        "one_call_targets": single,
        "searched_targets": searched,
        "rounds": args.rounds,
        "compiled_call_s": call_s,
        "cases": {},
    }
    for name, run in cases.items():
        data["cases"][name] = ratio(run, args.rounds)
    data["compiled_call_cpu_wall"] = cpu_and_wall(call, single, max(5, args.rounds // 5))
    for pool in pools.values():
        pool.shutdown()
    path = write_json("bench_thread_scaling.json", data)
    rows = []
    for name, r in data["cases"].items():
        lo, hi = r["round_ratio_quartiles"]
        one, two = r["one_thread_s"] * 1e3, r["two_threads_s"] * 1e3
        rows.append([name, f"{one:.2f} ms", f"{two:.2f} ms", f"{r['median_round_ratio']:.2f}x ({lo:.2f}-{hi:.2f})"])
    print(table(["1 vs 2 threads", "1 thread", "2 threads", "ratio per round (quartiles)"], rows))
    cw = data["compiled_call_cpu_wall"]
    rows = [
        [f"{n} thread(s)", f"{cw[f'{n}_thread']['cpu_s'] * 1e6:.1f} us", f"{cw[f'{n}_thread']['wall_s'] * 1e6:.1f} us"]
        for n in (1, 2)
    ]
    print(table(["compiled call (pool)", "thread CPU", "wall"], rows))
    print(f"wrote {path}")
    return 0


def timeit_sha(size: int) -> float:
    """Seconds of one sha256 of ``size`` zero bytes."""
    data = bytes(size)
    t0 = time.perf_counter()
    hashlib.sha256(data).digest()
    return time.perf_counter() - t0


if __name__ == "__main__":
    sys.exit(main())
