# SPDX-License-Identifier: GPL-3.0-or-later
"""The benchmark: accuracy against the gold standard and the two-line method, honest uncertainty, speed.

    python bench/run.py            # full run (about 15-25 min on 2 cores), writes bench/RESULTS.md + PNGs
    python bench/run.py --quick    # smoke run in a few seconds (few cells, few trials)

Everything is regenerated from scratch: synthetic Monte Carlo (fixed seeds), real photos from
../shared/datasets (skipped cleanly when absent), solve latency and the Blender timings. Raw numbers go to
bench/_work/results-*.pkl (not committed) so ``--report-only`` can re-render the report.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (HERE, ROOT):
    if p not in sys.path:
        sys.path.insert(0, p)
# One BLAS thread per process: the matrices are 3x3, and the machine is shared.
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: 3 cells x 20 trials, short timings")
    ap.add_argument("--trials", type=int, default=None, help="trials per Monte Carlo cell (default 500)")
    ap.add_argument("--workers", type=int, default=None, help="processes for the Monte Carlo (default 2)")
    ap.add_argument(
        "--only",
        default="synthetic,york,chess,snap,speed,detect,blender",
        help="comma-separated sections to run",
    )
    ap.add_argument(
        "--out",
        default=None,
        help="directory for RESULTS.md and the plots (default bench/, or bench/_work/quick with --quick)",
    )
    ap.add_argument(
        "--report-only", action="store_true", help="re-render from the last run's bench/_work/results-*.pkl"
    )
    ap.add_argument(
        "--combine",
        nargs="+",
        metavar="PKL",
        default=None,
        help="write one report from the raw results of several partial runs (bench/_work/results-*.pkl),"
        " e.g. sections run at different times so that the speed section runs on a quiet machine",
    )
    args = ap.parse_args(argv)

    work = os.path.join(HERE, "_work")
    os.makedirs(work, exist_ok=True)
    import report

    if args.out is None:
        args.out = os.path.join(work, "quick") if args.quick else HERE
    os.makedirs(args.out, exist_ok=True)
    tag = "full" if os.path.abspath(args.out) == HERE else os.path.basename(os.path.abspath(args.out))
    raw_path = os.path.join(work, f"results-{tag}.pkl")
    if args.combine:
        report.write(combine_runs(args.combine), args.out)
        print(f"wrote {os.path.join(args.out, 'RESULTS.md')}")
        return 0
    if args.report_only:
        with open(raw_path, "rb") as fh:
            raw = pickle.load(fh)
        report.write(raw, args.out)
        print(f"wrote {os.path.join(args.out, 'RESULTS.md')}")
        return 0

    trials = args.trials or (20 if args.quick else 500)
    workers = args.workers or (1 if args.quick else 2)
    sections = set(args.only.split(","))
    t_start = time.time()
    raw = {
        "quick": args.quick,
        "trials": trials,
        "workers": workers,
        "sections": sorted(sections),
        "command": " ".join(["python bench/run.py", *(argv if argv is not None else sys.argv[1:])]),
    }
    raw["environment"] = report.environment()

    def log(msg):
        print(f"[{time.time() - t_start:7.1f} s] {msg}", flush=True)

    if "synthetic" in sections:
        import montecarlo

        t0 = time.time()
        raw["synthetic"] = montecarlo.run(args.quick, trials, workers, log=log)
        raw["synthetic_seconds"] = time.time() - t0
        log(f"synthetic Monte Carlo done ({raw['synthetic_seconds']:.0f} s)")
    if "york" in sections or "chess" in sections:
        import real

        if "york" in sections:
            raw["york"] = real.york_run(log=log, limit=8 if args.quick else None)
            if raw["york"] is None:
                log(f"york: {real.YORK} absent, skipped")
            else:
                raw["york_residuals"] = real.york_residuals_by_length(raw["york"])
        if "chess" in sections:
            raw["chess"] = real.chess_run(log=log)
            if raw["chess"] is None:
                log(f"chessboard: {real.CHESS} absent, skipped")
    if "snap" in sections:
        import snap

        raw["snap"] = snap.run(quick=args.quick, log=log)
        log(f"snap done ({raw['snap']['seconds']:.0f} s)")
    if "speed" in sections:
        import speed

        raw["speed"] = speed.solve_latency(args.quick, log=log)
        raw["speed_other"] = speed.other_latency(args.quick, log=log)
    if "detect" in sections:
        import detect

        raw["detect"] = detect.run(args.quick, log=log)
        detect.pictures(os.path.join(args.out, "plot_detect.png"))
    if "lens" in sections:  # not in the default run: python bench/run.py --only lens (bench/lens.py)
        import lens

        raw["lens"] = lens.run(args.quick, trials=args.trials, workers=workers, log=log)
    if "blender" in sections:
        import speed

        raw["blender"] = speed.blender_timings(log=log)
        log(f"blender timings: {raw['blender']}")
    raw["runtime_s"] = time.time() - t_start
    with open(raw_path, "wb") as fh:
        pickle.dump(raw, fh)
    report.write(raw, args.out)
    log(f"wrote {os.path.join(args.out, 'RESULTS.md')} (total {raw['runtime_s']:.0f} s)")
    return 0


def combine_runs(paths):
    """One raw result dict from several partial runs' pickles.

    Each part keeps its own command, date, commit and run time in ``raw["parts"]`` (the report lists
    them); a section present in two parts is taken from the later file on the command line.
    """
    parts = []
    for path in paths:
        with open(path, "rb") as fh:
            parts.append(pickle.load(fh))
    if any(part["quick"] for part in parts):
        raise SystemExit("--combine: refusing to mix a --quick smoke run into a report")
    combined = {}
    for part in parts:
        combined.update(part)
    combined["sections"] = sorted({name for part in parts for name in part["sections"]})
    combined["runtime_s"] = sum(part["runtime_s"] for part in parts)
    combined["workers"] = max(part["workers"] for part in parts)
    combined["command"] = "python bench/run.py --combine " + " ".join(os.path.basename(p) for p in paths)
    combined["parts"] = [
        {
            "command": part["command"],
            "sections": part["sections"],
            "date": part["environment"]["date"],
            "commit": part["environment"]["commit"],
            "dirty": part["environment"]["dirty"],
            "runtime_s": part["runtime_s"],
        }
        for part in parts
    ]
    return combined


if __name__ == "__main__":
    sys.exit(main())
