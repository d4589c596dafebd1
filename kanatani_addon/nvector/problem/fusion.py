# SPDX-License-Identifier: GPL-3.0-or-later
"""Several images: ``fuse_results`` (Prop. 4, Eqs. 19-21) and ``relative_motion_results`` (Eq. 8).

Both take result dicts of solve_problem. Fusion weights each focal length by 1 / V[f_a] (Eq. 19), reports
Eq. (20) or, when the noise was estimated or the chi-square of the values is improbable, the larger of Eqs.
(20) and (21), with a Student-t interval (stats.py); docs/design.md "Fusion". Motion: R~ = R^T R' and
h~ = R^T (h' - h) between two poses (rows of R = scene axes in camera coordinates).
"""

import math

import numpy as np

from ..errors import CalibrationError
from ..focal import fuse_focal_lengths
from ..pose import relative_motion
from ..stats import chi2_quantile, t_quantile
from .schema import Z95, _number

# The smallest focal_std_px / focal_px a result may have (about the float resolution of f).
_MIN_REL_STD = 1e-15

# ----------------------------------------------------------------------------------------------------------
# Fusion over images and relative motion


def _result_focal(r, i):
    if not isinstance(r, dict):
        raise CalibrationError(f"Result {i + 1} is not a calibration result object.")
    f = r.get("focal_px")
    sd = r.get("focal_std_px")
    if f is None or sd is None:
        raise CalibrationError(f"Result {i + 1} has no focal_px and focal_std_px.")
    return _number(f, f"The focal_px of result {i + 1}"), _number(sd, f"The focal_std_px of result {i + 1}")


def _result_size(r, i):
    """(W, H) of result i, by the problem schema's rule for image_size (two positive whole numbers of
    pixels, at most 1e6), or a sentence naming the result."""
    size = r.get("image_size")
    what = f"The image_size of result {i + 1}"
    if not isinstance(size, (list, tuple)) or len(size) != 2:
        raise CalibrationError(
            f"{what} is missing or not [width, height]; fuse only results that say which image size their "
            "focal lengths in pixels belong to."
        )
    wh = []
    for v in size:
        x = _number(v, what, positive=True)
        if x != round(x) or x > 1e6:
            raise CalibrationError(f"{what} must be two positive whole numbers of pixels (at most 1e6).")
        wh.append(int(x))
    return tuple(wh)


def fuse_results(results):
    """Optimal fusion of the focal lengths of several results, Prop. 4 (Eqs. 19-20) and Eq. (21).

    results: list of result dicts (solve_problem outputs) of the same camera and image size. Results whose
    focal length was given are skipped with a warning. chi2 = sum (f_a - f_bar)^2 / V[f_a] is
    ~ chi2(count - 1) when the variances are right. Eq. (20) trusts the inputs' variances; Eq. (21) measures
    the scatter of the f_a and needs no noise level. When any input's noise level was estimated rather than
    given (noise_source != "given"), or chi2 is improbably large (beyond its 99% point), the reported
    focal_std_px is the larger of the two ("std_source" says which, both are kept), and the interval uses
    Student's t with count - 1 degrees of freedom when it is Eq. (21).
    Returns {"focal_px", "focal_std_px", "focal_ci95_px", "focal_std_apriori_px" (Eq. 20),
    "focal_std_aposteriori_px" (Eq. 21), "std_source" ("eq20" | "eq21"), "count", "chi2", "chi2_dof",
    "warnings"}.
    """
    if not isinstance(results, (list, tuple)) or len(results) == 0:
        raise CalibrationError("Fusing needs at least one calibration result.")
    warnings = []
    fs, vs, sizes = [], [], set()
    estimated = False
    for i, r in enumerate(results):
        f, sd = _result_focal(r, i)
        # every result's image size, the skipped ones too: a fused focal length in pixels belongs to one
        sizes.add(_result_size(r, i))
        if r.get("focal_source") == "given":
            warnings.append(f"Result {i + 1} has a given focal length, not a measured one; it was skipped.")
            continue
        # An uncertainty below the float resolution of f would make 1 / V[f] (Eq. 19) and chi2 overflow.
        if not (f > 0 and sd >= _MIN_REL_STD * f):
            raise CalibrationError(f"Result {i + 1} has no usable focal length and uncertainty.")
        estimated = estimated or r.get("noise_source") != "given"
        fs.append(f)
        vs.append(sd * sd)
    if not fs:
        raise CalibrationError("None of the results has an estimated focal length to fuse.")
    if len(sizes) > 1:
        raise CalibrationError(
            "The results come from images of different sizes, so their focal lengths in pixels cannot be "
            "fused; fuse only images of the same size taken with the same lens setting."
        )
    f_bar, var_bar, var_post = fuse_focal_lengths(fs, vs)
    std_prior = math.sqrt(var_bar)
    std_post = math.sqrt(var_post)
    chi2 = float(sum((f - f_bar) ** 2 / v for f, v in zip(fs, vs, strict=True)))
    k = len(fs) - 1
    large = k >= 1 and chi2 > chi2_quantile(0.99, k)
    if large:
        warnings.append(
            f"The images disagree more than their intervals allow: chi2 = {chi2:.1f} for {k} degrees of "
            f"freedom (chi2 / dof = {chi2 / k:.1f}), so the fused uncertainty comes from their scatter "
            "(Eq. 21). Check that every image was taken with the same lens and zoom setting; lens distortion "
            "or a wrong principal point also cause this."
        )
    std, source, quantile = std_prior, "eq20", Z95
    if k >= 1 and (estimated or large) and std_post > std_prior:
        std, source, quantile = std_post, "eq21", t_quantile(0.975, k)
    return {
        "focal_px": f_bar,
        "focal_std_px": std,
        "focal_ci95_px": [f_bar - quantile * std, f_bar + quantile * std],
        "focal_std_apriori_px": std_prior,
        "focal_std_aposteriori_px": std_post,
        "std_source": source,
        "count": len(fs),
        "chi2": chi2,
        "chi2_dof": k,
        "warnings": warnings,
    }


def _numbers(v, n, what):
    """A list of n numbers read by the strict parser (no bools, text or huge values), as floats."""
    if not isinstance(v, (list, tuple, np.ndarray)) or len(v) != n:
        raise CalibrationError(f"{what} must be {n} numbers.")
    return [_number(x, what) for x in v]


def _rotation_of(r, which):
    if not isinstance(r, dict) or r.get("rotation") is None:
        raise CalibrationError(f"Result {which} has no rotation.")
    rows = r["rotation"]
    what = f"The rotation of result {which}"
    if not isinstance(rows, (list, tuple, np.ndarray)) or len(rows) != 3:
        raise CalibrationError(f"{what} must be a 3x3 matrix of numbers.")
    R = np.array([_numbers(row, 3, f"{what} (a row)") for row in rows])
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise CalibrationError(f"The rotation of result {which} is not a 3x3 rotation matrix.")
    return R


def relative_motion_results(a, b):
    """Camera motion from result ``a`` to result ``b`` (same scene frame), Eq. (8).

    Returns {"rotation": R~ = R_a^T R_b (3x3, columns: the second camera's axes in the first camera's
    frame), "translation": h~ = R_a^T (h_b - h_a) in the first camera's frame, or None without positions,
    "angle_deg": rotation angle of R~, "distance": |h_b - h_a| or None, "warnings"}.
    """
    Ra = _rotation_of(a, "A")
    Rb = _rotation_of(b, "B")
    ha, hb = a.get("camera_position"), b.get("camera_position")
    warnings = []
    if ha is not None and hb is not None:
        # Each coordinate is at most MAX_MAGNITUDE, so the difference and its norm stay finite.
        ha = np.array(_numbers(ha, 3, "The camera_position of result A"))
        hb = np.array(_numbers(hb, 3, "The camera_position of result B"))
        Rt, ht = relative_motion(Ra, ha, Rb, hb)
        translation = ht.tolist()
        distance = float(np.linalg.norm(hb - ha))
    else:
        Rt, _ = relative_motion(Ra, np.zeros(3), Rb, np.zeros(3))
        translation = None
        distance = None
        warnings.append("Without a scale in both results only the rotation between the cameras is known.")
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(Rt)) - 1.0) / 2.0))))
    return {
        "rotation": Rt.tolist(),
        "translation": translation,
        "angle_deg": angle,
        "distance": distance,
        "warnings": warnings,
    }
