# SPDX-License-Identifier: GPL-3.0-or-later
"""The lens estimate (kanatani_addon/nvector/lens_estimate.py): Monte Carlo, the board_lens sample, York
Urban, and the speed of the lens path.

    python bench/lens.py [--trials N] [--quick]      prints the tables (also run by bench/run.py --only lens)

Sections (fixed seeds; trial i of a section uses seed SEED + i, the same scene for every method):
- edge: three sets of 6 lines, 40 edge points per line, 0.3 px RMS 2-D noise, k1 = -0.1 (bench/lens_scenes.py,
  f 800-1400 px on 1280 x 960), noise estimated: k1 RMS error, RMS of error / k1_std, f RMS error with k1
  estimated and with the true k1 given; and with k1 = 0 the fraction of trials within 3 sd of 0.
- endpoints: three sets of 8 endpoint lines (each 20-70% of its visible chord), 0.5 px noise, a known
  lens per scene (k1 uniform in -0.2..0, k2 = 0): median relative focal error with k1 estimated, with the
  true k1, and as a pinhole.
- board_lens: the sample's marks snapped to its picture (edges.snap_line, the block points), k1 estimated.
- york: the York Urban training half (../shared, skipped when absent), three-set photos, the labelled
  segments as endpoint lines and snapped to the photo: the per-photo k1 (against the cross-validated
  -0.06 of bench/real.py) and |df| against the ground truth, with the pinhole for comparison.
- speed: 20,003 endpoint lines (bench/speed.py's problem), with and without a known lens.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (HERE, ROOT):
    if p not in sys.path:
        sys.path.insert(0, p)
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402
from lens_scenes import lens_scene  # noqa: E402

from kanatani_addon.nvector import CalibrationError, solve_problem  # noqa: E402

SEED_EDGE = 700000
SEED_ZERO = 710000
SEED_ENDS = 720000
SEED_ENDS_LENS = 730000
YORK_CROSS_VALIDATED_K1 = -0.06


def _solve(problem):
    try:
        return solve_problem(problem), None
    except CalibrationError as err:
        return None, str(err)


def edge_trial(i, k1=-0.1, seed_base=SEED_EDGE):
    prob, truth = lens_scene(seed_base + i, k=(k1, 0.0, 0.0), per_set=6, edge_points=40, sigma=0.3)
    f = truth["focal_px"]
    t0 = time.perf_counter()
    est, err = _solve({**prob, "lens_distortion": {"estimate": ["k1"]}})
    seconds = time.perf_counter() - t0
    known, err_known = _solve({**prob, "lens_distortion": {"k1": k1}})
    if est is None or known is None:
        return {"error": err or err_known}
    L = est["lens_distortion"]
    return {
        "error": None,
        "k1": L["k1"],
        "k1_std": L["k1_std"],
        "k1_z": L["k1_z"],
        "significant": L["k1_significant"],
        "df": est["focal_px"] - f,
        "f_std": est["focal_std_px"],
        "df_known": known["focal_px"] - f,
        "f_std_known": known["focal_std_px"],
        "seconds": seconds,
        "solves": L["solves"],
    }


def endpoint_trial(i):
    rng = np.random.default_rng(SEED_ENDS_LENS + i)
    k1 = float(rng.uniform(-0.2, 0.0))
    prob, truth = lens_scene(
        SEED_ENDS + i, k=(k1, 0.0, 0.0), per_set=8, edge_points=0, sigma=0.5, fraction=(0.2, 0.7)
    )
    f = truth["focal_px"]
    out = {"k1_true": k1}
    for name, lens in (("estimated", {"estimate": ["k1"]}), ("known", {"k1": k1}), ("pinhole", None)):
        p = dict(prob)
        if lens is not None:
            p["lens_distortion"] = lens
        r, err = _solve(p)
        out[name] = None if r is None else abs(r["focal_px"] / f - 1.0)
        if name == "estimated" and r is not None:
            out["k1"] = r["lens_distortion"]["k1"]
            out["k1_std"] = r["lens_distortion"]["k1_std"]
        if r is None:
            out[f"{name}_error"] = err
    return out


def _map(fn, n, workers):
    if workers <= 1:
        return [fn(i) for i in range(n)]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers) as ex:
        return list(ex.map(fn, range(n), chunksize=max(1, n // (4 * workers))))


def _edge_zero(i):
    return edge_trial(i, k1=0.0, seed_base=SEED_ZERO)


def monte_carlo(trials, workers=1, log=print):
    t0 = time.time()
    edge = _map(edge_trial, trials, workers)
    log(f"  lens: edge-point Monte Carlo, {trials} trials, {time.time() - t0:.0f} s")
    t0 = time.time()
    zero = _map(_edge_zero, trials, workers)
    log(f"  lens: k1 = 0 Monte Carlo, {trials} trials, {time.time() - t0:.0f} s")
    t0 = time.time()
    ends = _map(endpoint_trial, trials, workers)
    log(f"  lens: endpoint Monte Carlo, {trials} trials, {time.time() - t0:.0f} s")
    return {"edge": edge, "zero": zero, "endpoints": ends}


def summarise(mc):
    """The numbers the checks of issue 14 name, from monte_carlo's trials."""
    out = {}
    ok = [t for t in mc["edge"] if t["error"] is None]
    e = np.array([t["k1"] + 0.1 for t in ok])
    sd = np.array([t["k1_std"] for t in ok])
    df = np.array([t["df"] for t in ok])
    dfk = np.array([t["df_known"] for t in ok])
    out["edge"] = {
        "trials": len(mc["edge"]),
        "failed": len(mc["edge"]) - len(ok),
        "k1_rms_error": float(np.sqrt(np.mean(e**2))),
        "k1_bias": float(np.mean(e)),
        "z_rms": float(np.sqrt(np.mean((e / sd) ** 2))),
        "k1_std_median": float(np.median(sd)),
        "f_rms_error": float(np.sqrt(np.mean(df**2))),
        "f_rms_error_known": float(np.sqrt(np.mean(dfk**2))),
        "f_ratio": float(np.sqrt(np.mean(df**2)) / np.sqrt(np.mean(dfk**2))),
        "f_z_rms": float(np.sqrt(np.mean((df / np.array([t["f_std"] for t in ok])) ** 2))),
        "f_z_rms_known": float(np.sqrt(np.mean((dfk / np.array([t["f_std_known"] for t in ok])) ** 2))),
        "seconds_median": float(np.median([t["seconds"] for t in ok])),
        "solves_median": float(np.median([t["solves"] for t in ok])),
    }
    okz = [t for t in mc["zero"] if t["error"] is None]
    z = np.array([t["k1_z"] for t in okz])
    out["zero"] = {
        "trials": len(mc["zero"]),
        "failed": len(mc["zero"]) - len(okz),
        "within_3sd": float(np.mean(np.abs(z) <= 3.0)),
        "significant_at_95": float(np.mean([t["significant"] for t in okz])),
        "z_rms": float(np.sqrt(np.mean(z**2))),
    }
    ends = mc["endpoints"]
    row = {"trials": len(ends)}
    for name in ("estimated", "known", "pinhole"):
        vals = [t[name] for t in ends if t[name] is not None]
        row[f"{name}_failed"] = len(ends) - len(vals)
        row[f"{name}_median_pct"] = float(100 * np.median(vals)) if vals else None
    e = np.array([t["k1"] - t["k1_true"] for t in ends if t.get("k1") is not None])
    sd = np.array([t["k1_std"] for t in ends if t.get("k1") is not None])
    row["k1_rms_error"] = float(np.sqrt(np.mean(e**2))) if len(e) else None
    row["z_rms"] = float(np.sqrt(np.mean((e / sd) ** 2))) if len(e) else None
    out["endpoints"] = row
    return out


def board_lens(log=print):
    """The board_lens sample's marks snapped to its picture, k1 estimated (and given, for comparison)."""
    from PIL import Image

    from kanatani_addon.nvector.edges import luminance, snap_line

    folder = os.path.join(ROOT, "samples", "board_lens")
    truth = json.load(open(os.path.join(folder, "truth.json")))
    prob = json.load(open(os.path.join(folder, "board_lines.problem.json")))
    gray = luminance(np.asarray(Image.open(os.path.join(folder, truth["image"]))))
    lines = {
        name: [{"edge_points": snap_line(gray, seg).block_points().tolist()} for seg in segs]
        for name, segs in prob["lines"].items()
    }
    base = {k: v for k, v in prob.items() if k not in ("lens_distortion", "lines")}
    base["lines"] = lines
    out = {"k1_true": truth["lens_distortion"]["k1"], "f_true": truth["focal_px"]}
    for name, lens in (("estimated", {"estimate": ["k1"]}), ("known", {"k1": out["k1_true"]})):
        r = solve_problem({**base, "lens_distortion": lens})
        out[name] = {
            "k1": r["lens_distortion"]["k1"],
            "k1_std": r["lens_distortion"].get("k1_std"),
            "f_error_pct": 100 * (r["focal_px"] / out["f_true"] - 1.0),
            "f_std": r["focal_std_px"],
        }
    log(f"  lens: board_lens k1 {out['estimated']['k1']:+.4f} +- {out['estimated']['k1_std']:.4f}")
    return out


def _york_snapped(prob, photo):
    """The labelled segments snapped to the photo (edges.snap_line, band 3 px; the block points); a segment
    whose snap fails, is poor (residual RMS above 1.5 px) or lands on a line already taken stays an
    endpoint line."""
    from PIL import Image

    from kanatani_addon.nvector.edges import luminance, snap_line

    gray = luminance(np.asarray(Image.open(photo)))
    lines, snapped = {}, 0
    for name, segs in prob["lines"].items():
        out, taken = [], []
        for seg in segs:
            try:
                res = snap_line(gray, seg, band_px=3.0)
            except CalibrationError:
                out.append(seg)
                continue
            pts = res.block_points()
            same = any(
                abs(res.line[:2] @ t[:2]) > 1 - 1e-6 and abs(abs(res.line[2]) - abs(t[2])) < 0.5
                for t in taken
            )
            if len(pts) >= 3 and res.rms_px < 1.5 and not same:
                out.append({"edge_points": pts.tolist()})
                taken.append(res.line)
                snapped += 1
            else:
                out.append(seg)
        lines[name] = out
    return {**prob, "lines": lines}, snapped


def york(log=print, limit=None):
    """Per three-set York photo: k1 estimated from the labelled segments (as endpoint lines, and snapped
    to the photo), |df| with it, as a pinhole, and with the cross-validated k1 given."""
    import real

    paths = real.york_images()[:limit]
    if not paths:
        return None
    rows = []
    for path in paths:
        case = real.york_case(path)
        if len(case["groups"]) != 3:
            continue
        labelled = real._lines_problem(case, 3)
        row = {"name": case["name"], "f_true": case["f"], "lines": len(case["lines"])}
        snapped, row["snapped"] = _york_snapped(labelled, os.path.splitext(path)[0] + ".jpg")
        for variant, prob in (("", labelled), ("snap_", snapped)):
            pin, err = _solve(prob)
            row[f"{variant}df_pinhole"] = None if pin is None else abs(pin["focal_px"] - case["f"])
            est, err = _solve({**prob, "lens_distortion": {"estimate": ["k1"]}})
            if est is None:
                row[f"{variant}error"] = err
            else:
                L = est["lens_distortion"]
                row[f"{variant}k1"] = L["k1"]
                row[f"{variant}k1_std"] = L["k1_std"]
                row[f"{variant}k1_significant"] = L["k1_significant"]
                row[f"{variant}phi"] = L["set_overdispersion"]
                row[f"{variant}df_estimated"] = abs(est["focal_px"] - case["f"])
            fixed, _ = _solve({**prob, "lens_distortion": {"k1": YORK_CROSS_VALIDATED_K1}})
            row[f"{variant}df_fixed"] = None if fixed is None else abs(fixed["focal_px"] - case["f"])
        rows.append(row)
    log(f"  lens: york {len(rows)} three-set photos")
    return rows


def york_summary(rows, variant=""):
    """Summary of the York rows for one variant ("" endpoint lines, "snap_" snapped)."""
    if not rows:
        return None
    ok = [r for r in rows if f"{variant}k1" in r]
    k = np.array([r[f"{variant}k1"] for r in ok])
    sd = np.array([r[f"{variant}k1_std"] for r in ok])

    def med(key):
        v = [r[f"{variant}{key}"] for r in rows if r.get(f"{variant}{key}") is not None]
        return float(np.median(v)) if v else None

    return {
        "photos": len(rows),
        "failed": len(rows) - len(ok),
        "k1_median": float(np.median(k)),
        "k1_quartiles": [float(np.percentile(k, 25)), float(np.percentile(k, 75))],
        "k1_std_median": float(np.median(sd)),
        "k1_significant": int(sum(r[f"{variant}k1_significant"] for r in ok)),
        # how far the per-photo values scatter about the cross-validated lens, in their own sd
        "z_vs_cross_validated_rms": float(np.sqrt(np.mean(((k - YORK_CROSS_VALIDATED_K1) / sd) ** 2))),
        "covers_cross_validated": float(np.mean(np.abs(k - YORK_CROSS_VALIDATED_K1) <= 1.96 * sd)),
        "phi_median": float(np.median([r[f"{variant}phi"] for r in ok])),
        "df_median_estimated": med("df_estimated"),
        "df_median_pinhole": med("df_pinhole"),
        "df_median_fixed": med("df_fixed"),
        "snapped_lines": int(sum(r["snapped"] for r in rows)),
        "lines": int(sum(r["lines"] for r in rows)),
    }


def speed(log=print, repeats=3):
    """Seconds for a 20,003-line endpoint problem without a lens and with a known one (best of repeats)."""
    from speed import _problem

    prob = _problem(20002)
    x0 = prob["lines"]["x"][0]
    prob["lines"]["x"].append([x0[0] + 3.0, x0[1] + 1.0, x0[2] + 2.0, x0[3] - 1.0])
    out = {"lines": sum(len(v) for v in prob["lines"].values())}
    for name, lens in (("pinhole", None), ("lens", {"k1": -0.05})):
        p = dict(prob)
        if lens is not None:
            p["lens_distortion"] = lens
        solve_problem(p)
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            solve_problem(p)
            best = min(best, time.perf_counter() - t0)
        out[f"{name}_s"] = best
    out["ratio"] = out["lens_s"] / out["pinhole_s"]
    log(f"  lens: speed {out['lines']} lines: {out['pinhole_s']:.3f} s, with a lens {out['lens_s']:.3f} s")
    return out


def run(quick=False, trials=None, workers=1, log=print, york_limit=None):
    trials = trials or (6 if quick else 200)
    raw = {"trials": trials}
    raw["mc"] = monte_carlo(trials, workers, log)
    raw["summary"] = summarise(raw["mc"])
    raw["board_lens"] = board_lens(log)
    rows = york(log, limit=8 if quick else york_limit)
    raw["york"] = rows
    raw["york_summary"] = york_summary(rows)
    raw["york_snap_summary"] = york_summary(rows, "snap_")
    raw["speed"] = speed(log, repeats=1 if quick else 3)
    return raw


def _fmt(x, nd=4):
    return "n/a" if x is None else f"{x:.{nd}f}"


def markdown(raw):
    """The lens section of bench/RESULTS.md."""
    s = raw["summary"]
    e, z, ends = s["edge"], s["zero"], s["endpoints"]
    lines = [
        "## Lens distortion estimated from the lines (issue 14)",
        "",
        f"`bench/lens.py`, {raw['trials']} trials per row (seeds {SEED_EDGE}+i, {SEED_ZERO}+i, "
        f'{SEED_ENDS}+i); `"lens_distortion": {{"estimate": ["k1"]}}`, noise estimated from the residuals.',
        "",
        "| edge points: 3 sets x 6 lines x 40 points, 0.3 px, k1 = -0.1 | value | target |",
        "|---|---|---|",
        f"| k1 RMS error | {_fmt(e['k1_rms_error'])} (bias {_fmt(e['k1_bias'], 5)}) | <= 0.01 |",
        f"| RMS of error / k1_std | {_fmt(e['z_rms'], 2)} (median k1_std {_fmt(e['k1_std_median'])})"
        " | 0.75-1.35 |",
        f"| f RMS error, k1 estimated / true k1 given | {_fmt(e['f_rms_error'], 3)} / "
        f"{_fmt(e['f_rms_error_known'], 3)} px (ratio {_fmt(e['f_ratio'], 2)}) | ratio <= 1.5 |",
        f"| RMS of f error / focal_std_px, estimated / given | {_fmt(e['f_z_rms'], 2)} / "
        f"{_fmt(e['f_z_rms_known'], 2)} | ~1 |",
        f"| k1 = 0: estimate within 3 sd | {100 * z['within_3sd']:.1f}% (significant at 95%: "
        f"{100 * z['significant_at_95']:.1f}%, z RMS {_fmt(z['z_rms'], 2)}) | >= 90% |",
        f"| failed solves | {e['failed']} + {z['failed']} of {e['trials']} + {z['trials']} | 0 |",
        f"| time per estimate (median) | {e['seconds_median']:.2f} s, {e['solves_median']:.0f} pinhole solves"
        " | |",
        "",
        "| endpoint lines only: 3 sets x 8 lines, 0.5 px, k1 in -0.2..0 | median abs focal error | target |",
        "|---|---|---|",
        f"| k1 estimated | {_fmt(ends['estimated_median_pct'], 3)}% | <= 0.45% |",
        f"| true k1 given | {_fmt(ends['known_median_pct'], 3)}% | |",
        f"| pinhole (lens ignored) | {_fmt(ends['pinhole_median_pct'], 3)}% | |",
        f"| k1 RMS error; RMS of error / k1_std | {_fmt(ends['k1_rms_error'])}; {_fmt(ends['z_rms'], 2)} | |",
        "",
    ]
    b = raw["board_lens"]
    be, bk = b["estimated"], b["known"]
    lines += [
        "| board_lens sample, snapped edge points (k1 = -0.12) | k1 | f error |",
        "|---|---|---|",
        f"| k1 estimated | {be['k1']:+.4f} +- {be['k1_std']:.4f} | {be['f_error_pct']:+.4f}% |",
        f"| true k1 given | {bk['k1']:+.4f} | {bk['f_error_pct']:+.4f}% |",
        "",
    ]
    for key, what in (
        ("york_summary", "the labelled segments as endpoint lines"),
        ("york_snap_summary", "the labelled segments snapped to the photo (edge points)"),
    ):
        y = raw.get(key)
        if not y:
            continue
        if key == "york_snap_summary":
            what += f", {y['snapped_lines']} of {y['lines']} snapped"
        lines += [
            f"York Urban training half, {y['photos']} three-set photos, {what}, given principal point"
            f" ({y['failed']} estimates failed):",
            "",
            "| York | value |",
            "|---|---|",
            f"| per-photo k1: median (quartiles) | {y['k1_median']:+.4f} ({y['k1_quartiles'][0]:+.4f}, "
            f"{y['k1_quartiles'][1]:+.4f}); cross-validated lens {YORK_CROSS_VALIDATED_K1} |",
            f"| median k1_std; significant at 95% | {y['k1_std_median']:.4f}; {y['k1_significant']} photos |",
            f"| RMS of (k1 - {YORK_CROSS_VALIDATED_K1}) / k1_std; k1 +- 1.96 sd covers it | "
            f"{y['z_vs_cross_validated_rms']:.2f}; {100 * y['covers_cross_validated']:.0f}% of photos "
            f"(median set overdispersion {y['phi_median']:.2f}) |",
            f"| median abs(df): pinhole / k1 estimated / k1 = {YORK_CROSS_VALIDATED_K1} given | "
            f"{_fmt(y['df_median_pinhole'], 1)} / {_fmt(y['df_median_estimated'], 1)} / "
            f"{_fmt(y['df_median_fixed'], 1)} px |",
            "",
        ]
    sp = raw["speed"]
    lines += [
        f"Speed, {sp['lines']} endpoint lines (best of 3): {sp['pinhole_s']:.3f} s without a lens, "
        f"{sp['lens_s']:.3f} s with a known lens ({sp['ratio']:.1f}x; target <= 10x).",
        "",
    ]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=None)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None, help="also write the markdown table to this file")
    args = ap.parse_args(argv)
    t0 = time.time()
    raw = run(args.quick, args.trials, args.workers, log=lambda m: print(f"[{time.time() - t0:6.0f} s] {m}"))
    text = markdown(raw)
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
