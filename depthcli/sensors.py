"""KITTI's sensor rig in numbers, defined once: the colour camera (image_02) and the Velodyne HDL-64E.

Used by the synthetic data generator (:mod:`depthcli.synth`) and by training, which simulates
the same LiDAR's scan pattern where no real scan exists. Values are those of KITTI raw's
2011_09_26 calibration (``calib_cam_to_cam.txt``) and the sensor's datasheet.
"""

from __future__ import annotations

import numpy as np

# ----------------------------------------------------------------------------- camera (rectified image_02)

KITTI_WIDTH, KITTI_HEIGHT = 1242, 375  #: full KITTI colour image, pixels
KITTI_FX, KITTI_FY = 721.5377, 721.5377  #: focal lengths, pixels (P_rect_02)
KITTI_CX, KITTI_CY = 609.5593, 172.854  #: principal point, pixels (P_rect_02)
CROP_WIDTH, CROP_HEIGHT = 1216, 352  #: val_selection_cropped size at the full resolution
CAMERA_HEIGHT_M = 1.65  #: colour cameras above the road (KITTI's setup page)

# ----------------------------------------------------------------------------- LiDAR (Velodyne HDL-64E)

LIDAR_HEIGHT_M = 1.73  #: Velodyne above the road
N_BEAMS = 64
#: the 64 lasers sit in two blocks: 32 upper lasers 1/3 degree apart, 32 lower lasers 1/2 degree apart
UPPER_TOP_DEG, UPPER_BOTTOM_DEG = 2.0, -8.33
LOWER_TOP_DEG, LOWER_BOTTOM_DEG = -8.83, -24.9


def beam_elevations_deg() -> np.ndarray:
    """The 64 nominal laser elevations, degrees, top (+2.0) to bottom (-24.9): ``(64,) float64``."""
    upper = np.linspace(UPPER_TOP_DEG, UPPER_BOTTOM_DEG, N_BEAMS // 2)
    lower = np.linspace(LOWER_TOP_DEG, LOWER_BOTTOM_DEG, N_BEAMS // 2)
    return np.concatenate([upper, lower])
