# SPDX-License-Identifier: GPL-3.0-or-later
"""Segment detector benchmark: recall and accuracy on York Urban against OpenCV's LSD, and speed.

Run from the repository root::

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=.:bench .venv/bin/python bench/segments_bench.py [--limit N] [--speed]

Recall: a hand-labelled York segment counts as found when one detected segment covers at least
``COVER`` of its length within ``TOL_PX`` (every 1-px sample of the labelled segment within TOL_PX of the
detected segment, perpendicular and along it); "union" allows several detected segments together.
Accuracy: for each found labelled segment, the perpendicular distances of the detection to the labelled
line: our sub-pixel edge points; for OpenCV its segment (sampled every pixel). The labels are hand-placed,
so part of the spread is theirs; both detectors are judged against the same labels. The labels' pixel
convention is not documented, so a global offset (dx, dy) between each detector and the labels is
estimated and reported (in the project's convention OpenCV's coordinates are shifted by +0.5 px).

OpenCV (opencv-python-headless) is a dev-only dependency used here as the reference only.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import time

import numpy as np

from kanatani_addon.nvector.segments import detect_segments

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
YORK = os.path.join(os.path.dirname(ROOT), "shared", "datasets", "york_urban_train")
TOL_PX = 1.5
COVER = 0.7


def load_gray(path):
    from PIL import Image

    rgb = np.asarray(Image.open(path).convert("RGB"), dtype=np.float32) / 255.0
    return (rgb @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)).astype(np.float32)


def cv2_lsd(gray):
    """OpenCV's LSD on the 8-bit image; segments (N, 2, 2) in the project's pixel convention."""
    import cv2

    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    g8 = np.clip(np.round(gray * 255.0), 0, 255).astype(np.uint8)
    lines = lsd.detect(g8)[0]
    if lines is None:
        return np.zeros((0, 2, 2))
    # OpenCV puts pixel centres at integer coordinates.
    return lines.reshape(-1, 2, 2).astype(np.float64) + 0.5


def coverage(labels, segs, tol=TOL_PX):
    """For each labelled segment (L, 4): best single-segment coverage and union coverage (fractions)."""
    best = np.zeros(len(labels))
    union = np.zeros(len(labels))
    if len(segs) == 0:
        return best, union, [None] * len(labels)
    a = segs[:, 0]
    d = segs[:, 1] - segs[:, 0]
    length = np.linalg.norm(d, axis=1)
    u = d / np.maximum(length, 1e-9)[:, None]
    which = []
    for i, (x1, y1, x2, y2) in enumerate(labels):
        n = max(2, int(np.hypot(x2 - x1, y2 - y1)) + 1)
        t = np.linspace(0, 1, n)
        pts = np.stack([x1 + t * (x2 - x1), y1 + t * (y2 - y1)], axis=1)
        rel = pts[:, None, :] - a[None, :, :]
        along = np.einsum("psk,sk->ps", rel, u)
        perp = np.abs(rel[..., 0] * u[None, :, 1] - rel[..., 1] * u[None, :, 0])
        # Labelled direction agrees within ~5 deg (else a crossing segment would cover one sample).
        lab_u = np.array([x2 - x1, y2 - y1]) / max(np.hypot(x2 - x1, y2 - y1), 1e-9)
        parallel = np.abs(u @ lab_u) > np.cos(np.radians(5.0))
        close = (perp <= tol) & (along >= -tol) & (along <= length[None, :] + tol) & parallel[None, :]
        frac = close.mean(axis=0)
        j = int(np.argmax(frac))
        best[i] = frac[j]
        union[i] = close.any(axis=1).mean()
        which.append(j if frac[j] >= COVER else None)
    return best, union, which


def perp_dist(label, pts):
    x1, y1, x2, y2 = label
    d = np.array([x2 - x1, y2 - y1])
    d /= np.linalg.norm(d)
    n = np.array([-d[1], d[0]])
    return (pts - np.array([x1, y1])) @ n, n


def york(limit=None):
    paths = sorted(glob.glob(os.path.join(YORK, "*", "*.json")))[:limit]
    if not paths:
        print("York Urban not found under ../shared: skipped")
        return
    rows = {"ours": [], "cv2": []}
    resid = {"ours": [], "cv2": []}
    normals = {"ours": [], "cv2": []}
    times = {"ours": [], "cv2": []}
    counts = {"ours": 0, "cv2": 0}
    for path in paths:
        with open(path) as fh:
            meta = json.load(fh)
        gray = load_gray(os.path.join(os.path.dirname(path), meta["image"]))
        labels = np.asarray(meta["segments"], float)[:, :4]
        # CPU time of this process: the benchmark machine is shared, wall time mostly measures the others.
        t0 = time.process_time()
        ours = detect_segments(gray)
        times["ours"].append(time.process_time() - t0)
        t0 = time.process_time()
        theirs = cv2_lsd(gray)
        times["cv2"].append(time.process_time() - t0)
        counts["ours"] += len(ours)
        counts["cv2"] += len(theirs)
        for name, segs in (("ours", ours.endpoints), ("cv2", theirs)):
            best, union, which = coverage(labels, segs)
            rows[name].append(np.stack([best, union], axis=1))
            for lab, j in zip(labels, which, strict=True):
                if j is None:
                    continue
                if name == "ours":
                    pts = ours.points[j]
                else:
                    e = segs[j]
                    m = max(2, int(np.linalg.norm(e[1] - e[0])) + 1)
                    t = np.linspace(0, 1, m)[:, None]
                    pts = e[0] + t * (e[1] - e[0])
                # Only the part alongside the label.
                d = np.array([lab[2] - lab[0], lab[3] - lab[1]])
                s = (pts - lab[:2]) @ d / (d @ d)
                pts = pts[(s >= 0) & (s <= 1)]
                if len(pts) < 3:
                    continue
                r, n = perp_dist(lab, pts)
                resid[name].append(r)
                normals[name].append(np.repeat(n[None, :], len(r), axis=0))
    print(f"York Urban train, {len(paths)} photos, {sum(len(r) for r in rows['ours'])} labelled segments")
    print(f"  found: one detection covers >= {COVER:.0%} within {TOL_PX} px (union: several together)")
    for name in ("ours", "cv2"):
        cov = np.concatenate(rows[name])
        r = np.concatenate(resid[name])
        nn = np.concatenate(normals[name])
        # Global offset (dx, dy) of the detector against the labels: least squares r ~ n . o.
        o, *_ = np.linalg.lstsq(nn, r, rcond=None)
        r0 = r - nn @ o
        t = np.array(times[name])
        single, union = np.mean(cov[:, 0] >= COVER), np.mean(cov[:, 1] >= COVER)
        print(
            f"  {name:5s} recall {single:.3f} (union {union:.3f}), "
            f"segments/photo {counts[name] / len(paths):.0f}, CPU median {1000 * np.median(t):.0f} ms; "
            f"offset to labels ({o[0]:+.3f}, {o[1]:+.3f}) px; |perp| median {np.median(np.abs(r)):.3f} px, "
            f"after the offset median {np.median(np.abs(r0)):.3f} RMS {np.sqrt(np.mean(r0**2)):.3f} px"
        )


def _sample_segment(e):
    """(M, 2) points every pixel along a segment (2, 2)."""
    t = np.linspace(0, 1, max(2, int(np.linalg.norm(e[1] - e[0])) + 1))[:, None]
    return e[0] + t * (e[1] - e[0])


def renders(seeds=range(8), min_contrast=0.04, min_length=20.0):
    """Exact truth: city renders (bench/city_scenes.py, pinhole) with their visible true edges.

    Accuracy: the perpendicular distance from the true edge of our edge points ("ours points"), and of
    the fitted segments sampled every pixel ("ours line", "cv2 line"), over the part alongside the edge.
    """
    import city_scenes

    found = {"ours": [], "cv2": []}
    errs = {"ours points": [], "ours line": [], "cv2 line": []}
    n_edges = 0
    for seed in seeds:
        sc = city_scenes.render_city(seed)
        edges = [e for e in sc.edges if e.contrast >= min_contrast and e.length_px >= min_length]
        n_edges += len(edges)
        labels = np.array([[*e.endpoints[0], *e.endpoints[1]] for e in edges])
        ours = detect_segments(sc.image)
        theirs = cv2_lsd(sc.image)
        for name, segs in (("ours", ours.endpoints), ("cv2", theirs)):
            best, _, which = coverage(labels, segs)
            found[name].append(best >= COVER)
            for lab, j in zip(labels, which, strict=True):
                if j is None:
                    continue
                variants = {f"{name} line": _sample_segment(segs[j])}
                if name == "ours":
                    variants["ours points"] = ours.points[j]
                d = lab[2:] - lab[:2]
                for key, pts in variants.items():
                    sfrac = (pts - lab[:2]) @ d / (d @ d)
                    pts = pts[(sfrac >= 0) & (sfrac <= 1)]
                    if len(pts) >= 3:
                        errs[key].append(perp_dist(lab, pts)[0])
    print(
        f"City renders ({len(list(seeds))} x 640 x 480, exact truth): {n_edges} visible edges, contrast >= "
        f"{min_contrast} and length >= {min_length:.0f} px"
    )
    for name in ("ours", "cv2"):
        print(f"  {name:5s} recall {np.mean(np.concatenate(found[name])):.3f}")
    for key, vals in errs.items():
        r = np.concatenate(vals)
        print(
            f"  {key:12s} perpendicular error: median |e| {np.median(np.abs(r)):.3f} px, "
            f"RMS {np.sqrt(np.mean(r**2)):.3f} px, mean {np.mean(r):+.3f} px"
        )


def _clock():
    return time.perf_counter(), time.process_time()


def _since(start):
    wall, cpu = _clock()
    return wall - start[0], cpu - start[1]


def twelve_megapixel_image():
    """A 4000 x 3000 city render (float32 grey), cached in /tmp: a 2000 x 1500 render upsampled 2x (pixel
    replication, then a blur) with fresh noise."""
    import city_scenes

    cache = "/tmp/segments_bench_12mp.npy"
    if os.path.exists(cache):
        return np.load(cache)
    sc = city_scenes.render_city(6, image_size=(2000, 1500), supersample=2, blur_px=1.0)
    big = np.repeat(np.repeat(sc.clean, 2, axis=0), 2, axis=1)
    big = city_scenes._gaussian_blur(big, 1.0)
    big = np.clip(big + np.random.default_rng(1).normal(0, 0.008, big.shape), 0, 1).astype(np.float32)
    np.save(cache, big)
    return big


def speed():
    """Time per 640 x 480 city render and for a 12 MP image, against one np.sort of its pixels.

    Wall and CPU time of this process are both reported: on a shared machine the CPU time is the fairer
    measure of the code, the wall time what a user would see at that load (os.getloadavg() is printed).
    """
    import city_scenes

    print(f"load average {os.getloadavg()[0]:.1f}")
    sc = city_scenes.render_city(5)
    detect_segments(sc.image)
    t = []
    for _ in range(7):
        start = _clock()
        s = detect_segments(sc.image)
        t.append(_since(start))
    t = np.array(t)
    print(
        f"640 x 480 city render: {len(s)} segments; wall best {1000 * t[:, 0].min():.0f} ms median "
        f"{1000 * np.median(t[:, 0]):.0f} ms; CPU best {1000 * t[:, 1].min():.0f} ms median "
        f"{1000 * np.median(t[:, 1]):.0f} ms"
    )
    big = twelve_megapixel_image()
    sorts, dets = [], []
    for _ in range(2):
        start = _clock()
        np.sort(big, axis=None)
        sorts.append(_since(start))
        start = _clock()
        s = detect_segments(big)
        dets.append(_since(start))
    t_sort = np.min(np.array(sorts), axis=0)
    t_det = np.min(np.array(dets), axis=0)
    print(f"12 MP ({big.shape[1]} x {big.shape[0]}): {len(s)} segments (work image 1/{s.scale})")
    print(
        f"  detection wall {t_det[0]:.2f} s, CPU {t_det[1]:.2f} s; np.sort of its pixels wall "
        f"{t_sort[0]:.2f} s, CPU {t_sort[1]:.2f} s; ratio (CPU) {t_det[1] / t_sort[1]:.1f}"
    )
    print(f"  stages (wall, s): { ({k: round(v, 2) for k, v in s.timings.items()}) }")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--speed", action="store_true")
    ap.add_argument("--no-york", action="store_true")
    ap.add_argument("--renders", action="store_true")
    args = ap.parse_args()
    if not args.no_york:
        york(args.limit)
    if args.renders:
        renders()
    if args.speed:
        speed()
