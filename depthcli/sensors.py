"""KITTI's sensor rig in numbers, defined once: the colour camera (image_02), the Velodyne HDL-64E,
and the other LiDARs ``depthmt synth --lidar`` simulates (:data:`LIDARS`).

Used by the synthetic data generator (:mod:`depthcli.synth`) and by training, which simulates
the HDL-64E's scan pattern where no real scan exists. Values are those of KITTI raw's
2011_09_26 calibration (``calib_cam_to_cam.txt``) and the sensors' datasheets.
"""

from __future__ import annotations

from dataclasses import dataclass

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


# ----------------------------------------------------------------------------- LiDARs for depthmt synth


@dataclass(frozen=True)
class LidarSpec:
    """One spinning LiDAR as the synthetic scan simulates it (:func:`depthcli.synth.lidar.make_lidar`).

    Attributes:
        name: the ``depthmt synth --lidar`` name.
        title: the sensor it stands for, and how close the pattern is to it.
        elevations_deg: nominal laser elevations, degrees, top to bottom (one per beam).
        azimuth_step_deg: horizontal angle between two firings of one laser at 10 Hz, degrees.
        min_range_m, max_range_m: returns outside (min, max) are dropped, metres.
        range_noise_m: 1-sigma range noise, metres.
        dropout: probability that a return from an ordinary surface is lost (dark glass and
            foliage lose more: ``depthcli.synth.pipeline.DROPOUT``).
        beam_offset_deg: 1-sigma fixed per-laser elevation calibration offset, degrees.
    """

    name: str
    title: str
    elevations_deg: tuple
    azimuth_step_deg: float
    min_range_m: float
    max_range_m: float
    range_noise_m: float
    dropout: float
    beam_offset_deg: float

    @property
    def n_beams(self) -> int:
        return len(self.elevations_deg)

    def elevations(self) -> np.ndarray:
        """Nominal laser elevations, degrees, top to bottom: ``(n_beams,) float64``."""
        return np.asarray(self.elevations_deg, dtype=np.float64)


#: the behaviour the HDL-64E model had before other sensors existed; the others copy its noise,
#: dropout and calibration spread where their datasheets give no different figure
_VELODYNE_MIN_RANGE_M = 0.9  #: the Velodyne driver's default minimum range
_BEAM_OFFSET_DEG = 0.04
_DROPOUT = 0.03
_SPIN_HZ = 10  #: every sensor here spins at 10 Hz, as KITTI's did

HDL_64E = LidarSpec(
    name="hdl-64e", title="Velodyne HDL-64E (KITTI): 64 beams, +2.0 to -24.9 deg in two blocks",
    elevations_deg=tuple(float(e) for e in beam_elevations_deg()),
    # the datasheet gives 0.08 deg at 5 Hz; at 10 Hz the step doubles (~2000 firings per laser per turn)
    azimuth_step_deg=0.08 * _SPIN_HZ / 5, min_range_m=_VELODYNE_MIN_RANGE_M, max_range_m=120.0,
    range_noise_m=0.025, dropout=_DROPOUT, beam_offset_deg=_BEAM_OFFSET_DEG)

VLP_16 = LidarSpec(
    name="vlp-16", title="Velodyne VLP-16 (Puck): 16 beams, +15 to -15 deg, 2 deg apart",
    elevations_deg=tuple(float(e) for e in np.arange(15.0, -16.0, -2.0)),
    # datasheet: 0.1-0.4 deg for 5-20 Hz, 100 m, +-3 cm typical accuracy
    azimuth_step_deg=0.2, min_range_m=_VELODYNE_MIN_RANGE_M, max_range_m=100.0,
    range_noise_m=0.03, dropout=_DROPOUT, beam_offset_deg=_BEAM_OFFSET_DEG)

#: the VLP-32C's published vertical angles (user manual, laser table), sorted top to bottom:
#: 1/3 deg apart from +1.667 to -4 deg around the horizon, sparser towards +15 and -25
VLP_32C_ELEVATIONS_DEG = (15.0, 10.333, 7.0, 4.667, 3.333, 2.333, 1.667, 1.333, 1.0, 0.667, 0.333, 0.0,
                          -0.333, -0.667, -1.0, -1.333, -1.667, -2.0, -2.333, -2.667, -3.0, -3.333, -3.667,
                          -4.0, -4.667, -5.333, -6.148, -7.254, -8.843, -11.31, -15.639, -25.0)

VLP_32C = LidarSpec(
    name="vlp-32c", title="Velodyne VLP-32C (Ultra Puck): 32 beams, +15 to -25 deg, densest near the horizon",
    elevations_deg=VLP_32C_ELEVATIONS_DEG,
    # datasheet: 0.1-0.4 deg for 5-20 Hz, 200 m, +-3 cm typical accuracy
    azimuth_step_deg=0.2, min_range_m=_VELODYNE_MIN_RANGE_M, max_range_m=200.0,
    range_noise_m=0.03, dropout=_DROPOUT, beam_offset_deg=_BEAM_OFFSET_DEG)

OS1_128_FOV_DEG = 45.0  #: the OS1's vertical field of view, centred on the horizon
OS1_128 = LidarSpec(
    name="os1-128", title="Ouster OS1-128-like: 128 beams, +22.5 to -22.5 deg, uniform (0.35 deg apart)",
    elevations_deg=tuple(float(e) for e in np.linspace(OS1_128_FOV_DEG / 2, -OS1_128_FOV_DEG / 2, 128)),
    # 2048 columns per turn at 10 Hz; datasheet: 120 m, 0.8 m minimum range, +-3 cm precision
    azimuth_step_deg=360.0 / 2048, min_range_m=0.8, max_range_m=120.0,
    range_noise_m=0.03, dropout=_DROPOUT, beam_offset_deg=_BEAM_OFFSET_DEG)

#: ``depthmt synth --lidar NAME`` -> the sensor it simulates
LIDARS = {spec.name: spec for spec in (HDL_64E, VLP_16, VLP_32C, OS1_128)}
DEFAULT_LIDAR = HDL_64E.name
#: ``--lidar-height`` accepts mounting heights above the road in this range, metres (a bumper to a truck roof)
LIDAR_HEIGHT_RANGE_M = (0.2, 5.0)


def lidar_spec(name: str) -> LidarSpec:
    """The registered LiDAR called ``name`` (:data:`LIDARS`).

    Raises:
        ValueError: an unknown name (the message lists the known ones).
    """
    if name not in LIDARS:
        raise ValueError(f"--lidar: unknown sensor {name!r}; choose one of {', '.join(LIDARS)}")
    return LIDARS[name]


def check_lidar_height(height_m: float) -> None:
    """Refuse a LiDAR mounting height (metres above the road) outside :data:`LIDAR_HEIGHT_RANGE_M`.

    Raises:
        ValueError: not finite or out of range.
    """
    low, high = LIDAR_HEIGHT_RANGE_M
    if not (np.isfinite(height_m) and low <= height_m <= high):
        raise ValueError(f"--lidar-height must be the LiDAR's height above the road in metres, {low:g} to "
                         f"{high:g} (KITTI's: {LIDAR_HEIGHT_M:g}), got {height_m:g}")
