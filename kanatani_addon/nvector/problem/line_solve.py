# SPDX-License-Identifier: GPL-3.0-or-later
"""Line mode as named steps: parse the sets, prior noise, solve, noise a posteriori, output.

``_solve_lines(problem, settings)`` is the reading order of a line solve: ``_parse_line_sets`` (two or
three sets), ``_prior_noise`` (given, from edge points, or unit), ``_solve_sets`` (sets.py, again with the
angular term of noise.py when adopted), ``_posterior_noise`` (the scale chi2 / dof), ``_set_overdispersion``
(three sets: the orthogonality misfit widens the covariances), ``_focal_std`` (f determined or an error),
then the camera, vanishing point, orthogonality and noise entries, and the position (pose_marks.py). Every
covariance is scaled by scale2 (px^2 of endpoint noise); pixels top-left origin, camera frame x right,
y down, z forward. Why: docs/design.md "Noise".
"""

import math
from dataclasses import dataclass

import numpy as np

from .. import line_test, vec3
from ..errors import CalibrationError
from ..intersection import batched_intersections
from ..noise import (
    ANGULAR_TEST_THRESHOLD,
    angular_noise_deg,
    fit_plain_scale,
    fit_variance_components,
    moderated_variances,
)
from ..nvectors import image_point_py
from ..stats import chi2_quantile, t_quantile
from ..vec3 import sum3
from .pose_marks import _origin_pixel, _pose_lines, _pose_marks
from .schema import (
    AXIS_NAMES,
    SET_NAMES,
    _check_duplicates,
    _edge_point_sets_at_once,
    _parse_axes,
    _parse_set,
)
from .sets import _estimate_principal_point, _orthogonality, _rows, _solve_three, _solve_two
from .vanishing import _at_infinity_z, _batch, _rms_residual_px, _set_angular, _undetermined_message

# Residual degrees of freedom (lines minus two per set) below which the angular term is not tested.
_MIN_NOISE_DOF = 6


def _angular_noise(sets, s, f, scale_known):
    """Test and estimate the angular noise term of noise.py from the sets' residuals at focal length f.

    Alternates the vanishing points (Prop. 1 weights for the current ratio kappa^2 / sigma^2) with the
    maximum-likelihood (sigma^2, kappa^2); scale_known keeps sigma^2 = 1 (the endpoint noise is given or
    measured). Returns (ratio, info): ratio = kappa^2 / sigma^2 to add to each line's angular variance (0 when
    the term is not adopted) and the result's "noise_model" entries (model, tested, test_statistic, dof).
    """
    dof = sum(len(ls) - 2 for ls in sets)
    info = {"model": "endpoint", "tested": False, "test_statistic": None, "dof": dof}
    if dof < _MIN_NOISE_DOF or s.noise_model != "angular":
        return 0.0, info
    bt = _batch(sets)
    bundle = bt.bundle(s.pp)
    n, a, b = bundle.parts(f)
    wa, wb = bundle.wa0, bundle.wb_endpoint
    aa = a[:, :, None] * a[:, None, :]
    bb = b[:, :, None] * b[:, None, :]
    count = len(sets)
    # What the solves below share: the lines' products n n^T, the vanishing points of the unweighted start
    # (the same for every ratio: each solve then makes its three weight refreshes from them, as from its
    # own uniform start), and n, b, a stacked for their dot products with m (vec3.sum3).
    nn, start = bt.uniform_start(s.pp, f, n)
    nba = np.stack([n, b, a])

    def residuals(ratio):
        V = wa[:, None, None] * aa + (wb + ratio)[:, None, None] * bb
        m, cov, _, _, _, _ = batched_intersections(
            n,
            V,
            bt.group,
            count,
            iterations=3,
            initial=start,
            onehot=bt.onehot,
            products=nn,
            want_chi2=False,
            want_residual=False,
        )
        mg = m[bt.group]
        r, mb, ma = sum3(nba * mg)
        mb2 = mb * mb
        p = wa * (ma * ma) + wb * mb2
        q = mb2
        # Leverage of each line in its vanishing point (they sum to 2 per set).
        lev = np.einsum("ai,aij,aj->a", n, cov[bt.group], n) / np.maximum(p + ratio * q, 1e-300)
        u = r * r / np.maximum(1.0 - lev, 1e-3)
        return u, np.maximum(p, 1e-300), np.maximum(q, 1e-300)

    try:
        u, p, q = residuals(np.zeros(1))
    except CalibrationError:
        return 0.0, info
    plain = fit_plain_scale(u, p, scale_known)
    comp = fit_variance_components(u, p, q, scale_known)
    for _ in range(6):
        ratio = comp.angular_variance / comp.scale2
        if ratio <= 0:
            break
        try:
            u, p, q = residuals(np.full(1, ratio))
        except CalibrationError:
            return 0.0, info
        new = fit_variance_components(u, p, q, scale_known, start=(comp.scale2, comp.angular_variance))
        r_new = new.angular_variance / new.scale2
        comp = new
        if abs(r_new - ratio) <= 1e-3 * ratio:
            break
    stat = max(2.0 * (comp.loglik - plain.loglik), 0.0)
    info.update(tested=True, test_statistic=stat)
    ratio = comp.angular_variance / comp.scale2
    if not (stat > ANGULAR_TEST_THRESHOLD and math.isfinite(ratio) and ratio > 0):
        return 0.0, info
    info["model"] = "endpoint+angular"
    return ratio, info


# ----------------------------------------------------------------------------------------------------------
# Lines mode


@dataclass
class _Noise:
    """The endpoint noise as the steps know it: known (given, or pooled from edge-point residuals) or to be
    estimated from the solve's residuals; px, source and dof as reported."""

    known: bool
    source: str | None
    px: float | None
    dof: float | None
    edge_prior_dof: float | None = None


def _parse_line_sets(problem, s):
    """The non-empty line sets of the problem to solve (at least two), validated and checked for
    duplicates, and the line_test.Exclusions: excluded lines are parsed and checked with the others (so
    every message counts lines as the user does), then left out of the sets to solve."""
    lines = problem.get("lines")
    if not isinstance(lines, dict):
        raise CalibrationError('The lines must be an object with line sets "x", "y" and optionally "z".')
    unknown = [k for k in lines if k not in SET_NAMES]
    if unknown:
        raise CalibrationError(f'Unknown line set "{unknown[0]}"; the sets are called "x", "y" and "z".')
    lines, excluded = line_test.split_exclusions(lines)
    sets = []
    # (a detected problem's sets of edge-point arrays in one pass; anything else set by set)
    at_once = _edge_point_sets_at_once(lines, s) or {}
    for name in SET_NAMES:
        if name in lines and lines[name] is not None:
            ls = at_once.get(name)
            if ls is None:
                ls = _parse_set(name, lines[name], s)
            if ls is not None:
                sets.append(ls)
    if len(sets) >= 2:
        _check_duplicates(sets)
    sets, exclusions = line_test.drop_excluded(sets, excluded)
    if len(sets) < 2:
        raise CalibrationError(
            "Mark at least two line sets (for example x and y) with at least two lines each; the focal "
            "length and the camera orientation need two perpendicular directions."
        )
    return sets, exclusions


def _prior_noise(sets, s):
    """Set each line's eps (its RMS endpoint noise, px) before the solve: the given noise; else edge-point
    lines' own noise moderated towards the pooled level, and the pooled level for endpoint lines (noise
    then counts as known); else unit noise, scaled after the solve (docs/design.md "Noise")."""
    if s.noise is not None:
        return _Noise(True, "given", s.noise, None)
    if not any(ls.has_edge for ls in sets):
        for ls in sets:
            ls.eps = [1.0] * len(ls)
        return _Noise(False, None, None, None)
    eps_e = np.concatenate([ls.eps[ls.is_edge] for ls in sets])
    k_e = np.concatenate([ls.count[ls.is_edge] for ls in sets])
    pooled = float(np.sqrt((eps_e**2 * (k_e - 2)).sum() / (k_e - 2).sum()))
    # A line fitted to a few points has a poor noise estimate of its own (4 degrees of freedom for six
    # points): moderate them towards the common level (noise.py), as much as their spread allows.
    if s.noise_model == "paper":
        moderated, edge_prior_dof = eps_e, 0.0
    else:
        moderated, edge_prior_dof, _ = moderated_variances(eps_e**2, k_e - 2)
        moderated = np.sqrt(moderated)
    start = 0
    for ls in sets:
        k = int(ls.is_edge.sum())
        eps_l = np.full(len(ls), pooled)
        eps_l[ls.is_edge] = moderated[start : start + k]
        start += k
        ls.eps = eps_l
    return _Noise(True, "estimated", pooled, float((k_e - 2).sum()), edge_prior_dof)


def _solve_sets(sets, mapping, s, noise_known, marks, pp_given):
    """One solve of f and R (and the principal point when estimated) from the sets as they are weighted."""
    if s.estimate_pp:
        # The orthocentre of the three vanishing points starts the joint estimate of f, R and the principal
        # point, whose covariance then includes the principal point's uncertainty.
        s.pp = pp_given.copy()
        _estimate_principal_point(sets, s, noise_known)
    if len(sets) == 2:
        return _solve_two(sets, mapping, s, noise_known, _origin_pixel(marks, sets, s))
    return _solve_three(sets, mapping, s, noise_known)


def _posterior_noise(core, noise, ratio, noise_model, warnings):
    """The noise scale a posteriori: scale2 multiplies every covariance (1 when the noise was known; else
    chi2 / dof of the solve, or 1 px assumed without redundancy). Updates noise in place."""
    extra_dof = 1 if ratio > 0 else 0
    if noise.known:
        if extra_dof:
            noise.dof = noise_model["dof"] - extra_dof
        # A known noise level gives no tighter intervals than the lines' own scatter (line_test.py).
        scale2, noise.dof = line_test.known_noise_scale(core, extra_dof, noise_model, warnings, noise.dof)
        return scale2
    if core["dof"] > 0:
        scale2 = max(core["chi2"] / core["dof"], 1e-24)
        noise.source = "estimated"
        noise.px = math.sqrt(scale2)
        noise.dof = core["dof"] - extra_dof
        if core["dof"] < 3:
            warnings.append(
                f"The noise level ({noise.px:.2g} px) is estimated from only {core['dof']} redundant "
                "line(s), so the uncertainties are rough; mark more lines for a reliable interval."
            )
        return scale2
    noise.source = "assumed"
    noise.px = 1.0
    warnings.append(
        "With only two lines per set the marking noise cannot be estimated, so 1 px is assumed and the "
        "uncertainties are only indicative; mark more lines or give line_noise_px."
    )
    return 1.0


def _set_overdispersion(core, s, scale2, noise_dof, noise_model, warnings):
    """(scale2 widened by phi, interval dof) for three sets (docs/design.md "Noise").

    The joint cost exceeds the sum of the separate vanishing-point costs by the misfit of the orthogonality
    constraints, ~ chi2(orth_dof) when the model holds. A larger misfit means errors common to all lines of
    a set (lens distortion, a wrong principal point, a scene that is not quite square) that the residuals
    about each vanishing point cannot show; the covariances are then widened by the moment estimate phi of
    that set-level excess beyond the 90% point of chi2(orth_dof)."""
    phi = 1.0
    interval_dof = noise_dof
    orth_dof = core["dof"] - core["sep_dof"] if "sep_dof" in core else 0
    # (Exact marks, with the noise estimated at round-off level, have no misfit to measure.)
    if orth_dof > 0 and scale2 > 1e-18 and s.noise_model != "paper":
        misfit = max(core["chi2"] - core["sep_chi2"], 0.0) / scale2
        phi = 1.0 + max(misfit - chi2_quantile(0.90, orth_dof), 0.0) / orth_dof
        noise_model["orthogonality_misfit"] = misfit
        noise_model["orthogonality_dof"] = int(orth_dof)
        if phi > 1.0:
            scale2 = scale2 * phi
            # The set-level share phi - 1 of the variance rests on orth_dof degrees of freedom only: the
            # interval uses Student's t with the Welch-Satterthwaite degrees of freedom of the sum.
            lines_dof = noise_dof if noise_dof is not None else math.inf
            interval_dof = phi * phi / (1.0 / lines_dof + (phi - 1.0) ** 2 / orth_dof)
            noise_model["interval_dof"] = interval_dof
            warnings.append(
                f"The three sets are less consistent with perpendicular directions than their lines' noise "
                f"allows (misfit {misfit:.1f} for {orth_dof} degrees of freedom), so the uncertainties were "
                f"widened {math.sqrt(phi):.1f}-fold; lens distortion, an off-centre principal point or edges "
                "that are not quite square cause this."
            )
    noise_model["set_overdispersion"] = phi
    return scale2, interval_dof


def _focal_std(core, s, sets, scale2, warnings):
    """The focal standard deviation (Eq. 18 times scale2), or the error that f is undetermined."""
    if s.focal is None and len(sets) == 2:
        # Eq. (18) is first order in the vanishing points; when one of them is within 3 sigma of infinity
        # its m3 may even change sign, f is not determined and V[f] is meaningless.
        for vp in core["vps"]:
            if _at_infinity_z(vp, scale2) < 3.0:
                raise CalibrationError(_undetermined_message(vp.set.name))
    f = core["f"]
    var_f = scale2 * float(core["var_f"])
    std_f = math.sqrt(max(var_f, 0.0))
    if s.focal is None:
        if not std_f < f:
            weakest = min(core["vps"], key=lambda v: abs(v.mt[2]))
            raise CalibrationError(
                "The focal length is practically undetermined (its uncertainty exceeds its value) because "
                f"the {weakest.set.name} lines are nearly parallel in the image; give the focal length "
                f"(focal_px), or take the photo with the camera turned so that the {weakest.set.name} lines "
                "converge."
            )
        if std_f > 0.1 * f:
            warnings.append(
                f"The focal length is poorly determined (+-{100 * std_f / f:.0f}% at one sigma): the "
                "vanishing points are far from the image centre; lines that converge more strongly give a "
                "better estimate."
            )
    return std_f


def _camera_result(core, s, scale2, std_f, interval_dof):
    """The result's focal length (with its Student-t interval) and principal point entries."""
    f = core["f"]
    cx, cy = float(s.pp[0]), float(s.pp[1])
    t95 = t_quantile(0.975, interval_dof)
    result = {
        "mode": "lines",
        "image_size": [s.W, s.H],
        "principal_point": [cx, cy],
        "principal_point_source": s.pp_source,
        "focal_px": f,
        "focal_std_px": std_f,
        "focal_ci95_px": [f - t95 * std_f, f + t95 * std_f],
        "focal_source": "given" if s.focal is not None else "estimated",
        "focal_method": "given" if s.focal is not None else core["method"],
    }
    if core.get("pp_cov") is not None:
        C = scale2 * core["pp_cov"]
        result["principal_point_std_px"] = np.sqrt(np.maximum(np.diag(C), 0.0)).tolist()
        result["principal_point_covariance"] = C.tolist()
    return result


def _vanishing_point_output(core, mapping, s, scale2):
    """result["vanishing_points"]: each oriented along the positive scene axis of its set."""
    f = core["f"]
    cx, cy = float(s.pp[0]), float(s.pp[1])
    vp_out = {}
    for vp in core["vps"]:
        A, sign = mapping[vp.set.name]
        c11, c12, c13, c22, c23, c33 = vp.ct
        c11, c12, c13, c22, c23, c33 = (
            scale2 * c11,
            scale2 * c12,
            scale2 * c13,
            scale2 * c22,
            scale2 * c23,
            scale2 * c33,
        )
        vp_out[vp.set.name] = {
            "nvector": list(vec3.scale(core["signs"][vp.set.name] * sign, vp.mt)),
            "covariance": [[c11, c12, c13], [c12, c22, c23], [c13, c23, c33]],
            "image_px": image_point_py(vp.mt, cx, cy, f),
            "residual_rms_px": _rms_residual_px(vp, s.pp, f),
            "line_count": len(vp.set),
            "axis": ("+" if sign > 0 else "-") + AXIS_NAMES[A],
        }
    return vp_out


def _orthogonality_output(core, s, scale2_lines, result, warnings):
    """Orthogonality of the X and Y (else the first two) sets, and a warning for any inconsistent pair."""
    vps = core["vps"]
    dirs = {vp.set.name: vec3.scale(core["signs"][vp.set.name], vp.mt) for vp in vps}
    pairs = [(vps[i], vps[j]) for i in range(len(vps)) for j in range(i + 1, len(vps))]
    ortho = {}
    for a, b in pairs:
        ang, z = _orthogonality(dirs[a.set.name], a.ct, dirs[b.set.name], b.ct, scale2_lines)
        ortho[a.set.name + b.set.name] = {"angle_deg": ang, "z": z}
        # (With the noise estimated at round-off level, from exact marks, z is round-off over round-off.)
        if z > 3.0 and scale2_lines > 1e-18 and not (len(vps) == 2 and s.focal is None):
            warnings.append(
                f"The {a.set.name} and {b.set.name} lines are not consistent with perpendicular directions "
                f"(angle {ang:.1f} deg, {z:.1f} sigma); check that the two sets are perpendicular in the "
                "scene and that each set's lines are parallel in the scene."
            )
    first = ortho[vps[0].set.name + vps[1].set.name]
    result["orthogonality_deg"] = first["angle_deg"]
    result["orthogonality_z"] = first["z"]
    if len(vps) == 3:
        result["orthogonality"] = ortho


def _drawn_against_warnings(core, warnings):
    """Only the drawn set's sign comes from the drawing direction; mixed directions there leave its axis to a
    vote that the user may not have meant."""
    for name, (_, against) in core["against"].items():
        if against:
            idx = ", ".join(str(int(i) + 1) for i in against[:12])
            if len(against) > 12:
                idx += f" and {len(against) - 12} more"
            warnings.append(
                f"Line(s) {idx} of the {name} set are drawn the opposite way to the others; the {name} set "
                f"sets the direction of its axis by the majority of its lines, so draw them all towards the "
                "positive axis (or flip the axis)."
            )


def _line_tests(exclusions, sets, core, s, noise, ratio, noise_model, warnings):
    """Every line, excluded ones too, tested against its set's vanishing point (line_test.py); the drawn
    set's lines drawn the other way renumbered as the user counts them (with the excluded lines)."""
    tests = line_test.line_tests(
        exclusions,
        sets,
        core["vps"],
        s.pp,
        core["f"],
        {
            "known": noise.known,
            "given": s.noise,
            "pooled": noise.px if noise.known and s.noise is None else None,
            "prior_dof": noise.edge_prior_dof,
            "inflated": noise_model.get("line_noise_inflation", 1.0) > 1.0,
            "extra_dof": 1 if ratio > 0 else 0,
        },
        warnings,
        batch=_batch(sets),
    )
    if exclusions.keep:
        for name, (sign, against) in list(core["against"].items()):
            core["against"][name] = (sign, [exclusions.original_index(name, int(i)) for i in against])
    return tests


def _solve_lines(problem, s):
    """Line mode: the result dict (before _finalize) of a problem with two or three line sets.

    The steps: parse the sets, axes and pose marks; the prior noise; solve f and R (again with the angular
    term when it is adopted); the noise scale a posteriori and, with three sets, the set-level
    overdispersion; check that f is determined; write the camera, vanishing points, orthogonality and noise
    entries; place the camera from the marks (Eq. 9).
    """
    sets, exclusions = _parse_line_sets(problem, s)
    mapping = _parse_axes(problem, [ls.name for ls in sets])
    marks = _pose_marks(problem, s)
    warnings = []
    noise = _prior_noise(sets, s)
    if s.estimate_pp and len(sets) != 3:
        raise CalibrationError(
            "Estimating the principal point needs three line sets (x, y and z); mark a third set or "
            "turn estimate_principal_point off."
        )
    pp_given = s.pp.copy()
    if len(sets) == 2:
        # The principal point stays as given: the default origin can be fixed now, once.
        marks = (_origin_pixel(marks, sets, s),) + marks[1:]

    core = _solve_sets(sets, mapping, s, noise.known, marks, pp_given)
    # Beyond Appendix A (noise.py): an angular term per line, estimated from the residuals and adopted when
    # the data need it; then everything is solved again with those covariances.
    ratio, noise_model = _angular_noise(sets, s, core["f"], noise.known)
    if noise.edge_prior_dof is not None:
        edge_prior_dof = noise.edge_prior_dof
        noise_model["edge_noise_prior_dof"] = edge_prior_dof if math.isfinite(edge_prior_dof) else None
    if ratio > 0:
        _set_angular(sets, ratio)
        core = _solve_sets(sets, mapping, s, noise.known, marks, pp_given)

    scale2_lines = _posterior_noise(core, noise, ratio, noise_model, warnings)
    scale2, interval_dof = _set_overdispersion(core, s, scale2_lines, noise.dof, noise_model, warnings)
    std_f = _focal_std(core, s, sets, scale2, warnings)
    f = core["f"]
    # Three sets return numpy arrays, two sets tuples: from here on plain floats.
    R = _rows(core["R"])
    cov_w = [[scale2 * x for x in r] for r in _rows(core["cov_w"])]

    result = _camera_result(core, s, scale2, std_f, interval_dof)
    result["vanishing_points"] = _vanishing_point_output(core, mapping, s, scale2)
    _orthogonality_output(core, s, scale2_lines, result, warnings)
    result["noise_px"] = noise.px
    result["noise_source"] = noise.source
    result["noise_dof"] = None if noise.dof is None else int(noise.dof)
    noise_model["endpoint_noise_px"] = noise.px
    noise_model["angular_noise_deg"] = angular_noise_deg(scale2 * ratio)
    result["noise_model"] = noise_model
    result["line_tests"] = _line_tests(exclusions, sets, core, s, noise, ratio, noise_model, warnings)
    _drawn_against_warnings(core, warnings)

    def cov_params():
        out = np.zeros((6, 6))
        if core.get("cov_fwp") is not None:
            out[:] = scale2 * np.asarray(core["cov_fwp"])
        else:
            out[:4, :4] = scale2 * np.asarray(core["cov_fw"])
        return out

    _pose_lines(marks, s, sets, mapping, f, R, cov_w, result, warnings, cov_params, 0.5 * noise.px**2)
    result["warnings"] = warnings + core["warnings"]
    return result
