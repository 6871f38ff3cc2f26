"""depthmt: monocular depth estimation and LiDAR depth completion for driving scenes.

    >>> from depthcli import estimate, complete, depth_to_points
    >>> depth_m = estimate("frame.png")           # H x W float32 metres
    >>> dense_m = complete("velodyne_raw.png")    # H x W float32 metres
    >>> points = depth_to_points(depth_m, fx=721.5)  # N x 3 float32: x right, y down, z forward (m)

Importing this package is cheap: torch loads on the first call.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["estimate", "complete", "load_model", "depth_to_points", "point_colors", "__version__"]


def __getattr__(name: str):
    # Lazy so that `depthmt --help` and `import depthcli` do not pay for importing torch.
    if name in ("estimate", "complete", "load_model"):
        from . import api

        return getattr(api, name)
    if name in ("depth_to_points", "point_colors"):  # numpy only
        from . import pointcloud

        return getattr(pointcloud, name)
    raise AttributeError(f"module 'depthcli' has no attribute {name!r}")
