"""Synthetic KITTI / Virtual KITTI 2 driving data with a simulated Velodyne HDL-64E.

``generate(out, scenes, frames, seed, layout, size, workers, progress)`` writes the published
folder layouts (SPEC sections 2-4) and returns measured statistics. Modules: ``scene`` (random
street layouts), ``raycast`` (vectorised analytic ray casting), ``rig`` (KITTI camera and
calibration), ``lidar`` (HDL-64E sweep and projection), ``render`` (textures, shading, weather,
camera look), ``writer`` (paths), ``pipeline`` (jobs, workers, statistics).
"""

from .pipeline import LAYOUTS, generate, write_preview  # noqa: F401
from .render import VARIATIONS  # noqa: F401
