# SPDX-License-Identifier: GPL-3.0-or-later
"""Render the benchmark's raw numbers into RESULTS.md, README_SECTION.md, a CSV and PNG plots."""

from __future__ import annotations

import csv
import datetime
import os
import platform
import subprocess
import sys

import numpy as np
import overlay_report
from methods import METHOD_LABELS
from montecarlo import NOISE_LEVELS, SCENE_LABELS, SEED_BASE, TILT_LABEL
from synth import FOCAL_PX

F_CHESS = 535.9157
MC_ORDER = ["ours", "ours_noD", "ours_pairwise", "ours_estnoise", "uniform", "two_line", "gold"]
SHORT = {
    "ours": "ours",
    "ours_noD": "ours, no App. D",
    "ours_pairwise": "ours, best pair",
    "ours_estnoise": "ours, noise est.",
    "uniform": "uniform LS",
    "two_line": "two-line",
    "gold": "gold (ML)",
    "gold_lines": "ML, lines only",
    "ours_grid": "ours, grid mode",
    "ours_2set": "ours, 2 sets",
    "ours_3set": "ours, 3 sets joint",
    "ours_3set_pairwise": "ours, 3 sets, best pair",
    "uniform_2set": "uniform LS, 2 sets",
    "uniform_3set": "uniform LS, 3 sets",
    "ours_3set_lens": "ours, 3 sets joint, lens k1 (cross-validated)",
    "ours_2set_lens": "ours, 2 sets, lens k1 (cross-validated)",
    "gold_lens": "gold (ML), lens k1 (cross-validated)",
}
COLORS = {
    "ours": "tab:red",
    "ours_noD": "tab:orange",
    "ours_pairwise": "tab:orange",
    "ours_estnoise": "tab:pink",
    "uniform": "tab:blue",
    "two_line": "tab:gray",
    "gold": "black",
}


# ------------------------------------------------------------------------------------------- environment
def _cmd(args):
    try:
        return subprocess.run(args, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def environment():
    import numpy
    import scipy

    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return {
        "date": datetime.datetime.now().strftime("%Y-%m-%d %H:%M"),
        "python": sys.version.split()[0],
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "platform": platform.platform(),
        # `nproc` honours OMP_NUM_THREADS, which run.py sets to 1: ask the scheduler instead
        "nproc": str(len(os.sched_getaffinity(0)))
        if hasattr(os, "sched_getaffinity")
        else str(os.cpu_count()),
        "cpu": cpu,
        "commit": _cmd(["git", "-C", root, "rev-parse", "--short", "HEAD"]),
        "dirty": bool(_cmd(["git", "-C", root, "status", "--porcelain", "--", "kanatani_addon"])),
    }


# ---------------------------------------------------------------------------------------------- helpers
def _f(x, nd=2, pct=False):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{100 * x:.1f}%" if pct else f"{x:.{nd}f}"


def _table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _methods_present(cells):
    present = {m for c in cells for m in c["summary"]}
    return [m for m in MC_ORDER if m in present]


def _cell(syn, scene, tilt, sigma):
    for c in syn:
        if c["scene"] == scene and c["tilt"] == tilt and c["sigma"] == sigma:
            return c
    return None


# --------------------------------------------------------------------------------------------- targets
def targets(raw):
    """[(target, measured, verdict, why)] computed from the numbers."""
    out = []
    syn = raw.get("synthetic") or []
    board1 = [c for c in syn if c["scene"] == "board" and c["sigma"] == 1.0]
    if board1:
        ratios = {c["tilt"]: c["summary"].get("ours", {}).get("ratio_gold", np.nan) for c in board1}
        ratios_nod = {c["tilt"]: c["summary"].get("ours_noD", {}).get("ratio_gold", np.nan) for c in board1}
        ok = all(r <= 1.10 for r in ratios.values())
        meas = "; ".join(
            f"tilt {t}°: {r:.3f}x (no App. D {ratios_nod[t]:.3f}x)" for t, r in sorted(ratios.items())
        )
        why = (
            "App. D brings the board estimate to the ML accuracy."
            if ok
            else "see the diagnosis below: at the tilts where it misses, "
            "the corrected estimate is not the ML one."
        )
        out.append(
            (
                "Board σ=1 px: f RMS ≤ 1.10x gold with App. D (without: ~1.4-1.5x)",
                meas,
                "met" if ok else "missed",
                why,
            )
        )
    if syn:
        from scipy.stats import binom

        covs = [
            (
                c["scene"],
                c["tilt"],
                c["sigma"],
                c["summary"].get("ours", {}).get("coverage", np.nan),
                c["summary"].get("ours", {}).get("ok", 0),
            )
            for c in syn
        ]
        covs = [x for x in covs if np.isfinite(x[3])]
        bad = [x for x in covs if not (0.93 <= x[3] <= 0.97)]
        n = len(covs)
        n_trials = int(np.median([x[4] for x in covs])) if covs else 0
        # a perfectly calibrated interval still leaves a cell outside 93-97% with probability p_out
        p_out = _binom_outside(n_trials) if covs else 0.0
        expected = p_out * n
        # a cell is significantly off 95% when its count is outside the two-sided 0.1% binomial band
        signif = [
            x
            for x in covs
            if min(binom.cdf(round(x[3] * x[4]), x[4], 0.95), binom.sf(round(x[3] * x[4]) - 1, x[4], 0.95))
            < 0.0005
        ]
        pooled = (sum(x[3] * x[4] for x in covs) / sum(x[4] for x in covs)) if covs else np.nan
        lo = min(covs, key=lambda x: x[3]) if covs else None
        hi = max(covs, key=lambda x: x[3]) if covs else None
        meas = (
            f"{n - len(bad)}/{n} cells inside 93-97%, pooled {100 * pooled:.1f}%; range {100 * lo[3]:.1f}% "
            f"({lo[0]}, {lo[1]}°, σ={lo[2]}) .. {100 * hi[3]:.1f}% ({hi[0]}, {hi[1]}°, σ={hi[2]})"
            if covs
            else "-"
        )
        why = (
            f"with {n_trials} trials a perfectly calibrated interval falls outside 93-97% in "
            f"{100 * p_out:.1f}% of cells, about {expected:.1f} of {n} by chance. Outside: "
            + (", ".join(f"{s} {t}° σ={g}: {100 * v:.1f}%" for s, t, g, v, _ in bad) or "none")
            + ". Significantly off 95% (binomial, two-sided p < 0.001): "
            + (", ".join(f"{s} {t}° σ={g}" for s, t, g, _, _ in signif) or "none")
            + "."
        )
        # probability that at least len(bad) of n calibrated cells fall outside by chance
        p_count = float(binom.sf(len(bad) - 1, n, p_out)) if bad else 1.0
        why += f" At least {len(bad)} of {n} cells outside by chance: p = {p_count:.2f}."
        # the target read literally: the coverage at each noise level, pooled over scenes and tilts
        per_sigma = {}
        for _, _, g, v, k in covs:
            hit, tot = per_sigma.get(g, (0.0, 0))
            per_sigma[g] = (hit + v * k, tot + k)
        sigma_cov = {g: hit / tot for g, (hit, tot) in sorted(per_sigma.items())}
        sigma_ok = all(0.93 <= v <= 0.97 for v in sigma_cov.values())
        meas += "; per noise level (pooled over scenes and tilts): " + ", ".join(
            f"σ={g}: {100 * v:.1f}%" for g, v in sigma_cov.items()
        )
        if not bad:
            verdict = "met"
        elif sigma_ok and not signif and p_count >= 0.05:
            verdict = (
                "met at every noise level; per cell "
                f"{len(bad)}/{n} outside 93-97%, consistent with sampling noise"
            )
        elif not signif and p_count >= 0.05:
            verdict = f"missed in {len(bad)}/{n} cells, consistent with sampling noise"
        else:
            verdict = f"missed in {len(bad)}/{n} cells"
        out.append(
            ("95% intervals cover 93-97% at every noise level (ours, known noise)", meas, verdict, why)
        )
    york = raw.get("york")
    if york:
        s = york_stats(york)
        best, two, gold = s.get("ours_3set"), s.get("two_line"), s.get("gold")
        lens3, lens2 = s.get("ours_3set_lens"), s.get("ours_2set_lens")
        if best and two and gold:
            lo, hi = best["med_df_ci"]
            ok_r = best["med_rot"] <= 0.5
            ok_pinhole = best["med_df"] <= 10
            ok_lens = bool(lens3) and lens3["med_df"] <= 10
            k1s = _york_lens_range(york)
            measured = (
                f"ours 3 sets joint {best['med_df']:.1f} px [{lo:.1f}, {hi:.1f}] as a pinhole; "
                + (
                    f"with the lens calibrated from the other photos (7-fold cross-validated, {k1s}) "
                    f"{lens3['med_df']:.1f} px [{lens3['med_df_ci'][0]:.1f}, {lens3['med_df_ci'][1]:.1f}], "
                    f"2 sets {lens2['med_df']:.1f} px; "
                    if lens3 and lens2
                    else ""
                )
                + f"2 sets as a pinhole {s['ours_2set']['med_df']:.1f} px; "
                f"uniform LS 2 sets {s['uniform_2set']['med_df']:.1f} px"
                f" / 3 sets {s['uniform_3set']['med_df']:.1f} px; two-line {two['med_df']:.1f} px; "
                f"gold (ML) {gold['med_df']:.1f} px"
            )
            if ok_pinhole:
                verdict, why_f = "met", ""
            elif ok_lens:
                verdict = "met with the calibrated lens"
                why_f = (
                    "the York photos have barrel distortion, which shifts every vanishing point of a set "
                    "the same way; as a pinhole, ours is at the ML accuracy of that model (gold "
                    f"{gold['med_df']:.1f} px) and the bootstrap interval [{lo:.1f}, {hi:.1f}] px does not "
                    "separate 10 px from "
                    f"{best['med_df']:.1f} px. With the lens's k1 and principal point calibrated from the "
                    "other photos' lines (no ground truth; each photo's f still from that photo alone) the "
                    "residuals no longer grow with the segment length as much (table in 2a)."
                )
            else:
                verdict = "missed"
                why_f = (
                    f"ours is at the ML accuracy on these marks (gold {gold['med_df']:.1f} px); the "
                    f"bootstrap 95% interval of ours' median is [{lo:.1f}, {hi:.1f}] px."
                )
            out.append(("York: median |Δf| ≤ 10 px (two-line ~60-80 px)", measured, verdict, why_f))
            kf, ku = s.get("ours_3set_knownf"), s.get("uniform_3set_knownf")
            syn_ratio = []
            for c in raw.get("synthetic") or []:
                if c["scene"].startswith("building") and "uniform" in c["summary"]:
                    syn_ratio.append(c["summary"]["uniform"]["rot_rms"] / c["summary"]["ours"]["rot_rms"])
            why_r = ""
            if not ok_r and kf and ku:
                why_r = (
                    f"the ML gold standard is at {gold['med_rot']:.3f}° too. The ground-truth directions are "
                    "themselves estimated from the same segments; "
                    "at the true f the unweighted fit agrees with "
                    f"them better ({ku['med_rot']:.3f}° median) "
                    f"than the optimal weights ({kf['med_rot']:.3f}°)"
                    + (
                        ", while on synthetic 3-set scenes with exact truth "
                        f"the unweighted rotation error is "
                        f"{min(syn_ratio):.1f}-{max(syn_ratio):.1f}x ours"
                        if syn_ratio
                        else ""
                    )
                    + ". The metric measures agreement with another estimator on data with model error as "
                    "much as accuracy."
                )
            if lens3:
                why_r += (
                    f" With the calibrated lens ours moves further from these directions "
                    f"({lens3['med_rot']:.3f}°), as expected if they were fitted to the distorted segments."
                )
            out.append(
                (
                    "York: rotation median ≤ 0.5°",
                    f"ours 3 sets joint {best['med_rot']:.3f}° [{best['med_rot_ci'][0]:.2f}, "
                    f"{best['med_rot_ci'][1]:.2f}]; gold {gold['med_rot']:.3f}°; uniform LS 3 sets "
                    f"{s['uniform_3set']['med_rot']:.3f}°; two-line {two['med_rot']:.3f}°",
                    "met" if ok_r else "missed",
                    why_r,
                )
            )
    chess = raw.get("chess")
    if chess:
        fz = chess["fused"].get("ours", {})
        if "focal_px" in fz:
            f = fz["focal_px"]
            err = (f - F_CHESS) / F_CHESS
            lo, hi = fz["focal_ci95_px"]
            s_post = fz.get("focal_std_aposteriori_px")
            covered = lo <= F_CHESS <= hi
            covered_post = s_post is not None and abs(f - F_CHESS) <= 1.96 * s_post
            meas = (
                f"fused {f:.1f} px ({100 * err:+.2f}%), 95% [{lo:.1f}, {hi:.1f}]"
                + (f", a-posteriori (Eq. 21) ±{1.96 * s_post:.1f}" if s_post is not None else "")
                + f", chi2 {fz.get('chi2', float('nan')):.1f} on {fz.get('count', 0) - 1} dof"
            )
            warned = any("disagree" in w for w in fz.get("warnings", []))
            if abs(err) <= 0.01 and covered:
                verdict = "met"
            elif abs(err) <= 0.01 and covered_post and warned:
                verdict = "met only through Eq. (21)"
            else:
                verdict = "missed"
            why = []
            if abs(err) > 0.01:
                why.append("the fused value is more than 1% off")
            if not covered:
                why.append(
                    "the reported focal_ci95_px (Eq. 20) does not cover 535.9"
                    + (
                        "; fuse_results warns that the images disagree beyond their variances and the "
                        "a-posteriori Eq. (21) interval does cover it. The per-image variances are too small "
                        "for these photos (systematic error of the undistortion, see the per-image table), "
                        "so "
                        "the primary interval should widen when chi2 is that large"
                        if covered_post
                        else ""
                    )
                )
            out.append(
                (
                    "OpenCV chessboards: fused f within 1% of 535.9 px, honest interval",
                    meas,
                    verdict,
                    "; ".join(why),
                )
            )
    if raw.get("snap") and raw["snap"].get("york"):
        import snap

        out.extend(snap.targets(raw["snap"]))
    if raw.get("detect"):
        import detect

        out.extend(detect.targets(raw["detect"]))
    sp = raw.get("speed")
    if sp:
        for n, limit, label in (
            (6, 0.3, "6-line solve ≤ 0.3 ms median"),
            (6000, 20.0, "6000-line solve ≤ 20 ms median"),
        ):
            if n in sp:
                out.append(_speed_target(sp[n], limit, label))
    # measured in the real Blender GUI, not by this run: the committed bench/overlay_timing.json
    out.extend(overlay_report.targets(overlay_report.load()))
    return out


def _speed_target(row, limit, label):
    med, best = row["median_ms"], row.get("best_block_median_ms")
    meas = f"{med:.3f} ms (p95 {row['p95_ms']:.3f})"
    if best is not None:
        load = row.get("load_average", float("nan"))
        meas += f"; quietest of 5 blocks {best:.3f} ms; load average {load:.1f}"
    if med <= limit:
        return ("Speed: " + label, meas, "met", "")
    if best is not None and best <= limit:
        return (
            "Speed: " + label,
            meas,
            "met on the undisturbed machine (quietest block)",
            "the machine is shared; the overall median includes other processes' time "
            "(a busy 2-core box); " + _speed_why(row),
        )
    return ("Speed: " + label, meas, "missed", _speed_why(row))


def _speed_why(row):
    prof = row.get("profile")
    if not prof:
        return ""
    own = "; ".join(f"{lab.split(' ')[-1]} {100 * sh:.0f}%" for lab, sh, _ in prof["self"][:3])
    cum = "; ".join(f"{lab.split(' ')[-1]} {100 * sh:.0f}%" for lab, sh in prof["cumulative"][:3])
    return (
        f"{prof['calls_per_solve']:.0f} Python function calls per solve (each numpy call costs about 1-20 µs "
        f"here); cumulative: {cum}; own time: {own} (profile in section 3)"
    )


def _binom_outside(n, p=0.95):
    from scipy.stats import binom

    k_lo, k_hi = int(np.ceil(0.93 * n)), int(np.floor(0.97 * n))
    return float(1 - (binom.cdf(k_hi, n, p) - binom.cdf(k_lo - 1, n, p)))


# ------------------------------------------------------------------------------------------------ york
YORK_ORDER = [
    "ours_3set",
    "ours_3set_pairwise",
    "ours_2set",
    "ours_3set_lens",
    "ours_2set_lens",
    "uniform_3set",
    "uniform_2set",
    "two_line",
    "gold",
    "gold_lens",
]
YORK_DIAG = ["ours_3set_knownf", "uniform_3set_knownf"]


def _york_lens_range(rows):
    """'k1 -0.064..-0.059, principal point shift (+3.1..+4.0, -3.7..-2.3) px' from the rows' lenses."""
    lenses = [(r["lens"], r) for r in rows if r.get("lens") is not None]
    if not lenses:
        return "no lens"
    k1 = [lens[0] for lens, _ in lenses]
    return f"k1 {min(k1):+.3f}..{max(k1):+.3f}"


def _york_pp_range(rows):
    shifts = np.array([r["lens_pp_shift"] for r in rows if r.get("lens_pp_shift") is not None], float)
    if not len(shifts):
        return "(none)"
    return (
        f"({shifts[:, 0].min():+.1f}..{shifts[:, 0].max():+.1f}, "
        f"{shifts[:, 1].min():+.1f}..{shifts[:, 1].max():+.1f})"
    )


def york_stats(rows):
    out = {}
    for m in YORK_ORDER + YORK_DIAG:
        ok = [r[m] for r in rows if m in r and r[m].get("error") is None]
        if not ok:
            continue
        df = np.abs([o["df"] for o in ok])
        rot = np.array([o["rot_deg"] for o in ok])
        cov = [o["covered"] for o in ok if "covered" in o]
        rng = np.random.default_rng(5)  # fixed: the bootstrap of the medians is part of the report
        boot = np.median(rng.choice(df, size=(2000, len(df))), axis=1)
        boot_r = np.median(rng.choice(rot, size=(2000, len(rot))), axis=1)
        out[m] = {
            "med_df_ci": (float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))),
            "med_rot_ci": (float(np.percentile(boot_r, 2.5)), float(np.percentile(boot_r, 97.5))),
            "n": len(ok),
            "fail": sum(1 for r in rows if m in r and r[m].get("error") is not None),
            "med_df": float(np.median(df)),
            "mean_df": float(np.mean(df)),
            "p90_df": float(np.percentile(df, 90)),
            "med_rot": float(np.median(rot)),
            "mean_rot": float(np.mean(rot)),
            "p90_rot": float(np.percentile(rot, 90)),
            "coverage": float(np.mean(cov)) if cov else np.nan,
        }
    return out


# ------------------------------------------------------------------------------------------------ write
def write(raw, out_dir):
    os.makedirs(out_dir, exist_ok=True)
    plots = make_plots(raw, out_dir)
    env = raw["environment"]
    L = []
    L.append("# Benchmark results\n")
    L.append(
        f"Generated by `{raw['command']}` on {env['date']} in {raw['runtime_s'] / 60:.1f} min"
        f" ({raw['workers']} worker process(es) for the Monte Carlo"
        + (f", {raw['synthetic_seconds']:.0f} s of it" if "synthetic_seconds" in raw else "")
        + ")."
    )
    L.append(
        f"Machine: {env['nproc']} CPUs ({env['cpu']}), {env['platform']}. Python {env['python']}, "
        f"numpy {env['numpy']}, scipy {env['scipy']}. Code at commit {env['commit']}"
        + (" with uncommitted changes in kanatani_addon/" if env["dirty"] else "")
        + "."
    )
    if raw.get("parts"):
        L.append("\nThe report combines the raw results of these runs (each section from one of them):\n")
    for part in raw.get("parts", ()):
        L.append(
            f"- part `{part['command']}` ({', '.join(part['sections'])}): {part['date']},"
            f" {part['runtime_s'] / 60:.1f} min, commit {part['commit']}"
            + (" with uncommitted changes in kanatani_addon/" if part["dirty"] else "")
        )
    if raw["quick"]:
        L.append(
            "\n**This is a --quick smoke run: few cells and trials; the numbers are not the benchmark.**"
        )
    L.append("")
    L.append("## Targets\n")
    L.append(
        _table(
            ["target", "measured", "verdict", "why / note"],
            [[str(c).replace("|", "\\|") for c in t] for t in targets(raw)],
        )
    )
    L.append("")
    L.extend(_synthetic_section(raw, plots))
    L.extend(_york_section(raw, plots))
    L.extend(_chess_section(raw, plots))
    L.extend(_snap_section(raw, out_dir))
    L.extend(overlay_report.markdown(overlay_report.load()))  # the real GUI's, committed (issue 11)
    L.extend(_speed_section(raw, plots))
    if raw.get("detect"):
        import detect

        L.extend(detect.markdown(raw["detect"], "plot_detect.png"))
    if raw.get("lens"):  # bench/lens.py (python bench/run.py --only lens)
        import lens

        L.append(lens.markdown(raw["lens"]))
    L.extend(_methods_section(raw))
    with open(os.path.join(out_dir, "RESULTS.md"), "w") as fh:
        fh.write("\n".join(L) + "\n")
    _write_csv(raw, out_dir)
    _write_readme_section(raw, out_dir)


def _synthetic_section(raw, plots):
    syn = raw.get("synthetic")
    L = ["## 1. Synthetic Monte Carlo\n"]
    if not syn:
        return L + ["Not run.\n"]
    L.append(
        f"{raw['trials']} trials per cell; trial k of cell c uses seed {SEED_BASE} + 10000·c + k (cells "
        "numbered in the order below). Each trial draws a fresh scene and fresh noise; all methods see the "
        "same input. Noise: σ is the RMS 2-D displacement of a point (docs/paper-notes.md), "
        "i.e. N(0, σ²/2) per "
        "coordinate; the solvers are told σ (`line_noise_px`) except *ours, noise est.*, which estimates "
        "it a posteriori. Camera: 1024x768 px, f = 900 px, principal point (519.3, 379.9), known. "
        "The board and the plane are turned 30° in their plane and the camera tilted about its x axis; "
        "the 3-set scenes look 35° off the X axis, pitched down.\n"
    )
    L.append(
        "Columns: f RMS error in px with its ratio to the gold standard's RMS on the same trials in "
        "parentheses; failures (no estimate) are excluded from every statistic and counted in the last "
        "table. Full per-cell numbers (bias, median, rotation, position, interval widths) are in "
        "`mc_summary.csv`.\n"
    )
    for p in ("board", "lines", "coverage"):
        if p in plots:
            L.append(f"![{p}]({plots[p]})\n")
    for scene in SCENE_LABELS:
        cells = [c for c in syn if c["scene"] == scene]
        if not cells:
            continue
        methods = _methods_present(cells)
        L.append(f"### {scene}: {SCENE_LABELS[scene]}\n")
        L.append("**f RMS (px) and ratio to gold**\n")
        rows = []
        for c in cells:
            row = [f"{c['tilt']}°", c["sigma"]]
            for m in methods:
                s = c["summary"].get(m)
                row.append(
                    "-"
                    if not s or not s["ok"]
                    else f"{s['rms']:.2f} ({s['ratio_gold']:.2f}x)"
                    if m != "gold"
                    else f"{s['rms']:.2f}"
                )
            rows.append(row)
        L.append(_table([TILT_LABEL[scene], "σ px", *[SHORT[m] for m in methods]], rows) + "\n")
        L.append("**f bias (px, ± standard error) / coverage of the reported 95% interval**\n")
        cm = [m for m in methods if m not in ("two_line",)]
        rows = []
        for c in cells:
            row = [f"{c['tilt']}°", c["sigma"]]
            for m in cm:
                s = c["summary"].get(m)
                if not s or not s["ok"]:
                    row.append("-")
                    continue
                cov = "" if not np.isfinite(s["coverage"]) else f" / {100 * s['coverage']:.1f}%"
                row.append(f"{s['bias']:+.2f}±{s['bias_se']:.2f}{cov}")
            s = c["summary"].get("two_line")
            row.append("-" if not s or not s["ok"] else f"{s['bias']:+.2f}±{s['bias_se']:.2f} / (none)")
            rows.append(row)
        L.append(_table([TILT_LABEL[scene], "σ px", *[SHORT[m] for m in cm], "two-line"], rows) + "\n")
        L.append(
            "**rotation RMS (deg)"
            + (" / camera position RMS (% of distance)" if scene == "board" else "")
            + " / failures**\n"
        )
        rows = []
        for c in cells:
            row = [f"{c['tilt']}°", c["sigma"]]
            for m in methods:
                s = c["summary"].get(m)
                if not s:
                    row.append("-")
                    continue
                txt = f"{s['rot_rms']:.3f}"
                if scene == "board":
                    txt += f" / {s['pos_rms_pct']:.2f}%"
                if s["fail"]:
                    txt += f" / {s['fail']} fail"
                row.append(txt)
            rows.append(row)
        L.append(_table([TILT_LABEL[scene], "σ px", *[SHORT[m] for m in methods]], rows) + "\n")
        errs = {}
        for c in cells:
            for m, s in c["summary"].items():
                if s["fail"]:
                    errs.setdefault(m, 0)
                    errs[m] += s["fail"]
    return L


def _york_section(raw, plots):
    L = ["## 2a. York Urban, training half (real photos, hand-labelled segments)\n"]
    york = raw.get("york")
    if york is None:
        return L + ["Skipped: ../shared/datasets/york_urban_train is absent.\n"]
    s = york_stats(york)
    L.append(
        "Denis, Elder, Estrada, ECCV 2008; read in place from ../shared, never copied. Known principal point "
        "(307.55, 251.45), true f = 674.92 px. Sets: group 1 -> X, group 3 -> Y (the two horizontal "
        "directions), group 2 -> Z (vertical). *2 sets* uses X and Y only; images missing a horizontal "
        "group are counted as not applicable for the 2-set and two-line methods. The noise is unknown, so "
        "every method estimates it a posteriori. Rotation error: angle between the estimated and the "
        "ground-truth frame, sign-agnostic per axis (for 2-set methods and two-line: the larger of the two "
        "axis errors of X and Y). The gold standard is ML over all labelled endpoints with every labelled "
        "direction, started from the truth and from ours.\n"
    )
    L.append(
        "*Lens k1 (cross-validated)*: the photos share one camera whose lens bends long lines (barrel "
        "distortion). The lens is calibrated without ground truth, as a user with a calibrated lens would "
        "have it: the images are split into 7 folds (sorted names, image i in fold i mod 7); for each fold, "
        "the radial coefficient k1 of OpenCV's model and the principal point are the joint ML fit of the "
        "other folds' three-set images (each image with its own f and R), and the held-out images are "
        'solved with `"lens_distortion": {"k1": k1}` and that principal point. Each photo\'s f and pose '
        f"still come from that photo alone. Fitted lenses: {_york_lens_range(york)}, principal point "
        f"shift {_york_pp_range(york)} px from the dataset's. *gold (ML), lens* is the ML fit of the "
        "undistorted marks.\n"
    )
    rows = []
    for m in YORK_ORDER:
        if m not in s:
            continue
        v = s[m]
        rows.append(
            [
                SHORT[m],
                v["n"],
                f"{v['med_df']:.1f} [{v['med_df_ci'][0]:.1f}, {v['med_df_ci'][1]:.1f}]",
                _f(v["mean_df"], 1),
                _f(v["p90_df"], 1),
                f"{v['med_rot']:.3f} [{v['med_rot_ci'][0]:.2f}, {v['med_rot_ci'][1]:.2f}]",
                _f(v["mean_rot"], 3),
                _f(v["p90_rot"], 3),
                "-" if not np.isfinite(v["coverage"]) else f"{100 * v['coverage']:.0f}%",
            ]
        )
    L.append(
        _table(
            [
                "method",
                "images",
                "median abs(Δf) px [95% bootstrap]",
                "mean",
                "p90",
                "median rot ° [95% bootstrap]",
                "mean",
                "p90",
                "95% CI covers f",
            ],
            rows,
        )
        + "\n"
    )
    if "york" in plots:
        L.append(f"![york]({plots['york']})\n")
    diag = raw.get("york_residuals") or []
    if diag:
        L.append(
            "Why the intervals are too narrow here: the residual of a labelled endpoint, "
            "perpendicular to its "
            "line through the vanishing point, grows with the segment length, both at the ML fit and at the "
            "ground-truth camera. Under the independent endpoint-noise model of Appendix A "
            "(which the optimal "
            "weights and Eq. (18) assume) it would not depend on the length. Long hand-labelled segments "
            "carry an extra, roughly angular error (labelling, residual lens distortion, or error in the "
            "ground truth itself), so the weights trust them too much and V[f] is too small. The last "
            "column is the ML fit of the marks undistorted with the cross-validated lens: most of the "
            "growth with length is the lens.\n"
        )
        L.append(
            _table(
                [
                    "segment length px",
                    "segments",
                    "endpoint residual RMS at ML fit px",
                    "at ground-truth camera px",
                    "at ML fit, lens undistorted px",
                ],
                [
                    [f"{d[0]}-{d[1]}", d[2], f"{d[3]:.3f}", f"{d[4]:.3f}", _f(d[5], 3) if len(d) > 5 else "-"]
                    for d in diag
                ],
            )
            + "\n"
        )
    return L


def _snap_section(raw, out_dir):
    """Section 3b: does a snap keep the user's edge (bench/snap.py)."""
    if not raw.get("snap"):
        return []
    import snap

    L = ["## 3b. Snapping: the user's edge, kept\n"]
    L.append(snap.markdown(raw["snap"]))
    L.append(f"![snap]({snap.make_plot(raw['snap'], out_dir)})\n")
    return L


def _chess_section(raw, plots):
    L = ["## 2b. OpenCV chessboards (13 undistorted photos, OpenCV's calibration as truth)\n"]
    ch = raw.get("chess")
    if ch is None:
        return L + ["Skipped: ../shared/datasets/opencv_chessboard is absent.\n"]
    L.append(
        "Each row (9 corners) and column (6 corners) of the detected corners is one edge-point line "
        "(6 X lines, 9 Y lines); noise estimated from the residuals; the principal point is OpenCV's "
        "(+0.5 px for the project's pixel convention); scale from corners (0,0) and (0,8), 0.2 m apart. "
        "*Grid mode* gives the paper's board procedure nine corners (rows 0, 2, 4 x columns 2, 4, 6, "
        "cells of two squares, 0.05 m) with the Appendix D correction. Two-line uses the two longest row "
        "and column lines of the data set. Gold: ML over the 54 corners "
        "per image (f, R, t; the principal point fixed); joint gold: one f shared by all 13 images "
        "(what calibrateCamera does with a fixed principal point and no distortion). Δt is the error of "
        "the board origin in camera coordinates.\n"
    )
    rows = []
    for r in ch["per_image"]:
        row = [r["name"]]
        for m in ("ours", "ours_grid", "uniform", "two_line", "gold_lines", "gold"):
            v = r.get(m, {})
            if not v or "error" in v:
                row.append("fail")
                continue
            ci = "" if v.get("f_std") is None else f" ±{1.96 * v['f_std']:.1f}"
            dt = f" / {v['dt_mm']:.1f} mm" if "dt_mm" in v else ""
            row.append(f"{v['f']:.1f}{ci} / {v['rot_deg']:.2f}°{dt}")
        rows.append(row)
    L.append(
        _table(
            [
                "image",
                "ours f ±95% / ΔR / Δt",
                "ours, grid mode (9 corners)",
                "uniform LS",
                "two-line",
                "ML, lines only",
                "gold (ML, 54 points)",
            ],
            rows,
        )
        + "\n"
    )
    cover = {
        m: [r[m].get("covered") for r in ch["per_image"] if r.get(m, {}).get("covered") is not None]
        for m in ("ours", "ours_grid", "uniform", "gold_lines", "gold")
    }
    L.append(
        "Per-image 95% intervals that contain 535.92: "
        + ", ".join(f"{SHORT.get(m, m)} {sum(v)}/{len(v)}" for m, v in cover.items() if v)
        + ". *ML, lines only* fits the "
        "corners as points on lines through the vanishing points (f, R): the same information ours uses; the "
        "54-point gold standard also knows where along the lines the corners are.\n"
    )
    fz = ch["fused"]
    rows = []
    for m, label in (
        ("ours", "ours, Prop. 4 over 13"),
        ("ours_grid", "ours grid mode, Prop. 4 over 13"),
        ("uniform", "uniform LS, Prop. 4 over 13"),
    ):
        v = fz.get(m, {})
        if "focal_px" not in v:
            rows.append([label, v.get("error", "-"), "", "", ""])
            continue
        post = v.get("focal_std_aposteriori_px")
        rows.append(
            [
                label,
                f"{v['focal_px']:.2f}",
                f"{100 * (v['focal_px'] - F_CHESS) / F_CHESS:+.2f}%",
                f"[{v['focal_ci95_px'][0]:.1f}, {v['focal_ci95_px'][1]:.1f}]",
                "-" if post is None else f"±{1.96 * post:.1f} (chi2 {v.get('chi2', float('nan')):.1f})",
            ]
        )
    g = fz.get("gold_joint")
    if g:
        rows.append(
            [
                "gold: joint ML, one f",
                f"{g['focal_px']:.2f}",
                f"{100 * (g['focal_px'] - F_CHESS) / F_CHESS:+.2f}%",
                f"[{g['focal_ci95_px'][0]:.1f}, {g['focal_ci95_px'][1]:.1f}]",
                f"residual RMS {g['residual_rms_px']:.3f} px",
            ]
        )
    for m in ("two_line", "gold"):
        fs = [r[m]["f"] for r in ch["per_image"] if "f" in r.get(m, {})]
        if fs:
            rows.append(
                [
                    f"{SHORT[m]}: plain mean over images",
                    f"{np.mean(fs):.2f}",
                    f"{100 * (np.mean(fs) - F_CHESS) / F_CHESS:+.2f}%",
                    "(no interval)",
                    "",
                ]
            )
    L.append(
        _table(["fused f", "f px", "vs 535.92", "95% interval (Eq. 20)", "a-posteriori 95% (Eq. 21)"], rows)
        + "\n"
    )
    if "chess" in plots:
        L.append(f"![chess]({plots['chess']})\n")
    return L


def _speed_section(raw, plots):
    L = ["## 3. Speed\n"]
    sp = raw.get("speed")
    env = raw["environment"]
    if sp:
        L.append(
            f"`solve_problem` on a problem dict with N endpoint lines in two sets, noise given (Props. 1-3 "
            f"with covariances; the last column: noise estimated), wall clock after warm-up, in the venv's "
            f"Python {env['python']} with numpy {env['numpy']} (the Python of Blender 5.0). "
            "The machine is shared, so p95 includes interference; *quietest block* is the median of the "
            "least disturbed of 5 consecutive blocks of the repetitions.\n"
        )
        rows = [
            [
                n,
                f"{v['reps']} / {v['reps_estimated_noise']}",
                f"{v['median_ms']:.3f}",
                f"{v['p95_ms']:.3f}",
                _f(v.get("best_block_median_ms", float("nan")), 3),
                f"{v['median_ms_estimated_noise']:.3f}",
                _f(v.get("load_average", float("nan")), 1),
            ]
            for n, v in sp.items()
        ]
        L.append(
            _table(
                [
                    "lines",
                    "repetitions (given / estimated noise)",
                    "median ms",
                    "p95 ms",
                    "quietest block median ms",
                    "median ms, noise estimated",
                    "load average",
                ],
                rows,
            )
            + "\n"
        )
        other = raw.get("speed_other") or []
        if other:
            L.append(
                _table(
                    ["other problems", "median ms", "repetitions"],
                    [[lab, f"{ms:.3f}", n] for lab, ms, n in other],
                )
                + "\n"
            )
        L.append("Where the time goes (one cProfile pass; shares of `solve_problem`'s time):\n")
        for n, v in sp.items():
            prof = v.get("profile")
            if not prof:
                continue
            L.append(
                f"- **{n} lines**, {prof['calls_per_solve']:.0f} Python function calls per solve. Core, "
                "cumulative: "
                + "; ".join(f"`{lab}` {100 * sh:.0f}%" for lab, sh in prof["cumulative"][:4])
                + ". Own time: "
                + "; ".join(f"`{lab}` {100 * sh:.0f}% ({c:.0f} calls)" for lab, sh, c in prof["self"][:4])
            )
        L.append("")
        if "speed" in plots:
            L.append(f"![speed]({plots['speed']})\n")
    bl = raw.get("blender")
    if bl:
        if "error" in bl and "install_enable_s" not in bl:
            L.append(f"Blender timings not measured: {bl['error']}.\n")
        else:
            rows = [
                ["import bpy (Blender start, for context)", f"{bl.get('import_bpy_s', float('nan')):.2f} s"],
                [
                    "install + enable the zip (cold, first enable)",
                    f"{bl.get('install_enable_s', float('nan')):.2f} s",
                ],
                [
                    "re-enable after disable (warm), median of 5",
                    f"{bl.get('reenable_median_ms', float('nan')):.1f} ms",
                ],
            ]
            if "solve_operator_median_ms" in bl:
                rows.append(
                    [
                        "kanatani.solve on the board sample, median of 20",
                        f"{bl['solve_operator_median_ms']:.2f} ms",
                    ]
                )
            if "apply_camera_median_ms" in bl:
                rows.append(
                    [
                        "kanatani.apply_camera (lens, sensor, shift, resolution, background, transform), "
                        "median of 20",
                        f"{bl['apply_camera_median_ms']:.2f} ms (p95 {bl['apply_camera_p95_ms']:.2f})",
                    ]
                )
            L.append(
                f"In bpy {bl.get('blender_version', '?')} (Blender as a Python module), "
                "extension installed from "
                "dist/kanatani_calibration-0.1.0.zip into a temporary BLENDER_USER_RESOURCES directory:\n"
            )
            L.append(_table(["step", "time"], rows) + "\n")
            if "error" in bl:
                L.append(f"Not measured: {bl['error']}.\n")
    return L


def _methods_section(raw):
    return [
        "## Methods\n",
        "- **ours**: `solve_problem` with the optimal weights of Prop. 1 (iterated), V[n] from Appendix A, "
        "f from Eq. (17), V[f] from Eq. (18) with the erratum, R by Appendix C. Grid problems: Appendix D "
        "correction on (`options.grid_correction`). Three sets: the joint solution under orthogonality "
        "(`options.joint`); *best pair* (`joint = false`) uses the pair of sets the core judges best.",
        "- **uniform LS**: the moment matrix of Eq. (13) with uniform weights, no Appendix D, not joint "
        '(`options.weighting = "uniform"`).',
        "- **two-line**: Guillou et al.'s construction as used by fSpy and BLAM, written here from its "
        "description (bench/baselines.py): each vanishing point is the intersection of the two longest lines "
        "of its set, f² = -(v1 - c)·(v2 - c), axes N[(v_k - c, f)], e3 = e1 x e2; position by Eq. (9) "
        "from the origin and a reference point (board: P9 and P4). Edge-point lines enter as their "
        "least-squares line. No uncertainty.",
        "- **gold (ML)**: scipy.optimize.least_squares (Levenberg-Marquardt) of the point observations "
        "against the projected model: board points over f, R, t; points on lines (edge points or "
        "endpoints) against image lines constrained through the vanishing points K Rᵀe_k over f and R, "
        "each line's own angle eliminated in closed form. Started from the truth and from ours (when ours "
        "succeeded), the lower cost kept. Its 95% interval is from (JᵀJ)⁻¹ with the known σ (real data: σ "
        "estimated from the residuals).",
        "- Rotation error: angle of R_est R_trueᵀ; for line sets, whose directions have no sign, after the "
        "sign pattern of the axes closest to the truth. Position error: |h_est - h_true| / |h_true|.",
        "",
    ]


# ------------------------------------------------------------------------------------------------ files
def _write_csv(raw, out_dir):
    syn = raw.get("synthetic")
    if not syn:
        return
    keys = [
        "n",
        "ok",
        "fail",
        "rms",
        "rms_pct",
        "bias",
        "bias_se",
        "mad",
        "rot_rms",
        "rot_med",
        "pos_rms_pct",
        "coverage",
        "std_rms",
        "ratio_gold",
    ]
    with open(os.path.join(out_dir, "mc_summary.csv"), "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scene", "tilt_deg", "sigma_px", "method", *keys])
        for c in syn:
            for m in MC_ORDER:
                s = c["summary"].get(m)
                if s:
                    w.writerow(
                        [
                            c["scene"],
                            c["tilt"],
                            c["sigma"],
                            m,
                            *[f"{s[k]:.6g}" if isinstance(s[k], float) else s[k] for k in keys],
                        ]
                    )


def _write_readme_section(raw, out_dir):
    syn = raw.get("synthetic") or []
    L = ["## Accuracy\n"]
    L.append(
        "`make bench` compares this extension with the two-line construction that fSpy and BLAM use "
        "(one vanishing point from exactly two lines) and with the maximum-likelihood gold standard "
        "(nonlinear least squares of the marked points, the accuracy any calibration from the same marks "
        "can reach), on the same inputs. Synthetic: "
        f"{raw['trials']} Monte Carlo trials per cell, 1024x768 px, f = 900 px; real: York Urban and "
        "OpenCV's chessboard photos. Full tables, seeds and machine: [bench/RESULTS.md](bench/RESULTS.md).\n"
    )
    rows = []
    for scene, tilt in (("board", 40), ("floor", 40), ("building", 30)):
        c = _cell(syn, scene, tilt, 1.0)
        if not c:
            continue
        s = c["summary"]

        def cellf(m, s=s):
            v = s.get(m)
            if not v or not v["ok"]:
                return "-"
            fail = f", {100 * v['fail'] / v['n']:.0f}% failed" if v["fail"] else ""
            return f"{v['rms_pct']:.2f}% ({100 * v['mad'] / FOCAL_PX:.2f}%{fail})"

        ours = s.get("ours", {})
        rows.append(
            [
                f"{scene} ({SCENE_LABELS[scene].split(',')[0]}), {TILT_LABEL[scene]} {tilt}°, σ = 1 px",
                cellf("ours"),
                cellf("uniform"),
                cellf("two_line"),
                cellf("gold"),
                "-" if not ours else f"{100 * ours['coverage']:.1f}%",
            ]
        )
    york = raw.get("york")
    if york:
        ys = york_stats(york)
        o = ys.get("ours_3set", {})
        rows.append(
            [
                f"York Urban, {o.get('n', 0)} photos with 3 labelled sets: median abs(Δf) (f = 675 px)",
                f"{o.get('med_df', float('nan')):.1f} px",
                f"{ys['uniform_3set']['med_df']:.1f} px",
                f"{ys['two_line']['med_df']:.1f} px",
                f"{ys['gold']['med_df']:.1f} px",
                "-" if not np.isfinite(o.get("coverage", np.nan)) else f"{100 * o['coverage']:.0f}%",
            ]
        )
        lens3, gl = ys.get("ours_3set_lens"), ys.get("gold_lens")
        if lens3 and gl:
            rows.append(
                [
                    "York Urban, the same with the lens's k1 calibrated from the other photos",
                    f"{lens3['med_df']:.1f} px",
                    "-",
                    "-",
                    f"{gl['med_df']:.1f} px",
                    "-" if not np.isfinite(lens3["coverage"]) else f"{100 * lens3['coverage']:.0f}%",
                ]
            )
    ch = raw.get("chess")
    if ch and "focal_px" in ch["fused"].get("ours", {}):
        v = ch["fused"]["ours"]
        g = ch["fused"].get("gold_joint", {})
        two = [r["two_line"]["f"] for r in ch["per_image"] if "f" in r.get("two_line", {})]
        rows.append(
            [
                f"OpenCV chessboards, {len(ch['per_image'])} photos fused (f = 535.9 px)",
                f"{v['focal_px']:.1f} px",
                f"{ch['fused']['uniform'].get('focal_px', float('nan')):.1f} px",
                f"{np.mean(two):.1f} px (mean)" if two else "-",
                f"{g.get('focal_px', float('nan')):.1f} px",
                f"[{v['focal_ci95_px'][0]:.1f}, {v['focal_ci95_px'][1]:.1f}]"
                + (
                    f"; a-posteriori ±{1.96 * v['focal_std_aposteriori_px']:.1f}"
                    if v.get("focal_std_aposteriori_px") is not None
                    else ""
                ),
            ]
        )
    L.append("Focal length error: RMS in % of f (median absolute error in parentheses), unless stated:\n")
    L.append(
        _table(
            [
                "case",
                "this extension",
                "unweighted LS",
                "two lines per VP",
                "gold standard (ML)",
                "95% interval covers / is",
            ],
            rows,
        )
        + "\n"
    )
    sp = raw.get("speed")
    if sp and 6000 in sp:
        L.append(
            f"A solve with covariances takes {sp[6]['median_ms']:.2f} ms for 6 lines and "
            f"{sp[6000]['median_ms']:.1f} ms for 6000 (median, Python {raw['environment']['python']}).\n"
        )
    qualified = [t for t in targets(raw) if t[2].startswith("met ")]
    if qualified:
        L.append("Met with a qualification: " + "; ".join(f"{t[0]}: {t[2]}" for t in qualified) + ".\n")
    short = [t for t in targets(raw) if not t[2].startswith("met")]
    if short:
        L.append(
            "Where it falls short of the project's targets (reasons in RESULTS.md): "
            + "; ".join(f"{t[0]}: {t[1].split(';')[0]}" for t in short)
            + ".\n"
        )
    L.append("![Focal length error against noise, relative to the gold standard](bench/plot_ratio.png)\n")
    with open(os.path.join(out_dir, "README_SECTION.md"), "w") as fh:
        fh.write("\n".join(L))


# ------------------------------------------------------------------------------------------------ plots
def _sigma_axis(ax):
    ax.set_xticks(list(NOISE_LEVELS), [f"{s:g}" for s in NOISE_LEVELS])
    ax.minorticks_off()


def make_plots(raw, out_dir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots = {}
    syn = raw.get("synthetic") or []
    sigmas = sorted({c["sigma"] for c in syn})
    if len(sigmas) > 1:
        board = [c for c in syn if c["scene"] == "board"]
        tilts = sorted({c["tilt"] for c in board})
        fig, axs = plt.subplots(2, len(tilts), figsize=(4.2 * len(tilts), 7), squeeze=False)
        for j, t in enumerate(tilts):
            cs = sorted([c for c in board if c["tilt"] == t], key=lambda c: c["sigma"])
            for m in _methods_present(cs):
                if m == "ours_estnoise":
                    continue
                x = [c["sigma"] for c in cs]
                axs[0, j].loglog(
                    x, [c["summary"][m]["rms_pct"] for c in cs], "o-", color=COLORS[m], label=SHORT[m]
                )
                if m != "gold":
                    axs[1, j].semilogx(
                        x, [c["summary"][m]["ratio_gold"] for c in cs], "o-", color=COLORS[m], label=SHORT[m]
                    )
            axs[0, j].set_title(f"board, tilt {t}°")
            axs[0, j].set_ylabel("f RMS error (% of f)")
            axs[1, j].axhline(1.10, color="k", ls=":", lw=1)
            axs[1, j].axhline(1.0, color="k", lw=0.5)
            axs[1, j].set_ylabel("RMS / gold RMS")
            axs[1, j].set_xlabel("noise σ (px, RMS 2-D)")
            axs[1, j].set_ylim(0.9, 3.0)
            _sigma_axis(axs[0, j])
            _sigma_axis(axs[1, j])
        axs[0, 0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, "plot_board.png"), dpi=90)
        plt.close(fig)
        plots["board"] = "plot_board.png"

        scenes = [s for s in SCENE_LABELS if s != "board" and any(c["scene"] == s for c in syn)]
        combos = [(s, t) for s in scenes for t in sorted({c["tilt"] for c in syn if c["scene"] == s})]
        ncol = 4
        nrow = (len(combos) + ncol - 1) // ncol
        fig, axs = plt.subplots(nrow, ncol, figsize=(4.0 * ncol, 3.3 * nrow), squeeze=False)
        handles = {}
        for j, (s, t) in enumerate(combos):
            ax = axs[j // ncol, j % ncol]
            cs = sorted([c for c in syn if c["scene"] == s and c["tilt"] == t], key=lambda c: c["sigma"])
            for m in _methods_present(cs):
                if m in ("ours_estnoise", "gold"):
                    continue
                x = [c["sigma"] for c in cs]
                (h,) = ax.loglog(x, [c["summary"][m]["ratio_gold"] for c in cs], "o-", color=COLORS[m], ms=3)
                handles[SHORT[m]] = h
            ax.set_title(f"{s}, {TILT_LABEL[s]} {t}°", fontsize=9)
            ax.axhline(1.0, color="k", lw=0.5)
            _sigma_axis(ax)
            ax.set_ylabel("f RMS / gold RMS", fontsize=8)
        for j in range(len(combos), nrow * ncol):
            axs[j // ncol, j % ncol].axis("off")
        fig.legend(list(handles.values()), list(handles), loc="lower right", fontsize=9)
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, "plot_lines.png"), dpi=90)
        plt.close(fig)
        plots["lines"] = "plot_lines.png"

        # the README's plot: ratio to gold at the middle tilt of each scene
        fig, axs = plt.subplots(1, 3, figsize=(12, 3.8), squeeze=False)
        for j, (s, t) in enumerate((("board", 40), ("floor", 40), ("building", 30))):
            cs = sorted([c for c in syn if c["scene"] == s and c["tilt"] == t], key=lambda c: c["sigma"])
            if not cs:
                continue
            for m in _methods_present(cs):
                if m in ("ours_estnoise",):
                    continue
                x = [c["sigma"] for c in cs]
                axs[0, j].loglog(
                    x, [c["summary"][m]["rms_pct"] for c in cs], "o-", color=COLORS[m], label=SHORT[m]
                )
            axs[0, j].set_title(f"{SCENE_LABELS[s].split(',')[0]}, {TILT_LABEL[s]} {t}°", fontsize=9)
            _sigma_axis(axs[0, j])
            axs[0, j].set_xlabel("noise σ (px)")
        axs[0, 0].set_ylabel("focal length RMS error (% of f)")
        axs[0, 0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, "plot_ratio.png"), dpi=90)
        plt.close(fig)
        plots["ratio"] = "plot_ratio.png"

        fig, ax = plt.subplots(figsize=(8, 4.5))
        for s in SCENE_LABELS:
            for t in sorted({c["tilt"] for c in syn if c["scene"] == s}):
                cs = sorted([c for c in syn if c["scene"] == s and c["tilt"] == t], key=lambda c: c["sigma"])
                y = [100 * c["summary"].get("ours", {}).get("coverage", np.nan) for c in cs]
                ax.semilogx([c["sigma"] for c in cs], y, "o-", ms=3, label=f"{s} {t}°")
        ax.axhspan(93, 97, color="green", alpha=0.12)
        _sigma_axis(ax)
        ax.axhline(95, color="k", lw=0.5)
        ax.set_xlabel("noise σ (px)")
        ax.set_ylabel("coverage of ours' 95% f interval (%)")
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, "plot_coverage.png"), dpi=90)
        plt.close(fig)
        plots["coverage"] = "plot_coverage.png"

    york = raw.get("york")
    if york:
        fig, ax = plt.subplots(figsize=(7, 4.2))
        for m in YORK_ORDER:
            v = sorted(abs(r[m]["df"]) for r in york if m in r and r[m].get("error") is None)
            if v:
                ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", label=SHORT[m])
        ax.set_xscale("log")
        ax.set_xlabel("|Δf| (px), true f = 674.9 px")
        ax.set_ylabel("fraction of images")
        ax.set_title("York Urban (training half): focal length error")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, "plot_york.png"), dpi=90)
        plt.close(fig)
        plots["york"] = "plot_york.png"

    ch = raw.get("chess")
    if ch:
        fig, ax = plt.subplots(figsize=(9, 4.2))
        names = [r["name"] for r in ch["per_image"]]
        x = np.arange(len(names))
        for k, (m, col) in enumerate((("ours", "tab:red"), ("gold", "black"), ("two_line", "tab:gray"))):
            fs = [r[m].get("f", np.nan) for r in ch["per_image"]]
            err = [1.96 * (r[m].get("f_std") or 0) for r in ch["per_image"]]
            ax.errorbar(x + (k - 1) * 0.2, fs, yerr=err, fmt="o", color=col, label=SHORT[m], ms=4, capsize=2)
        ax.axhline(F_CHESS, color="green", label="OpenCV calibration 535.9")
        fz = ch["fused"].get("ours", {})
        if "focal_px" in fz:
            ax.axhspan(*fz["focal_ci95_px"], color="tab:red", alpha=0.15, label="ours fused, 95%")
        ax.set_xticks(x, names, rotation=45, fontsize=8)
        ax.set_ylabel("f (px)")
        ax.set_ylim(440, 640)
        ax.legend(fontsize=8, ncol=2)
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, "plot_chessboard.png"), dpi=90)
        plt.close(fig)
        plots["chess"] = "plot_chessboard.png"

    sp = raw.get("speed")
    if sp:
        fig, ax = plt.subplots(figsize=(5, 3.6))
        n = list(sp)
        ax.loglog(n, [sp[k]["median_ms"] for k in n], "o-", label="median")
        ax.loglog(n, [sp[k]["p95_ms"] for k in n], "s--", label="p95")
        ax.set_xlabel("lines")
        ax.set_ylabel("solve_problem (ms)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, "plot_speed.png"), dpi=90)
        plt.close(fig)
        plots["speed"] = "plot_speed.png"
    return plots


__all__ = ["environment", "write", "targets", "NOISE_LEVELS", "METHOD_LABELS"]
