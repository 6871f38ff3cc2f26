"""Which ray engine a ``depthmt synth`` run casts with, and the mesh engine's per-process world cache.

``analytic``: boxes, vertical cylinders and ellipsoids cast by our numpy code (:mod:`.raycast`), the
default. ``mesh``: triangle meshes on Embree (:mod:`.embree_cast`), with the shapes of
:mod:`.shapes`; embreex is optional and imported only here, when a mesh world is first needed.
"""

from __future__ import annotations

GEOMETRIES = ("analytic", "mesh")
_WORLDS_KEPT = 2  #: a KITTI and a Virtual KITTI scene of the same index are rendered side by side

_WORLDS: dict = {}


def check_geometry(geometry: str) -> None:
    """Raise ValueError for an unknown engine, :class:`~depthcli.errors.DepthmtError` (one line naming the
    install) for ``mesh`` without embreex."""
    if geometry not in GEOMETRIES:
        raise ValueError(f"geometry must be one of {', '.join(GEOMETRIES)}, got {geometry!r}")
    if geometry == "mesh":
        from . import embree_cast

        embree_cast.require()


def mesh_world(geometry: str, key: tuple, scene):
    """The :class:`~.embree_cast.MeshWorld` of ``scene`` (its static BVH built once per process and
    kept under ``key``), or None for the analytic engine."""
    if geometry != "mesh":
        return None
    if key not in _WORLDS:
        from . import embree_cast

        if len(_WORLDS) >= _WORLDS_KEPT:
            _WORLDS.pop(next(iter(_WORLDS)))
        _WORLDS[key] = embree_cast.MeshWorld(scene.geometry, scene.speed_mpf)
    return _WORLDS[key]


def chunk_size(geometry: str, n_jobs: int, jobs_per_scene: int, workers: int) -> int:
    """Pass-1 jobs per worker hand-out: 1 for the analytic engine; for the mesh engine as much of a scene as
    keeps every worker busy, so each worker builds a scene's BVH as few times as it can."""
    if geometry != "mesh":
        return 1
    return max(1, min(jobs_per_scene, -(-n_jobs // workers)))
