# SPDX-License-Identifier: GPL-3.0-or-later
r"""The square-grid calibration board: Sects. 7-8 and the consistency correction of Appendix D.

The board (Fig. 8) is a 2 x 2 grid of squares whose nine corners are marked in the image, P9 in the middle and
P1..P8 clockwise from the top-left (numbering, lines l1..l8 and axes: docs/paper-notes.md "The grid board")::

    P1  P2  P3
    P8  P9  P4         scene origin P9, e1 along P9->P4 (X), e2 along P9->P2 (Y), e3 = e1 x e2 (Z)
    P7  P6  P5

Frames and units: pixels with the origin at the top-left corner of the image, x right, y down; the camera
frame x right, y down, z forward; R (3, 3) is the paper's rotation of Eq. (4) (rows e1, e2, e3 in camera
coordinates); h (3,) the camera position in scene units (Eq. 5), scaled by ``square_size``; f in pixels. Point
noise ``eps`` is the RMS 2-D displacement of a marked point, so each image axis has variance eps^2 / 2.

Plain procedure (``correction=False``), the paper's Sects. 7-8: fit l1..l6 to their three points
(``fit_line``, Appendix A for the actual spacing); vanishing points of l1..l3 and l4..l6 (Eq. 13, Props.
1-2); f by Eq. (17) at its own fixed point, V[f] by Eq. (18) with the erratum (docs/paper-notes.md); the signs
of Step 5 and the right-handed frame of Appendix C; depth by Eq. (9) averaged over the reference points
P1..P8; h by Eq. (5). Without ``noise_px`` the noise comes from the perpendicular residuals of the six fits.

Consistency correction (``correction=True``, Appendix D): the nearest configuration that is the image of a
square grid, i.e. the least-squares pinhole camera {f, R, t} over the nine points (Levenberg-Marquardt, a
7-parameter problem, 6 with f given), with V[theta] = (eps^2 / 2) (J^T J)^-1 and a Student-t interval when
the noise is estimated. Why this is the same as enforcing (A.10)-(A.21): docs/design.md "Grid board".
"""

from dataclasses import dataclass

import numpy as np

from .errors import CalibrationError
from .focal import focal_from_vanishing_points, focal_variance
from .frame import axis_angle_std_deg, frame_rotation_covariance, orthonormal_frame
from .intersection import common_intersection
from .lines import fit_line, line_nvectors_with_covariance
from .nvectors import image_point, point_nvectors
from .pose import camera_position, origin_distance
from .stats import chi2_quantile, t_quantile
from .vec3 import skew_array

# Scene coordinates (units of one square) of P1..P9, Fig. 8.
GRID_COORDINATES = np.array(
    [[-1, 1], [0, 1], [1, 1], [1, 0], [1, -1], [0, -1], [-1, -1], [-1, 0], [0, 0]], dtype=float
)
# Zero-based point indices of l1..l8 (Appendix D).
GRID_LINES = ((0, 1, 2), (7, 8, 3), (6, 5, 4), (0, 7, 6), (1, 8, 5), (2, 3, 4), (0, 8, 4), (2, 8, 6))
# Scene distance |P9 P_k| of P1..P8 in squares (Sect. 8, Step 8).
REFERENCE_DISTANCES = np.hypot(GRID_COORDINATES[:8, 0], GRID_COORDINATES[:8, 1])
# The four cells, each clockwise in the image when P1..P9 are in the paper's order.
_CELLS = ((0, 1, 8, 7), (1, 2, 3, 8), (8, 3, 4, 5), (7, 8, 5, 6))

_ORDER_HELP = (
    "P1 P2 P3 along the top row from the left, P4 at the right middle, P5 bottom-right, P6 bottom middle, "
    "P7 bottom-left, P8 at the left middle and P9 in the middle"
)
# Mark orders users confuse with the paper's: input index of each of P1..P9.
_COMMON_MISORDERS = (
    ("row by row (reading order)", (0, 1, 2, 5, 8, 7, 6, 3, 4)),
    ("with the middle point first", (1, 2, 3, 4, 5, 6, 7, 8, 0)),
    ("column by column", (0, 3, 6, 7, 8, 5, 2, 1, 4)),
)
# An f whose 1-sigma is more than this fraction of f is reported as undetermined (its 95% interval reaches 0).
_UNDETERMINED_FOCAL = 1.0 / 1.96
# Warn when the focal length is this uncertain (1-sigma relative).
_POOR_FOCAL = 0.1
# Residual RMS per point, as a fraction of the mean square side in the image: warn (noise unknown) / reject.
_ROUGH_GRID = 0.015
_NOT_A_GRID = 0.25


def _cross2(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _turn_signs(points):
    """Signs (+1, -1, 0) of the 16 corner turns of the four cells and of the 8 "middle point between its
    neighbours" tests, for (9, 2) points; all +1 for a plausible image in the paper's order."""
    p = np.asarray(points, dtype=float)
    extent = float(np.ptp(p, axis=0).max())
    tol = 1e-12 * extent * extent
    turns = []
    for cell in _CELLS:
        q = p[list(cell)]
        edges = np.roll(q, -1, axis=0) - q
        turns.extend(_cross2(edges, np.roll(edges, -1, axis=0)))
    turns = np.array(turns)
    between = np.array([np.dot(p[b] - p[a], p[c] - p[b]) for a, b, c in GRID_LINES])
    turn_sign = np.where(turns > tol, 1, np.where(turns < -tol, -1, 0))
    between_sign = np.where(between > tol, 1, np.where(between < -tol, -1, 0))
    return turn_sign, between_sign


def _is_plausible_order(points):
    turns, between = _turn_signs(points)
    return bool(np.all(turns == 1) and np.all(between == 1))


def validate_grid_points(points_px):
    """Check that nine marked points can be the image of the board in the paper's order.

    points_px: (9, 2) pixels, P1..P9. Returns them as a float array (9, 2). A perspective image of the board
    (in front of the camera) has four convex cells that all turn the same way, clockwise on screen for the
    paper's numbering, and the middle point of each of l1..l8 lies between its two neighbours.
    Raises CalibrationError with what to fix: a wrong count, non-finite or coincident points, all points on
    one line, the mirror-image (counter-clockwise) order, a common mix-up of the order, or a shape that is not
    the image of a grid.
    """
    try:
        p = np.array(points_px, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError(
            "The grid points must be nine [x, y] pixel pairs, P1..P9 in the paper's order; "
            "re-mark the nine corners of the 2 x 2 squares."
        ) from None
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] != 9:
        count = p.shape[0] if p.ndim >= 1 else 0
        raise CalibrationError(
            f"A grid board needs exactly nine points P1..P9 as [x, y] pairs (got {count}); "
            "mark the nine corners of the 2 x 2 squares."
        )
    bad = [k + 1 for k in range(9) if not np.all(np.isfinite(p[k]))]
    if bad:
        raise CalibrationError(
            f"Grid point P{bad[0]} has no finite position; mark all nine points P1..P9 on the image."
        )
    extent = float(np.ptp(p, axis=0).max())
    d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    d[np.diag_indices(9)] = np.inf
    k1, k2 = np.unravel_index(np.argmin(d), d.shape)
    if not d[k1, k2] > 1e-6 * extent or extent == 0:
        raise CalibrationError(
            f"Grid points P{min(k1, k2) + 1} and P{max(k1, k2) + 1} are at the same place; "
            "each of the nine points marks a different corner of the 2 x 2 squares."
        )
    q = p - p.mean(axis=0)
    sv = np.linalg.svd(q, compute_uv=False)
    if not sv[1] > 1e-6 * sv[0]:
        raise CalibrationError(
            "The nine grid points lie on one straight line (the board is seen edge-on, or the points are "
            "misplaced); mark the corners of a board that faces the camera."
        )
    if _is_plausible_order(p):
        return p
    turns, between = _turn_signs(p)
    if np.all(turns == -1) and np.all(between == 1):
        raise CalibrationError(
            "The grid points run counter-clockwise, a mirror image of the board's numbering; number them "
            f"clockwise from the top-left: {_ORDER_HELP}."
        )
    for name, order in _COMMON_MISORDERS:
        if _is_plausible_order(p[list(order)]):
            raise CalibrationError(
                "The grid points are not in the order P1..P9 (clockwise from the top-left, P9 in the "
                f"middle); they look numbered {name}. Re-mark them as {_ORDER_HELP}."
            )
    raise CalibrationError(
        "The grid points are not in the order P1..P9 (clockwise from the top-left, P9 in the middle), or "
        f"they do not outline a board of 2 x 2 squares; re-mark them as {_ORDER_HELP}."
    )


def _rotation_exp(w):
    """exp([w]x) (3, 3), Rodrigues."""
    theta = float(np.linalg.norm(w))
    K = skew_array(w)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * K @ K


def grid_camera_points(rotation, origin_camera):
    """Camera-frame coordinates (9, 3) of P1..P9: X_k = i_k e1 + j_k e2 + t, in units of one square.

    rotation: (3, 3) the paper's R (rows e1, e2, e3); origin_camera: (3,) t, the scene origin (P9) in camera
    coordinates (t = r0 m0, so Eq. 5 reads h = -R t).
    """
    R = np.asarray(rotation, dtype=float)
    return GRID_COORDINATES[:, :1] * R[0] + GRID_COORDINATES[:, 1:] * R[1] + np.asarray(origin_camera, float)


def project_grid(focal_px, rotation, origin_camera, principal_point):
    """Pixels (9, 2) of P1..P9 seen by the pinhole camera {f, R, t}, t the scene origin in camera coordinates
    (units of one square): p = c + f (X, Y) / Z. These nine points satisfy (A.10)-(A.21) exactly."""
    X = grid_camera_points(rotation, origin_camera)
    return np.asarray(principal_point, dtype=float) + float(focal_px) * X[:, :2] / X[:, 2:3]


def consistency_residuals(points_px, principal_point, focal_px):
    """The constraints of Appendix D, (A.10)-(A.21), evaluated for nine points (dimensionless).

    points_px: (9, 2) pixels P1..P9; principal_point: (2,); focal_px: f of the N-vectors (Eq. 10).
    Each line l_i is the line through the two outer points of its triple, n_i = N[m_a x m_c], so
    (A.10)-(A.17) reduce to (n_i, m_b) for the middle point b (the outer ones vanish identically).
    Returns a dict of arrays: "collinearity" (8,) (A.10)-(A.17); "concurrency" (2,) (A.18)-(A.19) as
    (m_P, n_2) and (m_Q, n_5) with m_P = N[n_1 x n_3], m_Q = N[n_4 x n_6]; "vanishing_line" (2,) (A.20) as
    (n_inf, m_R'), (n_inf, m_S') with n_inf = N[m_P x m_Q] and m_R', m_S' the vanishing points of l7, l8
    found with a parallel diagonal of the grid (l7 with P2P4, l8 with P2P8), since R and S as the paper
    defines them (l_inf meets l7, l8) lie on l_inf by construction; "orthogonality" (2,) (A.21) as
    (m_P, m_Q) and (m_R, m_S).
    All vanish (to rounding) exactly when the points are the image of a square grid (see the module
    docstring).
    """
    m = point_nvectors(points_px, principal_point, focal_px)

    def join(a, b):
        v = np.cross(a, b)
        return v / np.linalg.norm(v)

    n = np.array([join(m[a], m[c]) for a, _, c in GRID_LINES])
    collinear = np.array([n[i] @ m[b] for i, (_, b, _) in enumerate(GRID_LINES)])
    m_P = join(n[0], n[2])
    m_Q = join(n[3], n[5])
    concurrency = np.array([m_P @ n[1], m_Q @ n[4]])
    n_inf = join(m_P, m_Q)
    # The vanishing point of each diagonal direction from the diagonal and a parallel one of the grid:
    # l7 (direction e1 - e2) with P2P4, l8 (direction e1 + e2) with P2P8.
    d7 = join(n[6], join(m[1], m[3]))
    d8 = join(n[7], join(m[1], m[7]))
    vanishing_line = np.array([n_inf @ d7, n_inf @ d8])
    m_R = join(n_inf, n[6])
    m_S = join(n_inf, n[7])
    orthogonality = np.array([m_P @ m_Q, m_R @ m_S])
    return {
        "collinearity": collinear,
        "concurrency": concurrency,
        "vanishing_line": vanishing_line,
        "orthogonality": orthogonality,
    }


def _join(a, b):
    v = np.cross(a, b)
    return v / np.linalg.norm(v)


def reference_origin_distances(points_px, principal_point, focal_px, rotation):
    """Distance r0 of P9 from the viewpoint by Eq. (9) with each of P1..P8 as the reference point Q.

    points_px: (9, 2) pixels; rotation: (3, 3) the paper's R (its third row e3 is the board normal).
    Returns (8,) distances in units of one square (|P9 Q| = 1 or sqrt 2). They agree exactly when the points
    are the image of a square grid (after the Appendix D correction) and differ otherwise.
    """
    m = point_nvectors(points_px, principal_point, focal_px)
    e3 = np.asarray(rotation, dtype=float)[2]
    return np.array([origin_distance(m[8], m[k], e3, REFERENCE_DISTANCES[k]) for k in range(8)])


def reference_camera_positions(points_px, principal_point, focal_px, rotation, square_size=1.0):
    """Camera positions h (8, 3) by Eqs. (9) and (5), one per reference point P1..P8 (Sect. 8, Steps 8-9),
    in scene units (``square_size`` per square)."""
    m0 = point_nvectors(np.asarray(points_px, dtype=float)[8:9], principal_point, focal_px)[0]
    r0 = reference_origin_distances(points_px, principal_point, focal_px, rotation)
    return np.array([camera_position(rotation, m0, r) * float(square_size) for r in r0])


@dataclass
class VanishingPointSolution:
    """The plain board solution of Sects. 7-8 (no Appendix D).

    focal_px: f (Eq. 17 re-evaluated, or the given f); focal_variance_unit: V[f] by Eq. (18) for a point
    noise eps = 1 px (scale by eps^2; 0 when f is given); m, m_prime: (3,) vanishing points of l1..l3 and
    l4..l6 with the signs of Step 5, computed with f; V_m, V_m_prime: (3, 3) their covariances for eps = 1;
    rotation: (3, 3) R of Appendix C / Eq. (4); rotation_covariance_unit: (3, 3) of the small rotation w
    (e_k -> e_k + w x e_k) for eps = 1, radians^2; origin_nvector: (3,) m0 of P9; origin_distances: (8,) r0
    by Eq. (9) with P1..P8 as reference, squares; line_residuals: (6, 3) perpendicular residuals of the
    points of l1..l6 from their fitted lines, pixels; noise_px: eps estimated from them (6 degrees of
    freedom); fits: the six LineFit of l1..l6.
    """

    focal_px: float
    focal_variance_unit: float
    m: np.ndarray
    V_m: np.ndarray
    m_prime: np.ndarray
    V_m_prime: np.ndarray
    rotation: np.ndarray
    rotation_covariance_unit: np.ndarray
    origin_nvector: np.ndarray
    origin_distances: np.ndarray
    line_residuals: np.ndarray
    noise_px: float
    fits: list


_UNDETERMINED_MESSAGE = (
    "The focal length cannot be determined from this view: the board's lines barely converge in the image "
    "(the board is seen almost face-on), or the points are misplaced; photograph the board tilted by 30 "
    "degrees or more, or give the focal length."
)


def grid_line_fits(points_px, principal_point, focal_px):
    """Least-squares fits (``fit_line``, unit noise eps = 1 px) of l1..l6 to their three points each; the
    2-D fits do not depend on ``focal_px``, only the N-vectors do. Returns a list of six LineFit."""
    p = np.asarray(points_px, dtype=float)
    return [fit_line(p[list(t)], principal_point, focal_px, noise_px=1.0) for t in GRID_LINES[:6]]


def vanishing_point_solution(
    points_px, principal_point, focal_px, focal_known=False, weighting="optimal", iterations=10, fits=None
):
    """Sects. 7-8, Steps 1-6 and 8-9, on validated points (9, 2) pixels.

    focal_px: the tentative f-hat (pixels) when ``focal_known`` is False, else the known f. The N-vectors are
    recomputed with each new f until Eq. (17) reproduces it (relative change below 1e-10, at most
    ``iterations`` passes). ``fits``: the six LineFit of ``grid_line_fits`` when already at hand. Returns a
    VanishingPointSolution. Raises CalibrationError when f is undetermined
    (a vanishing point at infinity) or Eq. (17) has no real solution.
    """
    p = np.asarray(points_px, dtype=float)
    if fits is None:
        fits = grid_line_fits(p, principal_point, focal_px)
    centroid = np.array([L.centroid for L in fits])
    direction = np.array([L.direction for L in fits])
    count = np.array([L.count for L in fits], dtype=float)
    second = np.array([L.second_moment for L in fits])

    def intersections(f):
        n, V = line_nvectors_with_covariance(centroid, direction, count, second, 1.0, principal_point, f)
        return (
            common_intersection(n[:3], V[:3], weighting=weighting),
            common_intersection(n[3:], V[3:], weighting=weighting),
        )

    f = float(focal_px)
    X, Y = intersections(f)
    if not focal_known:
        for _ in range(iterations):
            try:
                f_new = focal_from_vanishing_points(X.m, Y.m, f)
            except CalibrationError:
                raise CalibrationError(_UNDETERMINED_MESSAGE) from None
            X, Y = intersections(f_new)
            # The passes converge much faster than linearly: a change of 1e-10 leaves f exact to rounding.
            done = abs(f_new - f) <= 1e-10 * f_new
            f = f_new
            if done:
                break
    m_pts = point_nvectors(p, principal_point, f)
    m, V_m = X.m, X.covariance
    mp, V_mp = Y.m, Y.covariance
    # Step 5: orient m along P8 -> P4 and m' along P6 -> P2.
    if m @ (m_pts[3] - m_pts[7]) < 0:
        m = -m
    if mp @ (m_pts[1] - m_pts[5]) < 0:
        mp = -mp
    var_f = 0.0 if focal_known else focal_variance(m, V_m, mp, V_mp, f)
    R = orthonormal_frame(m, V_m, mp, V_mp)
    rot_cov = frame_rotation_covariance(R, V_m, V_mp)
    r0 = np.array([origin_distance(m_pts[8], m_pts[k], R[2], REFERENCE_DISTANCES[k]) for k in range(8)])
    residuals = np.array([L.residuals for L in fits])
    eps = float(np.sqrt(2.0 * np.sum(residuals**2) / 6.0))
    return VanishingPointSolution(
        focal_px=f,
        focal_variance_unit=float(var_f),
        m=m,
        V_m=V_m,
        m_prime=mp,
        V_m_prime=V_mp,
        rotation=R,
        rotation_covariance_unit=rot_cov,
        origin_nvector=m_pts[8],
        origin_distances=r0,
        line_residuals=residuals,
        noise_px=eps,
        fits=fits,
    )


def homography_camera(points_px, principal_point, focal_px=None):
    """A closed-form camera {f, R, t} from the plane homography of the nine points (fallback start of the
    correction, used when the vanishing points do not give f, e.g. with one of them at infinity).

    The homography (x - cx, y - cy, 1) ~ H (i, j, 1) is the normalised DLT over the nine points. With
    K = diag(f, f, 1) and h1, h2 the first columns of H, a square grid requires (K^-1 h1, K^-1 h2) = 0 and
    |K^-1 h1| = |K^-1 h2| (the image of the absolute conic, as in (A.21)); both are linear in w = 1 / f^2
    and are solved together by least squares. Returns (f, R (3, 3), t (3,)) with t in squares. Raises
    CalibrationError when no positive w exists (f undetermined).
    """
    p = np.asarray(points_px, dtype=float) - np.asarray(principal_point, dtype=float)
    mu = p.mean(axis=0)
    s = np.sqrt(2.0) / np.mean(np.hypot(*(p - mu).T))
    q = (p - mu) * s
    A = np.zeros((18, 9))
    g = np.hstack([GRID_COORDINATES, np.ones((9, 1))])
    A[0::2, 0:3] = g
    A[0::2, 6:9] = -q[:, :1] * g
    A[1::2, 3:6] = g
    A[1::2, 6:9] = -q[:, 1:] * g
    Hn = np.linalg.svd(A)[2][-1].reshape(3, 3)
    T_inv = np.array([[1.0 / s, 0.0, mu[0]], [0.0, 1.0 / s, mu[1]], [0.0, 0.0, 1.0]])
    H = T_inv @ Hn
    h1, h2 = H[:, 0], H[:, 1]
    if focal_px is None:
        a = np.array([h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2])
        b = np.array([h1[2] * h2[2], h1[2] ** 2 - h2[2] ** 2])
        den = float(a @ a)
        w = -float(a @ b) / den if den > 0 else 0.0
        f = 1.0 / np.sqrt(w) if w > 0 else np.inf
        if not np.isfinite(f) or f > 1e6 * float(np.abs(p).max() + 1.0):
            raise CalibrationError(_UNDETERMINED_MESSAGE)
    else:
        f = float(focal_px)
    M = np.diag([1.0 / f, 1.0 / f, 1.0]) @ H
    scale = 0.5 * (np.linalg.norm(M[:, 0]) + np.linalg.norm(M[:, 1]))
    M = M / scale
    if M[2, 2] < 0:
        M = -M
    U, _, Vt = np.linalg.svd(M[:, :2], full_matrices=False)
    Q = U @ Vt
    R = np.array([Q[:, 0], Q[:, 1], np.cross(Q[:, 0], Q[:, 1])])
    return float(f), R, M[:, 2].copy()


@dataclass
class GridCorrection:
    """The Appendix D correction: the nearest exact image of a square grid.

    points: (9, 2) corrected pixels P1..P9; focal_px; rotation: (3, 3) R; origin_camera: (3,) t, scene origin
    in camera coordinates (squares), so h = -R t; cost: sum of squared displacements |p_k - p_bar_k|^2,
    pixels^2; normal: (k, k) J^T J at the solution over (f, w, t) (k = 7) or (w, t) (k = 6, f given),
    w the small rotation e_k -> e_k + w x e_k (radians), pixels^2 per unit^2; iterations; converged.
    """

    points: np.ndarray
    focal_px: float
    rotation: np.ndarray
    origin_camera: np.ndarray
    cost: float
    normal: np.ndarray
    iterations: int
    converged: bool


def _residual_jacobian(observed_c, f, R, t, fix_focal):
    """Residuals (18,) model - observed in pixels (x, y per point) and their Jacobian (18, 7 or 6)."""
    A = GRID_COORDINATES[:, :1] * R[0] + GRID_COORDINATES[:, 1:] * R[1]
    X = A + t
    Z = X[:, 2]
    x = X[:, 0] / Z
    y = X[:, 1] / Z
    r = np.empty((9, 2))
    r[:, 0] = f * x - observed_c[:, 0]
    r[:, 1] = f * y - observed_c[:, 1]
    P = np.zeros((9, 2, 3))
    P[:, 0, 0] = f / Z
    P[:, 0, 2] = -f * x / Z
    P[:, 1, 1] = f / Z
    P[:, 1, 2] = -f * y / Z
    # dX/dw = -[A]x: X moves by w x A under e_k -> e_k + w x e_k.
    C = np.zeros((9, 3, 3))
    C[:, 0, 1] = A[:, 2]
    C[:, 0, 2] = -A[:, 1]
    C[:, 1, 0] = -A[:, 2]
    C[:, 1, 2] = A[:, 0]
    C[:, 2, 0] = A[:, 1]
    C[:, 2, 1] = -A[:, 0]
    Jw = np.einsum("kij,kjl->kil", P, C)
    blocks = [Jw, P] if fix_focal else [np.stack([x, y], axis=1)[:, :, None], Jw, P]
    J = np.concatenate(blocks, axis=2).reshape(18, -1)
    return r.ravel(), J, Z


def correct_grid(
    points_px, principal_point, focal_px, rotation, origin_camera, fix_focal=False, max_iterations=100
):
    """Appendix D: move the nine points to the nearest exact perspective image of a square grid.

    Minimises sum_k |p_k - pi(f, R, t; P_k)|^2 (Euclidean = Mahalanobis for isotropic point noise) over
    f, R, t (over R, t with ``fix_focal``) by Levenberg-Marquardt with column scaling, starting from the
    camera {focal_px, rotation, origin_camera} (t in squares, every point in front of the camera).
    points_px: (9, 2) pixels. Returns a GridCorrection.
    """
    c = np.asarray(principal_point, dtype=float)
    obs = np.asarray(points_px, dtype=float) - c
    f = float(focal_px)
    R = np.array(rotation, dtype=float)
    t = np.array(origin_camera, dtype=float)
    r, J, Z = _residual_jacobian(obs, f, R, t, fix_focal)
    if not np.all(Z > 0):
        raise CalibrationError(
            "The board would lie behind the camera; check that the grid points are marked on the image "
            "of the board in the order P1..P9."
        )
    cost = float(r @ r)
    lam = 1e-4
    converged = False
    iterations = 0
    while iterations < max_iterations:
        iterations += 1
        D = np.sqrt(np.einsum("ij,ij->j", J, J))
        D[D == 0] = 1.0
        Js = J / D
        A = Js.T @ Js
        g = Js.T @ r
        if cost == 0.0 or np.max(np.abs(g)) <= 1e-13 * np.sqrt(cost):
            converged = True
            break
        accepted = False
        while lam < 1e16:
            step = np.linalg.solve(A + lam * np.eye(A.shape[0]), -g)
            delta = step / D
            if fix_focal:
                f_new, w, dt = f, delta[:3], delta[3:]
            else:
                f_new, w, dt = f + delta[0], delta[1:4], delta[4:]
            R_new = R @ _rotation_exp(w).T
            t_new = t + dt
            if f_new > 0:
                r_new, J_new, Z_new = _residual_jacobian(obs, f_new, R_new, t_new, fix_focal)
                cost_new = float(r_new @ r_new)
                if np.all(Z_new > 0) and cost_new <= cost:
                    accepted = True
                    break
            lam *= 10.0
        if not accepted:
            # No step lowers the cost any more: the minimum to rounding error.
            converged = True
            break
        small = np.linalg.norm(step) <= 1e-12 * (1.0 + np.sqrt(cost))
        f, R, t, r, J, cost = f_new, R_new, t_new, r_new, J_new, cost_new
        lam = max(lam * 0.1, 1e-12)
        if small:
            converged = True
            break
    # Keep R exactly orthonormal after the multiplicative updates.
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    r, J, _ = _residual_jacobian(obs, f, R, t, fix_focal)
    return GridCorrection(
        points=project_grid(f, R, t, c),
        focal_px=f,
        rotation=R,
        origin_camera=t,
        cost=float(r @ r),
        normal=J.T @ J,
        iterations=iterations,
        converged=converged,
    )


def _positive(value, what, hint):
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not (np.isfinite(v) and v > 0):
        raise CalibrationError(f"The {what} must be a positive number (got {value!r}); {hint}")
    return v


def _side_lengths(points):
    """Lengths (12,) in pixels of the twelve sides of the four cells."""
    p = np.asarray(points, dtype=float)
    sides = [(a, b) for a, b2, c in GRID_LINES[:6] for a, b in ((a, b2), (b2, c))]
    return np.array([np.hypot(*(p[b] - p[a])) for a, b in sides])


def _perpendicular_rms(points, model, lines):
    """RMS distance (pixels) of the points of ``lines`` from the lines through the model points."""
    d = []
    for a, b, c in lines:
        u = model[c] - model[a]
        u = u / np.hypot(*u)
        for k in (a, b, c):
            d.append(_cross2(u, points[k] - model[a]))
    return float(np.sqrt(np.mean(np.square(d))))


def _vanishing_entry(m, V, principal_point, f, residual_rms):
    ip = image_point(m, principal_point, f)
    return {
        "nvector": [float(v) for v in m],
        "covariance": np.asarray(V, dtype=float).tolist(),
        "image_px": None if ip is None else [float(ip[0]), float(ip[1])],
        "residual_rms_px": float(residual_rms),
        "line_count": 3,
    }


def _orthogonality(plain, eps):
    cos = float(np.clip(plain.m @ plain.m_prime, -1.0, 1.0))
    var = eps**2 * float(plain.m_prime @ plain.V_m @ plain.m_prime + plain.m @ plain.V_m_prime @ plain.m)
    z = abs(cos) / np.sqrt(var) if var > 0 else 0.0
    return float(np.degrees(np.arccos(cos))), float(min(z, 1e12))


def solve_grid(
    points_px,
    principal_point,
    image_size,
    square_size=1.0,
    noise_px=None,
    focal_px=None,
    correction=True,
    weighting="optimal",
):
    """Calibrate from the nine marked corners of a 2 x 2 square-grid board, Sects. 7-8 and Appendix D.

    points_px: (9, 2) pixels P1..P9 (module docstring); principal_point: (2,) pixels; image_size: (W, H)
    pixels; square_size: scene units per square; noise_px: RMS 2-D displacement eps of a marked point, or
    None to estimate it a posteriori; focal_px: known f in pixels (then only the pose is solved) or None;
    correction: apply the Appendix D consistency correction (else the plain vanishing-point result);
    weighting: "optimal" (Prop. 1) or "uniform" for the vanishing points of the plain solution.

    Returns a dict with the grid's result keys of docs/problem-schema.md: focal_px, focal_std_px,
    focal_ci95_px (Student's t when the noise is estimated), focal_source, focal_method, rotation (R, rows
    e1, e2, e3), axes_camera, rotation_std_deg (3,), camera_position (h, scene units), camera_distance,
    camera_position_std (3,) or None (plain), vanishing_points {"x", "y"}, horizon, orthogonality_deg,
    orthogonality_z (of the uncorrected vanishing points, computed with the final f), noise_px,
    noise_source, grid {points_corrected (None without correction), points_model (the grid seen by the
    solved camera, pixels), residual_rms_px (RMS 2-D distance of the marks from points_model),
    reference_camera_distances (8,) (Eq. 9 with each of P1..P8, scene units), correction, iterations,
    converged, chi2 (squared residuals over eps^2 / 2: of the correction, or of the six line fits without
    it), dof (11 or 12 with the correction, 6 without), noise_dof (dof of the estimated eps, None when
    given), pose_covariance (6, 6) of (w, h) with the correction, else None: w the small rotation
    e_k -> e_k + w x e_k in the camera frame (radians), h the camera position (scene units)}, warnings
    (sentences).
    Raises CalibrationError for points that cannot be the image of the board and when f is undetermined.
    """
    p = validate_grid_points(points_px)
    try:
        c = np.array(principal_point, dtype=float).reshape(2)
        size = np.array(image_size, dtype=float).reshape(2)
    except (TypeError, ValueError):
        raise CalibrationError(
            "The principal point and the image size must each be two numbers [x, y] and [W, H] in pixels."
        ) from None
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(size)) and np.all(size > 0)):
        raise CalibrationError(
            "The principal point and the image size must be finite, and the image size positive; "
            "check the problem's image_size and principal_point."
        )
    square = _positive(square_size, "square size", "give the side of one board square in scene units.")
    if noise_px is not None:
        noise_px = _positive(
            noise_px, "point noise (line_noise_px)", "omit it to estimate it from the points."
        )
    known = focal_px is not None
    if known:
        focal_px = _positive(focal_px, "focal length", "omit it to estimate the focal length.")
    if weighting not in ("optimal", "uniform"):
        raise CalibrationError('The weighting option must be "optimal" or "uniform".')

    warnings = []
    outside = [k + 1 for k in range(9) if not (0 <= p[k, 0] <= size[0] and 0 <= p[k, 1] <= size[1])]
    if outside:
        names = ", ".join(f"P{k}" for k in outside)
        warnings.append(f"Grid point(s) {names} lie outside the image; check that they are marked correctly.")

    # Eq. (17) accepts any tentative f-hat; the homography's f is close, so the re-evaluation passes
    # converge sooner (the fixed point, and so the result, is the same).
    homography, homography_error = None, None
    try:
        homography = homography_camera(p, c, focal_px)
    except CalibrationError as err:
        homography_error = err
    if known:
        f_tentative = focal_px
    elif homography is not None:
        f_tentative = homography[0]
    else:
        f_tentative = float(max(size))
    plain, plain_error = None, None
    try:
        plain = vanishing_point_solution(p, c, f_tentative, focal_known=known, weighting=weighting)
    except CalibrationError as err:
        plain_error = err

    if not correction:
        if plain is None:
            raise plain_error
        return _plain_result(p, c, size, square, noise_px, known, plain, warnings)
    return _corrected_result(
        p,
        c,
        size,
        square,
        noise_px,
        known,
        plain,
        plain_error or homography_error,
        homography,
        weighting,
        warnings,
    )


def _check_fit(points, model, side, noise_px, chi2, dof, warnings):
    """Reject points far from any square grid; warn when they fit worse than the noise explains (chi^2 test
    at 0.1% when the noise is given) or, with the noise unknown, by more than 1.5% of a square."""
    d = np.hypot(*(np.asarray(points) - np.asarray(model)).T)
    rms = float(np.sqrt(np.mean(d**2)))
    rel = rms / side
    worst = int(np.argmax(d))
    if rel > _NOT_A_GRID:
        raise CalibrationError(
            f"The nine points are not the image of a square grid: they are {rms:.3g} px ({100 * rel:.0f}% of "
            "a square) away from the nearest one; mark the corners of a board of 2 x 2 equal squares in the "
            "order P1..P9."
        )
    where = f"the largest displacement is {d[worst]:.3g} px at P{worst + 1}"
    if noise_px is not None:
        if chi2 > chi2_quantile(0.999, dof):
            warnings.append(
                f"The marked points deviate from an exact square-grid image by {rms:.3g} px RMS, more than "
                f"the given point noise of {noise_px:.3g} px explains (chi2 = {chi2:.1f} for {dof} degrees "
                f"of freedom; {where}); check the point positions and lens distortion, or raise the noise "
                "level."
            )
    elif rel > _ROUGH_GRID:
        warnings.append(
            f"The marked points deviate from an exact square-grid image by {rms:.3g} px RMS "
            f"({100 * rel:.1f}% of a square; {where}); check that each point is on its corner, that the "
            "squares are square and that the lens distortion is small."
        )


def _focal_checks(f, std, warnings):
    if std > _UNDETERMINED_FOCAL * f:
        raise CalibrationError(_UNDETERMINED_MESSAGE)
    if std > _POOR_FOCAL * f:
        warnings.append(
            f"The focal length is poorly determined (+-{100 * std / f:.0f}% at 1 sigma); tilt the board more "
            "(30-60 degrees) or let it fill more of the image."
        )


def _plain_result(p, c, size, square, noise_px, known, plain, warnings):
    if noise_px is not None:
        eps, source, dof = noise_px, "given", None
    else:
        eps, source, dof = plain.noise_px, "estimated", 6
    f = plain.focal_px
    R = plain.rotation
    std_f = float(np.sqrt(plain.focal_variance_unit)) * eps
    r0 = float(np.mean(plain.origin_distances))
    t = r0 * plain.origin_nvector
    model = project_grid(f, R, t, c)
    rms = float(np.sqrt(np.mean(np.sum((model - p) ** 2, axis=1))))
    side = float(np.mean(_side_lengths(p)))
    chi2 = float(np.sum(plain.line_residuals**2)) / (0.5 * eps**2) if eps > 0 else 0.0
    _check_fit(p, model, side, noise_px, chi2, 6, warnings)
    if not known:
        _focal_checks(f, std_f, warnings)
    half = t_quantile(0.975, dof) * std_f
    orth_deg, orth_z = _orthogonality(plain, eps)
    vps = {
        "x": _vanishing_entry(
            plain.m, eps**2 * plain.V_m, c, f, np.sqrt(np.mean(plain.line_residuals[:3] ** 2))
        ),
        "y": _vanishing_entry(
            plain.m_prime, eps**2 * plain.V_m_prime, c, f, np.sqrt(np.mean(plain.line_residuals[3:] ** 2))
        ),
    }
    return _result(
        f=f,
        std_f=std_f,
        half=half,
        known=known,
        method="eq17",
        R=R,
        t=t,
        square=square,
        rotation_std=axis_angle_std_deg(R, eps**2 * plain.rotation_covariance_unit),
        position_std=None,
        distance_std=None,
        vps=vps,
        orth=(orth_deg, orth_z),
        eps=eps,
        source=source,
        grid={
            "correction": False,
            "points_corrected": None,
            "points_model": model.tolist(),
            "residual_rms_px": rms,
            "reference_camera_distances": (plain.origin_distances * square).tolist(),
            "iterations": 0,
            "converged": True,
            "chi2": chi2,
            "dof": 6,
            "noise_dof": dof,
            "pose_covariance": None,
        },
        warnings=warnings,
    )


def _corrected_result(
    p, c, size, square, noise_px, known, plain, plain_error, homography, weighting, warnings
):
    best, error = None, plain_error
    if plain is not None:
        t0 = float(np.mean(plain.origin_distances)) * plain.origin_nvector
        try:
            best = correct_grid(p, c, plain.focal_px, plain.rotation, t0, fix_focal=known)
        except CalibrationError as err:
            error = err
    # The homography start is a safeguard: when the vanishing points give no f (one of them at infinity) or
    # the correction from them ends far from a grid, start again from the plane homography.
    if homography is not None and (
        best is None or np.sqrt(best.cost / 9.0) > _ROUGH_GRID * np.mean(_side_lengths(p))
    ):
        try:
            other = correct_grid(p, c, *homography, fix_focal=known)
            if best is None or other.cost < best.cost:
                best = other
        except CalibrationError as err:
            error = error or err
    if best is None:
        raise error
    f, R, t = best.focal_px, best.rotation, best.origin_camera
    k = best.normal.shape[0]
    dof = 18 - k
    if noise_px is not None:
        eps, source, noise_dof = noise_px, "given", None
    else:
        eps, source, noise_dof = float(np.sqrt(2.0 * best.cost / dof)), "estimated", dof
    sigma2 = 0.5 * eps**2
    rms = float(np.sqrt(best.cost / 9.0))
    side = float(np.mean(_side_lengths(p)))
    chi2 = best.cost / sigma2 if sigma2 > 0 else 0.0
    _check_fit(p, best.points, side, noise_px, chi2, dof, warnings)
    N = best.normal
    d = np.sqrt(np.diag(N))
    Ns = N / np.outer(d, d)
    lam, vec = np.linalg.eigh(Ns)
    if not lam[0] > 1e-12:
        if not known:
            raise CalibrationError(_UNDETERMINED_MESSAGE)
        raise CalibrationError(
            "The camera pose cannot be determined from these grid points; mark the nine corners of a board "
            "that faces the camera."
        )
    cov = sigma2 * ((vec / lam) @ vec.T / np.outer(d, d))
    if known:
        std_f = 0.0
        cov_w, cov_wt = cov[:3, :3], cov
    else:
        std_f = float(np.sqrt(cov[0, 0]))
        _focal_checks(f, std_f, warnings)
        cov_w, cov_wt = cov[1:4, 1:4], cov[1:, 1:]
    if not best.converged:
        warnings.append("The grid correction did not converge fully; the result may be slightly off.")
    # h = -R t: dh_k = -(e_k x t) . w - e_k . dt.
    Jh = -np.hstack([np.cross(R, t), R]) * square
    cov_h = Jh @ cov_wt @ Jh.T
    T = np.vstack([np.hstack([np.eye(3), np.zeros((3, 3))]), Jh])
    pose_cov = T @ cov_wt @ T.T
    r0 = float(np.linalg.norm(t))
    u = t / r0
    var_r0 = float(u @ cov_wt[3:, 3:] @ u) * square**2
    # Diagnostics of the input: the uncorrected vanishing points computed with the final f.
    if known and plain is not None:
        diag = plain
    else:
        fits = plain.fits if plain is not None else None
        diag = vanishing_point_solution(p, c, f, focal_known=True, weighting=weighting, fits=fits)
    vps = {}
    for key, e, lines in (("x", R[0], GRID_LINES[:3]), ("y", R[1], GRID_LINES[3:6])):
        E = skew_array(e)
        vps[key] = _vanishing_entry(e, E @ cov_w @ E.T, c, f, _perpendicular_rms(p, best.points, lines))
    return _result(
        f=f,
        std_f=std_f,
        half=t_quantile(0.975, noise_dof) * std_f,
        known=known,
        method="grid_corrected",
        R=R,
        t=t,
        square=square,
        rotation_std=axis_angle_std_deg(R, cov_w),
        position_std=np.sqrt(np.maximum(np.diag(cov_h), 0.0)),
        distance_std=np.sqrt(max(var_r0, 0.0)),
        vps=vps,
        orth=_orthogonality(diag, eps),
        eps=eps,
        source=source,
        grid={
            "correction": True,
            "points_corrected": best.points.tolist(),
            "points_model": best.points.tolist(),
            "residual_rms_px": rms,
            "reference_camera_distances": (
                reference_origin_distances(best.points, c, f, R) * square
            ).tolist(),
            "iterations": best.iterations,
            "converged": bool(best.converged),
            "chi2": float(chi2),
            "dof": dof,
            "noise_dof": noise_dof,
            "pose_covariance": pose_cov.tolist(),
        },
        warnings=warnings,
    )


def _result(
    f,
    std_f,
    half,
    known,
    method,
    R,
    t,
    square,
    rotation_std,
    position_std,
    distance_std,
    vps,
    orth,
    eps,
    source,
    grid,
    warnings,
):
    h = -(R @ t) * square
    return {
        "mode": "grid",
        "focal_px": float(f),
        "focal_std_px": float(std_f),
        "focal_ci95_px": [float(f - half), float(f + half)],
        "focal_source": "given" if known else "estimated",
        "focal_method": "given" if known else method,
        "rotation": R.tolist(),
        "axes_camera": R.tolist(),
        "rotation_std_deg": [float(v) for v in rotation_std],
        "camera_position": [float(v) for v in h],
        "camera_distance": float(np.linalg.norm(t) * square),
        "camera_position_std": None if position_std is None else [float(v) for v in position_std],
        "camera_distance_std": None if distance_std is None else float(distance_std),
        "vanishing_points": vps,
        "horizon": {"nvector": [float(v) for v in R[2]]},
        "orthogonality_deg": orth[0],
        "orthogonality_z": orth[1],
        "noise_px": float(eps),
        "noise_source": source,
        "grid": grid,
        "warnings": list(warnings),
    }
