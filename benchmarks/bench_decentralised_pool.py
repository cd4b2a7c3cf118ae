"""Does the worker pool of ``decentralised`` pay? One Jacobi step at M = N = 6 … 48.

Per team size: the median wall time of a step in process (``workers = 0``) and on a pool of
two workers (``workers = 2``), in the same run; the main process's CPU time per step; and the
pool's *projection* on two idle cores, main-process CPU plus the larger worker's CPU time
(what the wall time would be without other load, IPC latency aside), against the in-process
CPU time per step. On a shared machine the wall ratio measures the load as much as the pool;
the CPU ratio does not.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_decentralised_pool.py [6 12 24 48]
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

import scp_dzone as sd
from scp_dzone.studies.decentralised import team_scenario

REPEATS = 5


def measure(M: int) -> dict:
    sc = team_scenario(M, seed=0)
    z = sc.target_positions(0)
    P = np.repeat(np.eye(2)[None], sc.N, 0)
    out = {"M": M}
    for w in (0, 2):
        planner = sd.Planner(sc, formulation="decentralised", workers=w)
        planner.plan(sc.robots.start, z, P)  # builds the models (and starts the pool)
        wall, main_cpu, worker_cpu = [], [], []
        for _ in range(REPEATS):
            t, c = time.perf_counter(), time.process_time()
            step = planner.plan(sc.robots.start, z, P)
            wall.append(1e3 * (time.perf_counter() - t))
            main_cpu.append(1e3 * (time.process_time() - c))
            if w:
                worker_cpu.append(_largest_worker_cpu(planner, sc, z, P))
        out[f"wall_{w}"] = float(np.median(wall))
        out[f"main_cpu_{w}"] = float(np.median(main_cpu))
        if w:
            out["worker_cpu_max"] = float(np.median(worker_cpu))
            planner.model.close()
        out[f"u_{w}"] = step.u
    out["same_u"] = bool(np.allclose(out.pop("u_0"), out.pop("u_2"), atol=1e-9))
    out["projected_2"] = out["main_cpu_2"] + out["worker_cpu_max"]
    return out


def _largest_worker_cpu(planner, sc, z, P) -> float:
    """The larger of the two workers' CPU time (ms) for one step's Jacobi round."""
    from scp_dzone.formulations.decentralised import _outside, neighbours
    from scp_dzone.problem.step import StepState

    state = StepState.from_arrays(sc, sc.robots.start, z, P)
    known = neighbours(sc, state.x)
    outs = [_outside(sc, state.x, known, state.x, i) for i in range(sc.M)]
    chunks = np.array_split(np.arange(sc.M), 2)
    tasks = [
        (state, c.tolist(), [outs[i] for i in c], [None] * c.size, planner.settings) for c in chunks
    ]
    from scp_dzone.formulations.decentralised import _plan_robots

    parts = list(planner.model.pool.map(_plan_robots, tasks))
    return max(sum(st.info["worker_cpu_ms"] for st in part) for part in parts)


if __name__ == "__main__":
    sizes = [int(a) for a in sys.argv[1:]] or [6, 12, 24, 48]
    print("M   wall: in-process, 2 workers, ratio | CPU: in-process, 2 workers projected, ratio")
    for M in sizes:
        r = measure(M)
        print(
            f"{r['M']:<3d} {r['wall_0']:6.0f} ms {r['wall_2']:6.0f} ms"
            f" {r['wall_2'] / r['wall_0']:5.2f}"
            f" | {r['main_cpu_0']:6.0f} ms {r['projected_2']:6.0f} ms"
            f" {r['projected_2'] / r['main_cpu_0']:5.2f}  same u: {r['same_u']}",
            flush=True,
        )
