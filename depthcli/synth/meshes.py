"""Triangle meshes of the synthetic scenes, built in numpy (a leaf module: numpy only).

Every builder returns a triangle soup ``(triangles (T, 3, 3), normals (T, 3, 3))`` in world metres:
three vertices per triangle, counter-clockwise seen from outside, and a unit normal per vertex
(flat faces repeat the face normal; curved ones carry the smooth surface normal, which the renderer
interpolates). :func:`tessellate` turns the analytic primitives of a
:class:`~.geometry.Geometry` into such soups, each triangle tagged with its primitive id, so the
mesh engine can cast the very scene the analytic caster does.
"""

from __future__ import annotations

import functools

import numpy as np

CYLINDER_SEGMENTS = 16  #: sides of a tessellated vertical cylinder (poles, trunks) in scenes
SPHERE_SUBDIVISIONS = 3  #: icosphere subdivisions of a tessellated ellipsoid (1280 triangles)


def _soup(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> tuple:
    """Index lists -> soup: ``vertices (V, 3)``, ``faces (F, 3)`` ints, ``normals (V, 3)``."""
    return vertices[faces].astype(np.float32), normals[faces].astype(np.float32)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis (np.cross costs more than the arithmetic for the few vectors here)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _flat(tris: np.ndarray) -> tuple:
    """A soup whose vertex normals are the face normals (for planar faces)."""
    n = _cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return tris.astype(np.float32), np.repeat(n[:, None, :], 3, axis=1).astype(np.float32)


def concat(*soups) -> tuple:
    """Several soups as one."""
    soups = [s for s in soups if len(s[0])]
    if not soups:
        return np.zeros((0, 3, 3), np.float32), np.zeros((0, 3, 3), np.float32)
    return np.concatenate([s[0] for s in soups]), np.concatenate([s[1] for s in soups])


#: the six quads of a hexahedron whose corner i has bit 0 -> +x, bit 1 -> +y, bit 2 -> +z, each
#: counter-clockwise seen from outside: -x, +x, -y, +y, -z (bottom), +z (top)
_HEX_QUADS = np.array([(0, 4, 6, 2), (1, 3, 7, 5), (0, 1, 5, 4), (2, 6, 7, 3), (0, 2, 3, 1), (4, 5, 7, 6)])
HEX_FACES = ("-x", "+x", "-y", "+y", "bottom", "top")


def hexahedron(corners: np.ndarray, faces=HEX_FACES) -> tuple:
    """A six-sided solid (a box, a tapered car cabin) from its ``(8, 3)`` corners, flat shaded.

    Corner ``i`` is the one at +x where bit 0 of i is set, +y for bit 1, +z for bit 2 (so a box's
    corners are ``lo``/``hi`` per axis by bit). ``faces``: which of :data:`HEX_FACES` to include.
    """
    corners = np.asarray(corners, dtype=np.float64)
    quads = _HEX_QUADS[[HEX_FACES.index(f) for f in faces]]
    tris = np.concatenate([corners[quads[:, [0, 1, 2]]], corners[quads[:, [0, 2, 3]]]])
    return _flat(tris)


def box_corners(lo, hi) -> np.ndarray:
    """``(8, 3)`` corners of an axis-aligned box in :func:`hexahedron` order."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    idx = np.arange(8)
    return np.stack([np.where(idx & (1 << k), hi[k], lo[k]) for k in range(3)], axis=1)


def box(lo, hi, faces=HEX_FACES) -> tuple:
    """An axis-aligned box, 12 triangles."""
    return hexahedron(box_corners(lo, hi), faces)


@functools.lru_cache(maxsize=16)
def _cylinder_topology(segments: int) -> tuple:
    """``(ring (S, 2) cos/sin, faces (4S, 3), normal_index (4S, 3))`` of a capped cylinder: vertices are the
    bottom ring ``0..S-1``, the top ring ``S..2S-1``, the bottom centre ``2S`` and the top centre ``2S+1``;
    normals are the ``S`` radial directions, then ``-axis`` (``S``) and ``+axis`` (``S + 1``)."""
    ang = 2 * np.pi * np.arange(segments) / segments
    i = np.arange(segments)
    j = np.roll(i, -1)
    s_ = segments
    faces = np.concatenate([np.stack([i, j, s_ + j], 1), np.stack([i, s_ + j, s_ + i], 1),
                            np.stack([np.full(s_, 2 * s_), j, i], 1), np.stack([np.full(s_, 2 * s_ + 1), s_ + i, s_ + j], 1)])
    normal_index = np.concatenate([np.stack([i, j, j], 1), np.stack([i, j, i], 1), np.full((s_, 3), s_),
                                   np.full((s_, 3), s_ + 1)])
    return np.stack([np.cos(ang), np.sin(ang)], 1), faces, normal_index


def cylinder(p0, p1, radius: float, segments: int = 16, caps: bool = True) -> tuple:
    """A cylinder from ``p0`` to ``p1`` (any axis), smooth-shaded sides and flat caps.

    The polygon's vertices lie on the circle, so its sides are inside the true cylinder by at most
    ``radius * (1 - cos(pi / segments))``.
    """
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    axis = p1 - p0
    axis_u = axis / np.sqrt(axis @ axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis_u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = _cross(axis_u, helper)
    e1 /= np.sqrt(e1 @ e1)
    e2 = _cross(axis_u, e1)  # e1 x e2 = axis: the side faces (i, i+1, top i+1) face outwards
    cs, faces, normal_index = _cylinder_topology(segments)
    ring = cs[:, :1] * e1 + cs[:, 1:] * e2  # (S, 3) unit radial
    vertices = np.concatenate([p0 + radius * ring, p1 + radius * ring, p0[None], p1[None]])
    normals = np.concatenate([ring, -axis_u[None], axis_u[None]])
    if not caps:
        faces, normal_index = faces[:2 * segments], normal_index[:2 * segments]
    return vertices[faces].astype(np.float32), normals[normal_index].astype(np.float32)


@functools.lru_cache(maxsize=8)
def _icosphere(subdivisions: int) -> tuple:
    """Unit icosphere ``(vertices (V, 3), faces (F, 3))``: 20 * 4**subdivisions triangles."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
                  (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)], dtype=np.float64)
    f = np.array([(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
                  (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
                  (6, 2, 10), (8, 6, 7), (9, 8, 1)])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mid = v[unique].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = len(v) + inverse.reshape(3, -1)  # midpoints of edges 01, 12, 20 of every face
        v = np.concatenate([v, mid])
        f = np.concatenate([np.stack([f[:, 0], m[0], m[2]], 1), np.stack([f[:, 1], m[1], m[0]], 1),
                            np.stack([f[:, 2], m[2], m[1]], 1), np.stack([m[0], m[1], m[2]], 1)])
    v.setflags(write=False)
    f.setflags(write=False)
    return v, f


def ellipsoid(centre, radii, subdivisions: int = 1) -> tuple:
    """An ellipsoid (an icosphere scaled by ``radii``), smooth shaded (the true ellipsoid's normals).

    Its vertices lie on the ellipsoid, so the facets are inside it.
    """
    v, f = _icosphere(subdivisions)
    radii = np.asarray(radii, dtype=np.float64)
    n = v / radii
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return _soup(np.asarray(centre, dtype=np.float64) + v * radii, f, n)


def tessellate(geometry, prims: np.ndarray | None = None, cylinder_segments: int = CYLINDER_SEGMENTS,
               sphere_subdivisions: int = SPHERE_SUBDIVISIONS) -> tuple:
    """The analytic primitives of ``geometry`` as triangles.

    Args:
        prims: which analytic primitive ids to include (None: all boxes, cylinders, ellipsoids).
        cylinder_segments, sphere_subdivisions: resolution of the curved primitives.

    Returns:
        ``(triangles (T, 3, 3), normals (T, 3, 3), prim (T,) int32)``.
    """
    n_box, n_cyl, n_ell = len(geometry.box_lo), len(geometry.cyl), len(geometry.ell_c)
    keep = np.ones(n_box + n_cyl + n_ell, dtype=bool)
    if prims is not None:
        keep[:] = False
        keep[np.asarray(prims, dtype=np.int64)] = True
    tris, nrms, ids = [], [], []
    boxes = np.nonzero(keep[:n_box])[0]
    if len(boxes):  # all boxes at once: 12 triangles each
        unit_t, unit_n = box(np.zeros(3), np.ones(3))
        lo, size = geometry.box_lo[boxes], geometry.box_hi[boxes] - geometry.box_lo[boxes]
        tris.append((lo[:, None, None, :] + unit_t[None].astype(np.float64) * size[:, None, None, :]).reshape(-1, 3, 3))
        nrms.append(np.broadcast_to(unit_n[None], (len(boxes),) + unit_n.shape).reshape(-1, 3, 3))
        ids.append(np.repeat(boxes, len(unit_t)))
    for k in np.nonzero(keep[n_box:n_box + n_cyl])[0]:
        cx, cy, radius, z0, z1 = geometry.cyl[k]
        t, n = cylinder((cx, cy, z0), (cx, cy, z1), radius, cylinder_segments)
        tris.append(t), nrms.append(n), ids.append(np.full(len(t), n_box + k))
    for k in np.nonzero(keep[n_box + n_cyl:])[0]:
        t, n = ellipsoid(geometry.ell_c[k], geometry.ell_r[k], sphere_subdivisions)
        tris.append(t), nrms.append(n), ids.append(np.full(len(t), n_box + n_cyl + k))
    if not tris:
        return np.zeros((0, 3, 3), np.float32), np.zeros((0, 3, 3), np.float32), np.zeros(0, np.int32)
    return (np.concatenate(tris).astype(np.float32), np.concatenate(nrms).astype(np.float32),
            np.concatenate(ids).astype(np.int32))
