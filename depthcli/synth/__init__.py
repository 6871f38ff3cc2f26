"""Synthetic KITTI / Virtual KITTI 2 driving data with a simulated Velodyne HDL-64E.

``generate(out, scenes, frames, seed, layout, size, workers, progress)`` writes the published
folder layouts (``docs/synthetic-data.md`` lists each tree) and returns measured statistics. Modules: ``scene`` (random
street layouts), ``raycast`` (vectorised analytic ray casting), ``rig`` (KITTI camera and
calibration), ``lidar`` (HDL-64E sweep and projection), ``render`` (shading, weather, camera
look), ``texture`` (procedural albedo), ``writer`` (paths), ``pipeline`` (jobs, workers, statistics).
"""

from .pipeline import LAYOUTS, generate  # noqa: F401
from .writer import write_preview  # noqa: F401
from .render import VARIATIONS  # noqa: F401
