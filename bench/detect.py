# SPDX-License-Identifier: GPL-3.0-or-later
"""One-click calibration (issue 12): line sets found automatically, no hand marks.

    python bench/detect.py            # York half, city renders, samples; writes bench/DETECT.md + picture
    python bench/detect.py --quick    # a few photos of each
    python bench/run.py --only detect # the same section inside the full report (RESULTS.md)

Sections:
- York Urban, training half (../shared, read in place): the first half of the photo list sorted by name,
  with the dataset's principal point and f unknown. Beside it, on the same photos: ours on the hand-labelled
  segments (3 sets when labelled, else the 2 horizontal ones), the two-line method on the labelled
  segments, and our line sets on OpenCV's LSD segments (dev-only comparison of the segment detector).
- York Urban, second half (the photos the train half does not use): the same rows, a validation half
  that is reported separately and not tuned on. "failed" counts errors (no result); a result more than
  100 px (15%) off is counted beside it, as "> 100 px off".
- City renders (bench/city_scenes.py): known f, R, principal point; many Manhattan edges plus clutter, blur
  and noise; the principal point is given.
- The bundled samples: the rendered boards (truth and hand-marked problem) and the OpenCV chessboard photos
  (their hand-marked problems); detection gets the principal point of the hand-marked problem.
- Speed: the split (segments, sets, solve) per 640 x 480 York photo in this Python; "sets" is the
  clustering (line_sets.py steps 1-4), "solve" the rest (sets, lens, the lens pass, the solves and tests).
"""

from __future__ import annotations

import glob
import json
import math
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (HERE, ROOT):
    if p not in sys.path:
        sys.path.insert(0, p)
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

from kanatani_addon.io.png import read_png_gray  # noqa: E402
from kanatani_addon.nvector import CalibrationError, detect_line_sets, solve_problem  # noqa: E402
from kanatani_addon.nvector.edges import luminance  # noqa: E402
from kanatani_addon.nvector.line_sets import line_sets_from_segments  # noqa: E402

YORK = os.path.join(os.path.dirname(ROOT), "shared", "datasets", "york_urban_train")
SAMPLES = os.path.join(ROOT, "samples")


def _read_jpg_gray(path):
    from PIL import Image  # dev-only: the add-on reads photos through Blender or io/png.py

    return luminance(np.asarray(Image.open(path).convert("RGB")))


def _solve(prob):
    try:
        r = solve_problem(prob)
    except CalibrationError as err:
        return None, str(err)
    return r, None


def _detect(gray, pp=None, focal=None, **options):
    """(problem or None, result or None, error or None)."""
    try:
        prob = detect_line_sets(gray, principal_point=pp, focal_px=focal, **options)
    except CalibrationError as err:
        return None, None, str(err)
    r, err = _solve(prob)
    return prob, r, err


TIME_REPEATS = 3  # detections per York photo for its CPU time (the fastest counts)


def york_photos(quick=False, second=False):
    """The first half of the sorted photo list (the train half), or the second half (second True: a
    validation half, reported separately and not used for tuning)."""
    paths = sorted(glob.glob(os.path.join(YORK, "*", "*.json")))
    n = (len(paths) + 1) // 2
    half = paths[n:] if second else paths[:n]
    return half[:6] if quick else half


def york_run(quick=False, log=print, second=False):
    from baselines import BaselineFailure, two_line
    from lsd_standin import lsd_segments
    from methods import run_ours
    from real import _lines_problem, york_case

    paths = york_photos(quick, second)
    if not paths:
        return None
    rows = []
    for path in paths:
        case = york_case(path)
        name, f_true, pp = case["name"], case["f"], list(case["pp"])
        gray = _read_jpg_gray(os.path.join(os.path.dirname(path), name + ".jpg"))
        rec = {"name": name, "f": f_true}
        cpu0 = time.process_time()  # CPU seconds of the detection: wall time on a shared machine is noisy
        try:
            prob, err = detect_line_sets(gray, principal_point=pp), None
        except CalibrationError as e:
            prob, err = None, str(e)
        cpu = time.process_time() - cpu0
        # The machine is shared: other jobs slow a run down by tens of percent from one minute to the next
        # (caches, memory bandwidth), never speed it up, so the cost of the code is the fastest of a few
        # runs (the detection is deterministic: the same result every run).
        for _ in range(0 if quick else TIME_REPEATS - 1):
            cpu0 = time.process_time()
            try:
                detect_line_sets(gray, principal_point=pp)
            except CalibrationError:
                pass
            cpu = min(cpu, time.process_time() - cpu0)
        r, err = _solve(prob) if prob is not None else (None, err)
        if r is not None:
            d = prob["detection"]
            rec["ours"] = {
                "df": r["focal_px"] - f_true,
                "f_std": r.get("focal_std_px"),
                "sets": d["sets"],
                "segments": d["segments"],
                "rejected": d["rejected"],
                "outliers": d["outliers"],
                "time_s": d["time_s"],
                "cpu_s": cpu,
            }
        else:
            rec["ours"] = {"error": err}
        # our line sets on LSD's segments (dev-only)
        try:
            t0 = time.perf_counter()
            segs = lsd_segments(gray)
            t_lsd = time.perf_counter() - t0
            p2 = line_sets_from_segments(segs, case["size"], pp)
            r2, err2 = _solve(p2)
            rec["lsd"] = {"df": r2["focal_px"] - f_true, "t_lsd": t_lsd} if r2 else {"error": err2}
        except CalibrationError as e:
            rec["lsd"] = {"error": str(e)}
        # the labelled segments
        n = len(case["groups"])
        lab = run_ours(_lines_problem(case, 3 if n == 3 else 2))
        rec["labelled"] = {"df": lab["f"] - f_true} if lab["error"] is None else {"error": lab["error"]}
        if case["groups"][:2] == [1, 3]:
            try:
                rec["two_line"] = {"df": two_line(case["lines"], case["pp"])["f"] - f_true}
            except BaselineFailure as e:
                rec["two_line"] = {"error": str(e)}
        else:
            rec["two_line"] = {"error": "the two horizontal groups are not both labelled"}
        rows.append(rec)
        o = rec["ours"]
        log(f"york {name}: ours {o.get('df', o.get('error'))}")
    return rows


def city_run(quick=False, log=print):
    from city_scenes import render_city

    rows = []
    for seed in range(3 if quick else 16):
        t0 = time.perf_counter()
        sc = render_city(seed)
        t_render = time.perf_counter() - t0
        prob, r, err = _detect(sc.image, list(sc.principal_point))
        rec = {"seed": seed, "f": sc.focal_px, "size": list(sc.image.shape[::-1]), "t_render": t_render}
        if r is not None:
            rec.update(
                rel=r["focal_px"] / sc.focal_px - 1,
                sets=prob["detection"]["sets"],
                time_s=prob["detection"]["time_s"],
            )
        else:
            rec["error"] = err
        rows.append(rec)
        log(f"city {seed}: {rec.get('rel', rec.get('error'))}")
    return rows


def big_run(quick=False, log=print):
    """The 12 MP speed check: detect_line_sets on a 4000 x 3000 city render against one np.sort of its
    pixels, CPU time of this process (the fairer measure on a shared machine), best of two rounds each."""
    from segments_bench import twelve_megapixel_image

    if quick:
        return None
    big = twelve_megapixel_image()
    sorts, dets, prob = [], [], None
    for _ in range(2):
        c0 = time.process_time()
        np.sort(big, axis=None)
        sorts.append(time.process_time() - c0)
        c0 = time.process_time()
        try:
            prob = detect_line_sets(big)
        except CalibrationError as err:
            log(f"12 MP: {err}")
            return {"error": str(err)}
        dets.append(time.process_time() - c0)
    rec = {
        "size": [int(big.shape[1]), int(big.shape[0])],
        "sort_cpu_s": min(sorts),
        "detect_cpu_s": min(dets),
        "time_s": prob["detection"]["time_s"],
        "sets": prob["detection"]["sets"],
    }
    log(f"12 MP: detection {rec['detect_cpu_s']:.2f} s CPU, np.sort {rec['sort_cpu_s']:.2f} s")
    return rec


def samples_run(log=print):
    with open(os.path.join(SAMPLES, "index.json")) as fh:
        index = json.load(fh)["samples"]
    rows = []
    for key, s in sorted(index.items()):
        if "lens" in key:
            continue  # the detection is a pinhole one; board_lens has distorted lines
        marked_path = os.path.join(SAMPLES, s.get("problem_lines") or s["problem"])
        with open(marked_path) as fh:
            marked = json.load(fh)
        r_marked, err = _solve(marked)
        if r_marked is None:
            continue
        gray = read_png_gray(os.path.join(SAMPLES, s["image"]))
        prob, r, err = _detect(gray, marked.get("principal_point"))
        rec = {"name": key, "f_marked": r_marked["focal_px"], "sd_marked": r_marked.get("focal_std_px")}
        if s.get("truth"):
            with open(os.path.join(SAMPLES, s["truth"])) as fh:
                rec["f_truth"] = float(json.load(fh)["focal_px"])
        if r is not None:
            rec.update(
                f=r["focal_px"],
                sd=r.get("focal_std_px"),
                rel=r["focal_px"] / r_marked["focal_px"] - 1,
                sets=prob["detection"]["sets"],
                time_s=prob["detection"]["time_s"],
            )
        else:
            rec["error"] = err
        # the same detection with the pinhole model of the hand-marked problems (no lens estimated)
        _p, r_pin, _e = _detect(gray, marked.get("principal_point"), estimate_lens=False)
        if r_pin is not None:
            rec["rel_pinhole"] = r_pin["focal_px"] / r_marked["focal_px"] - 1
        rows.append(rec)
        log(f"sample {key}: {rec.get('rel', rec.get('error'))}")
    return rows


def pictures(out_path, york_names=("P1020177", "P1040812", "P1020845")):
    """Detected sets drawn on a few photos: x red, y green, z blue, rejected grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from city_scenes import render_city

    panels = []
    for nm in york_names:
        jpg = os.path.join(YORK, nm, nm + ".jpg")
        if os.path.exists(jpg):
            with open(os.path.join(YORK, nm, nm + ".json")) as fh:
                pp = json.load(fh)["principal_point"]
            panels.append((f"York {nm}", _read_jpg_gray(jpg), pp))
    sc = render_city(1)
    panels.append(("city render, seed 1", sc.image, list(sc.principal_point)))
    panels.append(("samples/board", read_png_gray(os.path.join(SAMPLES, "board", "board.png")), None))
    with open(os.path.join(SAMPLES, "opencv_chessboard", "left11.problem.json")) as fh:
        pp11 = json.load(fh).get("principal_point")
    panels.append(
        ("chessboard left11", read_png_gray(os.path.join(SAMPLES, "opencv_chessboard", "left11.png")), pp11)
    )
    cols = 3
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.2 * rows))
    colours = {"x": "#e41a1c", "y": "#4daf4a", "z": "#377eb8"}
    for ax, (title, gray, pp) in zip(np.ravel(axes), panels, strict=False):
        ax.imshow(gray, cmap="gray", vmin=0, vmax=1, extent=(0, gray.shape[1], gray.shape[0], 0))
        prob, r, err = _detect(gray, pp)
        if prob is not None:
            for s in prob["detection"]["rejected_segments"]:
                ax.plot([s[0], s[2]], [s[1], s[3]], color="0.75", lw=0.6)
            for k, lines in prob["lines"].items():
                for ln in lines:
                    e = ln["endpoints"]
                    ax.plot([e[0], e[2]], [e[1], e[3]], color=colours[k], lw=1.6)
            n = ", ".join(f"{k} {v}" for k, v in prob["detection"]["sets"].items())
            ftxt = f"f = {r['focal_px']:.0f} px" if r else f"solve: {err[:40]}"
            title = f"{title}: {n}; {ftxt}"
        else:
            title = f"{title}: {err[:50]}"
        ax.set_title(title, fontsize=8)
        ax.set_axis_off()
    for ax in np.ravel(axes)[len(panels) :]:
        ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(out_path, dpi=90)
    plt.close(fig)


def run(quick=False, log=print):
    return {
        "york": york_run(quick, log),
        "york_val": york_run(quick, log, second=True),
        "city": city_run(quick, log),
        "samples": samples_run(log),
        "big": big_run(quick, log),
    }


# --------------------------------------------------------------------------------------------- report
def _med(v):
    return float(np.median(v)) if len(v) else float("nan")


def summary(res):
    out = {}
    # York Urban's training set is the 51 photos in ../shared, which the issue calls York's "train half" (the
    # dataset's other half is held out); here it is split again into a tuning half and a validation half
    pooled = (res.get("york") or []) + (res.get("york_val") or []) if res.get("york_val") else []
    for part in ("york", "york_val", "york_all"):
        york = pooled if part == "york_all" else res.get(part) or []
        if not york:
            continue
        for key in ("ours", "lsd", "labelled", "two_line"):
            ok = [abs(r[key]["df"]) for r in york if "df" in r.get(key, {})]
            out[f"{part}_{key}"] = {
                "n": len(york),
                "ok": len(ok),
                # "failed" counts errors only; a photo more than 100 px (15%) off is counted beside it
                "over_100": int(sum(v > 100.0 for v in ok)),
                "median_abs_df": _med(ok),
                "p80_abs_df": float(np.percentile(ok, 80)) if ok else float("nan"),
            }
    york = res.get("york") or []
    if york:
        t = [r["ours"]["time_s"] for r in york if "time_s" in r["ours"]]
        if t:
            out["york_time"] = {k: _med([x[k] for x in t]) for k in ("segments", "sets", "solve", "total")}
            out["york_time"]["cpu"] = _med([r["ours"]["cpu_s"] for r in york if "cpu_s" in r["ours"]])
    city = res.get("city") or []
    if city:
        ok = [abs(r["rel"]) for r in city if "rel" in r]
        out["city"] = {"n": len(city), "ok": len(ok), "median_abs_rel": _med(ok)}
    return out


def targets(res):
    """Rows (target, measured, verdict, note) of issue 12's targets for RESULTS.md's table."""
    sm = summary(res)
    rows = []
    parts = (
        ("york_all", "York Urban training set, all photos in ../shared"),
        ("york", "its first half (tuned on)"),
        ("york_val", "its second half (validation)"),
    )
    for part, label in parts:
        y = sm.get(f"{part}_ours")
        if not y:
            continue
        failed = y["n"] - y["ok"]
        gross = failed + y["over_100"]
        lab = sm.get(f"{part}_labelled", {})
        rows.append(
            (
                f"Detect Lines, {label}: median abs df <= 15 px, <= 5% of photos failing",
                f"median {y['median_abs_df']:.1f} px; {failed} of {y['n']} errors, {y['over_100']} more than"
                f" 100 px off ({100 * gross / y['n']:.0f}% failing)",
                "met" if y["median_abs_df"] <= 15 and gross <= 0.05 * y["n"] else "NOT met",
                f"the labelled segments give {lab.get('median_abs_df', float('nan')):.1f} px with"
                f" {lab.get('over_100', 0)} photo(s) over 100 px off; bench/DETECT.md",
            )
        )
    t = sm.get("york_time")
    if t:
        rows.append(
            (
                "Detect Lines, 640x480 photo: <= 0.3 s",
                f"CPU time median {t['cpu']:.3f} s (fastest of {TIME_REPEATS} runs, wall {t['total']:.3f} s)",
                "met" if t["cpu"] <= 0.3 else "NOT met",
                "York photos, bpy's numpy",
            )
        )
    b = res.get("big")
    if b and "detect_cpu_s" in b:
        ratio = b["detect_cpu_s"] / b["sort_cpu_s"]
        rows.append(
            (
                "Detect Lines, 12 MP photo: <= 8x one np.sort of its pixels",
                f"{b['detect_cpu_s']:.2f} s CPU, {ratio:.2f}x np.sort ({b['sort_cpu_s']:.2f} s)",
                "met" if ratio <= 8.0 else "NOT met",
                f"a {b['size'][0]} x {b['size'][1]} city render, the whole detect_line_sets (segments at a "
                "reduced scale, refined at full resolution; sets; solve)",
            )
        )
    c = sm.get("city")
    if c:
        rows.append(
            (
                "Detect Lines, city renders with known f: median abs df/f <= 2%",
                f"median {100 * c['median_abs_rel']:.2f}% over {c['n']} scenes, {c['n'] - c['ok']} failed",
                "met" if c["median_abs_rel"] <= 0.02 and c["ok"] == c["n"] else "NOT met",
                "bench/city_scenes.py",
            )
        )
    samples = res.get("samples") or []
    if samples:
        within = [r for r in samples if "rel" in r and abs(r["rel"]) <= 0.01]
        truth_det = [abs(r["f"] / r["f_truth"] - 1) for r in samples if "rel" in r and r.get("f_truth")]
        truth_marked = [abs(r["f_marked"] / r["f_truth"] - 1) for r in samples if r.get("f_truth")]
        worst = max(samples, key=lambda r: abs(r.get("rel", float("inf"))))
        rows.append(
            (
                "Detect Lines, bundled board and chessboard samples: f within 1% of the hand-marked result",
                f"{len(within)} of {len(samples)} within 1%; worst {worst['name']}"
                f" {100 * worst.get('rel', float('nan')):+.2f}%",
                "met" if len(within) == len(samples) else "NOT met",
                "the hand-marked chessboard problems are themselves 0.3-3% uncertain (their focal_std_px); "
                f"against the truth (the render's f, OpenCV's calibration) the detection is off by a median "
                f"of {100 * _med(truth_det):.2f}%, the hand marks by {100 * _med(truth_marked):.2f}%",
            )
        )
    return rows


def markdown(res, picture=None):
    s = summary(res)
    L = ["## Detection: one-click calibration (issue 12)\n"]
    L.append(
        "Line sets found automatically (segments.py, then line_sets.py) and solved with solve_problem; no "
        "hand marks. f is unknown, the principal point given (the dataset's, the render's, or the "
        "hand-marked problem's).\n"
    )
    titles = {
        "york_all": "### York Urban training set, all photos (both halves below)\n",
        "york": "### York Urban, training half (first half of the sorted photo list)\n",
        "york_val": "### York Urban, second half (validation: reported, not tuned on)\n",
    }
    for part, title in titles.items():
        if f"{part}_ours" not in s:
            continue
        L.append(title)
        L.append("| method | photos | failed (error) | > 100 px off | median \\|Δf\\| px | p80 \\|Δf\\| px |")
        L.append("|---|---|---|---|---|---|")
        names = {
            "ours": "**ours, detected** (segments.py + line_sets.py)",
            "lsd": "our line sets on OpenCV LSD segments (dev-only)",
            "labelled": "ours on the hand-labelled segments",
            "two_line": "two-line method on the labelled segments",
        }
        for k, label in names.items():
            v = s[f"{part}_{k}"]
            failed = v["n"] - v["ok"]
            L.append(
                f"| {label} | {v['n']} | {failed} | {v['over_100']} | {v['median_abs_df']:.1f} "
                f"| {v['p80_abs_df']:.1f} |"
            )
        L.append("")
        if part == "york_all":
            continue  # the photos are listed under the two halves
        L.append("Per photo (Δf px; ours detected / LSD / labelled / two-line; sets found):\n")
        L.append("| photo | ours | LSD | labelled | two-line | sets | time s (segments + sets + solve) |")
        L.append("|---|---|---|---|---|---|---|")
        for r in res[part]:

            def cell(k, r=r):
                v = r.get(k, {})
                return f"{v['df']:+.1f}" if "df" in v else "fail"

            o = r["ours"]
            sets = ", ".join(f"{a} {b}" for a, b in o.get("sets", {}).items())
            t = o.get("time_s")
            tt = f"{t['segments']:.2f} + {t['sets']:.2f} + {t['solve']:.2f}" if t else ""
            L.append(
                f"| {r['name']} | {cell('ours')} | {cell('lsd')} | {cell('labelled')} | {cell('two_line')} "
                f"| {sets} | {tt} |"
            )
        L.append("")
    if "york_time" in s:
        t = s["york_time"]
        L.append(
            f"Speed per 640 x 480 York photo (median, this machine, shared with other jobs): segments "
            f"{t['segments']:.3f} s, line sets {t['sets']:.3f} s, solve and outlier test {t['solve']:.3f} s, "
            f"total {t['total']:.3f} s; CPU time of the detection {t['cpu']:.3f} s (median over the "
            f"photos of the fastest of {TIME_REPEATS} runs of each).\n"
        )
    b = res.get("big")
    if b and "detect_cpu_s" in b:
        t = b["time_s"]
        L.append(
            f"12 MP ({b['size'][0]} x {b['size'][1]} city render): detect_line_sets "
            f"{b['detect_cpu_s']:.2f} s CPU (segments {t['segments']:.2f} s, sets {t['sets']:.2f} s, "
            f"solve {t['solve']:.2f} s wall), "
            f"{b['detect_cpu_s'] / b['sort_cpu_s']:.2f}x one np.sort of its pixels ({b['sort_cpu_s']:.2f} s "
            f"CPU) in the same process.\n"
        )
    if "city" in s:
        c = s["city"]
        L.append("### City renders (bench/city_scenes.py, 640 x 480, known f)\n")
        L.append(
            f"{c['n']} scenes, {c['n'] - c['ok']} failed; median |Δf|/f = {100 * c['median_abs_rel']:.2f}%.\n"
        )
        L.append("| seed | f px | Δf/f | sets |")
        L.append("|---|---|---|---|")
        for r in res["city"]:
            sets = ", ".join(f"{a} {b}" for a, b in r.get("sets", {}).items())
            rel = f"{100 * r['rel']:+.2f}%" if "rel" in r else "fail: " + r["error"][:60]
            L.append(f"| {r['seed']} | {r['f']:.1f} | {rel} | {sets} |")
        L.append("")
    if res.get("samples"):
        L.append("### Bundled samples: detected vs hand-marked\n")
        rels = [abs(r["rel"]) for r in res["samples"] if "rel" in r]
        pins = [abs(r["rel_pinhole"]) for r in res["samples"] if "rel_pinhole" in r]
        within = sum(v <= 0.01 for v in rels)
        L.append(
            f"{len(res['samples'])} samples, {len(res['samples']) - len(rels)} failed, {within} within 1% of "
            f"the hand-marked f; median |difference| {100 * _med(rels):.2f}%. With the pinhole model of the "
            f"hand-marked problems (estimate_lens=False, column 'pinhole'): {sum(v <= 0.01 for v in pins)} "
            f"within 1%, median {100 * _med(pins):.2f}%; the default detection fits one radial lens "
            "coefficient where the lines bow (by the same plumb-line fit, the hand-marked corners of 8 of "
            "the 13 OpenCV photos bow too, k1 -0.01 to -0.04). The truth column is the render's f (boards) "
            "or OpenCV's calibration of the chessboard photos (the hand-marked problems are themselves "
            "0.3-3% uncertain, solve_problem's "
            "focal_std_px). 'diff / sd': the difference in units of the two solves' combined standard "
            "deviation (bench/samples_diagnosis.py and SAMPLES_DIAGNOSIS.md take the photos apart line by "
            "line).\n"
        )
        L.append(
            "| sample | f marked px | f detected px | difference | diff / sd | pinhole | f truth px "
            "| vs truth | sets |"
        )
        L.append("|---|---|---|---|---|---|---|---|---|")
        for r in res["samples"]:
            sets = ", ".join(f"{a} {b}" for a, b in r.get("sets", {}).items())
            ft = r.get("f_truth")
            tcell = f"{ft:.1f}" if ft else ""
            pin = f"{100 * r['rel_pinhole']:+.2f}%" if "rel_pinhole" in r else "fail"
            if "rel" in r:
                vs = f"{100 * (r['f'] / ft - 1):+.2f}%" if ft else ""
                comb = math.hypot(r.get("sd_marked") or 0.0, r.get("sd") or 0.0)
                z = f"{(r['f'] - r['f_marked']) / comb:+.2f}" if comb > 0 else ""
                L.append(
                    f"| {r['name']} | {r['f_marked']:.1f} | {r['f']:.1f} | {100 * r['rel']:+.2f}% | {z} "
                    f"| {pin} | {tcell} | {vs} | {sets} |"
                )
            else:
                L.append(
                    f"| {r['name']} | {r['f_marked']:.1f} | fail | {r['error'][:80]} | | {pin} | {tcell} "
                    "| | |"
                )
        L.append("")
    if picture:
        L.append(f"![detected line sets]({picture})\n")
        L.append("x red, y green, z blue, rejected segments grey.\n")
    return L


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=HERE)
    args = ap.parse_args(argv)
    t0 = time.time()

    def log(msg):
        print(f"[{time.time() - t0:7.1f} s] {msg}", flush=True)

    res = run(args.quick, log)
    pic = os.path.join(args.out, "plot_detect.png")
    pictures(pic)
    with open(os.path.join(args.out, "DETECT.md"), "w") as fh:
        fh.write("# Detection benchmark\n\n")
        fh.write(f"Generated by `python bench/detect.py{' --quick' if args.quick else ''}` in ")
        fh.write(f"{(time.time() - t0) / 60:.1f} min.\n\n")
        fh.write("\n".join(markdown(res, "plot_detect.png")) + "\n")
    log(f"wrote {os.path.join(args.out, 'DETECT.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
