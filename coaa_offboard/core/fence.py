"""Fences in the local NED frame: where the vehicle may fly, as the planner enforces it.

A :class:`Fence` is a set of inclusion and exclusion shapes (simple polygons and circles).
The vehicle may be where it is inside **every** inclusion shape and outside **every**
exclusion shape (PX4's own rule: ``Geofence::isInsidePolygonOrCircle`` requires every
polygon and circle to pass). With no inclusion shape, everywhere outside the exclusions is
allowed.

The signed distance of a point is the distance to the nearest fence boundary that bounds
the allowed region there, positive inside the allowed region and negative outside it: the
minimum of the signed distances to each shape (positive inside an inclusion, outside an
exclusion). Inside the allowed region this is the exact distance to the nearest boundary;
outside it is the depth of the worst violation.

For the planner a fence becomes two boolean layers over its grid
(:meth:`Fence.rasterise`): the cells whose centre is closer than ``margin_m`` to the fence
or beyond it (obstacles for the vector field, the braking envelope and A*), and the cells
whose centre is beyond the fence (never planned through). Both are computed once per grid.

Vectors are (north, east) in metres, per docs/frames.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from coaa_offboard.core.gridspec import GridSpec

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

DEFAULT_MARGIN_M = 2.0
"""Default fence margin: the planner keeps the vehicle's centre this far inside [m]."""

_CHUNK = 1 << 20
"""Largest points x edges block evaluated at once (memory bound of the distance query)."""


@dataclass(frozen=True)
class FencePolygon:
    """A simple polygon, vertices (north_m, east_m) [m], implicitly closed."""

    vertices_ne_m: tuple[tuple[float, float], ...]
    name: str = ""

    def __post_init__(self) -> None:
        if len(self.vertices_ne_m) < 3:
            raise ValueError(f"a fence polygon needs at least 3 vertices, got {self}")
        if not np.all(np.isfinite(np.asarray(self.vertices_ne_m, dtype=np.float64))):
            raise ValueError(f"fence polygon vertices must be finite, got {self}")

    @property
    def edges(self) -> tuple[FloatArray, FloatArray]:
        """Edge start and end points, each shape (k, 2) [m]."""
        a = np.asarray(self.vertices_ne_m, dtype=np.float64)
        return a, np.roll(a, -1, axis=0)


@dataclass(frozen=True)
class FenceCircle:
    """A circle: centre (north_m, east_m) [m] and radius [m]."""

    center_ne_m: tuple[float, float]
    radius_m: float
    name: str = ""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius_m) and self.radius_m > 0.0):
            raise ValueError(f"a fence circle needs a positive radius, got {self}")
        if not np.all(np.isfinite(np.asarray(self.center_ne_m, dtype=np.float64))):
            raise ValueError(f"fence circle centre must be finite, got {self}")


def _polygon_signed(poly: FencePolygon, n: FloatArray, e: FloatArray) -> FloatArray:
    """Signed distance of points to a polygon's boundary, positive inside [m]."""
    a, b = poly.edges
    out = np.empty(n.shape[0], dtype=np.float64)
    step = max(1, _CHUNK // a.shape[0])
    an, ae = a[None, :, 0], a[None, :, 1]
    dn, de = (b - a)[None, :, 0], (b - a)[None, :, 1]
    len2 = np.maximum(dn * dn + de * de, 1e-18)
    for s in range(0, n.shape[0], step):
        pn, pe = n[s : s + step, None], e[s : s + step, None]
        rn, re = pn - an, pe - ae
        t = np.clip((rn * dn + re * de) / len2, 0.0, 1.0)
        dist = np.hypot(rn - t * dn, re - t * de).min(axis=1)
        # Even-odd ray cast towards +east (the rule of mission.geo.point_in_polygon).
        bn = an + dn
        straddles = (an > pn) != (bn > pn)
        with np.errstate(divide="ignore", invalid="ignore"):
            cross_e = ae + (pn - an) * de / np.where(dn == 0.0, 1.0, dn)
        inside = (np.count_nonzero(straddles & (pe < cross_e), axis=1) % 2) == 1
        out[s : s + step] = np.where(inside, dist, -dist)
    return out


@njit(cache=True, nogil=True)
def _signed_kernel(
    n: FloatArray,
    e: FloatArray,
    edges: FloatArray,
    poly_start: NDArray[np.int64],
    poly_sign: FloatArray,
    circles: FloatArray,
    out: FloatArray,
) -> None:  # pragma: no cover (compiled; covered through Fence.signed_distances_m)
    """The fence's signed distance at each point, into ``out``: for every polygon (edges
    ``edges[poly_start[k]:poly_start[k + 1]]`` as rows n0, e0, n1, e1, sign +1 inclusion,
    -1 exclusion) and every circle (rows n, e, radius, sign), the minimum of sign times the
    signed distance (positive inside the shape). Compiled: the planner asks for a few points
    every tick, where numpy's per-call overhead dominated (1 ms a tick, measured)."""
    for p in range(n.shape[0]):
        pn = n[p]
        pe = e[p]
        best = math.inf
        for k in range(poly_sign.shape[0]):
            dmin = math.inf
            inside = False
            for q in range(poly_start[k], poly_start[k + 1]):
                an = edges[q, 0]
                ae = edges[q, 1]
                bn = edges[q, 2]
                be = edges[q, 3]
                dn = bn - an
                de = be - ae
                len2 = dn * dn + de * de
                t = 0.0
                if len2 > 0.0:
                    t = ((pn - an) * dn + (pe - ae) * de) / len2
                    t = min(1.0, max(0.0, t))
                d = math.hypot(pn - an - t * dn, pe - ae - t * de)
                dmin = min(dmin, d)
                if (an > pn) != (bn > pn) and pe < ae + (pn - an) * de / dn:
                    inside = not inside
            sd = dmin if inside else -dmin
            best = min(best, poly_sign[k] * sd)
        for c in range(circles.shape[0]):
            sd = circles[c, 2] - math.hypot(pn - circles[c, 0], pe - circles[c, 1])
            best = min(best, circles[c, 3] * sd)
        out[p] = best


def _circle_signed(circle: FenceCircle, n: FloatArray, e: FloatArray) -> FloatArray:
    """Signed distance of points to a circle, positive inside [m]."""
    cn, ce = circle.center_ne_m
    return circle.radius_m - np.hypot(n - cn, e - ce)


@dataclass(frozen=True)
class Fence:
    """Inclusion and exclusion shapes in local NED, and the margin the planner keeps.

    Parameters
    ----------
    inclusion_polygons, inclusion_circles
        The vehicle must stay inside every one of these.
    exclusion_polygons, exclusion_circles
        The vehicle must stay outside every one of these.
    margin_m
        The planner keeps the vehicle's centre at least this far inside the fence [m].
    """

    inclusion_polygons: tuple[FencePolygon, ...] = ()
    exclusion_polygons: tuple[FencePolygon, ...] = ()
    inclusion_circles: tuple[FenceCircle, ...] = ()
    exclusion_circles: tuple[FenceCircle, ...] = ()
    margin_m: float = DEFAULT_MARGIN_M
    _shapes: tuple[tuple[FencePolygon | FenceCircle, bool], ...] = field(
        init=False, repr=False, compare=False
    )
    _packed: tuple[FloatArray, NDArray[np.int64], FloatArray, FloatArray] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if not (np.isfinite(self.margin_m) and self.margin_m >= 0.0):
            raise ValueError(f"fence margin must be finite and >= 0, got {self.margin_m}")
        shapes: list[tuple[FencePolygon | FenceCircle, bool]] = []
        shapes += [(p, True) for p in self.inclusion_polygons]
        shapes += [(c, True) for c in self.inclusion_circles]
        shapes += [(p, False) for p in self.exclusion_polygons]
        shapes += [(c, False) for c in self.exclusion_circles]
        object.__setattr__(self, "_shapes", tuple(shapes))
        # Flat arrays for the compiled query.
        rows: list[FloatArray] = []
        starts = [0]
        signs: list[float] = []
        circles: list[tuple[float, float, float, float]] = []
        for shape_, inclusion in shapes:
            sign = 1.0 if inclusion else -1.0
            if isinstance(shape_, FencePolygon):
                a, b = shape_.edges
                rows.append(np.hstack([a, b]))
                starts.append(starts[-1] + a.shape[0])
                signs.append(sign)
            else:
                circles.append((*shape_.center_ne_m, shape_.radius_m, sign))
        packed = (
            np.vstack(rows) if rows else np.zeros((0, 4)),
            np.asarray(starts, dtype=np.int64),
            np.asarray(signs, dtype=np.float64),
            np.asarray(circles, dtype=np.float64).reshape(-1, 4),
        )
        object.__setattr__(self, "_packed", packed)

    @property
    def empty(self) -> bool:
        """True when the fence has no shape at all (everywhere allowed)."""
        return not self._shapes

    @property
    def shapes(self) -> tuple[tuple[FencePolygon | FenceCircle, bool], ...]:
        """Every shape with its kind (True: inclusion)."""
        return self._shapes

    # ------------------------------------------------------------------ point queries
    def signed_distances_m(self, north_m: ArrayLike, east_m: ArrayLike) -> FloatArray:
        """Signed distance to the fence, positive inside the allowed region [m].

        Parameters
        ----------
        north_m, east_m
            Points [m], any (equal) shape.

        Returns
        -------
        Array of the points' shape; +inf everywhere for an empty fence.
        """
        n_in = np.asarray(north_m, dtype=np.float64)
        shape = n_in.shape
        n = n_in.reshape(-1)
        e_in = np.asarray(east_m, dtype=np.float64)
        if e_in.shape != shape:
            e_in = np.broadcast_to(e_in, shape)
        e = e_in.reshape(-1)
        out = np.full(n.shape[0], np.inf)
        if self._shapes:
            edges, starts, signs, circles = self._packed
            _signed_kernel(
                np.ascontiguousarray(n), np.ascontiguousarray(e), edges, starts, signs, circles, out
            )
        return out.reshape(shape)

    def signed_distance_m(self, north_m: float, east_m: float) -> float:
        """Signed distance of one point to the fence, negative outside [m]."""
        if not self._shapes:
            return math.inf
        out = np.empty(1)
        edges, starts, signs, circles = self._packed
        _signed_kernel(
            np.array([float(north_m)]),
            np.array([float(east_m)]),
            edges,
            starts,
            signs,
            circles,
            out,
        )
        return float(out[0])

    def contains_points(self, north_m: ArrayLike, east_m: ArrayLike) -> BoolArray:
        """True where points are inside the allowed region (on the boundary counts)."""
        result: BoolArray = self.signed_distances_m(north_m, east_m) >= 0.0
        return result

    def contains(self, north_m: float, east_m: float) -> bool:
        """True if the point is inside every inclusion and outside every exclusion."""
        return self.signed_distance_m(north_m, east_m) >= 0.0

    def nearest_violation(
        self, north_m: float, east_m: float, margin_m: float = 0.0
    ) -> tuple[FencePolygon | FenceCircle, bool, float] | None:
        """The shape a point violates worst (closer than ``margin_m`` to it, or on its wrong
        side), with its kind (True: inclusion) and the point's signed distance to it [m];
        None when the point keeps ``margin_m`` from every shape."""
        n, e = np.array([north_m]), np.array([east_m])
        worst: tuple[FencePolygon | FenceCircle, bool, float] | None = None
        for shape_, inclusion in self._shapes:
            if isinstance(shape_, FencePolygon):
                s = float(_polygon_signed(shape_, n, e)[0])
            else:
                s = float(_circle_signed(shape_, n, e)[0])
            s = s if inclusion else -s
            if s < margin_m and (worst is None or s < worst[2]):
                worst = (shape_, inclusion, s)
        return worst

    # ------------------------------------------------------------------ grids
    def signed_distance_grid(self, spec: GridSpec, band_m: float) -> FloatArray:
        """Signed distance of every cell centre of ``spec`` [m], exact within ``band_m`` of
        a fence boundary and clamped to +-``band_m`` beyond.

        The sign comes from an exact even-odd raster fill; the exact distance is computed
        only for the cells a distance transform of the rasterised boundaries puts near one
        (boundaries beyond the grid included), so the cost grows with the grid's area and
        the fence's perimeter, not their product.
        """
        res = spec.resolution_m
        band_m = max(float(band_m), res)
        out = np.full(spec.shape, band_m, dtype=np.float64)
        if self.empty:
            return out
        inside = self._allowed_cells(spec)
        out[~inside] = -band_m
        # Cells near a boundary: distance transform of the boundary raster on a padded grid.
        pad = int(np.ceil(band_m / res)) + 2
        padded = GridSpec(
            spec.origin_n_m - pad * res,
            spec.origin_e_m - pad * res,
            res,
            spec.n_rows + 2 * pad,
            spec.n_cols + 2 * pad,
        )
        boundary = np.zeros(padded.shape, dtype=bool)
        for shape_, _ in self._shapes:
            self._mark_boundary(shape_, padded, boundary)
        if not boundary.any():
            return out
        near_cells = ndimage.distance_transform_edt(~boundary, return_distances=True)
        near = np.asarray(near_cells)[pad : pad + spec.n_rows, pad : pad + spec.n_cols]
        band = near * res <= band_m + 1.5 * res
        ii, jj = np.nonzero(band)
        if ii.size:
            n, e = spec.cell_to_world(ii, jj)
            exact = self.signed_distances_m(n, e)
            out[ii, jj] = np.clip(exact, -band_m, band_m)
        return out

    def rasterise(self, spec: GridSpec, margin_m: float) -> BoolArray:
        """Cells of ``spec`` whose centre is beyond the fence or closer than ``margin_m`` to
        it (the fence shrunk by the margin, complemented): True = blocked."""
        sd = self.signed_distance_grid(spec, max(margin_m, 0.0) + 2.0 * spec.resolution_m)
        blocked: BoolArray = sd < margin_m
        return blocked

    def layers(
        self, spec: GridSpec, thickness_m: float | None = None
    ) -> tuple[BoolArray, BoolArray]:
        """The planner's two layers over ``spec``, from one distance computation: the cells
        beyond the fence minus ``margin_m`` (with ``thickness_m``, only those less than that
        beyond the fence: a wall of that thickness along the margin, all an obstacle query
        from inside needs), and the cells beyond the fence."""
        res = spec.resolution_m
        reach = max(self.margin_m, thickness_m or 0.0) + 2.0 * res
        sd = self.signed_distance_grid(spec, reach)
        layer: BoolArray = sd < self.margin_m
        if thickness_m is not None:
            layer &= sd >= -thickness_m
        outside: BoolArray = sd < 0.0
        return layer, outside

    def _allowed_cells(self, spec: GridSpec) -> BoolArray:
        """Cell centres inside every inclusion and outside every exclusion."""
        allowed = np.ones(spec.shape, dtype=bool)
        for shape_, inclusion in self._shapes:
            if isinstance(shape_, FencePolygon):
                inside = _fill_polygon(shape_, spec)
            else:
                inside = _fill_circle(shape_, spec)
            allowed &= inside if inclusion else ~inside
        return allowed

    @staticmethod
    def _mark_boundary(
        shape_: FencePolygon | FenceCircle, spec: GridSpec, boundary: BoolArray
    ) -> None:
        """Set the cells of ``spec`` a shape's boundary passes through (sampled every
        quarter cell, clipped to the grid first)."""
        res = spec.resolution_m
        lo = np.array([spec.origin_n_m, spec.origin_e_m])
        hi = lo + res * np.array(spec.shape, dtype=np.float64)
        if isinstance(shape_, FencePolygon):
            a, b = shape_.edges
            pieces = [_clip_segment(a[k], b[k], lo, hi) for k in range(a.shape[0])]
            segments = [p for p in pieces if p is not None]
        else:
            c = np.asarray(shape_.center_ne_m, dtype=np.float64)
            r = shape_.radius_m
            if np.any(c + r < lo) or np.any(c - r > hi):
                return
            k = max(16, int(np.ceil(2.0 * np.pi * r / (0.25 * res))))
            ang = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
            pts = c[None, :] + r * np.stack([np.cos(ang), np.sin(ang)], axis=1)
            keep = np.all((pts >= lo) & (pts < hi), axis=1)
            _set_cells(spec, pts[keep], boundary)
            return
        for p0, p1 in segments:
            k = max(2, int(np.ceil(float(np.hypot(*(p1 - p0))) / (0.25 * res))) + 1)
            t = np.linspace(0.0, 1.0, k)[:, None]
            _set_cells(spec, p0[None, :] + t * (p1 - p0)[None, :], boundary)


def _set_cells(spec: GridSpec, pts: FloatArray, mask: BoolArray) -> None:
    if pts.shape[0] == 0:
        return
    i, j = spec.world_to_cell(pts[:, 0], pts[:, 1])
    ok = spec.contains(i, j)
    mask[i[ok], j[ok]] = True


def _clip_segment(
    p0: FloatArray, p1: FloatArray, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, FloatArray] | None:
    """The part of segment p0-p1 inside the box [lo, hi] (Liang-Barsky), or None."""
    d = p1 - p0
    t0, t1 = 0.0, 1.0
    for axis in range(2):
        for p, q in ((-d[axis], p0[axis] - lo[axis]), (d[axis], hi[axis] - p0[axis])):
            if p == 0.0:
                if q < 0.0:
                    return None
                continue
            t = q / p
            if p < 0.0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
            if t0 > t1:
                return None
    return p0 + t0 * d, p0 + t1 * d


def _fill_polygon(poly: FencePolygon, spec: GridSpec) -> BoolArray:
    """Cell centres inside a polygon, by an even-odd fill: every edge toggles the cells of
    each row it crosses east of the crossing; a cumulative sum along the row gives the
    parity."""
    res = spec.resolution_m
    a, b = poly.edges
    toggles = np.zeros((spec.n_rows, spec.n_cols + 1), dtype=np.int32)
    for k in range(a.shape[0]):
        (n0, e0), (n1, e1) = a[k], b[k]
        if n0 == n1:
            continue
        lo_n, hi_n = min(n0, n1), max(n0, n1)
        # Rows whose centre n_c satisfies lo_n <= n_c < hi_n ("(n0 > n_c) != (n1 > n_c)").
        i_lo = int(np.ceil((lo_n - spec.origin_n_m) / res - 0.5))
        i_hi = int(np.ceil((hi_n - spec.origin_n_m) / res - 0.5)) - 1
        i_lo, i_hi = max(i_lo, 0), min(i_hi, spec.n_rows - 1)
        if i_lo > i_hi:
            continue
        rows = np.arange(i_lo, i_hi + 1)
        n_c = spec.origin_n_m + (rows + 0.5) * res
        e_cross = e0 + (n_c - n0) * (e1 - e0) / (n1 - n0)
        # Cells whose centre lies strictly west of the crossing toggle (ray towards +east).
        j_first = np.ceil((e_cross - spec.origin_e_m) / res - 0.5).astype(np.int64)
        # Toggle the span [0, j_first): +1 at 0 and -1 at j_first, parity after cumsum.
        j_first = np.clip(j_first, 0, spec.n_cols)
        toggles[rows, 0] += 1
        np.subtract.at(toggles, (rows, j_first), 1)
    parity = np.cumsum(toggles[:, :-1], axis=1) % 2
    inside: BoolArray = parity == 1
    return inside


def _fill_circle(circle: FenceCircle, spec: GridSpec) -> BoolArray:
    """Cell centres inside (or on) a circle."""
    res = spec.resolution_m
    out = np.zeros(spec.shape, dtype=bool)
    cn, ce = circle.center_ne_m
    r = circle.radius_m
    lo_i, lo_j = spec.world_to_cell(cn - r, ce - r)
    hi_i, hi_j = spec.world_to_cell(cn + r, ce + r)
    i0, i1 = max(int(lo_i), 0), min(int(hi_i) + 1, spec.n_rows)
    j0, j1 = max(int(lo_j), 0), min(int(hi_j) + 1, spec.n_cols)
    if i0 >= i1 or j0 >= j1:
        return out
    n = spec.origin_n_m + (np.arange(i0, i1) + 0.5) * res
    e = spec.origin_e_m + (np.arange(j0, j1) + 0.5) * res
    out[i0:i1, j0:j1] = np.hypot(n[:, None] - cn, e[None, :] - ce) <= r
    return out


def fence_from_shapes(
    inclusion_polygons: Sequence[Sequence[tuple[float, float]]] = (),
    exclusion_polygons: Sequence[Sequence[tuple[float, float]]] = (),
    inclusion_circles: Sequence[tuple[tuple[float, float], float]] = (),
    exclusion_circles: Sequence[tuple[tuple[float, float], float]] = (),
    margin_m: float = DEFAULT_MARGIN_M,
) -> Fence:
    """A fence from plain coordinates (tests, benches): polygons as vertex lists, circles as
    ``((north_m, east_m), radius_m)`` [m]."""

    def polys(items: Sequence[Sequence[tuple[float, float]]]) -> tuple[FencePolygon, ...]:
        return tuple(
            FencePolygon(tuple((float(n), float(e)) for n, e in p), name=f"polygon {k}")
            for k, p in enumerate(items)
        )

    def circles(items: Sequence[tuple[tuple[float, float], float]]) -> tuple[FenceCircle, ...]:
        return tuple(
            FenceCircle((float(c[0]), float(c[1])), float(r), name=f"circle {k}")
            for k, (c, r) in enumerate(items)
        )

    return Fence(
        inclusion_polygons=polys(inclusion_polygons),
        exclusion_polygons=polys(exclusion_polygons),
        inclusion_circles=circles(inclusion_circles),
        exclusion_circles=circles(exclusion_circles),
        margin_m=margin_m,
    )
