# SPDX-License-Identifier: GPL-3.0-or-later
"""Step 6c of nvector/line_sets.py (relens): with a lens found, the segments are undistorted and clustered
again; the sets keep the photo's points for the returned problem."""

import glob
import json
import os

import numpy as np
import pytest
from test_line_sets import Segs, _assert_pure, _scene

from kanatani_addon.nvector import line_sets as LS
from kanatani_addon.nvector import solve_problem

YORK = os.path.join(
    os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))),
    "shared",
    "datasets",
    "york_urban_train",
)


def _distort(P, pp, lam):
    """The exact inverse of the undistortion u = c + d (1 + lam |d|^2): Newton on r_d (1 + lam r_d^2) = r_u.
    P (..., 2) pixels."""
    P = np.asarray(P, dtype=float)
    d = P - pp
    ru = np.linalg.norm(d, axis=-1)
    rd = ru.copy()
    for _ in range(60):
        rd = rd - (rd * (1 + lam * rd**2) - ru) / (1 + 3 * lam * rd**2)
    scale = np.where(ru > 0, rd / np.maximum(ru, 1e-300), 1.0)
    return pp + d * scale[..., None]


def _distorted_scene(seed, lam):
    segs, labels, R, f, pp, size = _scene(np.random.default_rng(seed), clutter=15, size=(1280, 960))
    pts = [_distort(P, pp, lam) for P in segs.points]
    ends = _distort(segs.endpoints, pp, lam)
    return Segs(ends, pts, segs.log_nfa, segs.polarity), labels, f, pp, size


def test_relens_undistorts_the_working_points_and_keeps_the_photos():
    """Exact bookkeeping: the second pass works on _undistort of the photo's endpoints and points, each
    set line's working points are the undistortion of its photo points (the same edge points, in the same
    order), and the photo points are the input's own points."""
    lam = 0.06 / 640.0**2  # barrel distortion seen as a bow of about 0.06 * r at the image's edge
    segs, labels, f, pp, size = _distorted_scene(7, lam)
    w = LS._Work(segs, size, pp, None, LS._options({}))
    w.cluster()
    w.make_sets()
    w.estimate_lens()
    assert w.lam == pytest.approx(lam, rel=1e-3)  # exact straight edges: the plumb-line fit finds it
    w2 = w.relens()
    np.testing.assert_allclose(w2.E, LS._undistort(w.E, pp, w.lam), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(w2.E_photo, w.E)
    photo_points = {tuple(p) for P in segs.points for p in np.round(P, 9)}
    for k, lines in w2.sets.items():
        assert len(lines) >= 3, k
        for P_work, e_work, P_photo, e_photo in lines:
            np.testing.assert_allclose(P_work, LS._undistort(P_photo, pp, w.lam), rtol=0, atol=1e-9)
            assert all(tuple(p) in photo_points for p in np.round(P_photo, 9))
            assert e_work.shape == e_photo.shape == (4,)


def test_relens_refit_undistorts_with_the_second_lens():
    """lens_refit: the lens is fitted again to the second pass's sets (from the photo's points), and the
    sets' working points are the photo's points undistorted with it."""
    from kanatani_addon.nvector.lens_from_sets import estimate_lens_from_sets

    segs, labels, f, pp, size = _distorted_scene(7, 0.06 / 640.0**2)
    w = LS._Work(segs, size, pp, None, LS._options({"lens_refit": True}))
    w.cluster()
    w.make_sets()
    w.estimate_lens()
    w2 = w.relens()
    lines = [
        [np.concatenate([w.pts_photo[w.usable[i]] for i in g]) for g in w2.members_of[k]]
        for k in w2.members_of
    ]
    assert w2.lam == estimate_lens_from_sets(lines, pp, w.s, w2.phi * w.s).lam != w.lam
    for set_lines in w2.sets.values():
        for P_work, e_work, P_photo, e_photo in set_lines:
            np.testing.assert_allclose(P_work, LS._undistort(P_photo, pp, w2.lam), rtol=0, atol=1e-9)
            np.testing.assert_allclose(
                e_work, LS._undistort(e_photo.reshape(2, 2), pp, w2.lam).ravel(), atol=1e-9
            )


def test_relens_recovers_the_camera_from_distorted_segments():
    """Exact segments seen through a lens: the returned problem carries the lens, its sets are pure, and
    the working (undistorted) problem of the second pass gives f within 2e-4 (seed 8: the first pass's
    sets, clustered on bowed edges, give a lens 1.3% off), and exactly (1e-9) with lens_refit, whose lens
    comes from the second pass's sets."""
    lam = 0.06 / 640.0**2
    for seed in (7, 8):
        segs, labels, f, pp, size = _distorted_scene(seed, lam)
        prob = LS.line_sets_from_segments(segs, size, pp)
        assert prob["lens_distortion"]["k1"] < 0  # barrel
        _assert_pure(prob["detection"], labels, 8)
        for refit, tol in ((False, 2e-4), (True, 1e-9)):
            w = LS._Work(segs, size, pp, None, LS._options({"lens_refit": refit}))
            w.cluster()
            w.make_sets()
            w.estimate_lens()
            _, res, _, _, _ = w.relens().choose()  # the solves of the second pass, after the chi-square test
            assert res["focal_px"] == pytest.approx(f, rel=tol)


def test_relens_off_is_the_first_pass():
    """lens_recluster False: the result is the first pass's (the behaviour before step 6c), and with it on
    the returned problem is the second pass's. (On these clean scenes both are right.)"""
    lam = 0.06 / 640.0**2
    segs, labels, f, pp, size = _distorted_scene(7, lam)
    w = LS._Work(segs, size, pp, None, LS._options({}))
    w.cluster()
    w.make_sets()
    w.estimate_lens()
    first = w.choose()[1]["focal_px"]
    second = w.relens().choose()[1]["focal_px"]
    off = LS.line_sets_from_segments(segs, size, pp, lens_recluster=False)["detection"]
    on = LS.line_sets_from_segments(segs, size, pp)["detection"]
    assert off["focal_px"] == first and on["focal_px"] == second
    assert off["lens_k1"] is not None and on["lens_k1"] is not None


@pytest.mark.skipif(not os.path.isdir(YORK), reason="York Urban (../shared/datasets) is not available")
def test_york_photos_of_the_lens_pass():
    """York Urban P1020845 and P1020887 (train half), default detection: within 11 px of the truth (674.9
    px) with the lens pass and without it (P1020845 with the lens pass: 10.04 px with the concurrency
    lens of step 6b, within 10 px with the plumb-line one). (On P1020845's segments alone the first pass
    was once more than 100 px off and the lens pass rescued it; since step 4 climbs to the score's
    maximum, the first pass finds the right frame itself.)"""
    from PIL import Image

    from kanatani_addon.nvector import detect_line_sets
    from kanatani_addon.nvector.edges import luminance

    for name in ("P1020845", "P1020887"):
        (path,) = glob.glob(os.path.join(YORK, name, name + ".json"))
        with open(path) as fh:
            d = json.load(fh)
        gray = luminance(np.asarray(Image.open(path[:-5] + ".jpg").convert("RGB")))
        for on in (False, True):
            prob = detect_line_sets(gray, principal_point=d["principal_point"], lens_recluster=on)
            assert abs(solve_problem(prob)["focal_px"] - d["focal_px"]) < 11.0, (name, on)


def test_use_frame_repeats_the_clustering():
    """use_frame on the best refined candidate gives exactly the labels and phi of cluster()."""
    segs, labels, R, f, pp, size = _scene(np.random.default_rng(9), clutter=30)
    w = LS._Work(segs, size, pp, None, LS._options({}))
    w.cluster()
    lab, phi, frame = w.labels.copy(), w.phi, w.frame
    assert len(w.candidates) == LS.DEFAULTS["local_refine"]
    w.use_frame(*w.candidates[0])
    np.testing.assert_array_equal(w.labels, lab)
    assert w.phi == phi
    np.testing.assert_array_equal(w.frame[0], frame[0])


def test_fallback_to_the_next_frame(monkeypatch):
    """Step 8: when the best frame's sets do not solve, the next refined candidates whose phi differs by
    2% or more from the frames tried are tried (at most fallback_frames of them), and the reason of the
    best frame is raised when none solves. (A cluttered scene with few samples, whose candidates differ.)"""
    segs, labels, R, f, pp, size = _scene(np.random.default_rng(42), clutter=40)
    opts = {"hypotheses": 200}
    real = LS._sets_and_solve
    seen = []

    def fail_first(work):
        seen.append(work.phi)
        if len(seen) == 1:
            raise LS.CalibrationError("first frame refused")
        return real(work)

    monkeypatch.setattr(LS, "_sets_and_solve", fail_first)
    prob = LS.line_sets_from_segments(segs, size, pp, **opts)
    assert len(seen) >= 2
    assert all(abs(seen[j] / seen[i] - 1) >= 0.02 for j in range(1, len(seen)) for i in range(j))
    assert prob["detection"]["focal_px_initial"] == pytest.approx(seen[-1] * max(size), rel=1e-12)

    def fail_all(work):
        seen.append(work.phi)
        raise LS.CalibrationError("refused " + str(len(seen)))

    seen.clear()
    monkeypatch.setattr(LS, "_sets_and_solve", fail_all)
    with pytest.raises(LS.CalibrationError, match="refused 1$"):
        LS.line_sets_from_segments(segs, size, pp, fallback_frames=1, **opts)
    assert len(seen) == 2
