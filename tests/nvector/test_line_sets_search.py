# SPDX-License-Identifier: GPL-3.0-or-later
"""Step 4 of nvector/line_sets.py as an ascent of step 3's score (the least-squares rounds kept only when
they raise it, then _polish_many's Levenberg-Marquardt climb), and step 6c's search started from the
first pass's refined candidates, with no fresh random samples."""

import numpy as np
import pytest
from test_line_sets import Segs, _scene
from test_line_sets_relens import _distorted_scene

from kanatani_addon.nvector import line_sets as LS


def _work(segs, size, pp, **options):
    return LS._Work(segs, size, pp, None, LS._options(options))


def _scoring(w):
    ns = int(w.opt["score_segments"])
    return (w.mid[:ns], w.t[:ns], w.half[:ns], w.L[:ns], float(w.opt["inlier_px"]))


def _exact_frame(w, labels, phi):
    """The frame of the true vanishing points (from two exact lines of each axis) read at phi: (3, 3)."""
    lab = labels[w.usable]
    D = np.empty((3, 3))
    for axis in range(3):
        i, j = np.nonzero(lab == axis)[0][:2]
        v = np.cross(w.lines[i], w.lines[j])
        D[axis] = LS._normalise(np.array([v[0], v[1], phi * v[2]]))
    return D


def _score_of(w, D, phi, with_prior=True):
    prior = LS._focal_prior(None, w.opt["focal_prior"]) if with_prior else (lambda p: np.ones_like(p))
    return float(LS._score(D[None], np.array([phi]), *_scoring(w))[0] * prior(np.array([phi]))[0])


def test_rotations_are_rodrigues():
    """_rotations: orthonormal, det 1, the axis fixed, and the angle the vector's length (to 1e-12)."""
    w = np.array([[0.3, -0.2, 0.9], [0.0, 0.0, 0.0], [1e-9, 0.0, 0.0]])
    R = LS._rotations(w)
    for Rk, wk in zip(R, w, strict=True):
        np.testing.assert_allclose(Rk @ Rk.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(Rk) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(Rk @ wk, wk, atol=1e-12)
    a = np.linalg.norm(w[0])
    assert np.arccos((np.trace(R[0]) - 1.0) / 2.0) == pytest.approx(a, abs=1e-12)
    np.testing.assert_array_equal(R[1], np.eye(3))


def test_residual_jacobian_is_the_derivative():
    """_weighted_residuals' analytic derivatives (rotation vector, ln phi) against central differences of
    the residuals themselves, on random frames, assignments and weights (to 1e-7 of the largest)."""
    segs, labels, R, f, pp, size = _scene(np.random.default_rng(11), clutter=40)
    w = _work(segs, size, pp)
    rng = np.random.default_rng(0)
    D, phi = LS._hypotheses(w.lines, w.L / w.L.sum(), None, (0.25, 5.0), 6, rng)
    k = rng.integers(0, 3, size=(len(D), len(w.mid)))
    sw = rng.uniform(0.5, 2.0, size=(len(D), len(w.mid)))
    e, J = LS._weighted_residuals(D, phi, k, sw, w.mid, w.t, jacobian=True)
    np.testing.assert_array_equal(e, LS._weighted_residuals(D, phi, k, sw, w.mid, w.t))
    h = 1e-6
    for q in range(4):
        x = np.zeros((len(D), 4))
        diffs = []
        for sign in (1.0, -1.0):
            x[:, q] = sign * h
            Dq = np.einsum("mij,mkj->mik", D, LS._rotations(x[:, :3]))
            diffs.append(LS._weighted_residuals(Dq, phi * np.exp(x[:, 3]), k, sw, w.mid, w.t))
        num = (diffs[0] - diffs[1]) / (2.0 * h)
        np.testing.assert_allclose(J[..., q], num, rtol=0, atol=1e-7 * np.abs(num).max())


def test_polish_climbs_to_the_exact_frame():
    """Noise-free segments, no clutter: from the true frame turned by 0.1 degree and phi 0.5% off, the
    climb (no gain tolerance) ends at the true frame and f, where every segment's residual is zero and
    the score is the prior (at the phi found) times the summed length of the scoring segments (1e-12).
    The frame is found to 1e-7 only: within sqrt(machine epsilon) of its maximum the score is flat to
    rounding, and a step is taken only when the score rises."""
    segs, labels, R, f, pp, size = _scene(np.random.default_rng(3), clutter=0)
    w = _work(segs, size, pp)
    phi_true = f / w.s
    D_true = _exact_frame(w, labels, phi_true)
    np.testing.assert_allclose(D_true @ D_true.T, np.eye(3), atol=1e-9)
    D0 = D_true @ LS._rotations(np.radians([[0.06, -0.05, 0.06]]))[0].T
    prior = LS._focal_prior(None, w.opt["focal_prior"])
    D, phi, score = LS._polish_many(
        D0[None], np.array([1.005 * phi_true]), *_scoring(w), prior, True, (0.25, 5.0), 100, 0.0
    )
    assert phi[0] == pytest.approx(phi_true, rel=1e-7)
    np.testing.assert_allclose(np.abs(np.sum(D[0] * D_true, axis=1)), 1.0, atol=1e-13)  # within 2.6e-5 deg
    ns = int(w.opt["score_segments"])
    assert score[0] == pytest.approx(w.L[:ns].sum() * prior(phi)[0], rel=1e-12)
    assert score[0] == _score_of(w, D[0], phi[0])


def test_polish_never_lowers_the_score_and_reports_it():
    """Cluttered scene, frames of random minimal samples: each polished frame's score without the prior
    is at least the one it started with, the returned score is the frame's own score (step 3, with the
    prior), phi stays in focal_range, and with f given phi is not changed. With iterations 0 nothing
    moves."""
    segs, labels, R, f, pp, size = _scene(np.random.default_rng(11), clutter=40)
    w = _work(segs, size, pp)
    rng = np.random.default_rng(0)
    D0, phi0 = LS._hypotheses(w.lines, w.L / w.L.sum(), None, (0.25, 5.0), 60, rng)
    prior = LS._focal_prior(None, w.opt["focal_prior"])
    before = LS._score(D0, phi0, *_scoring(w))
    D, phi, score = LS._polish_many(D0, phi0, *_scoring(w), prior, True, (0.25, 5.0))
    after = LS._score(D, phi, *_scoring(w))
    assert np.all(after >= before)
    assert np.sum(after > 1.05 * before) >= 10
    np.testing.assert_array_equal(score, after * prior(phi))
    assert np.all((phi > 0.25) & (phi < 5.0))
    eye = np.broadcast_to(np.eye(3), D.shape)
    np.testing.assert_allclose(np.einsum("mij,mkj->mik", D, D), eye, atol=1e-12)
    flat = LS._focal_prior(0.9, None)
    Dg, phig, _ = LS._polish_many(D0, np.full(len(D0), 0.9), *_scoring(w), flat, False, (0.25, 5.0))
    assert np.all(phig == 0.9)
    D1, phi1, s1 = LS._polish_many(D0, phi0, *_scoring(w), prior, True, (0.25, 5.0), 0)
    np.testing.assert_array_equal(D1, D0)
    np.testing.assert_array_equal(s1, before * prior(phi0))


def test_refine_keeps_only_rounds_that_raise_the_score():
    """_refine with score_of (here the score without the prior, as cluster() passes it): the frame it
    returns scores at least as much as its start; when no round
    was kept it returns the start itself, and the labels are always the assignment of the returned frame
    unless the rounds ran out (here: four rounds, which these samples do not exhaust)."""
    segs, labels, R, f, pp, size = _scene(np.random.default_rng(12), clutter=40)
    w = _work(segs, size, pp)
    rng = np.random.default_rng(1)
    D0, phi0 = LS._hypotheses(w.lines, w.L / w.L.sum(), None, (0.25, 5.0), 40, rng)
    geometry = (w.lines, w.mid, w.t, w.half, w.L, 1.0)
    kept = unchanged = 0
    for Ds, ps in zip(D0, phi0, strict=True):
        D, phi, lab = LS._refine(
            Ds, float(ps), *geometry, 4, True, (0.25, 5.0), 3, lambda a, b: _score_of(w, a, b, False)
        )
        assert _score_of(w, D, phi, False) >= _score_of(w, Ds, float(ps), False)
        if D is Ds:
            unchanged += 1
            assert phi == float(ps)
        else:
            kept += 1
        np.testing.assert_array_equal(lab, LS._assign(D, phi, w.mid, w.t, w.half, 1.0))
    assert kept > 0 and unchanged > 0


def _canonical(labels):
    """Labels renamed in order of first appearance (the frame's rows may come in any order)."""
    names, out = {}, np.full(len(labels), -1)
    for i, v in enumerate(labels):
        if v >= 0:
            out[i] = names.setdefault(int(v), len(names))
    return out


@pytest.mark.parametrize("axes", [(0, 1, 2), (0, 2)])
def test_noise_free_frame_does_not_depend_on_the_seed(axes):
    """Exact segments, three sets or two, at seeds 0-5: without clutter the clustered f is the true one
    (1e-9 with three sets; 1e-8 with two, whose f rests on one pair of vanishing points); with 30 clutter
    segments (some within tau of a vanishing point, which moves the score's maximum a little off the
    truth) it is the same at every seed (1e-9), and so are the labels (up to the order of the rows)."""
    for clutter in (0, 30):
        got = []
        for seed in range(6):
            segs, labels, R, f, pp, size = _scene(np.random.default_rng(21), axes=axes, clutter=clutter)
            w = _work(segs, size, pp, seed=seed)
            w.cluster()
            got.append((w.phi * w.s, _canonical(w.labels)))
            if clutter == 0:
                assert w.phi * w.s == pytest.approx(f, rel=1e-9 if len(axes) == 3 else 1e-8)
        for phi_s, lab in got[1:]:
            assert phi_s == pytest.approx(got[0][0], rel=1e-9)
            np.testing.assert_array_equal(lab, got[0][1])


def test_lens_pass_draws_no_samples():
    """Step 6c with the default lens_hypotheses (0) starts only from the first pass's frame and refined
    candidates: relens() gives exactly the same frame, labels and sets whatever the seed option says."""
    assert LS.DEFAULTS["lens_hypotheses"] == 0
    lam = 0.06 / 640.0**2
    segs, labels, f, pp, size = _distorted_scene(7, lam)
    w = _work(segs, size, pp)
    w.cluster()
    w.make_sets()
    w.estimate_lens()
    assert w.lam != 0.0
    a = w.relens()
    w.opt = {**w.opt, "seed": 12345}
    b = w.relens()
    np.testing.assert_array_equal(a.frame[0], b.frame[0])
    assert a.frame[1] == b.frame[1]
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.members_of.keys() == b.members_of.keys()
    for k in a.members_of:
        assert [g.tolist() for g in a.members_of[k]] == [g.tolist() for g in b.members_of[k]]
    # its candidates came from the first pass's: as many as local_refine, and the best at least as good
    # as the first pass's frame re-scored on the undistorted segments
    assert len(a.candidates) == LS.DEFAULTS["local_refine"]
    assert a.cluster_score >= _score_of(a, *w.frame) * (1.0 - 1e-12)


def test_segs_helper_is_the_shared_one():
    """The helpers come from test_line_sets (one definition of a synthetic scene)."""
    assert Segs.__module__.endswith("test_line_sets")
