# SPDX-License-Identifier: GPL-3.0-or-later
"""Radial lens distortion estimated from the photo's own lines (beyond the paper).

``"lens_distortion": {"estimate": ["k1"]}`` (or ``["k1", "k2"]``) asks for k1 (k2) of the polynomial model
of distortion.py, jointly with f, the rotation (and the principal point when it is estimated), by maximum
likelihood over the marks as they are in the photo.

Likelihood. Every marked point (an edge point, or a line's endpoint) is displaced from the image of its
scene line by isotropic Gaussian noise, the same for all points: RMS 2-D size eps (``line_noise_px``), so
sigma = eps / sqrt(2) across a line. Given the lens kappa = (k1, k2) and the camera theta = (f, R, c), the
image of a line of set s is the distorted image of a straight line through the set's vanishing point m_s
(the row of R, Eq. 4). Profiled over each line's one free parameter (its angle about m_s),

    -2 log L(kappa, theta) = sum over lines l, points p of  d_lp^2 / sigma^2 + const,

where d_lp is the distance, in photo pixels, of point p from the curve. It is computed in the undistorted
image (the marks undistorted at f, where the lines are straight): the perpendicular distance to the line
through m_s that fits the line's points best, times the scale s_p = det(J) / |J t| by which the lens
stretches distances across the line at that point (J the 2x2 Jacobian of the distortion, t the line's
direction; without it an estimate of k would be biased: a barrel undistortion magnifies the noise of the
outer points). The criterion contains both signals of a lens: the bend of each edge-point line
(plumb-line: its points off the best straight line) and the misfit of every line at its set's vanishing
point, with the orthogonality of the sets (the vanishing points are rows of one rotation); endpoint lines
only give the second.

Profile likelihood in kappa. For fixed kappa the paper's optimal solver (with the known-lens fixed point of
distortion.py) gives theta_hat(kappa), a first-order maximum-likelihood estimate; the residual vector
r(kappa) = (s_p d_lp) over all points, at theta_hat(kappa), is minimised over kappa by Gauss-Newton with
forward-difference derivatives dr/dkappa (the total derivative along the profile, the solver re-run at
kappa + h), steps halved until the sum of squares decreases. The covariance of kappa is the inverse of the
profile's observed information, sigma^2 (J^T J)^-1 (J = dr/dkappa at the optimum); when the noise is
estimated, sigma^2 = sum r^2 / dof with dof = sum over lines (points - 1) - (4 camera parameters: f and
R; 3 with f given) - 2 (estimated principal point) - n_kappa. Grid mode: the residuals are the nine marks'
2-D offsets from the board seen by the solved camera, mapped by J (dof = 18 - 7 - 2 [pp] - n_kappa, one less
camera parameter with f given).

With three sets, the solver's set overdispersion phi (errors common to all lines of a set, measured by the
orthogonality misfit; problem.py) widens V[kappa] phi-fold, as it widens the solver's own covariances.

The reported uncertainties of f, the axes, the camera position and the principal point add the lens's
share, g^T V[kappa] g with g = d theta_hat / d kappa along the profile (the profile is linear in kappa to
first order, so this is the marginal covariance of the joint maximum-likelihood estimate).
"""

from __future__ import annotations

import math

import numpy as np

from .distortion import MarkTable, parse_lens_distortion, solve_with_lens_distortion
from .errors import CalibrationError
from .stats import t_quantile

ESTIMABLE = ("k1", "k2")
_STEP = 1e-6  # forward-difference step in k (dimensionless, of order 0.01-0.3): 1e-5 relative accuracy
_MAX_ITERATIONS = 12
_MAX_HALVINGS = 8
Z95 = 1.959963984540054
_HOPELESS_STD = 1.0  # a k1 this uncertain is not determined by the marks at all


def estimation_request(value):
    """The estimate request of a "lens_distortion" object: (names, fixed) or None when none is asked.

    value: the problem's "lens_distortion" entry. names: tuple of the coefficients to estimate, in
    ESTIMABLE order; fixed: (k1, k2, k3) with the given values of the others (0 when absent). Raises
    CalibrationError for a malformed request.
    """
    if not isinstance(value, dict) or "estimate" not in value:
        return None
    names = value["estimate"]
    if isinstance(names, str):
        names = [names]
    if not isinstance(names, (list, tuple)) or not names or not all(isinstance(n, str) for n in names):
        raise CalibrationError(
            'lens_distortion.estimate must be a list of coefficient names, ["k1"] or ["k1", "k2"].'
        )
    for n in names:
        if n == "k3":
            raise CalibrationError(
                "The coefficient k3 cannot be estimated from lines (it is indistinguishable from k1 and k2 "
                'over a photo); estimate ["k1"] or ["k1", "k2"], and give k3 if it is known.'
            )
        if n not in ESTIMABLE:
            raise CalibrationError(
                f'Unknown coefficient "{n}" in lens_distortion.estimate; the estimable ones are k1 and k2.'
            )
    if len(set(names)) != len(names):
        raise CalibrationError("A coefficient is named twice in lens_distortion.estimate; name it once.")
    if "k2" in names and "k1" not in names:
        raise CalibrationError(
            'Estimate k2 only together with k1 (["k1", "k2"]): k1 is the main term of the lens.'
        )
    for n in names:
        if n in value:
            raise CalibrationError(
                f"The lens distortion coefficient {n} is both given ({value[n]!r}) and to be estimated; give "
                "its value or estimate it, not both."
            )
    rest = {k: v for k, v in value.items() if k != "estimate"}
    fixed = parse_lens_distortion(rest) or (0.0, 0.0, 0.0)
    return tuple(n for n in ESTIMABLE if n in names), fixed


def estimate_lens_distortion(problem, solve):
    """Solve a problem whose "lens_distortion" asks to estimate k1 (k2): see the module docstring.

    problem: the problem dict (lists, as solve_problem passes it); solve: the pinhole solver, problem dict
    -> result dict. Returns the result at the estimated lens; its "lens_distortion" holds "model", "k1",
    "k2", "k3", "source": "estimated", "estimated" (the names), for each estimated coefficient "<k>_std",
    "<k>_z" (its value over its standard deviation) and "<k>_significant" (|z| beyond the two-sided 95%
    point: the lens differs from none), "covariance" (n x n, in the order of "estimated"), "noise_px" (the
    eps used, photo pixels), "noise_source", "chi2" (sum of squared residuals over sigma^2), "dof",
    "iterations" (Gauss-Newton steps), "solves" (lens solves) and "focal_iterations".
    """
    names, fixed = estimation_request(problem["lens_distortion"])
    table = MarkTable(problem)
    grid_mode = problem.get("grid") is not None and problem.get("lines") is None
    no_marks = table.grid is None if grid_mode else len(table.line_start) == 0
    if table.centre is None or table.size is None or no_marks:
        # malformed marks or image size: the pinhole solver's own validation says what is wrong
        raw = {k: v for k, v in problem.items() if k != "lens_distortion"}
        solve(raw)
        raise CalibrationError(
            "The lens distortion cannot be estimated from these marks; mark lines (or the grid) first."
        )
    W, H = problem["image_size"]  # well-formed: MarkTable read it
    outside = table.first_outside(0.5 * max(W, H))
    if outside is not None:
        label, x, y = outside
        raise CalibrationError(
            f"{label[0].upper()}{label[1:]} has a mark at ({x:.1f}, {y:.1f}) px far outside the {W}x{H} "
            "image; the lens can only be estimated from marks on the photo: move or remove that mark."
        )
    dof = _degrees_of_freedom(problem, table, grid_mode, len(names))
    if dof < 1:
        raise CalibrationError(
            "These marks are too few to see a lens: estimating "
            + " and ".join(names)
            + " needs lines with edge points (the bend of each line shows the lens) or more lines per set "
            "(their misfit at the vanishing point shows it); add lines or snap them to the photo's edges."
        )
    noise = problem.get("line_noise_px")
    given_noise = (
        isinstance(noise, (int, float)) and not isinstance(noise, bool) and math.isfinite(noise) and noise > 0
    )
    model = _Profile(problem, table, names, fixed, solve, grid_mode)
    kappa = np.zeros(len(names))
    state = model.evaluate(kappa, None)
    iterations = 0
    while iterations < _MAX_ITERATIONS:
        iterations += 1
        J = model.jacobian(kappa, state)
        step = _gauss_newton_step(J, state.r)
        accepted = None
        for _ in range(_MAX_HALVINGS):
            try:
                trial = model.evaluate(kappa + step, state.focal)
            except CalibrationError:
                trial = None  # the trial lens folds the marks over or leaves nothing to solve: shorter step
            if trial is not None and trial.cost <= state.cost * (1.0 + 1e-12) + 1e-300:
                accepted = trial
                break
            step = 0.5 * step
        if accepted is None:
            break
        kappa, state = kappa + step, accepted
        # converged when the step is a thousandth of a standard deviation of kappa (exact marks: 1e-10)
        sigma_now = float(noise) / math.sqrt(2.0) if given_noise else math.sqrt(state.cost / dof)
        if np.all(np.abs(step) <= np.maximum(1e-10, 1e-3 * sigma_now * _scale(J))):
            break
    J = model.jacobian(kappa, state)
    if given_noise:
        sigma = float(noise) / math.sqrt(2.0)
        source = "given"
    else:
        sigma = math.sqrt(state.cost / dof)
        source = "estimated"
    JtJ = J.T @ J
    try:
        cov = sigma**2 * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        cov = None
    # Errors common to all lines of a set (a scene not quite square, a principal point off), which the
    # solver measures by the three-set orthogonality misfit at the estimated lens and answers by widening
    # every covariance phi-fold (problem.py, noise_model.set_overdispersion), widen the lens's too: its
    # information comes partly from the same misfit.
    noise_model = state.result.get("noise_model")
    phi = noise_model.get("set_overdispersion", 1.0) if isinstance(noise_model, dict) else 1.0
    phi = float(phi) if isinstance(phi, (int, float)) and math.isfinite(phi) and phi > 1.0 else 1.0
    if cov is not None:
        cov = phi * cov
    std = None if cov is None else np.sqrt(np.maximum(np.diag(cov), 0.0))
    if cov is None or not np.all(np.isfinite(cov)) or std[0] > _HOPELESS_STD or not np.all(np.diag(JtJ) > 0):
        raise CalibrationError(
            "The marks do not determine the lens distortion: the lines are straight and meet at their "
            "vanishing points equally well for any k1. Add long lines near the image border, with edge "
            "points, or give the lens (k1) instead."
        )
    result = state.result
    _add_lens_uncertainty(result, model.derivatives(kappa, state), cov)
    lens = {"model": "polynomial"}
    coeffs = model.coefficients(kappa)
    for n, k in zip(("k1", "k2", "k3"), coeffs, strict=True):
        lens[n] = float(k)
    lens["source"] = "estimated"
    lens["estimated"] = list(names)
    q = Z95 if given_noise else t_quantile(0.975, dof)
    for j, n in enumerate(names):
        sd = float(std[j])
        z = float(kappa[j] / sd) if sd > 0 else (0.0 if kappa[j] == 0 else math.copysign(1e300, kappa[j]))
        lens[f"{n}_std"] = sd
        lens[f"{n}_z"] = z
        lens[f"{n}_significant"] = bool(abs(z) > q)
    lens["covariance"] = cov.tolist()
    lens["noise_px"] = sigma * math.sqrt(2.0)
    lens["noise_source"] = source
    lens["set_overdispersion"] = phi
    lens["chi2"] = float(state.cost / sigma**2) if sigma > 0 else 0.0
    lens["dof"] = int(dof)
    lens["iterations"] = iterations
    lens["solves"] = model.solves
    lens["focal_iterations"] = state.focal_iterations
    result["lens_distortion"] = lens
    if not given_noise and dof < 5:
        result.setdefault("warnings", []).append(
            f"The lens was estimated with only {dof} redundant measurements; its uncertainty is rough."
        )
    return result


def _scale(J):
    """Per-coefficient size of one standard deviation at unit noise (1 / sqrt of the information)."""
    info = np.einsum("ij,ij->j", J, J)
    return 1.0 / np.sqrt(np.where(info > 0, info, np.inf))


def _gauss_newton_step(J, r):
    """argmin_s |r + J s|^2, by least squares (J may be badly conditioned for k1 with k2)."""
    step, *_ = np.linalg.lstsq(J, -r, rcond=None)
    return step


def _degrees_of_freedom(problem, table, grid_mode, n_kappa):
    focal_given = problem.get("focal_px") is not None
    pp = 2 if problem.get("estimate_principal_point") is True else 0
    if grid_mode:
        return 2 * len(table.grid) - (7 - focal_given) - pp - n_kappa
    return int(np.sum(table.line_count - 1)) - (4 - focal_given) - pp - n_kappa


class _State:
    """One point of the profile: the lens solve at kappa and its residual vector."""

    __slots__ = ("result", "r", "cost", "focal", "focal_iterations")


class _Profile:
    """r(kappa): the residuals of the marks at the solver's camera for lens kappa (module docstring)."""

    def __init__(self, problem, table, names, fixed, solve, grid_mode):
        self.problem = problem
        self.table = table
        self.index = [ESTIMABLE.index(n) for n in names]
        self.fixed = fixed
        self.solve = solve
        self.grid_mode = grid_mode
        self.solves = 0
        if not grid_mode:
            # each line's rows and a reference normal (from its first to its last mark) for the residual sign
            L = len(table.line_start)
            self.rows = np.repeat(np.arange(L), table.line_count)
            self.point_index = np.concatenate(
                [np.arange(s, s + c) for s, c in zip(table.line_start, table.line_count, strict=True)]
            )
            P = table.points
            d = P[table.line_start + table.line_count - 1] - P[table.line_start]
            self.ref_normal = np.stack([-d[:, 1], d[:, 0]], axis=1)
            self.set_names = [table.set_names[i] for i in range(len(table.set_names))]

    def coefficients(self, kappa):
        k = list(self.fixed)
        for j, i in enumerate(self.index):
            k[i] = float(kappa[j])
        return tuple(k)

    def evaluate(self, kappa, focal_start):
        coeffs = self.coefficients(kappa)
        result = solve_with_lens_distortion(
            self.problem, coeffs, self.solve, table=self.table, focal_start=focal_start
        )
        self.solves += result["lens_distortion"]["focal_iterations"]
        f = float(result["focal_px"])
        U = self.table.undistorted(f, coeffs)
        with np.errstate(all="ignore"):
            r = (
                self._grid_residuals(result, U, f, coeffs)
                if self.grid_mode
                else self._line_residuals(result, U, f, coeffs)
            )
        if not np.all(np.isfinite(r)):
            raise CalibrationError(
                "The lens distortion estimate ran into a degenerate geometry; give the lens (k1) instead."
            )
        s = _State()
        s.result, s.r, s.cost, s.focal = result, r, float(r @ r), f
        s.focal_iterations = result["lens_distortion"]["focal_iterations"]
        return s

    def jacobian(self, kappa, state):
        """(n_residuals, n_kappa) forward differences of r along the profile."""
        cols = []
        self._neighbours = []
        for j in range(len(kappa)):
            dk = np.zeros(len(kappa))
            dk[j] = _STEP
            other = self.evaluate(kappa + dk, state.focal)
            self._neighbours.append(other)
            cols.append((other.r - state.r) / _STEP)
        return np.stack(cols, axis=1)

    def derivatives(self, kappa, state):
        """d(result quantity)/d kappa_j from the last jacobian's neighbours (same kappa as state)."""
        out = []
        for other in self._neighbours:
            out.append((state.result, other.result, _STEP))
        return out

    def _line_residuals(self, result, U, f, coeffs):
        """(P,) signed distances, in photo pixels, of every line's marks from the straight line through its
        set's vanishing point that fits them best (weighted by the lens's stretch across the line)."""
        table = self.table
        c = np.asarray(result["principal_point"], float)
        R = np.asarray(result["rotation"], float)
        m_of_set = []
        for name in table.set_names:
            vp = result["vanishing_points"].get(name)
            if vp is None:  # an empty set the solver ignored: its lines (none) need no vanishing point
                m_of_set.append(np.array([0.0, 0.0, 1.0]))
                continue
            n = np.asarray(vp["nvector"], float)
            m_of_set.append(R[int(np.argmax(np.abs(R @ n)))])
        M = np.array(m_of_set)[table.line_set]  # (L, 3) unit vanishing directions, camera frame
        # an orthonormal basis b1, b2 of the lines through m (the plane m^perp), per line
        helper = np.where(np.abs(M[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        b1 = np.cross(M, helper)
        b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
        b2 = np.cross(M, b1)
        pts = U[self.point_index]
        X = (pts - c) / f  # normalised camera coordinates (x, y, 1) of the undistorted marks
        rows = self.rows
        a1 = X[:, 0] * b1[rows, 0] + X[:, 1] * b1[rows, 1] + b1[rows, 2]
        a2 = X[:, 0] * b2[rows, 0] + X[:, 1] * b2[rows, 1] + b2[rows, 2]
        q11 = b1[:, 0] ** 2 + b1[:, 1] ** 2
        q22 = b2[:, 0] ** 2 + b2[:, 1] ** 2
        q12 = b1[:, 0] * b2[:, 0] + b1[:, 1] * b2[:, 1]
        x_lens = (pts - self.table.centre) / f  # the distortion's own normalised coordinates
        w = np.ones(len(pts))
        L = len(M)
        for _ in range(2):  # the stretch s_p depends on the line's direction: refit once with it
            A11 = np.bincount(rows, w * a1 * a1, L)
            A22 = np.bincount(rows, w * a2 * a2, L)
            A12 = np.bincount(rows, w * a1 * a2, L)
            alpha = _smallest_generalised(A11, A12, A22, q11, q12, q22)
            n = alpha[:, :1] * b1 + alpha[:, 1:] * b2  # (L, 3) the line through m, camera frame
            n12 = np.hypot(n[:, 0], n[:, 1])
            n = n / n12[:, None]
            flip = np.sign(np.einsum("ij,ij->i", n[:, :2], self.ref_normal))
            n = n * np.where(flip == 0, 1.0, flip)[:, None]
            tangent = np.stack([-n[:, 1], n[:, 0]], axis=1)[rows]
            s = _stretch_across(x_lens, tangent, coeffs)
            w = s * s
        d = (X[:, 0] * n[rows, 0] + X[:, 1] * n[rows, 1] + n[rows, 2]) * f
        return d * s

    def _grid_residuals(self, result, U, f, coeffs):
        """(18,) the nine marks' offsets from the solved board, mapped into photo pixels by the lens's J."""
        model = np.asarray(result["grid"]["points_model"], float)
        pts = U[self.table.grid]
        delta = pts - model
        x = (pts - self.table.centre) / f
        k1, k2, k3 = coeffs
        r2 = np.einsum("ij,ij->i", x, x)
        g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        gp = k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3)
        xd = np.einsum("ij,ij->i", x, delta)
        mapped = g[:, None] * delta + (2.0 * gp * xd)[:, None] * x
        return mapped.ravel()


def _smallest_generalised(A11, A12, A22, q11, q12, q22):
    """(L, 2) alpha minimising alpha^T A alpha / alpha^T Q alpha for each of L symmetric 2x2 pairs.

    The smallest root of det(A - lambda Q) = 0, in the form that stays accurate when A is singular (exact
    marks) or Q is (a vanishing point at infinity), then the null vector of A - lambda Q from its better row.
    """
    detA = A11 * A22 - A12 * A12
    detQ = q11 * q22 - q12 * q12
    beta = A11 * q22 + A22 * q11 - 2.0 * A12 * q12
    disc = np.sqrt(np.maximum(beta * beta - 4.0 * detQ * detA, 0.0))
    lam = 2.0 * detA / np.where(beta + disc > 0, beta + disc, 1.0)
    m11, m12, m22 = A11 - lam * q11, A12 - lam * q12, A22 - lam * q22
    row1 = np.stack([-m12, m11], axis=1)  # null vector of the first row (m11, m12)
    row2 = np.stack([m22, -m12], axis=1)  # of the second row (m12, m22)
    use1 = np.abs(m11) >= np.abs(m22)
    alpha = np.where(use1[:, None], row1, row2)
    return alpha / np.linalg.norm(alpha, axis=1, keepdims=True)


def _stretch_across(x, t, coeffs):
    """(P,) det(J) / |J t|: how much the lens stretches distances across a line of direction t (P, 2)
    at undistorted normalised points x (P, 2); J = g I + 2 g' x x^T, g = 1 + k1 r^2 + k2 r^4 + k3 r^6."""
    k1, k2, k3 = coeffs
    r2 = np.einsum("ij,ij->i", x, x)
    g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    gp = k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3)
    det = g * (g + 2.0 * gp * r2)
    xt = np.einsum("ij,ij->i", x, t)
    jt = g[:, None] * t + (2.0 * gp * xt)[:, None] * x
    return det / np.linalg.norm(jt, axis=1)


def _add_lens_uncertainty(result, derivatives, cov):
    """Widen the camera's uncertainties by the lens's share g^T V[kappa] g (g = d quantity / d kappa)."""
    if not derivatives:
        return

    def grad(key, transform=np.asarray):
        cols = []
        for base, other, h in derivatives:
            a, b = base.get(key), other.get(key)
            if a is None or b is None:
                return None
            cols.append((transform(np.asarray(b, float)) - transform(np.asarray(a, float))) / h)
        return np.stack(cols, axis=-1)  # (..., n_kappa)

    def widened(std, g):
        share = np.einsum("...i,ij,...j->...", g, cov, g)
        return np.sqrt(np.asarray(std, float) ** 2 + np.maximum(share, 0.0))

    g = grad("focal_px")
    sd = result.get("focal_std_px")
    if g is not None and sd is not None and sd > 0:
        new = float(widened(sd, g))
        lo, hi = result["focal_ci95_px"]
        q = (hi - lo) / (2.0 * sd)
        f = result["focal_px"]
        result["focal_std_px"] = new
        result["focal_ci95_px"] = [f - q * new, f + q * new]
    g = grad("rotation")  # (3, 3, n): rows e_i
    if g is not None and result.get("rotation_std_deg") is not None:
        # angular rate of each axis: |d e_i / d kappa| (unit vectors), in degrees per unit kappa
        share = np.einsum("kai,ij,kaj->k", g, cov, g)
        old = np.asarray(result["rotation_std_deg"], float)
        result["rotation_std_deg"] = np.sqrt(
            old**2 + np.degrees(np.sqrt(np.maximum(share, 0.0))) ** 2
        ).tolist()
    for key, std_key in (
        ("camera_position", "camera_position_std"),
        ("principal_point", "principal_point_std_px"),
    ):
        g = grad(key)
        if g is not None and result.get(std_key) is not None:
            result[std_key] = widened(result[std_key], g).tolist()
    g = grad("camera_distance")
    if g is not None and result.get("camera_distance_std") is not None:
        result["camera_distance_std"] = float(widened(result["camera_distance_std"], g))
