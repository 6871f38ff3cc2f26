"""The primitives of a synthetic street and the builder that collects them (a leaf module: numpy only).

:mod:`.scene` lays a street out with a :class:`Builder`, and :mod:`.props` adds its trees, cars and
fences to the same builder; both import it from here, so neither imports the other for its type.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Geometry:
    """The primitives of one frame.

    Attributes:
        box_lo, box_hi: ``(B, 3)`` float64 AABB corners, metres.
        cyl: ``(C, 5)`` vertical cylinders ``(cx, cy, radius, z0, z1)``, metres.
        ell_c, ell_r: ``(E, 3)`` ellipsoid centres and semi-axes, metres.
    Primitive ids: boxes ``0..B-1``, cylinders ``B..B+C-1``, ellipsoids ``B+C..B+C+E-1``.
    """

    box_lo: np.ndarray
    box_hi: np.ndarray
    cyl: np.ndarray
    ell_c: np.ndarray
    ell_r: np.ndarray

    def box_id(self, k: int) -> int:
        return k

    def cyl_id(self, k: int) -> int:
        return len(self.box_lo) + k

    def ell_id(self, k: int) -> int:
        return len(self.box_lo) + len(self.cyl) + k

    @property
    def n_prims(self) -> int:
        return len(self.box_lo) + len(self.cyl) + len(self.ell_c)


class Builder:
    """Collects a scene's primitives with their materials, in the order of their primitive ids."""

    def __init__(self):
        self.boxes, self.box_speed, self.cyl, self.ell = [], [], [], []
        self.box_mat, self.cyl_mat, self.ell_mat = [], [], []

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

    def build(self):
        """``(Geometry, box speeds (B,) m per frame, material (P,) int16, colour (P, 3), param (P, 4))``."""
        lo = np.array([b[0] for b in self.boxes], dtype=np.float64).reshape(-1, 3)
        hi = np.array([b[1] for b in self.boxes], dtype=np.float64).reshape(-1, 3)
        cyl = np.array(self.cyl, dtype=np.float64).reshape(-1, 5)
        ell_c = np.array([e[0] for e in self.ell], dtype=np.float64).reshape(-1, 3)
        ell_r = np.array([e[1] for e in self.ell], dtype=np.float64).reshape(-1, 3)
        mats = self.box_mat + self.cyl_mat + self.ell_mat
        material = np.array([m[0] for m in mats], dtype=np.int16)
        colour = np.array([m[1] for m in mats], dtype=np.float32).reshape(-1, 3)
        param = np.array([m[2] for m in mats], dtype=np.float32).reshape(-1, 4)
        return Geometry(lo, hi, cyl, ell_c, ell_r), np.array(self.box_speed, dtype=np.float64), material, colour, param
