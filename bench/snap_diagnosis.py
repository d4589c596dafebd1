# SPDX-License-Identifier: GPL-3.0-or-later
"""What loses accuracy when York Urban marks are snapped and solved as a pinhole?  (issue 11, bench/SNAP.md)

    python bench/snap_diagnosis.py            # snaps cached in bench/_work/snap/diagnosis-snaps.pkl

The marks of bench/snap.py's York part (the same photos, seeds and precision; noise 0 = the labelled
segments themselves, one draw; 1, 2, 3 px: three draws) are snapped once with the project's snap, then
turned into the solver's LINEs in several ways and solved with three sets, as a pinhole and with
bench/real.py's cross-validated lens. Each variant changes one thing:

- how a snapped line is given: its edge points (the add-on), the two marked ends projected onto it (one
  noise level for all lines), the chord of a line-plus-curvature fit between the marked ends (idea a);
- the snapped line's accuracy floor: its offset standard deviation raised to at least F px (the add-on's is
  0.003 px, calibrated on renders), also F proportional to the fitted curvature (sagitta);
- the noise of the unsnapped (drawn) lines, which the solver otherwise takes from the snapped lines' pooled
  edge-point noise: the true drawing noise given to them (an oracle);
- the solver's angular noise model (noise.py).

Printed: the median |f - f_true| (px) pooled over photos and draws per noise level, and the paired bootstrap
standard deviation (over photos) of a variant's median minus the labelled one.
"""

from __future__ import annotations

import math
import os
import pickle
import sys
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (HERE, ROOT):
    if p not in sys.path:
        sys.path.insert(0, p)
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402
import snap  # noqa: E402

from kanatani_addon.nvector import edges  # noqa: E402
from kanatani_addon.nvector.edges import _fit_tls  # noqa: E402
from kanatani_addon.nvector.problem import line_solve  # noqa: E402

LEVELS = (0.0, 1.0, 2.0, 3.0)
CACHE = os.path.join(HERE, "_work", "snap", "diagnosis-snaps.pkl")


def snap_all(log=print):
    """{name: {"case": case, "marks": {(n, draw): [[{seg, true, status, result}]]}}}, cached."""
    if os.path.exists(CACHE):
        with open(CACHE, "rb") as fh:
            return pickle.load(fh)
    from PIL import Image

    out = {}
    for path in snap.york_paths():
        case = snap._york_case(path)
        if case is None:
            continue
        gray = edges.luminance(np.asarray(Image.open(case["image"]).convert("L")))
        marks = {}
        for n in LEVELS:
            opts = {"precision_px": snap.PRECISION_PER_NOISE * math.hypot(n, snap.LABEL_ERROR_PX)}
            for d in range(1 if n == 0 else 3):
                rng = np.random.default_rng([zlib.crc32(case["name"].encode()), int(10 * n), d])
                sets = []
                for group in case["sets"]:
                    noisy = group + rng.normal(0.0, n, group.shape)
                    lines = []
                    for seg, true in zip(noisy, group, strict=True):
                        st, res, _msg = snap._snap(edges, gray, seg, opts)
                        lines.append({"seg": seg, "true": true, "status": st, "result": res})
                    sets.append(lines)
                marks[(n, d)] = sets
        out[case["name"]] = {"case": case, "marks": marks}
        log(f"snapped {case['name']}")
    os.makedirs(os.path.dirname(CACHE), exist_ok=True)
    with open(CACHE, "wb") as fh:
        pickle.dump(out, fh)
    return out


# ------------------------------------------------------------------------------------------- line forms


def _seg(s):
    return [float(v) for v in s]


def labelled(m):
    return _seg(m["true"])


def drawn(m):
    return _seg(m["seg"])


def edge_points(m):
    return m["result"].problem_line() if m["status"] == "snapped" else drawn(m)


def snapped_ends(m):
    return _seg(m["result"].endpoints) if m["status"] == "snapped" else drawn(m)


def _curve(res):
    """A line-plus-curvature fit of the inliers in the snapped line's frame: (normal, c, direction, s0,
    scale, quadratic coefficients of the offset in (s - s0) / scale)."""
    normal, c = res.line[:2], res.line[2]
    direction = np.array([-normal[1], normal[0]])
    pts = res.inlier_points
    s = pts @ direction
    s0, scale = float(s.mean()), max(float(np.ptp(s)) / 2.0, 1e-9)
    coef = np.polyfit((s - s0) / scale, pts @ normal + c, 2)
    return normal, c, direction, s0, scale, coef


def chord(m):
    """The chord of the curved fit between the marked ends (idea a)."""
    if m["status"] != "snapped":
        return drawn(m)
    res = m["result"]
    normal, c, direction, s0, scale, coef = _curve(res)
    s12 = np.reshape(res.endpoints, (2, 2)) @ direction
    d12 = np.polyval(coef, (s12 - s0) / scale)
    return _seg((s12[:, None] * direction[None] + (d12 - c)[:, None] * normal[None]).reshape(-1))


def sagitta(res):
    """|offset of the ends from the middle| of the curved fit, px."""
    return abs(float(_curve(res)[5][0]))


def floored(floor_px, per_sagitta=0.0):
    """Edge points whose least-squares line has an offset standard deviation of at least
    max(floor_px, per_sagitta * sagitta) (problem_line's tau floor, with another floor)."""

    def form(m):
        if m["status"] != "snapped":
            return drawn(m)
        res = m["result"]
        floor = max(floor_px, per_sagitta * sagitta(res)) if per_sagitta else floor_px
        pts = res.block_points()
        if len(pts) >= 3:
            fitted = _fit_tls(pts)
            normal, c = fitted[:2], fitted[2]
            r = pts @ normal + c
            implied = float(r @ r) / max(len(pts) - 2, 1) / len(pts)
            wanted = max(res.rms_px**2 * res.tau / max(int(np.count_nonzero(res.inliers)), 1), floor**2)
            if implied > 0 and wanted > implied:
                pts = pts + ((math.sqrt(wanted / implied) - 1.0) * r)[:, None] * normal[None, :]
        return {"edge_points": [[float(x), float(y)] for x, y in pts], "endpoints": _seg(res.endpoints)}

    return form


# ------------------------------------------------------------------------------------------------ solving

_ORACLE = {"eps": None}
_prior_noise = line_solve._prior_noise


def _prior_noise_oracle(sets, s):
    """The solver's prior noise, but the endpoint lines get _ORACLE["eps"] (the true drawing noise)."""
    noise = _prior_noise(sets, s)
    if _ORACLE["eps"] is not None:
        for ls in sets:
            e = np.array(ls.eps, float)
            e[~np.asarray(ls.is_edge, bool)] = _ORACLE["eps"]
            ls.eps = e
    return noise


def run_variant(data, form, lenses=None, options=None, oracle=False):
    """{(name, n, draw): |df|}."""
    out = {}
    for name, item in data.items():
        lens = lenses.get(name) if lenses is not None else None
        for (n, d), sets in item["marks"].items():
            _ORACLE["eps"] = math.sqrt(2.0) * math.hypot(n, 0.7) if oracle else None
            marks = [[form(m) for m in ms] for ms in sets]
            out[(name, n, d)] = snap._solve(item["case"], marks, lens, options)
    _ORACLE["eps"] = None
    return out


def bootstrap_sd(a, b, n, draws=2000, seed=0):
    names = sorted({k[0] for k in a})
    per = {
        nm: ([v for k, v in a.items() if k[:2] == (nm, n)], [v for k, v in b.items() if k[:2] == (nm, n)])
        for nm in names
    }
    rng = np.random.default_rng(seed)
    diffs = []
    for _ in range(draws):
        pick = rng.choice(len(names), len(names))
        diffs.append(
            np.nanmedian(np.concatenate([per[names[i]][1] for i in pick]))
            - np.nanmedian(np.concatenate([per[names[i]][0] for i in pick]))
        )
    return float(np.std(diffs))


def main():
    import real

    data = snap_all()
    lenses = real.york_lens_cross_validated(
        [real.york_case(p) for p in snap.york_paths()], log=lambda m: None
    )
    line_solve._prior_noise = _prior_noise_oracle
    variants = [
        ("labelled", labelled, None, None, False),
        ("drawn", drawn, None, None, False),
        ("snapped: edge points (the add-on)", edge_points, None, None, False),
        ("snapped: marked ends on the line", snapped_ends, None, None, False),
        ("snapped: chord of line + curvature", chord, None, None, False),
        ("snapped: edge points, angular noise model", edge_points, None, {"noise_model": "angular"}, False),
        ("snapped: floor 0.05 px", floored(0.05), None, None, False),
        ("snapped: floor 0.1 px", floored(0.1), None, None, False),
        ("snapped: floor 0.5 x sagitta", floored(0.003, 0.5), None, None, False),
        ("snapped, drawn lines' true noise (oracle)", edge_points, None, None, True),
        ("snapped, oracle noise, floor 0.1 px", floored(0.1), None, None, True),
        ("CV lens: labelled", labelled, lenses, None, False),
        ("CV lens: drawn", drawn, lenses, None, False),
        ("CV lens: snapped, edge points", edge_points, lenses, None, False),
        ("CV lens: snapped, marked ends", snapped_ends, lenses, None, False),
        ("CV lens: snapped, floor 0.05 px", floored(0.05), lenses, None, False),
    ]
    print("| variant | " + " | ".join(f"n = {n:g}" for n in LEVELS) + " |")
    print("|---|" + "---|" * len(LEVELS))
    ref = {}
    for label, form, lens, options, oracle in variants:
        out = run_variant(data, form, lens, options, oracle)
        if label in ("labelled", "CV lens: labelled"):
            ref[lens is None] = out
        base = ref[lens is None]
        cells = []
        for n in LEVELS:
            med = np.nanmedian([v for k, v in out.items() if k[1] == n])
            cells.append(f"{med:.2f}" if out is base else f"{med:.2f} (sd {bootstrap_sd(base, out, n):.1f})")
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)
    line_solve._prior_noise = _prior_noise
    return 0


if __name__ == "__main__":
    sys.exit(main())
