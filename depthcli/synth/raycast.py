"""Vectorised analytic ray casting against boxes, vertical cylinders, ellipsoids and the ground.

All rays of one sensor share one origin and are laid out on a 2-D grid (camera pixels, or
LiDAR beams x azimuth steps). Every primitive is tested only against the rectangular block of
rays that can possibly reach it (its screen / angular bounding rectangle, supplied by the
sensor as a ``bounds`` callable), so the cost is proportional to the image area the scene
covers, not to ``pixels x primitives``. The same intersector serves the camera and the LiDAR.

Coordinates are world metres: X forward along the road, Y left, Z up; the ground is ``Z = 0``.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

SKY_ID = -1  #: primitive id of rays that hit nothing
GROUND_ID = -2  #: primitive id of the ground plane
MIN_T = 1e-3  #: hits closer than this along the ray are ignored (self-intersection guard)
MAX_GROUND_T = 650.0  #: ground hits farther than this count as sky (vKITTI's 655.35 m sentinel)
_TINY = 1e-9

#: ``bounds(lo (3,), hi (3,)) -> (r0, r1, c0, c1)`` ray-grid block that can see the world AABB, or None.
BoundsFn = Callable[[np.ndarray, np.ndarray], Optional[tuple]]


class Hits:
    """Nearest hit per ray: ``t`` (H x W float32, ray parameter; inf = none) and ``prim`` (H x W int32)."""

    def __init__(self, shape: tuple):
        self.t = np.full(shape, np.inf, dtype=np.float32)
        self.prim = np.full(shape, SKY_ID, dtype=np.int32)


def _safe_inverse(d: np.ndarray) -> np.ndarray:
    return (1.0 / np.where(np.abs(d) < _TINY, _TINY, d)).astype(np.float32)


def cast(origin: np.ndarray, dirs: np.ndarray, scene_geometry, bounds: BoundsFn,
         max_ground_t: float = MAX_GROUND_T) -> Hits:
    """Cast ``H x W`` rays ``origin + t * dirs`` into the scene and keep the nearest hit.

    Args:
        origin: ``(3,)`` world position of the sensor, metres.
        dirs: ``H x W x 3`` float32 world directions (need not be unit length; ``t`` is in units
            of ``|dir|``, so camera rays with unit camera-z give z-depth directly).
        scene_geometry: a :class:`depthcli.synth.geometry.Geometry` (boxes, cylinders, ellipsoids).
        bounds: maps a world AABB to the block of rays that can hit it (see :data:`BoundsFn`).
        max_ground_t: ground hits beyond this ``t`` are left as sky.

    Returns:
        :class:`Hits` with ``t`` and ``prim`` (``SKY_ID``, ``GROUND_ID`` or a primitive index).
    """
    origin = np.asarray(origin, dtype=np.float64)
    h, w = dirs.shape[:2]
    hits = Hits((h, w))
    dx, dy, dz = (np.ascontiguousarray(dirs[..., k]) for k in range(3))
    inv = [_safe_inverse(dx), _safe_inverse(dy), _safe_inverse(dz)]

    # ground plane z = 0, seen by rays going down
    with np.errstate(divide="ignore"):
        t_ground = (-origin[2] * inv[2]).astype(np.float32)
    ok = (dz < 0) & (t_ground > MIN_T) & (t_ground < max_ground_t)
    hits.t[ok] = t_ground[ok]
    hits.prim[ok] = GROUND_ID

    g = scene_geometry
    for k in range(len(g.box_lo)):
        block = bounds(g.box_lo[k], g.box_hi[k])
        if block is None:
            continue
        r0, r1, c0, c1 = block
        sl = (slice(r0, r1), slice(c0, c1))
        tmin = np.full((r1 - r0, c1 - c0), -np.inf, dtype=np.float32)
        tmax = np.full_like(tmin, np.inf)
        for axis in range(3):
            iv = inv[axis][sl]
            t1 = (np.float32(g.box_lo[k, axis] - origin[axis])) * iv
            t2 = (np.float32(g.box_hi[k, axis] - origin[axis])) * iv
            np.maximum(tmin, np.minimum(t1, t2), out=tmin)
            np.minimum(tmax, np.maximum(t1, t2), out=tmax)
        t_block = hits.t[sl]
        hit = (tmax >= tmin) & (tmin > MIN_T) & (tmin < t_block)
        t_block[hit] = tmin[hit]
        hits.prim[sl][hit] = g.box_id(k)

    for k in range(len(g.cyl)):
        cx, cy, radius, z0, z1 = g.cyl[k]
        block = bounds(np.array([cx - radius, cy - radius, z0]), np.array([cx + radius, cy + radius, z1]))
        if block is None:
            continue
        r0, r1, c0, c1 = block
        sl = (slice(r0, r1), slice(c0, c1))
        bx, by = dx[sl], dy[sl]
        ox, oy = np.float32(origin[0] - cx), np.float32(origin[1] - cy)
        a = bx * bx + by * by
        b = bx * ox + by * oy  # half of the usual b
        c = np.float32(ox * ox + oy * oy - radius * radius)
        disc = b * b - a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b - np.sqrt(disc)) / a
            z = np.float32(origin[2]) + t * dz[sl]
        t_block = hits.t[sl]
        hit = (disc > 0) & (t > MIN_T) & (z >= z0) & (z <= z1) & (t < t_block)
        t_block[hit] = t[hit]
        hits.prim[sl][hit] = g.cyl_id(k)

    for k in range(len(g.ell_c)):
        centre, radii = g.ell_c[k], g.ell_r[k]
        block = bounds(centre - radii, centre + radii)
        if block is None:
            continue
        r0, r1, c0, c1 = block
        sl = (slice(r0, r1), slice(c0, c1))
        # scale space so the ellipsoid becomes the unit sphere
        o = ((origin - centre) / radii).astype(np.float32)
        sx, sy, sz = (dx[sl] / np.float32(radii[0]), dy[sl] / np.float32(radii[1]), dz[sl] / np.float32(radii[2]))
        a = sx * sx + sy * sy + sz * sz
        b = sx * o[0] + sy * o[1] + sz * o[2]
        c = np.float32(o @ o - 1.0)
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / a
        t_block = hits.t[sl]
        hit = (disc > 0) & (t > MIN_T) & (t < t_block)
        t_block[hit] = t[hit]
        hits.prim[sl][hit] = g.ell_id(k)
    return hits


# ----------------------------------------------------------------------------- sensor bounds


_BOX_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1])


def _corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``(8, 3)`` corners of an AABB; corner i takes hi on axis k where bit k of i is set."""
    idx = np.arange(8)
    return np.stack([np.where(idx & (1 << k), hi[k], lo[k]) for k in range(3)], axis=1)


def pinhole_bounds(origin: np.ndarray, world_to_cam: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                   width: int, height: int, near_m: float = 0.05, far_m: float = np.inf) -> BoundsFn:
    """Bounds for a pinhole camera whose pixel (r, c) ray projects to ``u = c, v = r``.

    The AABB is clipped against the near plane (corners in front plus edge crossings) before
    projection, so the rectangle is exact for boxes that straddle the camera plane.

    Args:
        origin: ``(3,)`` camera centre in world metres.
        world_to_cam: ``3 x 3`` rotation world -> camera (x right, y down, z forward).
        near_m, far_m: AABBs entirely outside ``[near_m, far_m]`` in camera z are skipped.
    """
    origin = np.asarray(origin, dtype=np.float64)

    def bounds(lo, hi):
        pc = (_corners(lo, hi) - origin) @ world_to_cam.T
        z = pc[:, 2]
        if z.max() < near_m or z.min() > far_m:
            return None
        pts = pc[z >= near_m]
        if (z < near_m).any():
            a, b = pc[_BOX_EDGES[:, 0]], pc[_BOX_EDGES[:, 1]]
            za, zb = a[:, 2], b[:, 2]
            cross = (za - near_m) * (zb - near_m) < 0
            if cross.any():
                s = ((near_m - za[cross]) / (zb[cross] - za[cross]))[:, None]
                pts = np.concatenate([pts, a[cross] + s * (b[cross] - a[cross])])
        u = fx * pts[:, 0] / pts[:, 2] + cx
        v = fy * pts[:, 1] / pts[:, 2] + cy
        c0, c1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, width)
        r0, r1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())) + 1, height)
        if c0 >= c1 or r0 >= r1:
            return None
        return r0, r1, c0, c1

    return bounds


def spherical_bounds(origin: np.ndarray, world_to_sensor: np.ndarray, elevations_rad: np.ndarray,
                     azimuth0_rad: float, azimuth_step_rad: float, n_azimuth: int,
                     max_range_m: float) -> BoundsFn:
    """Bounds for a spinning LiDAR: rows are beams (elevations sorted descending), columns azimuths.

    Azimuth is measured from the sensor's x (forward) towards y (left); column j has azimuth
    ``azimuth0_rad + j * azimuth_step_rad``.
    """
    origin = np.asarray(origin, dtype=np.float64)
    neg_el = -np.asarray(elevations_rad)  # ascending, for searchsorted
    n_beams = len(neg_el)
    margin = 1e-4

    def bounds(lo, hi):
        ps = (_corners(lo, hi) - origin) @ world_to_sensor.T
        slo, shi = ps.min(axis=0), ps.max(axis=0)
        nx = np.clip(0.0, slo[0], shi[0])
        ny = np.clip(0.0, slo[1], shi[1])
        d_min = float(np.hypot(nx, ny))
        if d_min > max_range_m:
            return None
        xs = np.array([slo[0], shi[0], slo[0], shi[0]])
        ys = np.array([slo[1], slo[1], shi[1], shi[1]])
        d_max = float(np.hypot(xs, ys).max())
        el = np.arctan2([slo[2], slo[2], shi[2], shi[2]], [d_min, d_max, d_min, d_max])
        r0 = int(np.searchsorted(neg_el, -el.max() - margin, side="left"))
        r1 = int(np.searchsorted(neg_el, -el.min() + margin, side="right"))
        r0, r1 = max(r0, 0), min(r1, n_beams)
        if r0 >= r1:
            return None
        if d_min == 0.0:  # sensor inside the footprint
            c0, c1 = 0, n_azimuth
        else:
            az = np.arctan2(ys, xs)
            if az.max() - az.min() > np.pi:  # footprint straddles the backward axis
                if (xs > 0).any():
                    c0, c1 = 0, n_azimuth
                else:
                    return None
            else:
                c0 = int(np.floor((az.min() - azimuth0_rad) / azimuth_step_rad)) - 1
                c1 = int(np.ceil((az.max() - azimuth0_rad) / azimuth_step_rad)) + 2
                c0, c1 = max(c0, 0), min(c1, n_azimuth)
        if c0 >= c1:
            return None
        return r0, r1, c0, c1

    return bounds
