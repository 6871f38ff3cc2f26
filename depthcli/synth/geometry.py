"""The primitives of a synthetic street and the builder that collects them (a leaf module: numpy only).

:mod:`.scene` lays a street out with a :class:`Builder`, and :mod:`.props` adds its trees, cars and
fences to the same builder; both import it from here, so neither imports the other for its type.

Besides the analytic primitives (boxes, vertical cylinders, ellipsoids) a geometry may hold mesh
parts: triangle soups with per-vertex normals (:mod:`.meshes` builds them), each part one primitive
with its own material. Only the mesh engine (:mod:`.embree_cast`) casts against mesh parts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _no_triangles() -> np.ndarray:
    return np.zeros((0, 3, 3), dtype=np.float32)


@dataclass
class Geometry:
    """The primitives of one frame.

    Attributes:
        box_lo, box_hi: ``(B, 3)`` float64 AABB corners, metres.
        cyl: ``(C, 5)`` vertical cylinders ``(cx, cy, radius, z0, z1)``, metres.
        ell_c, ell_r: ``(E, 3)`` ellipsoid centres and semi-axes, metres.
        mesh_tri: ``(T, 3, 3)`` float32 triangles of the mesh parts (world metres, vertex-major).
        mesh_nrm: ``(T, 3, 3)`` float32 unit vertex normals of those triangles.
        mesh_part: ``(T,)`` int32 mesh part of each triangle, ``0..M-1``.
    Primitive ids: boxes ``0..B-1``, cylinders ``B..B+C-1``, ellipsoids ``B+C..B+C+E-1``, mesh parts
    ``B+C+E..B+C+E+M-1``.
    """

    box_lo: np.ndarray
    box_hi: np.ndarray
    cyl: np.ndarray
    ell_c: np.ndarray
    ell_r: np.ndarray
    mesh_tri: np.ndarray = field(default_factory=_no_triangles)
    mesh_nrm: np.ndarray = field(default_factory=_no_triangles)
    mesh_part: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32))
    n_mesh_parts: int = 0

    def box_id(self, k: int) -> int:
        return k

    def cyl_id(self, k: int) -> int:
        return len(self.box_lo) + k

    def ell_id(self, k: int) -> int:
        return len(self.box_lo) + len(self.cyl) + k

    @property
    def n_analytic(self) -> int:
        """Boxes, cylinders and ellipsoids: the mesh parts' ids start here."""
        return len(self.box_lo) + len(self.cyl) + len(self.ell_c)

    @property
    def n_prims(self) -> int:
        return self.n_analytic + self.n_mesh_parts


class Builder:
    """Collects a scene's primitives with their materials, in the order of their primitive ids.

    ``detail``: a generator for mesh shapes (cars with wheels and glass, leaf clusters, people), or
    None for the analytic scene. :mod:`.props` draws every analytic number from the scene's own
    generator in both cases and only the extra detail from ``detail``, so a street's layout is the
    same with either geometry.
    """

    def __init__(self, detail: np.random.Generator | None = None):
        self.detail = detail
        self.boxes, self.box_speed, self.cyl, self.ell = [], [], [], []
        self.box_mat, self.cyl_mat, self.ell_mat = [], [], []
        self.parts, self.part_speed, self.part_mat = [], [], []

    def box(self, lo, hi, material, colour, param=(0, 0, 0, 0), speed=0.0):
        self.boxes.append((lo, hi))
        self.box_speed.append(speed)
        self.box_mat.append((material, colour, param))

    def cylinder(self, cx, cy, radius, z0, z1, material, colour, param=(0, 0, 0, 0)):
        self.cyl.append((cx, cy, radius, z0, z1))
        self.cyl_mat.append((material, colour, param))

    def ellipsoid(self, centre, radii, material, colour, param=(0, 0, 0, 0)):
        self.ell.append((centre, radii))
        self.ell_mat.append((material, colour, param))

    def mesh(self, triangles, normals, material, colour, param=(0, 0, 0, 0), speed=0.0):
        """One mesh part: ``triangles`` and ``normals`` ``(T, 3, 3)`` (see :mod:`.meshes`), metres."""
        self.parts.append((np.asarray(triangles, dtype=np.float32), np.asarray(normals, dtype=np.float32)))
        self.part_speed.append(speed)
        self.part_mat.append((material, colour, param))

    def build(self):
        """``(Geometry, speeds (B + M,) m per frame of the boxes then the mesh parts, material (P,) int16,
        colour (P, 3), param (P, 4))``."""
        lo = np.array([b[0] for b in self.boxes], dtype=np.float64).reshape(-1, 3)
        hi = np.array([b[1] for b in self.boxes], dtype=np.float64).reshape(-1, 3)
        cyl = np.array(self.cyl, dtype=np.float64).reshape(-1, 5)
        ell_c = np.array([e[0] for e in self.ell], dtype=np.float64).reshape(-1, 3)
        ell_r = np.array([e[1] for e in self.ell], dtype=np.float64).reshape(-1, 3)
        mats = self.box_mat + self.cyl_mat + self.ell_mat + self.part_mat
        material = np.array([m[0] for m in mats], dtype=np.int16)
        colour = np.array([m[1] for m in mats], dtype=np.float32).reshape(-1, 3)
        param = np.array([m[2] for m in mats], dtype=np.float32).reshape(-1, 4)
        geometry = Geometry(lo, hi, cyl, ell_c, ell_r)
        if self.parts:
            geometry.mesh_tri = np.concatenate([p[0] for p in self.parts]).reshape(-1, 3, 3)
            geometry.mesh_nrm = np.concatenate([p[1] for p in self.parts]).reshape(-1, 3, 3)
            geometry.mesh_part = np.repeat(np.arange(len(self.parts), dtype=np.int32), [len(p[0]) for p in self.parts])
            geometry.n_mesh_parts = len(self.parts)
        speed = np.array(self.box_speed + self.part_speed, dtype=np.float64)
        return geometry, speed, material, colour, param
