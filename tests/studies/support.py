"""A toy study for the runner tests (no tests here): cheap, deterministic, optionally slow
or failing, importable by spawned workers and by a subprocess as
``tests.studies.support``."""

from __future__ import annotations

import os
import sys
import time

import numpy as np
import pandas as pd

from scp_dzone.studies.study import Study


def _axes(quick: bool) -> dict:
    return {"x": tuple(range(4 if quick else 8)), "seed": (0, 1), "delay": (0.0,), "fail_at": (-1,)}


def run_toy_cell(cell: dict) -> pd.DataFrame:
    """Rows that depend only on the cell: x², and seeded normal draws."""
    if cell["x"] == cell["fail_at"]:
        raise ValueError(f"toy cell x = {cell['x']} fails on purpose")
    time.sleep(cell["delay"])
    rng = np.random.default_rng([cell["seed"], cell["x"]])
    return pd.DataFrame(
        {"row": np.arange(3), "square": float(cell["x"] ** 2), "draw": rng.standard_normal(3)}
    )


def reduce_toy(frames) -> dict[str, pd.DataFrame]:
    df = pd.concat(frames, ignore_index=True)
    main = df.groupby("x").agg(square=("square", "first"), draws=("draw", "size")).reset_index()
    return {"toy": main, "seeds": df.groupby("seed").size().rename("rows").reset_index()}


TOY = Study(
    name="toy",
    description="a toy study for tests",
    axes=_axes,
    run_cell=run_toy_cell,
    reduce=reduce_toy,
)


def run_threads_cell(cell: dict) -> pd.DataFrame:
    """The BLAS/OpenMP thread counts and the process a cell ran in."""
    from threadpoolctl import threadpool_info

    counts = [lib["num_threads"] for lib in threadpool_info()]
    return pd.DataFrame({"max_threads": [max(counts)], "pid": [os.getpid()]})


def _threads_axes(quick: bool) -> dict:
    return {"x": tuple(range(4))}


def _reduce_threads(frames) -> dict[str, pd.DataFrame]:
    return {"threads": pd.concat(frames, ignore_index=True)}


THREADS = Study(
    name="threads",
    description="where a cell runs, for tests",
    axes=_threads_axes,
    run_cell=run_threads_cell,
    reduce=_reduce_threads,
)


def main(argv: list[str]) -> int:
    """``python -c`` entry of the subprocess tests: run TOY into argv[0], cells slow."""
    from scp_dzone.studies.runner import Backend, run_study

    run_study(
        TOY,
        out=argv[0],
        overrides={"delay": (float(argv[1]),)},
        backend=Backend(jobs=int(argv[2])),
        progress=False,
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
