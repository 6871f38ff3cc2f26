"""The visible surface of a rendered frame: per hit pixel its point, normal, material and texture coordinates.

A leaf module (numpy and the ray caster's hit record): :mod:`.render` shades a :class:`Surface`
and :mod:`.texture` colours it, and both import it from here.
"""

from __future__ import annotations

import numpy as np

from . import raycast
from .scene import Scene


class Surface:
    """Per-pixel geometry of the visible points (flattened over hit pixels).

    ``hits`` from the mesh engine (:class:`~.embree_cast.MeshHits`) carry the normals of mesh parts; the
    analytic primitives' normals are computed here from the hit points either way.

    Attributes:
        index: ``(N,)`` flat pixel indices; p: ``(N, 3)`` world points; n: ``(N, 3)`` unit normals;
        prim: ``(N,)`` primitive ids; material: ``(N,)`` material codes (-1 = ground);
        uv: ``(N, 2)`` surface texture coordinates in metres; depth_m: ``(N,)`` distance along the ray.
    """

    def __init__(self, scene: Scene, geometry, hits: raycast.Hits, origin: np.ndarray, dirs: np.ndarray):
        flat_prim = hits.prim.ravel()
        self.index = np.nonzero(flat_prim != raycast.SKY_ID)[0]
        self.prim = flat_prim[self.index]
        t = hits.t.ravel()[self.index]
        d = dirs.reshape(-1, 3)[self.index]
        self.depth_m = t
        self.view = d * (np.float32(-1.0) / np.sqrt(np.einsum("ij,ij->i", d, d)))[:, None]
        self.p = origin.astype(np.float32)[None, :] + t[:, None] * d
        n = np.zeros_like(self.p)
        n[:, 2] = 1.0
        self.material = np.full(len(self.prim), -1, dtype=np.int16)
        objects = self.prim >= 0
        self.material[objects] = scene.material[self.prim[objects]]
        n_box, n_cyl, n_ell = len(geometry.box_lo), len(geometry.cyl), len(geometry.ell_c)
        # boxes: the face is the slab whose plane the point lies closest to
        sel = np.nonzero((self.prim >= 0) & (self.prim < n_box))[0]
        if len(sel):
            lo = geometry.box_lo.astype(np.float32)[self.prim[sel]]
            hi = geometry.box_hi.astype(np.float32)[self.prim[sel]]
            p = self.p[sel]
            d_lo, d_hi = np.abs(p - lo), np.abs(p - hi)
            dist = np.minimum(d_lo, d_hi)
            axis = np.argmin(dist, axis=1)
            sign = np.where(d_lo[np.arange(len(sel)), axis] < d_hi[np.arange(len(sel)), axis], -1.0, 1.0)
            nb = np.zeros((len(sel), 3), dtype=np.float32)
            nb[np.arange(len(sel)), axis] = sign
            n[sel] = nb
        sel = np.nonzero((self.prim >= n_box) & (self.prim < n_box + n_cyl))[0]
        if len(sel):
            c = geometry.cyl[self.prim[sel] - n_box]
            radial = self.p[sel, :2] - c[:, :2]
            n[sel, :2] = radial / np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-6)
            n[sel, 2] = 0.0
        sel = np.nonzero((self.prim >= n_box + n_cyl) & (self.prim < n_box + n_cyl + n_ell))[0]
        if len(sel):
            k = self.prim[sel] - n_box - n_cyl
            g = (self.p[sel] - geometry.ell_c[k]) / geometry.ell_r[k] ** 2
            n[sel] = g / np.linalg.norm(g, axis=1, keepdims=True)
        sel = np.nonzero(self.prim >= n_box + n_cyl + n_ell)[0]
        if len(sel):  # mesh parts: the mesh engine's interpolated normals (embree_cast.MeshHits)
            n[sel] = hits.normals_at(self.index[sel])
        self.n = n
        # texture coordinates: the two world axes across the surface
        ax = np.argmax(np.abs(n), axis=1)
        u = np.where(ax == 0, self.p[:, 1], self.p[:, 0])
        v = np.where(ax == 2, self.p[:, 1], self.p[:, 2])
        self.uv = np.stack([u, v], axis=1)
        self.normal_axis = ax
        # pixel footprint on the surface (metres), for filtering textures: ray length times the angle
        # between neighbouring pixel rays, widened towards grazing view (geometric mean of the
        # footprint's two axes, so a road seen at a low angle is neither sparkling nor over-blurred)
        h, w = dirs.shape[:2]
        r, c = h // 2, w // 2
        a = dirs[r, c].astype(np.float64)
        b = dirs[r, c + 1].astype(np.float64) if w > 1 else dirs[min(r + 1, h - 1), c].astype(np.float64)
        pixel_rad = float(np.linalg.norm(a / np.linalg.norm(a) - b / np.linalg.norm(b))) or 1e-3
        length = t * np.sqrt(np.einsum("ij,ij->i", d, d))
        cos_v = np.clip(np.abs(np.einsum("ij,ij->i", n, self.view)), 0.02, 1.0)
        self.footprint_m = (length * np.float32(pixel_rad) / np.sqrt(cos_v)).astype(np.float32)
