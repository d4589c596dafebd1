# SPDX-License-Identifier: GPL-3.0-or-later
"""Speed: solve latency with covariances, and the Blender-side timings (in a separate bpy process).

Latency is wall-clock ``time.perf_counter`` around ``solve_problem`` on a problem dict with N endpoint
lines split evenly over two sets (given noise, so Props. 1-3 run with covariances), after warm-up, with
the garbage collector left on as in Blender.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
from synth import floor_trial

from kanatani_addon.nvector import solve_problem

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ZIP = os.path.join(ROOT, "dist", "kanatani_calibration-0.1.0.zip")
SIZES = (6, 60, 600, 6000)
BLOCKS = 5


def _problem(n_lines, seed=7, estimated_noise=False):
    trial = floor_trial(40, 1.0, seed, per_set=n_lines // 2)
    prob = trial.problem()
    if estimated_noise:
        prob.pop("line_noise_px", None)
    return prob


def solve_latency(quick: bool, log=print):
    """{n_lines: {"median_ms", "p95_ms", "reps", "best_block_median_ms", "load_average", and the same
    with the suffix _estimated_noise}}."""
    out = {}
    for n in SIZES if not quick else SIZES[:3]:
        reps = {6: 2000, 60: 1000, 600: 200, 6000: 40}[n]
        if quick:
            reps = max(3, reps // 100)
        row = {}
        for key, est in (("", False), ("_estimated_noise", True)):
            prob = _problem(n, estimated_noise=est)
            t0 = time.perf_counter()
            solve_problem(prob)
            first = time.perf_counter() - t0
            # keep each size within about 30 s even when a solve is slow (never fewer than 5 repetitions)
            count = max(min(reps, 5), min(reps, int(30.0 / max(first, 1e-6))))
            for _ in range(min(3, count)):
                solve_problem(prob)
            times = np.empty(count)
            for i in range(count):
                t0 = time.perf_counter()
                solve_problem(prob)
                times[i] = time.perf_counter() - t0
            row[f"reps{key}"] = count
            row[f"median_ms{key}"] = float(1000 * np.median(times))
            row[f"p95_ms{key}"] = float(1000 * np.percentile(times, 95))
            # The machine is shared: the median of the least disturbed of BLOCKS consecutive blocks is the
            # latency of the code itself (timeit's "best of" idea); both are reported.
            blocks = np.array_split(times, min(BLOCKS, count))
            row[f"best_block_median_ms{key}"] = float(1000 * min(np.median(b) for b in blocks))
        row["load_average"] = os.getloadavg()[0]
        row["profile"] = profile_breakdown(n, runs=max(1, min(50, count // 4)))
        out[n] = row
        log(f"  speed: {n} lines: median {row['median_ms']:.3f} ms, p95 {row['p95_ms']:.3f} ms")
    return out


def other_latency(quick: bool, log=print):
    """Median latency of other problem kinds: the 9-point board (grid mode, with and without App. D) and
    edge-point lines (Appendix A fits inside the solve). Returns [(label, median_ms, reps)]."""
    from synth import EDGE_POINT_DENSITY, board_trial

    cases = [
        ("board, grid mode, App. D on (9 points)", board_trial(40, 1.0, 3).problem()),
        ("board, grid mode, App. D off", board_trial(40, 1.0, 3).problem(grid_correction=False)),
    ]
    edge = floor_trial(40, 1.0, 11, per_set=30, edge_points=True).problem()
    count = sum(len(ln["edge_points"]) for lines in edge["lines"].values() for ln in lines)
    cases.append((f"60 edge-point lines ({count} points, {EDGE_POINT_DENSITY:g} per px)", edge))
    out = []
    for label, prob in cases:
        t0 = time.perf_counter()
        solve_problem(prob)
        first = time.perf_counter() - t0
        reps = max(5, min(10 if quick else 300, int(20.0 / max(first, 1e-6))))
        times = np.empty(reps)
        for i in range(reps):
            t0 = time.perf_counter()
            solve_problem(prob)
            times[i] = time.perf_counter() - t0
        out.append((label, float(1000 * np.median(times)), reps))
        log(f"  speed: {label}: median {out[-1][1]:.3f} ms")
    return out


def blender_timings(log=print, timeout=600):
    """Run bench/blender_timing.py in a fresh venv python (bpy) process; returns its JSON or a reason."""
    if not os.path.isfile(ZIP):
        return {"error": f"{os.path.relpath(ZIP, ROOT)} is missing (run `make build`)"}
    script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "blender_timing.py")
    try:
        proc = subprocess.run(
            [sys.executable, script, ZIP], capture_output=True, text=True, timeout=timeout, cwd=ROOT
        )
    except subprocess.TimeoutExpired:
        return {"error": f"the bpy timing process did not finish in {timeout} s"}
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith("BENCH_JSON "):
            return json.loads(line[len("BENCH_JSON ") :])
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
    return {"error": "the bpy timing process failed: " + " | ".join(tail)}


def profile_breakdown(n_lines, runs, top=6):
    """Where a solve spends its time, from one cProfile pass over ``runs`` solves.

    Returns dict(calls_per_solve, cumulative=[(function, share)], self=[(function, share)]): the core's
    functions by cumulative share of solve_problem, and any function (numpy included) by its own share.
    The profiler inflates small calls, so read the shares, not absolute times.
    """
    import cProfile
    import pstats

    prob = _problem(n_lines)
    solve_problem(prob)
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(runs):
        solve_problem(prob)
    prof.disable()
    st = pstats.Stats(prof)
    total = None
    cum, own = [], []
    for (path, line, name), (_, ncalls, tottime, cumtime, _) in st.stats.items():
        short = os.path.relpath(path, ROOT) if path.startswith(ROOT) else os.path.basename(path)
        label = f"{short}:{line} {name}" if line else name
        if name == "solve_problem" and "kanatani_addon" in path:
            total = cumtime
        if "kanatani_addon" in path:
            cum.append((label, cumtime))
        own.append((label, tottime, ncalls / runs))
    total = total or 1.0
    cum.sort(key=lambda r: -r[1])
    own.sort(key=lambda r: -r[1])
    return {
        "calls_per_solve": st.total_calls / runs,
        "cumulative": [(lab, t / total) for lab, t in cum[1 : top + 1]],
        "self": [(lab, t / total, n) for lab, t, n in own[:top]],
    }
