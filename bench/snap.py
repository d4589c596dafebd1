# SPDX-License-Identifier: GPL-3.0-or-later
"""Does a snap keep the user's edge?  York Urban marks with endpoint noise, and renders with known edges.

    python bench/snap.py                      # both checks, tables to stdout and bench/_work/snap/
    python bench/snap.py --edges OLD.py       # the same with another edges.py (e.g. `git show REV:...`)
    python bench/run.py --only snap           # as a section of bench/RESULTS.md

1. York Urban, training half (the first half of the photos sorted by name, read in place from ../shared):
   every labelled segment of the three Manhattan groups gets Gaussian endpoint noise of `n` px per
   coordinate (n = 1, 2, 3; fixed seeds, several draws per level), is snapped with the precision a user of
   that hand has (``precision_px = 1.5 sqrt(n^2 + 1)``: the labels themselves are off their edges by about
   1 px), and the three sets are solved. A refused or failed snap keeps
   the drawn (noisy) segment, as the add-on does. Reported: the median |f - f_true| pooled over images and
   draws, for the labelled segments, the noisy ones and the snapped ones.
2. Renders with known edges (numpy, anti-aliased by 8 x 8 supersampling, blur 0.5-1 px, noise, 8-bit): a
   step edge with a thin bright or dark line beside it (a gap of 2-8 px to its near edge), and two parallel
   steps 4-8 px apart (a staircase, or a band whose two sides differ by a factor 1.7-3.3: a band with alike
   sides is a printed line), several contrasts and angles. The mark's ends are each 2-3 px from the target
   step, on either side (towards the other edge or away from it), snapped with precision_px = 3.5. Plus the
   board renders of samples/ (their printed lines, marks 2-3 px off). Reported per scene family: how many
   snaps land within 1 px of the target over the whole mark, how many land elsewhere (on the other edge),
   how many are refused (SnapRefused) and how many found no edge.
"""

from __future__ import annotations

import argparse
import glob
import importlib.util
import json
import math
import os
import sys
import time
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (HERE, ROOT):
    if p not in sys.path:
        sys.path.insert(0, p)
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

from kanatani_addon.nvector import CalibrationError, solve_problem  # noqa: E402

DATASETS = os.path.join(os.path.dirname(ROOT), "shared", "datasets")
YORK = os.path.join(DATASETS, "york_urban_train")
SAMPLES = os.path.join(ROOT, "samples")
YORK_GROUP_ORDER = (1, 3, 2)  # as bench/real.py: the two horizontal groups, then the vertical one
NOISE_LEVELS = tuple(float(v) for v in os.environ.get("SNAP_NOISE_LEVELS", "1,2,3").split(","))
# The user's precision for a hand of n px endpoint noise: the band that holds both ends of the true edge for
# nearly every mark. The perpendicular error of an end is N(0, n^2) plus the labels' own offset from the
# edges they follow (about 1 px RMS: at n = 1 a band of 2.5 px missed the edge of one labelled line in seven),
# so precision = PRECISION_PER_NOISE * sqrt(n^2 + 1). 1.5 holds both ends of the edge for most marks; on 6
# images at n = 2, 2.5 snapped 84% of the lines but 14% of those landed > 3 px from the label (neighbouring
# edges), 1.5 snapped 75% and 7% landed > 3 px off.
PRECISION_PER_NOISE = float(os.environ.get("SNAP_PRECISION_PER_NOISE", "1.5"))
LABEL_ERROR_PX = 1.0
# --fixed-band: every snap with this band_px instead of the precision (what the add-on did before).
FIXED_BAND_PX = None


def load_edges(path=None):
    """The edges module: the project's, or another version of edges.py loaded from `path`."""
    if path is None:
        from kanatani_addon.nvector import edges

        return edges
    spec = importlib.util.spec_from_file_location("kanatani_addon.nvector._edges_other", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _snap(edges, gray, seg, options):
    """(status, SnapResult or None, sentence): status 'snapped', 'refused' (the snap kept the drawn line
    and said why) or 'failed' (CalibrationError)."""
    opts = dict(options)
    if FIXED_BAND_PX is not None:
        opts = {"band_px": FIXED_BAND_PX}
    if not hasattr(edges, "SnapRefused") and "precision_px" in opts:
        # The old snap has no precision: its band is the precision.
        opts["band_px"] = opts.pop("precision_px")
    refused = getattr(edges, "SnapRefused", ())
    try:
        res = edges.snap_line(gray, seg, **opts)
    except CalibrationError as err:
        return ("refused" if refused and isinstance(err, refused) else "failed"), None, str(err)
    return "snapped", res, ""


# ------------------------------------------------------------------------------------------------ York Urban


def york_paths():
    paths = sorted(glob.glob(os.path.join(YORK, "*", "*.json")))
    return paths[: (len(paths) + 1) // 2]


def _york_case(path):
    with open(path) as fh:
        d = json.load(fh)
    seg = np.asarray(d["segments"], float)
    groups = [g for g in YORK_GROUP_ORDER if np.sum(seg[:, 4] == g) >= 2]
    if len(groups) < 3:
        return None
    return {
        "name": d["name"],
        "image": os.path.join(os.path.dirname(path), d["image"]),
        "size": [d["width"], d["height"]],
        "pp": list(d["principal_point"]),
        "f": float(d["focal_px"]),
        "sets": [seg[seg[:, 4] == g, :4] for g in groups],
    }


def _solve(case, sets, lens=None, options=None):
    """|f - f_true| (px) of the three-set solve of `sets` (lists of LINEs), NaN when it fails. lens: (k1, cx,
    cy) of bench/real.py's cross-validated York lens, or None for a pinhole; options: the problem's
    "options" object, or None."""
    prob = {
        "image_size": case["size"],
        "principal_point": case["pp"],
        "lines": {k: lines for k, lines in zip("xyz", sets, strict=True)},
    }
    if lens is not None:
        prob["lens_distortion"] = {"k1": lens[0]}
        prob["principal_point"] = [lens[1], lens[2]]
    if options:
        prob["options"] = options
    try:
        res = solve_problem(prob)
    except CalibrationError:
        return math.nan
    return abs(float(res["focal_px"]) - case["f"])


def _end_distance(res, seg):
    """Largest distance (px) of the labelled segment's two ends from a snapped line."""
    return float(np.max(np.abs(res.distance(np.reshape(seg, (2, 2))))))


def _solve_result(case, sets, lens_distortion=None):
    """The solver's result dict for the three sets (pinhole at the dataset's principal point, or with the
    given "lens_distortion" entry, centred on it), None when it fails."""
    prob = {
        "image_size": case["size"],
        "principal_point": case["pp"],
        "lines": {k: lines for k, lines in zip("xyz", sets, strict=True)},
    }
    if lens_distortion is not None:
        prob["lens_distortion"] = lens_distortion
    try:
        return solve_problem(prob)
    except CalibrationError:
        return None


def _df(case, result):
    return math.nan if result is None else abs(float(result["focal_px"]) - case["f"])


ESTIMATE_K1 = {"estimate": ["k1"]}


def lens_workflow(case, gray, lines, segments, opts):
    """The add-on's lens workflow on one photo, without ground truth or other photos: Estimate from Lines
    (k1 from these marks alone, nvector/lens_estimate.py), Snap All again through that lens (each mark from
    its current ends, nvector/lens_snap.py as blender/lens_ops.snap_through_lens does; a mark that fails or
    is refused keeps what it had), then Solve with the lens.

    lines: per set, the marks as the first Snap All left them (LINEs: edge-point objects or segments);
    segments: per set, their current (4,) ends. Returns (|df| of the final solve, the estimated k1, the
    share of marks snapped through the lens); NaNs when the estimate fails.
    """
    from kanatani_addon.nvector.lens_snap import snap_line_lens

    est = _solve_result(case, lines, ESTIMATE_K1)
    if est is None:
        return math.nan, math.nan, math.nan
    k1, f1 = float(est["lens_distortion"]["k1"]), float(est["focal_px"])
    out, snapped, total = [], 0, 0
    for group_lines, group_segs in zip(lines, segments, strict=True):
        kept = []
        for line, seg in zip(group_lines, group_segs, strict=True):
            total += 1
            try:
                res = snap_line_lens(gray, seg, case["pp"], f1, (k1, 0.0, 0.0), **opts)
            except CalibrationError:
                kept.append(line)
                continue
            kept.append(res.problem_line())
            snapped += 1
        out.append(kept)
    final = _solve_result(case, out, {"k1": k1})
    return _df(case, final), k1, snapped / max(total, 1)


def york_image(path, edges, draws, lens, log=print, lens_workflow_on=True):
    """Rows of one York photo (york_run); lens: bench/real.py's cross-validated (k1, cx, cy) or None."""
    from PIL import Image

    case = _york_case(path)
    if case is None:
        return []
    gray = edges.luminance(np.asarray(Image.open(case["image"]).convert("L")))
    labelled = [[[float(v) for v in s] for s in group] for group in case["sets"]]
    df_label = _solve(case, labelled)
    df_label_lens = _solve(case, labelled, lens) if lens is not None else math.nan
    df_label_lw = _df(case, _solve_result(case, labelled, ESTIMATE_K1)) if lens_workflow_on else math.nan
    rows = []
    for n in NOISE_LEVELS:
        opts = {"precision_px": PRECISION_PER_NOISE * math.hypot(n, LABEL_ERROR_PX)}
        for d in range(draws):
            rng = np.random.default_rng([zlib.crc32(case["name"].encode()), int(10 * n), d])
            noisy_sets, snapped_sets, snapped_ends = [], [], []
            status, dist_noisy, dist_snap, moved = [], [], [], []
            for group in case["sets"]:
                noisy = group + rng.normal(0.0, n, group.shape)
                noisy_sets.append([[float(v) for v in s] for s in noisy])
                out, ends = [], []
                for seg, true in zip(noisy, group, strict=True):
                    st, res, _msg = _snap(edges, gray, seg, opts)
                    status.append(st)
                    # How far the drawn ends are from the labelled line (perpendicular).
                    lab = np.asarray(true, float)
                    dvec = (lab[2:] - lab[:2]) / np.hypot(*(lab[2:] - lab[:2]))
                    nrm = np.array([-dvec[1], dvec[0]])
                    dist_noisy.append(float(np.max(np.abs((np.reshape(seg, (2, 2)) - lab[:2]) @ nrm))))
                    if st == "snapped":
                        out.append(res.problem_line())
                        ends.append([float(v) for v in res.endpoints])
                        dist_snap.append(_end_distance(res, true))
                        moved.append(float(np.max(np.abs(res.distance(np.reshape(seg, (2, 2)))))))
                    else:
                        out.append([float(v) for v in seg])
                        ends.append([float(v) for v in seg])
                snapped_sets.append(out)
                snapped_ends.append(ends)
            row = {
                "name": case["name"],
                "noise": n,
                "draw": d,
                "df_label": df_label,
                "df_noisy": _solve(case, noisy_sets),
                "df_snap": _solve(case, snapped_sets),
                # The same snaps given to the solver as their two endpoints (one noise level for
                # every line), without the measured edge-point covariances.
                "df_snap_ends": _solve(case, snapped_ends),
                "df_label_lens": df_label_lens,
                "df_noisy_lens": _solve(case, noisy_sets, lens) if lens is not None else math.nan,
                "df_snap_lens": _solve(case, snapped_sets, lens) if lens is not None else math.nan,
                "n_lines": len(status),
                "n_snapped": status.count("snapped"),
                "n_refused": status.count("refused"),
                "n_failed": status.count("failed"),
                "dist_noisy": dist_noisy,
                "dist_snap": dist_snap,
                "moved": moved,
            }
            if lens_workflow_on:
                # The lens workflow, per photo: the labelled and the drawn lines with the lens estimated
                # from them (no snap), and Snap All -> Estimate from Lines -> Snap All -> Solve.
                row["df_label_lw"] = df_label_lw
                row["df_noisy_lw"] = _df(case, _solve_result(case, noisy_sets, ESTIMATE_K1))
                df, k1, share = lens_workflow(case, gray, snapped_sets, snapped_ends, opts)
                row.update(df_snap_lw=df, k1_lw=k1, lw_snapped=share)
            rows.append(row)
    log(f"york snap: {case['name']} done")
    return rows


def _york_image_job(args):
    path, edges_path, draws, lens, lens_workflow_on = args
    return york_image(
        path, load_edges(edges_path), draws, lens, log=lambda m: None, lens_workflow_on=lens_workflow_on
    )


def york_run(edges, draws=3, limit=None, log=print, edges_path=None, workers=1, lens_workflow_on=True):
    """Rows per (image, noise level, draw): |df| labelled / noisy / snapped (pinhole, with the
    cross-validated lens, and in the add-on's lens workflow), and per-line snap statistics."""
    paths = york_paths()[:limit]
    if not paths or not os.path.isdir(YORK):
        return None
    # The photos' barrel distortion bends long edges: a line fitted to a bent edge's points is not the
    # chord a labeller draws between its ends. bench/real.py's lens, calibrated by cross-validation on the
    # labelled segments (no ground truth), undistorts every mark in a second set of solves.
    import real

    lenses = real.york_lens_cross_validated([real.york_case(p) for p in paths], log=lambda m: None)
    rows = []
    if workers > 1:
        import multiprocessing

        jobs = [
            (p, edges_path, draws, lenses.get(os.path.basename(os.path.dirname(p))), lens_workflow_on)
            for p in paths
        ]
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for part in pool.imap(_york_image_job, jobs):
                rows.extend(part)
                if part:
                    log(f"york snap: {part[0]['name']} done")
        return rows
    for path in paths:
        name = os.path.basename(os.path.dirname(path))
        rows.extend(
            york_image(path, edges, draws, lenses.get(name), log=log, lens_workflow_on=lens_workflow_on)
        )
    return rows


def _paired_bootstrap_sd(sel, key_a, key_b, draws=2000, seed=0):
    """Standard deviation of median(b) - median(a) over photos resampled with replacement (px); NaN when
    the keys are absent."""
    names = sorted({r["name"] for r in sel})
    per = {
        nm: (
            [r.get(key_a, math.nan) for r in sel if r["name"] == nm],
            [r.get(key_b, math.nan) for r in sel if r["name"] == nm],
        )
        for nm in names
    }
    if not names or all(np.all(np.isnan(per[nm][1])) for nm in names):
        return math.nan
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        pick = rng.choice(len(names), len(names))
        a = np.concatenate([per[names[i]][0] for i in pick])
        b = np.concatenate([per[names[i]][1] for i in pick])
        with np.errstate(all="ignore"):
            out.append(np.nanmedian(b) - np.nanmedian(a))
    return float(np.nanstd(out))


def york_table(rows):
    """Per noise level: pooled medians and the line statistics. Returns a list of dicts."""
    out = []
    for n in NOISE_LEVELS:
        sel = [r for r in rows if r["noise"] == n]
        if not sel:
            continue
        lab = np.array([r["df_label"] for r in sel])
        noisy = np.array([r["df_noisy"] for r in sel])
        snap = np.array([r["df_snap"] for r in sel])
        draws = sorted({r["draw"] for r in sel})
        per_draw = [
            (
                float(np.nanmedian([r["df_noisy"] for r in sel if r["draw"] == d])),
                float(np.nanmedian([r["df_snap"] for r in sel if r["draw"] == d])),
            )
            for d in draws
        ]
        lines = sum(r["n_lines"] for r in sel)
        dist = np.concatenate([r["dist_snap"] for r in sel]) if lines else np.zeros(0)
        out.append(
            {
                "noise": n,
                "images": len({r["name"] for r in sel}),
                "draws": len(draws),
                "median_label": float(np.nanmedian(lab)),
                "median_noisy": float(np.nanmedian(noisy)),
                "median_snap": float(np.nanmedian(snap)),
                "median_snap_ends": float(np.nanmedian([r.get("df_snap_ends", math.nan) for r in sel])),
                "lens": {
                    k: float(np.nanmedian([r.get(f"df_{k}_lens", math.nan) for r in sel]))
                    for k in ("label", "noisy", "snap")
                },
                "lw": {
                    k: float(np.nanmedian([r.get(f"df_{k}_lw", math.nan) for r in sel]))
                    for k in ("label", "noisy", "snap")
                },
                "lw_k1": float(np.nanmedian([r.get("k1_lw", math.nan) for r in sel])),
                "lw_snapped_pct": 100.0 * float(np.nanmean([r.get("lw_snapped", math.nan) for r in sel])),
                "ratio": float(np.nanmedian(snap) / np.nanmedian(lab)),
                # How well the pooled medians are known: paired bootstrap over the photos (the draws of a
                # photo stay together), the standard deviation of median(snapped) - median(labelled).
                "boot_sd": _paired_bootstrap_sd(sel, "df_label", "df_snap"),
                "boot_sd_lw": _paired_bootstrap_sd(sel, "df_label_lw", "df_snap_lw"),
                "per_draw": per_draw,
                "failed_solves": int(np.sum(~np.isfinite(snap))),
                "lines": lines,
                "snapped_pct": 100.0 * sum(r["n_snapped"] for r in sel) / lines,
                "refused_pct": 100.0 * sum(r["n_refused"] for r in sel) / lines,
                "failed_pct": 100.0 * sum(r["n_failed"] for r in sel) / lines,
                "snap_end_p50": float(np.median(dist)) if len(dist) else math.nan,
                "snap_end_p90": float(np.percentile(dist, 90)) if len(dist) else math.nan,
                "snap_far_pct": 100.0 * float(np.mean(dist > 3.0)) if len(dist) else math.nan,
            }
        )
    return out


# -------------------------------------------------------------------------------------------- scene renders


def _render_profile(size, angle_deg, centre, profile, ss=8, blur=0.7, noise=0.01, seed=0):
    """(H, W) uint8 image of a straight-edge scene: intensity profile(d) of the signed distance d (px) from
    the line through `centre` at angle_deg (direction (cos, sin), normal (-sin, cos)); box-filtered by
    ss x ss supersampling, Gaussian blur `blur` px, Gaussian noise, 8-bit."""
    w, h = size
    a = math.radians(angle_deg)
    nx, ny = -math.sin(a), math.cos(a)
    sub = (np.arange(ss) + 0.5) / ss
    xs = (np.arange(w)[:, None] + sub[None, :]).reshape(-1)
    ys = (np.arange(h)[:, None] + sub[None, :]).reshape(-1)
    d = (xs[None, :] - centre[0]) * nx + (ys[:, None] - centre[1]) * ny
    img = profile(d).reshape(h, ss, w, ss).mean(axis=(1, 3))
    if blur > 0:
        r = int(math.ceil(4 * blur))
        t = np.arange(-r, r + 1)
        k = np.exp(-0.5 * (t / blur) ** 2)
        k /= k.sum()
        pad = np.pad(img, r, mode="edge")
        tmp = sum(k[i] * pad[:, i : i + w] for i in range(2 * r + 1))
        img = sum(k[i] * tmp[i : i + h, :] for i in range(2 * r + 1))
    img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8), np.array([nx, ny])


def scene_cases(count_per_family=48, seed=0):
    """Scene parameters: dicts with family, profile function and the target edge at d = 0."""
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(count_per_family):
        lo = rng.uniform(0.15, 0.35)
        c = rng.uniform(0.15, 0.5)
        sign = 1 if i % 2 == 0 else -1
        angle = rng.uniform(0, 180)
        blur = rng.uniform(0.5, 1.0)
        noise = rng.uniform(0.005, 0.02)
        # Step + thin line: a gap of g px between the step and the line's near edge, on either side, bright
        # or dark.
        g = [2.0, 3.0, 4.0, 5.0, 6.0, 8.0][i % 6]
        width = rng.uniform(1.0, 2.0)
        side = 1 if (i // 2) % 2 == 0 else -1
        dark = (i // 4) % 2 == 0
        depth = c * rng.uniform(0.6, 1.4)
        # No clipping: the line stays inside [0.05, 0.95].
        level = lo + c * (sign * side > 0)
        depth = -min(depth, level - 0.05) if dark else min(depth, 0.95 - level)

        def step_thin(d, lo=lo, c=c, sign=sign, g=g, width=width, side=side, depth=depth):
            base = lo + c * (sign * d > 0)
            return base + depth * (np.abs(d - side * (g + 0.5 * width)) <= 0.5 * width)

        cases.append(
            {
                "family": "step + thin line",
                "profile": step_thin,
                "angle": angle,
                "blur": blur,
                "noise": noise,
                "distractor": side * (g + 0.5 * width),
                "label": f"gap {g:g} px, {'dark' if dark else 'bright'} {width:.1f} px line",
            }
        )
        # Two parallel steps s px apart: a staircase (same polarity) or a band (opposite polarity).
        s = [4.0, 5.0, 6.0, 7.0, 8.0][i % 5]
        stair = (i // 2) % 2 == 0
        # The second step's contrast differs from the first's by a factor 1.7-3.3 either way: a band with
        # alike sides is a printed line, whose middle the snap takes when the mark is in it.
        small = rng.uniform(0.08, 0.2)
        big = small * rng.uniform(1.7, 3.3)
        c1, c2 = (small, big) if i % 3 == 0 else (big, small)  # the target's contrast, the other's
        q = side * s
        first, second = (c1, c2) if q > 0 else (c2, c1)  # the steps at the lower and the higher d
        if sign < 0:
            first, second = -first, -second
        if not stair:
            second = -second
        low = 0.5 - 0.5 * (first + second)
        levels = (low, low + first, low + first + second)

        def two_steps(d, q=q, levels=levels):
            a, b = min(0.0, q), max(0.0, q)
            return np.where(d < a, levels[0], np.where(d < b, levels[1], levels[2]))

        cases.append(
            {
                "family": "two parallel steps",
                "profile": two_steps,
                "angle": angle,
                "blur": blur,
                "noise": noise,
                "distractor": q,
                "label": f"{'staircase' if stair else 'band'} {s:g} px",
            }
        )
    return cases


def scenes_run(edges, cases=None, size=(160, 120), marks_per_side=2, seed=1, log=print):
    """Snap marks drawn 2-3 px from the target step (both sides) in each scene. Returns per-mark rows."""
    cases = cases if cases is not None else scene_cases()
    rng = np.random.default_rng(seed)
    rows = []
    centre = np.array([0.5 * size[0], 0.5 * size[1]])
    for k, case in enumerate(cases):
        img, normal = _render_profile(
            size, case["angle"], centre, case["profile"], blur=case["blur"], noise=case["noise"], seed=k
        )
        gray = edges.luminance(img)
        direction = np.array([normal[1], -normal[0]])
        half = 0.5 * min(size) - 12.0
        for side in (1, -1):
            for _ in range(marks_per_side):
                # Each end 2-3 px from the target, on the same side.
                off1, off2 = side * rng.uniform(2.0, 3.0, 2)
                along = rng.uniform(-5, 5)
                p1 = centre + (along - half) * direction + off1 * normal
                p2 = centre + (along + half) * direction + off2 * normal
                seg = np.r_[p1, p2]
                st, res, msg = _snap(edges, gray, seg, {"precision_px": 3.5})
                row = {
                    "family": case["family"],
                    "label": case["label"],
                    "towards": bool(side * case["distractor"] > 0),
                    "status": st,
                    "message": msg,
                }
                if st == "snapped":
                    # Distance of the snapped line from the target edge (d = 0) at the two mark ends.
                    ends = np.stack(
                        [centre + (along - half) * direction, centre + (along + half) * direction]
                    )
                    err = np.abs(res.distance(ends))
                    row["error"] = float(err.max())
                    # Did it land on the distractor?
                    dis = ends + case["distractor"] * normal
                    row["on_distractor"] = bool(np.abs(res.distance(dis)).max() < 1.0)
                    row["kind"] = res.kind
                rows.append(row)
    log(f"scenes: {len(rows)} marks in {len(cases)} scenes")
    return rows


def board_run(edges, marks_per_line=8, seed=2, log=print):
    """The board renders of samples/: their printed lines, marks 2-3 px off either side."""
    from PIL import Image

    rows = []
    rng = np.random.default_rng(seed)
    for name in ("board", "board_portrait"):
        folder = os.path.join(SAMPLES, name)
        if not os.path.isdir(folder):
            continue
        gray = edges.luminance(np.asarray(Image.open(os.path.join(folder, "board.png")).convert("L")))
        with open(os.path.join(folder, "board_lines.problem.json")) as fh:
            prob = json.load(fh)
        for key in ("x", "y"):
            for seg in prob["lines"][key]:
                seg = np.asarray(seg, float)
                d = (seg[2:] - seg[:2]) / np.hypot(*(seg[2:] - seg[:2]))
                nrm = np.array([-d[1], d[0]])
                for j in range(marks_per_line):
                    off1, off2 = (1 if j % 2 == 0 else -1) * rng.uniform(2.0, 3.0, 2)
                    mark = np.r_[seg[:2] + off1 * nrm, seg[2:] + off2 * nrm]
                    st, res, msg = _snap(edges, gray, mark, {"precision_px": 3.5})
                    row = {"family": f"samples/{name}", "label": key, "status": st, "message": msg}
                    if st == "snapped":
                        row["error"] = float(np.abs(res.distance(np.reshape(seg, (2, 2)))).max())
                        row["on_distractor"] = False
                        row["kind"] = res.kind
                    rows.append(row)
    log(f"board renders: {len(rows)} marks")
    return rows


def scenes_table(rows):
    out = []
    families = []
    for r in rows:
        if r["family"] not in families:
            families.append(r["family"])
    for fam in families + ["all"]:
        sel = [r for r in rows if fam == "all" or r["family"] == fam]
        snapped = [r for r in sel if r["status"] == "snapped"]
        off = [r for r in snapped if r["error"] > 1.0]
        out.append(
            {
                "family": fam,
                "marks": len(sel),
                "snapped": len(snapped),
                "within_1px": len(snapped) - len(off),
                "off_1px": len(off),
                "off_pct": 100.0 * len(off) / max(len(snapped), 1),
                "on_distractor": sum(r.get("on_distractor", False) for r in snapped),
                "refused": sum(r["status"] == "refused" for r in sel),
                "failed": sum(r["status"] == "failed" for r in sel),
                "median_error": float(np.median([r["error"] for r in snapped])) if snapped else math.nan,
            }
        )
    return out


# -------------------------------------------------------------------------------------------------- output


def _md(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def york_markdown(table):
    rows = []
    for t in table:
        draws = ", ".join(f"{a:.1f}/{b:.1f}" for a, b in t["per_draw"])
        rows.append(
            [
                f"{t['noise']:g}",
                f"{t['images']} x {t['draws']}",
                f"{t['median_label']:.2f}",
                f"{t['median_noisy']:.2f}",
                f"{t['median_snap']:.2f}",
                f"{t['ratio']:.2f}",
                f"{t['median_snap_ends']:.2f}",
                f"{t['lens']['label']:.2f} / {t['lens']['noisy']:.2f} / {t['lens']['snap']:.2f}"
                f" ({t['lens']['snap'] / t['lens']['label']:.2f})",
                draws,
                f"{t['snapped_pct']:.0f} / {t['refused_pct']:.0f} / {t['failed_pct']:.0f}",
                f"{t['snap_end_p50']:.2f} / {t['snap_end_p90']:.2f} / {t['snap_far_pct']:.1f}%",
                f"{t['boot_sd']:.1f}",
            ]
        )
    return _md(
        [
            "endpoint noise (px)",
            "images x draws",
            "median abs df labelled",
            "noisy",
            "snapped",
            "snapped / labelled",
            "snapped, as endpoints",
            "with the lens: labelled / noisy / snapped (snapped / labelled)",
            "per draw: noisy/snapped",
            "lines snapped / refused / failed (%)",
            "snapped ends from label: p50 / p90 (px) / >3 px",
            "sd of snapped - labelled (paired bootstrap over photos)",
        ],
        rows,
    )


def york_lens_workflow_markdown(table):
    """The add-on's lens workflow per photo (york_image): a table, or '' when it was not run."""
    rows = []
    for t in table:
        lw = t["lw"]
        if not np.isfinite(lw["snap"]):
            continue
        rows.append(
            [
                f"{t['noise']:g}",
                f"{t['images']} x {t['draws']}",
                f"{t['median_label']:.2f}",
                f"{lw['label']:.2f}",
                f"{lw['noisy']:.2f}",
                f"**{lw['snap']:.2f}**",
                f"{lw['snap'] / t['median_label']:.2f} / {lw['snap'] / lw['label']:.2f}",
                f"{t['boot_sd_lw']:.1f}",
                f"{t['lw_k1']:+.4f}",
                f"{t['lw_snapped_pct']:.0f}%",
            ]
        )
    if not rows:
        return ""
    return _md(
        [
            "endpoint noise (px)",
            "images x draws",
            "labelled, pinhole",
            "labelled, k1 estimated from them",
            "drawn, k1 estimated from them",
            "Snap All, Estimate from Lines, Snap All, Solve",
            "snapped / labelled (pinhole / own k1)",
            "sd of snapped - labelled own k1 (bootstrap)",
            "median k1 estimated from the snaps",
            "lines snapped through the lens",
        ],
        rows,
    )


def targets(raw):
    """Issue 11's York check as rows of RESULTS.md's target table: (target, measured, verdict, note), for the
    pinhole solve and for the lens workflow."""
    table = york_table(raw["york"])
    out = []
    for label, key, ref in (
        ("pinhole", "snap", "label"),
        ("lens workflow (k1 estimated per photo)", "lw", "lw"),
    ):
        vals, margins = [], []
        ok = True
        for t in table:
            snap_v = t["median_snap"] if key == "snap" else t["lw"]["snap"]
            lab_v = t["median_label"] if ref == "label" else t["lw"]["label"]
            noisy_v = t["median_noisy"] if key == "snap" else t["lw"]["noisy"]
            if not (np.isfinite(snap_v) and np.isfinite(lab_v)):
                ok = None
                break
            vals.append(
                f"n={t['noise']:g}: {snap_v:.2f} vs {lab_v:.2f} ({snap_v / lab_v:.2f}x), drawn {noisy_v:.2f}"
            )
            ok = ok and snap_v <= 1.1 * lab_v and snap_v <= noisy_v
            margins.append(1.1 * lab_v - snap_v)
        if ok is None:
            continue
        sd = max(t["boot_sd"] if key == "snap" else t["boot_sd_lw"] for t in table)
        out.append(
            (
                f"York train half, snapped, three sets ({label}): median abs df <= 1.1x labelled, "
                "never worse than drawn",
                "; ".join(vals),
                "met" if ok else "NOT met",
                f"labelled solved the same way; smallest margin to 1.1x {min(margins):+.2f} px, against a "
                f"paired bootstrap sd of the difference up to {sd:.1f} px (bench/SNAP.md)",
            )
        )
    return out


def scenes_markdown(table):
    rows = [
        [
            t["family"],
            t["marks"],
            t["snapped"],
            t["within_1px"],
            f"{t['off_1px']} ({t['off_pct']:.1f}%)",
            t["on_distractor"],
            t["refused"],
            t["failed"],
            f"{t['median_error']:.2f}",
        ]
        for t in table
    ]
    return _md(
        [
            "scenes",
            "marks",
            "snapped",
            "within 1 px of the edge",
            "more than 1 px off (% of snapped)",
            "on the distractor",
            "refused",
            "no edge",
            "median error (px)",
        ],
        rows,
    )


def run(edges_path=None, draws=3, limit=None, quick=False, log=print, workers=2, lens_workflow_on=True):
    edges = load_edges(edges_path)
    t0 = time.time()
    raw = {"edges": edges_path or "kanatani_addon/nvector/edges.py", "draws": draws}
    raw["scenes"] = scenes_run(edges, scene_cases(12 if quick else 48), log=log)
    raw["board"] = board_run(edges, marks_per_line=2 if quick else 8, log=log)
    raw["york"] = york_run(
        edges,
        draws=1 if quick else draws,
        limit=2 if quick else limit,
        log=log,
        edges_path=edges_path,
        workers=workers,
        lens_workflow_on=lens_workflow_on,
    )
    raw["seconds"] = time.time() - t0
    return raw


def markdown(raw):
    L = []
    L.append(f"Snap of `{raw['edges']}` ({raw['seconds']:.0f} s).\n")
    L.append("Renders with known edges (marks 2-3 px from the target, both sides; precision 3.5 px):\n")
    L.append(scenes_markdown(scenes_table(raw["scenes"] + raw["board"])))
    if raw.get("york"):
        L.append("\nYork Urban train half, three sets (precision 1.5 sqrt(noise^2 + 1) px):\n")
        table = york_table(raw["york"])
        L.append(york_markdown(table))
        lw = york_lens_workflow_markdown(table)
        if lw:
            L.append(
                "\nThe lens workflow, per photo (no ground truth, no other photos): Snap All; Estimate from "
                'Lines (`"lens_distortion": {"estimate": ["k1"]}` on the snapped marks); Snap All again '
                "through that lens (nvector/lens_snap.py, from each mark's current ends; a mark that fails "
                "keeps its first snap); Solve with the lens. Labelled and drawn: k1 estimated from those "
                "lines, solved with it. Median |df| (px):\n"
            )
            L.append(lw)
    else:
        L.append("\nYork Urban: ../shared/datasets absent, skipped.")
    return "\n".join(L) + "\n"


def make_plot(raw, out_dir, name="plot_snap.png"):
    """York medians per noise level (labelled / drawn / snapped) and the scene outcomes: a PNG, its name."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    table = york_table(raw["york"]) if raw.get("york") else []
    if table:
        x = np.array([t["noise"] for t in table])
        colours = ("tab:blue", "tab:orange", "tab:green")
        for j, (key, label) in enumerate(
            (
                ("label", "labelled segments"),
                ("noisy", "drawn (endpoint noise)"),
                ("snap", "drawn, then snapped"),
            )
        ):
            axs[0].bar(
                x - 0.4 + 0.13 * j, [t[f"median_{key}"] for t in table], 0.12, color=colours[j], label=label
            )
            axs[0].bar(
                x + 0.03 + 0.13 * j,
                [t["lens"][key] for t in table],
                0.12,
                color=colours[j],
                hatch="//",
                edgecolor="white",
                label=f"{label}, with the lens" if j == 0 else None,
            )
        axs[0].set_xticks(x, [f"{v:g}" for v in x])
        axs[0].set_xlabel("endpoint noise per coordinate (px)")
        axs[0].set_ylabel("median |f - f_true| (px), three sets")
        axs[0].set_title("York Urban train half (hatched: solved with the cross-validated lens)", fontsize=9)
        axs[0].legend(fontsize=8)
    else:
        axs[0].set_axis_off()
    st = scenes_table(raw["scenes"] + raw["board"])
    names = [t["family"] for t in st]
    good = np.array([t["within_1px"] for t in st])
    off = np.array([t["off_1px"] for t in st])
    refused = np.array([t["refused"] for t in st])
    failed = np.array([t["failed"] for t in st])
    y = np.arange(len(names))
    axs[1].barh(y, good, label="within 1 px")
    axs[1].barh(y, off, left=good, label="more than 1 px off", color="tab:red")
    axs[1].barh(y, refused, left=good + off, label="refused (ambiguous)", color="tab:gray")
    axs[1].barh(y, failed, left=good + off + refused, label="no edge", color="lightgray")
    axs[1].set_yticks(y, names, fontsize=8)
    axs[1].invert_yaxis()
    axs[1].set_xlabel("marks")
    axs[1].set_title("Renders with known edges (marks 2-3 px off)")
    axs[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, name), dpi=110)
    plt.close(fig)
    return name


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--edges", default=None, help="another edges.py to benchmark (default: the project's)")
    ap.add_argument("--draws", type=int, default=3)
    ap.add_argument("--limit", type=int, default=None, help="York images (default: the whole train half)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--tag", default="current")
    ap.add_argument("--skip-york", action="store_true")
    ap.add_argument("--workers", type=int, default=2, help="processes for the York photos")
    ap.add_argument(
        "--no-lens-workflow", action="store_true", help="skip the per-photo lens workflow (the slow part)"
    )
    ap.add_argument("--fixed-band", type=float, default=None, help="snap with this band_px, no precision")
    args = ap.parse_args(argv)
    global FIXED_BAND_PX
    FIXED_BAND_PX = args.fixed_band
    out_dir = os.path.join(HERE, "_work", "snap")
    os.makedirs(out_dir, exist_ok=True)
    if args.skip_york:
        edges = load_edges(args.edges)
        t0 = time.time()
        raw = {"edges": args.edges or "kanatani_addon/nvector/edges.py", "draws": 0}
        raw["scenes"] = scenes_run(edges, scene_cases(12 if args.quick else 48))
        raw["board"] = board_run(edges, marks_per_line=2 if args.quick else 8)
        raw["york"] = None
        raw["seconds"] = time.time() - t0
    else:
        raw = run(
            args.edges,
            args.draws,
            args.limit,
            args.quick,
            workers=args.workers,
            lens_workflow_on=not args.no_lens_workflow,
        )
    text = markdown(raw)
    print(text)
    import pickle

    with open(os.path.join(out_dir, f"snap-{args.tag}.pkl"), "wb") as fh:
        pickle.dump(raw, fh)
    with open(os.path.join(out_dir, f"snap-{args.tag}.md"), "w") as fh:
        fh.write(text)
    make_plot(raw, out_dir, f"plot_snap-{args.tag}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
