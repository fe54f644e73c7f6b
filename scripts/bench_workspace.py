#!/usr/bin/env python3
"""Workspace maps: problems per second on 1 and 2 workers, Dask's overhead per chunk, in one run.

The paper's arm, a grid of ``--step`` m and ``--directions`` tip directions.
One worker is this process (no Dask); two are a ``LocalCluster`` of two
processes, started and warmed up (each worker builds its models on a first
small chunk) before the clock starts, so that the rate is the steady one.
Interleaved: 1 worker, 2 workers, 1, 2, ... ``--repeats`` times.  Dask's
overhead per chunk is the time per chunk of a map of empty chunks.  Writes
``results/bench_workspace.json`` and prints a table with an estimate for
100 workers.  Usage: ``python scripts/bench_workspace.py [--step 0.4] [--directions 6]``.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time

import numpy as np
from benchlib import machine, table, write_json

import eqplan
from eqplan.parallel import WORKER_ENV, run_chunks
from eqplan.workspace import MapSpec, WorkspaceMap, chunks, fibonacci_directions, solve_chunk


def nothing(chunk):
    return chunk["first"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=0.4)
    ap.add_argument("--directions", type=int, default=6)
    ap.add_argument("--chunk", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    spec = MapSpec.of(eqplan.load_problem(), args.step, fibonacci_directions(args.directions))
    work = chunks(spec, args.chunk)
    problems = sum(c["count"] for c in work)
    solve_chunk(work[0])  # this process's models
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", env=WORKER_ENV)
    client = Client(cluster)
    try:
        run_chunks(solve_chunk, work[:2], client=client)  # each worker's models
        rates = {1: [], 2: []}
        maps = {}
        for _ in range(args.repeats):
            for w in (1, 2):
                t0 = time.perf_counter()
                parts = (
                    run_chunks(solve_chunk, work, workers=1) if w == 1 else run_chunks(solve_chunk, work, client=client)
                )
                rates[w].append(problems / (time.perf_counter() - t0))
                maps[w] = WorkspaceMap.assemble(spec, parts)
        empty = [{"first": i} for i in range(400)]
        run_chunks(nothing, empty[:10], client=client)
        t0 = time.perf_counter()
        run_chunks(nothing, empty, client=client)
        overhead = (time.perf_counter() - t0) / len(empty)
    finally:
        client.close()
        cluster.close()
    same = all(np.array_equal(getattr(maps[1], k), getattr(maps[2], k)) for k in ("reached", "active", "iterations"))
    r1, r2 = statistics.median(rates[1]), statistics.median(rates[2])
    per_chunk = args.chunk / r1  # seconds of work in one chunk, one core
    est100 = 100 / (per_chunk + overhead) * args.chunk
    out = {
        "machine": machine(),
        "step_m": args.step,
        "directions": args.directions,
        "problems": problems,
        "chunk": args.chunk,
        "chunks": len(work),
        "repeats": args.repeats,
        "problems_per_s_1_worker": r1,
        "problems_per_s_2_workers": r2,
        "speedup_2_over_1": r2 / r1,
        "dask_overhead_per_chunk_s": overhead,
        "work_per_chunk_s": per_chunk,
        "estimate_100_workers_problems_per_s": est100,
        "same_map_1_and_2_workers": same,
        "summary": maps[2].summary(),
    }
    path = write_json("bench_workspace.json", out)
    print(f"paper arm, {problems} problems ({len(work)} chunks of {args.chunk}); machine: {out['machine']['cpu']}")
    print(table(["workers", "problems/s", "vs 1"], [[1, f"{r1:.0f}", "1.00"], [2, f"{r2:.0f}", f"{r2 / r1:.2f}"]]))
    print(
        f"Dask overhead per chunk {overhead * 1e3:.2f} ms against {per_chunk * 1e3:.0f} ms of work; "
        f"100 workers: about {est100:.0f} problems/s; same map on 1 and 2 workers: {same}"
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
