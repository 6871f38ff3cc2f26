"""Point clouds on disk: binary little-endian PLY, as Open3D, MeshLab and CloudCompare read them.

Arrays in (``N x 3`` points, ``N x 3 uint8`` colours), bytes or an atomically written file out;
the points themselves come from :func:`depthcli.pointcloud.depth_to_points`.
"""

from __future__ import annotations

import numpy as np

from .atomic import atomic_write


def encode_ply(points: np.ndarray, colors: np.ndarray | None = None, comment: str = "") -> bytes:
    """Points -> binary little-endian PLY bytes, as Open3D, MeshLab and CloudCompare read them.

    Args:
        points: ``N x 3`` (x, y, z), written as ``float`` (float32).
        colors: ``N x 3 uint8`` RGB (``uchar red/green/blue``), or None for no colour properties.
        comment: one line for the header's ``comment`` (e.g. the axes and the camera).
    """
    points = np.asarray(points, dtype="<f4").reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertex = np.empty(len(points), dtype=fields)
    vertex["x"], vertex["y"], vertex["z"] = points.T
    if colors is not None:
        colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        vertex["red"], vertex["green"], vertex["blue"] = colors.T
    kind = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0"] + [f"comment {line}" for line in comment.splitlines()]
    header += [f"element vertex {len(points)}"] + [f"property {kind[t]} {name}" for name, t in fields]
    # the header is ASCII: characters outside it (a file name in the comment) become "?"
    return ("\n".join(header + ["end_header"]) + "\n").encode("ascii", "replace") + vertex.tobytes()


def write_ply(path, points: np.ndarray, colors: np.ndarray | None = None, overwrite: bool = False,
              comment: str = "") -> bool:
    """Write ``N x 3`` points (and ``N x 3 uint8`` colours) as a binary PLY (atomic). See :func:`encode_ply`."""
    return atomic_write(path, encode_ply(points, colors, comment), overwrite)
