"""Timing and accuracy of scp_dzone.maths.risk.disk_probability (plain script, no pytest).

Goals (task brief): a single scalar evaluation <= 100 µs, a batched call >= 20,000
evaluations/s, on a 2-core machine. Run: ``python benchmarks/bench_disk_probability.py``.
"""

from __future__ import annotations

import math
import os
import platform
import time

import numpy as np
import scipy
from scipy.stats import ncx2

from scp_dzone.maths.risk import disk_probability

SINGLE_GOAL_US = 100.0
BATCH_GOAL_PER_S = 20_000.0


def cov(l1, l2, theta):
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s], [s, c]])
    return R @ np.diag([l1, l2]) @ R.T


SINGLE = {  # name: (mean, Σ, r, counts towards the goal)
    "isotropic, near": (np.array([0.5, 0.3]), 0.3 * np.eye(2), 1.0, True),
    "anisotropic, cond 100": (np.array([1.0, 0.5]), cov(1.0, 0.01, 0.4), 0.7, True),
    "far (P ~ 1e-52)": (np.array([8.0, 3.0]), 0.25 * np.eye(2), 1.0, True),
    "anisotropic, cond 1e4 (info)": (np.array([1.0, 0.5]), cov(1.0, 1e-4, 0.4), 0.7, False),
}


def median_us(f, calls=2000):
    f()  # warm the node-table cache
    times = np.empty(calls)
    for k in range(calls):
        t = time.perf_counter()
        f()
        times[k] = time.perf_counter() - t
    return 1e6 * float(np.median(times))


def mixed_batch(B, rng):
    """B cases, a third each: isotropic near, anisotropic cond 100 rotated, far-ish."""
    kind = rng.integers(0, 3, B)
    th = rng.uniform(0, np.pi, B)
    c, s = np.cos(th), np.sin(th)
    l1 = rng.uniform(0.1, 1.0, B)
    l2 = np.where(kind == 1, l1 / 100, np.where(kind == 0, l1, l1 / 3))
    S = np.empty((B, 2, 2))
    S[:, 0, 0] = c * c * l1 + s * s * l2
    S[:, 1, 1] = s * s * l1 + c * c * l2
    S[:, 0, 1] = S[:, 1, 0] = c * s * (l1 - l2)
    m = rng.normal(size=(B, 2)) * np.where(kind == 2, 6.0, 1.0)[:, None]
    return m, S, rng.uniform(0.2, 2.0, B)


def verdict(ok):
    return "PASS" if ok else "MISS"


def main():
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}")
    print(f"cpus {os.cpu_count()}, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}\n")

    print(f"single evaluation, median of 2000 calls (goal <= {SINGLE_GOAL_US:.0f} µs)")
    for name, (m, S, r, goal) in SINGLE.items():
        t = median_us(lambda m=m, S=S, r=r: disk_probability(m, S, r))
        tg = median_us(lambda m=m, S=S, r=r: disk_probability(m, S, r, grad=True))
        mark = verdict(t <= SINGLE_GOAL_US) if goal else "    "
        print(f"  {name:30s} {t:8.1f} µs  {mark}   with grad {tg:8.1f} µs")

    B = 100_000
    m, S, r = mixed_batch(B, np.random.default_rng(20240601))
    disk_probability(m[:1000], S[:1000], r[:1000])  # warm the node-table cache
    rates, rates_g = [], []
    for _ in range(3):
        t = time.perf_counter()
        disk_probability(m, S, r)
        rates.append(B / (time.perf_counter() - t))
        t = time.perf_counter()
        disk_probability(m, S, r, grad=True)
        rates_g.append(B / (time.perf_counter() - t))
    rate = float(np.median(rates))
    print(f"\nbatched, {B:,} mixed cases, median of 3 calls (goal >= {BATCH_GOAL_PER_S:,.0f}/s)")
    print(f"  P only      {rate:10,.0f} evaluations/s  {verdict(rate >= BATCH_GOAL_PER_S)}")
    print(f"  with grad   {float(np.median(rates_g)):10,.0f} evaluations/s")

    rng = np.random.default_rng(7)
    n = 5000
    s = 10 ** rng.uniform(-1, 0.5, n)
    mm = rng.normal(size=(n, 2)) * 10 ** rng.uniform(-1, 1, n)[:, None]
    rr = s * 10 ** rng.uniform(-1, 1.2, n)
    P = disk_probability(mm, s[:, None, None] ** 2 * np.eye(2), rr)
    ref = ncx2.cdf((rr / s) ** 2, 2, np.sum(mm**2, axis=1) / s**2)
    err = np.abs(P - ref)
    tail = (ref > 1e-300) & (ref < 1e-6)
    rel = float(np.max(err[tail] / ref[tail])) if np.any(tail) else float("nan")
    print(f"\naccuracy on {n} random isotropic cases vs scipy.stats.ncx2.cdf (goal <= 1e-10)")
    print(f"  max abs error {err.max():.2e}  {verdict(err.max() <= 1e-10)}")
    print(f"  max rel error where 1e-300 < P < 1e-6 ({int(tail.sum())} cases): {rel:.2e}")


if __name__ == "__main__":
    main()
