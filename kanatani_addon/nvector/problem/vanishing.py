# SPDX-License-Identifier: GPL-3.0-or-later
"""Vanishing points of the line sets (Eq. 13, Props. 1-2) and the sign rules of the scene axes.

``_vanishing_points`` intersects each set with the optimal weights of Prop. 1 (iterated from uniform
weights), with the covariance of Prop. 2: m a unit 3-vector in the camera frame, its covariance six
symmetric entries (plain floats for up to _SMALL lines, the vectorised intersection beyond). The sign rules
(``_default_signs``: Z up in the image, the drawn set by its drawing direction, the rest right-handed) are
explained in docs/design.md "Signs of the axes".
"""

import math

import numpy as np

from .. import vec3
from ..errors import CalibrationError
from ..intersection import batched_intersections, intersection_chi2, intersection_small
from ..lines import LineBundle
from ..vec3 import cross_arrays
from .schema import _SMALL

# ----------------------------------------------------------------------------------------------------------
# Vanishing points


class _VP:
    """A set's vanishing point at one focal length (unit-noise scale): the set, the intersection mt (3-tuple)
    with covariance ct (its six symmetric entries) and chi2 = sum (m, n)^2 / (m, V m). ``m`` (3,) and
    ``cov`` (3, 3) are the same as numpy arrays, made when first asked for. A vanishing point computed in
    plain floats may leave chi2 to be summed when first asked for, from its ``lines`` (the f-loop needs it
    at every pass only when the noise is estimated); one computed with others by the vectorised
    intersection takes it from their ``_SetsChi2`` (``lines`` then). ``move``: see intersection_small."""

    __slots__ = ("set", "f", "mt", "ct", "move", "_chi2", "_lines", "_m", "_cov", "_index")

    def __init__(self, ls, f, mt, ct, chi2, lines=None, move=0.0, index=0):
        self.set = ls
        self.f = f
        self.mt = mt
        self.ct = ct
        # The squared Mahalanobis length (unit noise) of the last weight refresh's step (intersection.py).
        self.move = move
        self._chi2 = chi2
        self._lines = lines
        self._m = None
        self._cov = None
        self._index = index

    @property
    def chi2(self):
        if self._chi2 is None:
            lines = self._lines
            if isinstance(lines, _SetsChi2):
                self._chi2 = float(lines.values()[self._index])
            else:
                self._chi2 = intersection_chi2(lines, self.mt)
        return self._chi2

    @property
    def m(self):
        if self._m is None:
            self._m = np.array(self.mt)
        return self._m

    @property
    def cov(self):
        if self._cov is None:
            self._cov = np.array(vec3.sym(self.ct))
        return self._cov


class _SetsChi2:
    """chi2 = sum (m, n)^2 / (m, V[n] m) of each set of a vectorised intersection, computed when first
    asked for, as batched_intersections computes it (the same operations, so the same values): with the
    noise known, the f-loop and the first vanishing points of a three-set solve never need it.
    n, a, b (N, 3): the lines and the factors of V[n] = a a^T + b b^T; group (N,); G (count, N) its
    indicator matrix; m (count, 3) the vanishing points."""

    def __init__(self, n, a, b, group, G, m):
        self.args = (n, a, b, group, G, m.copy())
        self._values = None

    def values(self):
        if self._values is None:
            n, a, b, group, G, m = self.args
            mg = m.take(group, axis=0)
            r2 = vec3.dot_rows(n, mg)
            r2 *= r2
            d = vec3.sum3(np.stack((a, b)) * mg)
            d *= d
            q = d[0] + d[1]
            self._values = G @ (r2 / np.maximum(q, 1e-300))
            self.args = None
        return self._values


_GEOMETRY = ("centroid", "direction", "count", "second_moment", "eps", "angular")


class _Batch:
    """All lines of some sets, concatenated once per solve (the f-loop re-evaluates them many times). The
    numpy arrays are made when first needed: a small problem in plain floats needs none of them."""

    def __init__(self, sets):
        self.sets = sets
        counts = [len(ls) for ls in sets]
        self.small = sum(counts) <= _SMALL
        self.bounds = [0]
        for c in counts:
            self.bounds.append(self.bounds[-1] + c)
        self._geometry = None
        self._group = None
        self._onehot = None
        self._pp = None
        self._bundle = None
        self._constants_pp = None
        self._constants = None
        self._lines_key = None
        self._lines = None
        self._starts = {}

    def angular_changed(self):
        """Take the sets' new angular variances (line_solve: the angular term adopted): the geometry's last
        entry and the bundle's weights follow them, the rest (the lines' N-vectors at any f, the
        unweighted starts) does not depend on them and is kept."""
        if self._geometry is not None:
            self._geometry[5] = np.concatenate([ls.angular for ls in self.sets])
            if self._bundle is not None:
                self._bundle = self._bundle.with_angular(self._geometry[5])
        self._constants = self._constants_pp = None
        self._lines_key = self._lines = None

    def uniform_start(self, pp, f, n):
        """(n n^T (N, 9) of each line, the vanishing points (count, 3) of the unweighted moment matrices)
        of the lines n (N, 3) at principal point pp (the array) and focal length f: where Prop. 1's weights
        start (batched_intersections without ``initial``), kept for the next solve at the same f."""
        key = (f, id(pp))
        hit = self._starts.get(key)
        if hit is None or hit[0] is not pp:
            nn = (n[:, :, None] * n[:, None, :]).reshape(-1, 9)
            start = np.linalg.eigh((self.onehot @ nn).reshape(len(self.sets), 3, 3))[1][:, :, 0]
            if len(self._starts) >= 4:
                self._starts.clear()
            hit = self._starts[key] = (pp, nn, start)
        return hit[1], hit[2]

    @property
    def geometry(self):
        if self._geometry is None:
            self._geometry = [np.concatenate([getattr(ls, k) for ls in self.sets]) for k in _GEOMETRY]
        return self._geometry

    @property
    def group(self):
        if self._group is None:
            self._group = np.concatenate([np.full(len(ls), i) for i, ls in enumerate(self.sets)])
        return self._group

    @property
    def onehot(self):
        if self._onehot is None:
            N = self.bounds[-1]
            self._onehot = np.zeros((len(self.sets), N))
            self._onehot[self.group, np.arange(N)] = 1.0
        return self._onehot

    def bundle(self, pp):
        if pp is not self._pp:
            self._pp = pp
            self._bundle = LineBundle(*self.geometry[:5], pp, self.geometry[5])
        return self._bundle

    def _line_constants(self, pp):
        """Per set, the f-independent constants of LineBundle for each line, in plain floats: (t_x, t_y,
        kappa, kappa^2, c . t, sqrt(wa0), sqrt(wb0)) with c the centroid from the principal point."""
        if self._constants is None or self._constants_pp is not pp:
            cx0, cy0 = float(pp[0]), float(pp[1])
            out = []
            for ls in self.sets:
                rows = []
                for (gx, gy), (tx, ty), k, s2, e, ang in zip(
                    ls.rows("centroid"),
                    ls.rows("direction"),
                    ls.rows("count"),
                    ls.rows("second_moment"),
                    ls.rows("eps"),
                    ls.rows("angular"),
                    strict=True,
                ):
                    cx, cy = gx - cx0, gy - cy0
                    kap = cx * ty - cy * tx
                    half_eps2 = 0.5 * e**2
                    rows.append(
                        (
                            tx,
                            ty,
                            kap,
                            kap**2,
                            cx * tx + cy * ty,
                            math.sqrt(half_eps2 / k),
                            math.sqrt(half_eps2 / s2 + ang),
                        )
                    )
                out.append(rows)
            self._constants, self._constants_pp = out, pp
        return self._constants

    def lines_at(self, pp, f):
        """Per set, the lines at focal length f as 9-tuples (n, a, b) with V[n] = a a^T + b b^T (the algebra
        of LineBundle.at in plain floats). The last f's lines are kept: the f-loop may refresh the weights
        twice at one f."""
        if self._lines_key is not None and self._lines_key[0] is pp and self._lines_key[1] == f:
            return self._lines
        out = []
        sqrt = math.sqrt
        ff = f * f
        nf = -f
        for consts in self._line_constants(pp):
            rows = []
            append = rows.append
            for tx, ty, kap, k2, ct, ra, rb in consts:
                inv = 1.0 / sqrt(ff + k2)
                # b_raw = (-f t_x, -f t_y, c . t), and n = (-f t_y, f t_x, kappa) / |.| shares its products.
                bx, by = nf * tx, nf * ty
                n1, n2, n3 = by * inv, -bx * inv, kap * inv
                sa = ra * inv
                sb = rb * inv
                bn = bx * n1 + by * n2 + ct * n3
                append(
                    (
                        n1,
                        n2,
                        n3,
                        n3 * n1 * sa,
                        n3 * n2 * sa,
                        (n3 * n3 - 1.0) * sa,
                        (bx - bn * n1) * sb,
                        (by - bn * n2) * sb,
                        (ct - bn * n3) * sb,
                    )
                )
            out.append(rows)
        self._lines_key, self._lines = (pp, f), out
        return out


def _batch(sets):
    key = tuple([ls.name for ls in sets])
    cache = sets[0].batches
    if key not in cache:
        cache[key] = _Batch(sets)
    return cache[key]


def _set_angular(sets, ratio):
    """Give every line of the sets the angular variance ``ratio`` (radians^2 at the noise scale of eps,
    noise.py) and bring the sets' batches up to date with it."""
    for ls in sets:
        ls.angular = np.full(len(ls), ratio)
    for ls in sets:
        for bt in ls.batches.values():
            bt.angular_changed()


def _collinear_error(name):
    return CalibrationError(
        f"The lines of the {name} set all lie on one line in the image, so they have no single "
        "vanishing point; mark lines on distinct edges."
    )


def _vanishing_points(sets, pp, f, weighting, initial=None, iterations=3, near=False):
    """Vanishing points of several sets at focal length f: in plain floats for a few lines with optimal
    weights, else vectorised over all their lines. ``near``: see intersection_small (plain floats only)."""
    bt = _batch(sets)
    optimal = weighting == "optimal"
    if bt.small and optimal:
        out = []
        for i, rows in enumerate(bt.lines_at(pp, f)):
            try:
                start = None if initial is None else initial[i]
                mt, ct, _, move = intersection_small(
                    rows, start, iterations, want_chi2=False, want_move=True, near=near
                )
            except CalibrationError as err:
                raise _collinear_error(sets[i].name) from err
            out.append(_VP(sets[i], f, mt, ct, None, rows, move))
        return out
    bundle = bt.bundle(pp)
    n, a, b = bundle.parts(f)
    # V[n] = wa0 a a^T + wb0 b b^T is only ever used as a quadratic form: pass its factors.
    ra, rb = bundle.factor_scales()
    a = a * ra[:, None]
    b = b * rb[:, None]
    nn = None
    if optimal and initial is None and iterations > 0:
        # Prop. 1's weights start from the unweighted solution, the same for every weighting of these
        # lines (the solve again with the angular term starts where the first did).
        nn, initial = bt.uniform_start(pp, f, n)
    try:
        m, cov, _, _, _, _, move = batched_intersections(
            n,
            None,
            bt.group,
            len(sets),
            weighting=weighting,
            iterations=iterations,
            initial=None if (initial is None or not optimal) else np.asarray(initial),
            onehot=None if bt.small else bt.onehot,
            factors=(a, b),
            want_move=True,
            want_residual=False,
            want_chi2=False,
            products=nn,
        )
    except CalibrationError as err:
        raise _collinear_error(sets[getattr(err, "set_index", 0)].name) from err
    chi2 = _SetsChi2(n, a, b, bt.group, bt.onehot, m)
    out = []
    for i, ls in enumerate(sets):
        c = cov[i]
        (c11, c12, c13), (_, c22, c23), (_, _, c33) = c.tolist()
        vp = _VP(ls, f, tuple(m[i].tolist()), (c11, c12, c13, c22, c23, c33), None, chi2, float(move[i]), i)
        vp._m = m[i]
        vp._cov = c
        out.append(vp)
    return out


def _endpoint_rays(ls, pp, f):
    """Unnormalised viewing rays (N, 2, 3) of the segment endpoints, (x - cx, y - cy, f), cached per set."""
    key = (float(pp[0]), float(pp[1]), float(f))
    if ls.rays_key != key:
        E = ls.ends.reshape(-1, 2, 2)
        rays = np.empty((len(ls), 2, 3))
        rays[:, :, :2] = E - pp
        rays[:, :, 2] = f
        ls.rays, ls.rays_key = rays, key
    return ls.rays


def _drawn_sign(vp, pp, f):
    """+1 or -1 so that the set's lines are drawn towards sign * m (p1 -> p2, the vote of each line weighted
    by its angular length), and the indices (a list) of the lines drawn against that direction."""
    ls = vp.set
    if len(ls) <= _SMALL:
        cx, cy = float(pp[0]), float(pp[1])
        m1, m2, m3 = vp.mt
        ff = f * f
        proj = []
        for x1, y1, x2, y2 in ls.rows("ends"):
            ax, ay, bx, by = x1 - cx, y1 - cy, x2 - cx, y2 - cy
            k1 = 1.0 / math.sqrt(ax * ax + ay * ay + ff)
            k2 = 1.0 / math.sqrt(bx * bx + by * by + ff)
            proj.append((bx * k2 - ax * k1) * m1 + (by * k2 - ay * k1) * m2 + (f * k2 - f * k1) * m3)
        sign = 1.0 if sum(proj) >= 0 else -1.0
        return sign, [i for i, p in enumerate(proj) if p * sign < 0]
    rays = _endpoint_rays(ls, pp, f)
    unit = rays / np.sqrt(vec3.dot_rows(rays, rays))[:, :, None]
    proj = (unit[:, 1] - unit[:, 0]) @ vp.m
    sign = 1.0 if proj.sum() >= 0 else -1.0
    return sign, np.nonzero(proj * sign < 0)[0].tolist()


def _up_sign(vp, pp, f):
    """+1 or -1 so that sign * m points up in the image along the set's lines.

    At a line's centroid c (pixels from the principal point) the image of the direction d = (d_xy, d_z)
    moves along f d_xy - c d_z (up to a positive factor: the point is in front of the camera), which does
    not depend on the tentative f. Each line votes with the upward component of that unit direction,
    weighted by its length, so a few lines near a vanishing point inside the image cannot outvote the rest.
    """
    ls = vp.set
    cx, cy = float(pp[0]), float(pp[1])
    d1, d2, d3 = vp.mt
    if len(ls) > _SMALL:
        c = ls.centroid - pp
        v = f * vp.m[:2] - c * d3
        norm = np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-300)
        E = ls.ends
        length = np.hypot(E[:, 2] - E[:, 0], E[:, 3] - E[:, 1])
        return 1.0 if -float((length * v[:, 1] / norm).sum()) >= 0 else -1.0
    vote = 0.0
    for (gx, gy), (x1, y1, x2, y2) in zip(ls.rows("centroid"), ls.rows("ends"), strict=True):
        vx = f * d1 - (gx - cx) * d3
        vy = f * d2 - (gy - cy) * d3
        norm = max(math.hypot(vx, vy), 1e-300)
        vote -= math.hypot(x2 - x1, y2 - y1) * vy / norm
    return 1.0 if vote >= 0 else -1.0


def _sign_roles(names, mapping):
    """The rule of docs/problem-schema.md "Axis signs": (drawn, vertical, remaining) set names. The set of
    scene axis Z (if any) is vertical and points up in the image; the first other set takes its sign from
    the drawing direction; the remaining set (if any) completes a right-handed frame."""
    vertical = next((n for n in names if mapping[n][0] == 2), None)
    drawn = next(n for n in names if n != vertical)
    rest = [n for n in names if n not in (drawn, vertical)]
    return drawn, vertical, (rest[0] if rest else None)


def _default_signs(vps, mapping, pp, f, origin_px=None):
    """Default sign (+1 or -1, before the user's ``axes`` signs) of each set's vanishing point m (3,) at
    focal length f, and the lines of the drawn set drawn against its direction.

    Three sets: the remaining set's sign makes the frame right-handed. Two sets X and Y: Z = X x Y must point
    to the camera's side of the X-Y plane through the origin (h_z > 0, Eq. 5: h_z = -r0 (e3, m_origin)), i.e.
    (e3, m_origin) < 0; the sign of that product is which side of the horizon the origin pixel lies on, so
    it does not depend on f. When the origin is on the horizon itself, Z points up in the image instead.
    Returns (signs {name: +-1}, against {drawn name: (sign, indices)}).
    """
    by = {vp.set.name: vp for vp in vps}
    drawn, vertical, remaining = _sign_roles(list(by), mapping)
    signs = {}
    sg, ag = _drawn_sign(by[drawn], pp, f)
    signs[drawn] = sg
    if vertical is not None:
        signs[vertical] = _up_sign(by[vertical], pp, f)
    if remaining is not None:
        d = {name: vec3.scale(signs.get(name, 1.0), by[name].mt) for name in by}
        axis_of = {mapping[name][0]: name for name in by}
        if vertical is not None:
            det = vec3.dot(d[axis_of[0]], vec3.cross(d[axis_of[1]], d[axis_of[2]]))
            signs[remaining] = 1.0 if det >= 0 else -1.0
        else:
            n = vec3.cross(d[axis_of[0]], d[axis_of[1]])
            ray = (float(origin_px[0]) - float(pp[0]), float(origin_px[1]) - float(pp[1]), f)
            side = vec3.dot(n, ray)
            if abs(side) > 1e-12 * math.sqrt(vec3.dot(n, n) * vec3.dot(ray, ray)):
                signs[remaining] = 1.0 if side < 0 else -1.0
            else:
                signs[remaining] = 1.0 if n[1] <= 0 else -1.0
    return signs, {drawn: (sg, ag)}


def _rms_residual_px(vp, pp, f):
    """RMS distance (pixels) of the segment endpoints from the lines joining each segment's centroid to the
    vanishing point m: how far the marks are from passing exactly through the vanishing point."""
    # The line through the midpoint ray and m, as (A, B, C/f) up to scale; the distance of (x, y) from it
    # is |n . (x, y, f)| / |(A, B)|.
    ls = vp.set
    if len(ls) <= _SMALL:
        cx, cy = float(pp[0]), float(pp[1])
        m1, m2, m3 = vp.mt
        total = 0.0
        for x1, y1, x2, y2 in ls.rows("ends"):
            ax, ay, bx, by = x1 - cx, y1 - cy, x2 - cx, y2 - cy
            gx, gy = 0.5 * (ax + bx), 0.5 * (ay + by)
            n1, n2, n3 = gy * m3 - f * m2, f * m1 - gx * m3, gx * m2 - gy * m1
            inv = 1.0 / max(math.hypot(n1, n2), 1e-300)
            da = (n1 * ax + n2 * ay + n3 * f) * inv
            db = (n1 * bx + n2 * by + n3 * f) * inv
            total += da * da + db * db
        return math.sqrt(total / (2 * len(ls)))
    rays = _endpoint_rays(ls, pp, f)
    nc = cross_arrays(0.5 * (rays[:, 0] + rays[:, 1]), vp.m)
    norm = np.maximum(np.hypot(nc[:, 0], nc[:, 1]), 1e-300)
    d = np.abs(vec3.dot_rows(nc[:, None, :], rays)) / norm[:, None]
    return float(np.sqrt((d * d).mean()))


def _at_infinity_z(vp, scale2):
    """|m3| in units of its standard deviation: below ~2 the vanishing point may lie beyond infinity."""
    s = math.sqrt(max(scale2 * vp.ct[5], 0.0))
    return abs(vp.mt[2]) / s if s > 0 else math.inf


def _undetermined_message(name):
    return (
        f"The focal length is undetermined because the {name} lines are (nearly) parallel in the image, "
        "so their vanishing point is at infinity; give the focal length (focal_px), or take the photo "
        f"with the camera turned so that the {name} lines converge."
    )


def _not_orthogonal_message(a, b):
    return (
        f"The {a} and {b} lines meet at vanishing points that are not orthogonal for any focal length; "
        f"check that the {a} lines and the {b} lines are perpendicular in the scene and that the lines "
        "of each set are parallel in the scene."
    )


def _check_distinct_vps(a, b):
    if vec3.norm(vec3.cross(a.mt, b.mt)) < 1e-9:
        raise CalibrationError(
            f"All lines of the {a.set.name} and {b.set.name} sets pass through one point, so they cannot "
            "show two perpendicular directions; mark each set on edges that run in its own direction."
        )
