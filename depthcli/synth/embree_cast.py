"""Ray casting against triangle meshes on Embree (Intel's ray tracing kernels, through ``embreex``).

The mesh engine of ``depthmt synth --geometry mesh``: the same scene the analytic caster
(:mod:`.raycast`) sees, plus mesh parts (cars with wheels and glass, leaf clusters, people),
as triangles in one bounding volume hierarchy. Camera, LiDAR and shadow rays all go through it.
The ground stays the analytic plane ``Z = 0``, exactly as in :mod:`.raycast`.

Embree is optional (``pip install 'depthmt[mesh]'``) and imported only when a mesh world is built.
It was chosen over Open3D's ``RaycastingScene`` because it is Intel's maintained production ray
tracer, its BVH builds and traversals are deterministic, it is multi-threaded, and its Python
wheel is small, where Open3D is a dependency of more than 100 MB.
"""

from __future__ import annotations

import numpy as np

from ..errors import DepthmtError
from . import meshes
from .raycast import GROUND_ID, MAX_GROUND_T, MIN_T, SKY_ID, Hits, _safe_inverse

MISSING = "--geometry mesh needs Embree (the embreex package): pip install 'depthmt[mesh]'"
_NO_HIT = 1e30  #: embree reports a miss as tfar ~1e37; anything above this is none


def _embree():
    """``(rtcore_scene, TriangleMesh)`` of embreex, or a one-line :class:`DepthmtError` naming the fix."""
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError:
        raise DepthmtError(MISSING) from None
    return rtcore_scene, TriangleMesh


def require() -> None:
    """Raise :class:`DepthmtError` (one line: how to install it) when Embree cannot be imported."""
    _embree()


def _ground_rays(origin: np.ndarray, dirs: np.ndarray, max_ground_t: float):
    """``(origins, dirs, t_ground, ground)`` of ``H x W`` rays, flat: float32 ``(N, 3)`` origins and
    directions, each ray's ``t`` to the ground plane and whether it reaches it within ``max_ground_t``.

    In the very arithmetic of :func:`.raycast.cast` (objects win only when strictly nearer); rays
    stop there, which also spares Embree the traversal of everything behind it.
    """
    origin = np.asarray(origin, dtype=np.float64)
    d = np.ascontiguousarray(dirs.reshape(-1, 3), dtype=np.float32)
    o = np.broadcast_to(origin.astype(np.float32), d.shape)
    dz = d[:, 2]
    with np.errstate(divide="ignore"):
        t_ground = (-origin[2] * _safe_inverse(dz)).astype(np.float32)
    return o, d, t_ground, (dz < 0) & (t_ground > MIN_T) & (t_ground < max_ground_t)


class MeshHits(Hits):
    """:class:`~.raycast.Hits` plus ``n``: ``H x W x 3`` float32 unit normals facing the ray origin
    (interpolated vertex normals; ``(0, 0, 1)`` on the ground, 0 for sky), computed on first use;
    :meth:`normals_at` gives those of some rays only."""

    def __init__(self, shape: tuple):
        super().__init__(shape)
        self._n = None
        self._from = np.full(shape[0] * shape[1], -1, dtype=np.int8)  # per ray: 0 static, 1 moving, -1 neither
        self._records = ()  # (static bvh, its hit record), (moving bvh, its record, the rays it was cast for)
        self._dirs = None

    def normals_at(self, rays: np.ndarray) -> np.ndarray:
        """``(K, 3)`` normals at flat ray indices ``rays`` (0 where a ray hit no triangle)."""
        out = np.zeros((len(rays), 3), dtype=np.float32)
        src = self._from[rays]
        for code, record in enumerate(self._records):
            mine = np.nonzero(src == code)[0]
            if len(mine) == 0:
                continue
            bvh, hit = record[0], record[1]
            q = rays[mine]
            rows = q if code == 0 else np.searchsorted(record[2], q)
            out[mine] = bvh.normal(hit, rows, self._dirs[q])
        return out

    @property
    def n(self) -> np.ndarray:
        if self._n is None:
            n = np.zeros(self.t.shape + (3,), dtype=np.float32)
            flat = n.reshape(-1, 3)
            flat[self.prim.reshape(-1) == GROUND_ID] = (0.0, 0.0, 1.0)
            rays = np.nonzero(self._from >= 0)[0]
            flat[rays] = self.normals_at(rays)
            self._n = n
        return self._n


class _Bvh:
    """One Embree scene over a triangle soup whose triangles carry primitive ids and vertex normals."""

    def __init__(self, triangles: np.ndarray, normals: np.ndarray, prim: np.ndarray):
        self.normals, self.prim = normals, prim.astype(np.int32)
        self.scene = None
        if len(triangles):
            rtcore_scene, triangle_mesh = _embree()
            self.scene = rtcore_scene.EmbreeScene()
            triangle_mesh(self.scene, np.ascontiguousarray(triangles, dtype=np.float32))

    def intersect(self, origins: np.ndarray, dirs: np.ndarray, tfar: np.ndarray | None = None) -> dict:
        """Nearest hit of rays ``(N, 3)``: ``t`` (N,) float32 (inf = none), ``tri`` (N,) (-1 = none), ``u``, ``v``, ``Ng``."""
        n = len(dirs)
        if self.scene is None or n == 0:
            return {"t": np.full(n, np.inf, np.float32), "tri": np.full(n, -1, np.int64)}
        out = self.scene.run(np.ascontiguousarray(origins, dtype=np.float32), np.ascontiguousarray(dirs, dtype=np.float32),
                             dists=None if tfar is None else np.array(tfar, dtype=np.float32), output=1)
        tri = out["primID"]
        t = out["tfar"]
        miss = (tri < 0) | (t >= _NO_HIT)
        t[miss], tri[miss] = np.inf, -1
        return {"t": t, "tri": tri, "u": out["u"], "v": out["v"], "Ng": out["Ng"]}

    def distance(self, origins: np.ndarray, dirs: np.ndarray, tfar: np.ndarray) -> np.ndarray:
        """``(N,)`` float32: the nearest hit's ``t`` of rays ``(N, 3)``, or ``tfar`` where none is nearer (no hit record)."""
        if self.scene is None or len(dirs) == 0:
            return np.array(tfar, dtype=np.float32)
        return self.scene.run(np.ascontiguousarray(origins, dtype=np.float32), np.ascontiguousarray(dirs, dtype=np.float32),
                              dists=np.array(tfar, dtype=np.float32), query="DISTANCE")

    def normal(self, hit: dict, index: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """``(K, 3)`` unit normals at hits ``index`` (rays ``dirs (K, 3)``), turned towards the ray origin."""
        tri = hit["tri"][index]
        u, v = hit["u"][index, None], hit["v"][index, None]
        nv = self.normals[tri]
        n = (1 - u - v) * nv[:, 0] + u * nv[:, 1] + v * nv[:, 2]
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), np.float32(1e-12))
        back = np.einsum("ij,ij->i", hit["Ng"][index], dirs) > 0  # seen from behind: a thin sheet's far side
        n[back] = -n[back]
        return n.astype(np.float32)


class MeshWorld:
    """A scene's geometry as triangles on Embree: the static part's BVH is built once, the moving
    part's (driving cars, cyclists) per frame by :meth:`frame`.

    Args:
        geometry: the scene's frame-0 :class:`~.geometry.Geometry` (analytic primitives are tessellated).
        speed_mpf: ``(B + M,)`` X speed of each box then each mesh part, metres per frame (None: all static).
        cylinder_segments, sphere_subdivisions: tessellation of the analytic curved primitives.
    """

    def __init__(self, geometry, speed_mpf: np.ndarray | None = None,
                 cylinder_segments: int = meshes.CYLINDER_SEGMENTS, sphere_subdivisions: int = meshes.SPHERE_SUBDIVISIONS):
        n_box = len(geometry.box_lo)
        speed = np.zeros(n_box + geometry.n_mesh_parts) if speed_mpf is None else np.asarray(speed_mpf)
        self.resolution = (cylinder_segments, sphere_subdivisions)
        self.moving_boxes = np.nonzero(speed[:n_box] != 0)[0]
        moving_part = speed[n_box:] != 0
        self.moving_tris = moving_part[geometry.mesh_part] if geometry.n_mesh_parts else np.zeros(0, dtype=bool)
        static = np.setdiff1d(np.arange(geometry.n_analytic), self.moving_boxes)
        t, n, p = meshes.tessellate(geometry, static, *self.resolution)
        keep = ~self.moving_tris
        self.static = _Bvh(np.concatenate([t, geometry.mesh_tri[keep]]), np.concatenate([n, geometry.mesh_nrm[keep]]),
                           np.concatenate([p, geometry.n_analytic + geometry.mesh_part[keep]]))
        self.n_triangles = len(self.static.prim)

    def frame(self, geometry) -> "FrameWorld":
        """The world at one frame: ``geometry`` is that frame's (moving primitives shifted)."""
        t, n, p = meshes.tessellate(geometry, self.moving_boxes, *self.resolution)
        m = self.moving_tris
        tris = np.concatenate([t, geometry.mesh_tri[m]])
        moving = _Bvh(tris, np.concatenate([n, geometry.mesh_nrm[m]]),
                      np.concatenate([p, geometry.n_analytic + geometry.mesh_part[m]]))
        # the moving triangles' AABBs, so only the rays that can reach them are cast against them
        boxes = [(geometry.box_lo[k], geometry.box_hi[k]) for k in self.moving_boxes]
        parts = geometry.mesh_part[m]
        for part in np.unique(parts):
            v = geometry.mesh_tri[m][parts == part].reshape(-1, 3)
            boxes.append((v.min(axis=0).astype(np.float64), v.max(axis=0).astype(np.float64)))
        return FrameWorld(self.static, moving, boxes)


class FrameWorld:
    """The triangles of one frame; :meth:`cast` is the mesh counterpart of :func:`.raycast.cast`."""

    def __init__(self, static: _Bvh, moving: _Bvh, moving_boxes: list):
        self.static, self.moving, self.moving_boxes = static, moving, moving_boxes

    def intersect(self, origins: np.ndarray, dirs: np.ndarray, tfar: np.ndarray | None = None) -> tuple:
        """Nearest mesh hit of rays ``(N, 3)`` (no ground): ``(t (N,) float32, inf = none; prim (N,) int32, -1 = none)``."""
        a, b = self.static.intersect(origins, dirs, tfar), self.moving.intersect(origins, dirs, tfar)
        use_b = b["t"] < a["t"]
        t = np.where(use_b, b["t"], a["t"])
        prim = np.where(a["tri"] >= 0, self.static.prim[np.maximum(a["tri"], 0)], -1)
        if self.moving.scene is not None:
            prim = np.where(use_b, self.moving.prim[np.maximum(b["tri"], 0)], prim)
        return t, prim.astype(np.int32)

    def cast(self, origin: np.ndarray, dirs: np.ndarray, bounds=None, max_ground_t: float = MAX_GROUND_T) -> MeshHits:
        """Cast ``H x W`` rays ``origin + t * dirs`` (as :func:`.raycast.cast`: ``t`` in units of ``|dir|``).

        Args:
            bounds: the sensor's :data:`.raycast.BoundsFn`; used to cast only the rays that can reach a
                moving object against the moving triangles (None: all rays).
            max_ground_t: ground hits beyond this ``t`` are left as sky.

        Returns:
            :class:`MeshHits`: ``t``, ``prim`` (``SKY_ID``, ``GROUND_ID`` or a primitive id) and normals ``n``.
        """
        h, w = dirs.shape[:2]
        o, d, t_ground, ground = _ground_rays(origin, dirs, max_ground_t)
        t_ground[~ground] = np.inf
        a = self.static.intersect(o, d, np.minimum(t_ground, np.float32(_NO_HIT)))
        t, prim = a["t"], np.where(a["tri"] >= 0, self.static.prim[a["tri"]], SKY_ID)
        rays = self._moving_rays(bounds, (h, w))
        b, moved = None, np.zeros(0, dtype=np.int64)
        if len(rays):
            b = self.moving.intersect(o[rays], d[rays], np.minimum(t[rays], t_ground[rays]))
            nearer = np.nonzero(b["t"] < t[rays])[0]
            moved = rays[nearer]
            t[moved], prim[moved] = b["t"][nearer], self.moving.prim[b["tri"][nearer]]
        obj = (t > MIN_T) & (t < t_ground)
        hits = MeshHits((h, w))
        hits.t.reshape(-1)[:] = np.where(obj, t, t_ground)
        hits.prim.reshape(-1)[:] = np.where(obj, prim, np.where(ground, GROUND_ID, SKY_ID))
        hits._from[obj] = 0
        hits._from[moved[obj[moved]]] = 1
        hits._records = ((self.static, a), (self.moving, b, rays))
        hits._dirs = d
        return hits

    def depth(self, origin: np.ndarray, dirs: np.ndarray, bounds=None, max_ground_t: float = MAX_GROUND_T) -> np.ndarray:
        """``H x W`` float32 ``t`` of :meth:`cast` (inf = sky) without the hit records: a cheaper query for a
        sensor that needs distances only (the right camera of the stereo check)."""
        h, w = dirs.shape[:2]
        o, d, t_ground, ground = _ground_rays(origin, dirs, max_ground_t)
        t = np.where(ground, t_ground, np.float32(_NO_HIT)).astype(np.float32)
        t = self.static.distance(o, d, t)
        rays = self._moving_rays(bounds, (h, w))
        if len(rays):
            t[rays] = self.moving.distance(o[rays], d[rays], t[rays])
        t[t >= _NO_HIT] = np.inf
        return t.reshape(h, w)

    def _moving_rays(self, bounds, shape: tuple) -> np.ndarray:
        """Sorted flat indices of the rays that can reach a moving object (all when ``bounds`` is None)."""
        if self.moving.scene is None:
            return np.zeros(0, dtype=np.int64)
        if bounds is None:
            return np.arange(shape[0] * shape[1])
        mask = np.zeros(shape, dtype=bool)
        for lo, hi in self.moving_boxes:
            block = bounds(lo, hi)
            if block is not None:
                r0, r1, c0, c1 = block
                mask[r0:r1, c0:c1] = True
        return np.nonzero(mask.ravel())[0]


def cast(origin: np.ndarray, dirs: np.ndarray, scene_geometry, bounds=None, max_ground_t: float = MAX_GROUND_T,
         cylinder_segments: int = meshes.CYLINDER_SEGMENTS, sphere_subdivisions: int = meshes.SPHERE_SUBDIVISIONS) -> MeshHits:
    """:func:`.raycast.cast` on Embree: tessellate ``scene_geometry`` (all of it static) and cast ``H x W`` rays.

    Builds a BVH on every call; renders keep a :class:`MeshWorld` per scene instead.

    Raises:
        DepthmtError: embreex is not installed.
    """
    world = MeshWorld(scene_geometry, None, cylinder_segments, sphere_subdivisions)
    return world.frame(scene_geometry).cast(origin, dirs, bounds, max_ground_t)
