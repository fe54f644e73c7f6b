#!/usr/bin/env python3
"""qp's compiled node loop against its Python loop and against an older commit, and threads.

1. **Free arc**: ``plan_qp`` on the paper's arc with the compiled loop, with the Python loop
   (``compiled_loop=false``), and with the code of ``--base`` (default 2971964, before the compiled
   loop), each in its own fresh process, the three interleaved over ``--rounds`` rounds; each process
   reports the median of ``--repeats`` plans after warming up.  The table gives the medians over the
   rounds and the ratios of each round's medians (median over rounds).
2. **Threads**: ``eqplan.solve`` (motion included) and ``plan_qp`` alone on 64 reachable single targets,
   from 1 and from 2 threads, interleaved over ``--thread-rounds`` rounds; the throughput ratio of the
   medians, the median and quartiles of the per-round ratios, and whether the answers are identical.

Writes ``results/bench_node_loop.json``.  Usage: ``python scripts/bench_node_loop.py [--rounds 5]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from benchlib import machine, table, write_json

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, statistics, sys, time
sys.path.insert(0, sys.argv[1])
import eqplan
from eqplan.planners.qp import QPOptions, plan_qp
opts = QPOptions(**json.loads(sys.argv[2]))
problem = eqplan.load_problem()
for _ in range(5):
    plan = plan_qp(problem, opts)
times = []
for _ in range(int(sys.argv[3])):
    t0 = time.perf_counter()
    plan = plan_qp(problem, opts)
    times.append(time.perf_counter() - t0)
print(json.dumps({"median_s": statistics.median(times), "status": plan.status.value, "file": eqplan.__file__}))
"""


def child(tree: Path, options: dict, repeats: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(tree), json.dumps(options), str(repeats)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
        cwd=tempfile.gettempdir(),
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def free_arc(base: str, rounds: int, repeats: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="eqplan-base-") as tmp:
        old = Path(tmp) / "tree"
        old.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", base, "eqplan"], capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(old)], input=archive.stdout, check=True)
        configs = {
            "compiled loop": (ROOT, {}),
            "Python loop": (ROOT, {"compiled_loop": False}),
            f"commit {base}": (old, {}),
        }
        per_round = {name: [] for name in configs}
        for _ in range(rounds):
            for name, (tree, options) in configs.items():
                r = child(tree, options, repeats)
                assert r["file"].startswith(str(tree)), r["file"]  # the tree meant, not an installed copy
                per_round[name].append(r["median_s"])
    first = f"commit {base}"
    rows = {}
    for name, times in per_round.items():
        rows[name] = {
            "median_s": statistics.median(times),
            "rounds_s": times,
            f"ratio_to_{base}": statistics.median(t / b for t, b in zip(times, per_round[first], strict=True)),
        }
    return {"base": base, "rounds": rounds, "repeats_per_process": repeats, "configs": rows}


def threads(count: int, repeats: int) -> dict:
    import eqplan
    from eqplan.planners.qp import QPOptions, plan_qp

    sys.path.insert(0, str(ROOT))
    from tests.conftest import random_active
    from tests.test_hardening import waypoints

    rng = np.random.default_rng(2026)
    arm = eqplan.load_problem().arm
    frames = arm.fk_chain(random_active(rng, arm, count))
    problems = [waypoints(f[None, :3, 3], f[None, :3, 2]) for f in frames]
    opts = QPOptions()
    jobs = {
        "eqplan.solve (motion included)": lambda p: eqplan.solve(p, "qp").active,
        "plan_qp alone": lambda p: plan_qp(p, opts).active,
    }
    out = {}
    # pools made once: a thread's first call of each compiled model allocates its own buffers
    pools = {n: ThreadPoolExecutor(n) for n in (1, 2)}
    for name, job in jobs.items():
        for pool in pools.values():  # warm up: models built, every thread's buffers made
            list(pool.map(job, problems))
        times = {1: [], 2: []}
        answers = {}
        for _ in range(repeats):
            for n, pool in pools.items():
                t0 = time.perf_counter()
                answers[n] = list(pool.map(job, problems))
                times[n].append(time.perf_counter() - t0)
        same = all(np.array_equal(a, b) for a, b in zip(answers[1], answers[2], strict=True))
        one, two = statistics.median(times[1]), statistics.median(times[2])
        ratios = sorted(a / b for a, b in zip(times[1], times[2], strict=True))  # per round: load falls on both
        quartiles = statistics.quantiles(ratios, n=4)
        out[name] = {
            "one_thread_s": one,
            "two_threads_s": two,
            "throughput_ratio": one / two,
            "median_round_ratio": statistics.median(ratios),
            "round_ratio_quartiles": [quartiles[0], quartiles[2]],
            "identical": same,
        }
    for pool in pools.values():
        pool.shutdown()
    return {"targets": count, "repeats": repeats, "jobs": out}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="2971964", help="the commit to compare with (default 2971964)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=21, help="plans timed per process")
    ap.add_argument("--thread-rounds", type=int, default=31, help="rounds of 1 then 2 threads")
    args = ap.parse_args()
    data = {"machine": machine(), "free_arc": free_arc(args.base, args.rounds, args.repeats)}
    data["threads"] = threads(64, args.thread_rounds)
    path = write_json("bench_node_loop.json", data)
    fa = data["free_arc"]
    key = f"ratio_to_{fa['base']}"
    rows = [[name, f"{r['median_s'] * 1e3:.2f} ms", f"{r[key]:.3f}"] for name, r in fa["configs"].items()]
    print(table(["qp on the paper arc", "median", f"x commit {fa['base']}"], rows))
    rows = []
    for name, r in data["threads"]["jobs"].items():
        one, two = f"{r['one_thread_s'] * 1e3:.1f} ms", f"{r['two_threads_s'] * 1e3:.1f} ms"
        lo, hi = r["round_ratio_quartiles"]
        spread = f"{r['median_round_ratio']:.2f}x ({lo:.2f}-{hi:.2f})"
        rows.append([name, one, two, f"{r['throughput_ratio']:.2f}x", spread, str(r["identical"])])
    head = ["64 single targets", "1 thread", "2 threads", "throughput", "per round (quartiles)", "identical"]
    print(table(head, rows))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
