"""The sensor rig: KITTI's colour camera (image_02) and a LiDAR (the Velodyne HDL-64E) on one car body.

Frames:
* world: X forward along the road, Y left, Z up (metres).
* velodyne / rig: x forward, y left, z up, origin at the LiDAR, 1.73 m above the road (KITTI's).
* camera (rectified image_02): x right, y down, z forward.

A LiDAR mounted at another height (``depthmt synth --lidar-height``) sits on the body's up axis
``lidar_height_m - 1.73`` m above KITTI's place; the camera stays where KITTI's is (1.65 m above
the road), or where ``--camera-height`` puts it on the same axis, so only the translation of the
velodyne -> camera chain changes (and with it ``calib_velo_to_cam.txt``).

The velodyne -> camera chain is KITTI's own (2011_09_26 calibration):
``p_cam = P_rect_02 @ R_rect_00 @ [R | T] @ p_velo`` (homogeneous), which puts the camera
about 0.27 m ahead of and 0.08 m below the LiDAR. The same matrices are written to
``calib_cam_to_cam.txt`` / ``calib_velo_to_cam.txt``, so the Eigen-split projection code
reproduces our ``velodyne_raw`` from our ``.bin`` files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sensors import (CAMERA_HEIGHT_M, CROP_HEIGHT, CROP_WIDTH, KITTI_CX, KITTI_CY, KITTI_FX, KITTI_FY,
                       KITTI_HEIGHT, KITTI_WIDTH, LIDAR_HEIGHT_M)

# KITTI 2011_09_26 calibration (public calib files of the raw dataset)
VELO_TO_CAM_R = np.array([[7.533745e-03, -9.999714e-01, -6.166020e-04],
                          [1.480249e-02, 7.280733e-04, -9.998902e-01],
                          [9.998621e-01, 7.523790e-03, 1.480755e-02]])
VELO_TO_CAM_T = np.array([-4.069766e-03, -7.631618e-02, -2.717806e-01])
R_RECT_00 = np.array([[9.999239e-01, 9.837760e-03, -7.445048e-03],
                      [-9.869795e-03, 9.999421e-01, -4.278459e-03],
                      [7.402527e-03, 4.351614e-03, 9.999631e-01]])
#: translation column of P_rect_02 / P_rect_03 at full resolution (pixels * metres, metres)
P_RECT_02_COL = np.array([4.485728e+01, 2.163791e-01, 2.745884e-03])
P_RECT_03_COL = np.array([-3.395242e+02, 2.199936e+00, 2.729905e-03])


def rotation_xyz(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``3 x 3`` rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (radians) in a z-up frame."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class Camera:
    """Pinhole image_02 at ``width x height`` pixels; KITTI's intrinsics scaled to that size.

    ``fx`` (pixels, square pixels) gives another camera: its focal length, with the principal
    point at KITTI's relative place in the image (``KITTI_CX / 1242`` of the width,
    ``KITTI_CY / 375`` of the height). None: KITTI's fx and fy scaled to the size.
    ``lidar_height_m``, ``camera_height_m``: the LiDAR's and the camera's heights above the road,
    metres (module docstring): the calibration between them is KITTI's but for the difference.

    Pixel (r, c) looks along the ray that projects to ``u = c, v = r`` (0-based pixel centres).
    """

    width: int
    height: int
    fx: float | None = None
    lidar_height_m: float = LIDAR_HEIGHT_M
    camera_height_m: float = CAMERA_HEIGHT_M
    mount_pitch_rad: float = 0.0  #: the camera tilted on the body, up positive (``depthmt synth --camera-variety``)
    mount_roll_rad: float = 0.0

    def facts(self) -> dict:
        """Height (m), focal length (px) and mounting tilt (degrees), as ``stats.json`` records them."""
        return {"camera_height_m": round(self.camera_height_m, 4), "fx": round(float(self.K[0, 0]), 3),
                "pitch_deg": round(float(np.rad2deg(self.mount_pitch_rad)), 3),
                "roll_deg": round(float(np.rad2deg(self.mount_roll_rad)), 3)}

    @property
    def sx(self) -> float:
        return self.width / KITTI_WIDTH

    @property
    def sy(self) -> float:
        return self.height / KITTI_HEIGHT

    @property
    def K(self) -> np.ndarray:
        """``3 x 3`` intrinsics, pixels."""
        fx, fy = (KITTI_FX * self.sx, KITTI_FY * self.sy) if self.fx is None else (self.fx, self.fx)
        return np.array([[fx, 0, KITTI_CX * self.sx], [0, fy, KITTI_CY * self.sy], [0, 0, 1]])

    def P_rect(self, col: np.ndarray) -> np.ndarray:
        """``3 x 4`` rectified projection with KITTI's translation column rescaled to this size."""
        k_full = np.array([[KITTI_FX, 0, KITTI_CX], [0, KITTI_FY, KITTI_CY], [0, 0, 1]])
        t_m = np.linalg.solve(k_full, col)  # metres, in the rectified frame
        return np.concatenate([self.K, (self.K @ t_m)[:, None]], axis=1)

    @property
    def P_rect_02(self) -> np.ndarray:
        return self.P_rect(P_RECT_02_COL)

    @property
    def crop(self) -> tuple:
        """``(top, left, crop_h, crop_w)`` of the val_selection_cropped bottom-centre crop at this size."""
        crop_w = min(self.width, int(round(CROP_WIDTH * self.sx)))
        crop_h = min(self.height, int(round(CROP_HEIGHT * self.sy)))
        return self.height - crop_h, (self.width - crop_w) // 2, crop_h, crop_w

    @property
    def velo_to_cam_t_m(self) -> np.ndarray:
        """``(3,)`` translation ``T`` of ``p_cam0 = R @ p_velo + T`` (metres, unrectified camera 0) for
        these heights: KITTI's ``T`` plus the LiDAR's offset from KITTI's place above the camera,
        along the body's up axis."""
        offset = (self.lidar_height_m - self.camera_height_m) - (LIDAR_HEIGHT_M - CAMERA_HEIGHT_M)
        return VELO_TO_CAM_T + VELO_TO_CAM_R[:, 2] * offset

    def velo_to_cam_of(self, col: np.ndarray = P_RECT_02_COL) -> tuple:
        """``(A 3x3, b 3)`` with ``p_cam = A @ p_velo + b`` in metres for the camera whose
        ``P_rect`` translation column is ``col`` (default image_02; ``P_RECT_03_COL`` = image_03)."""
        t_m = np.linalg.solve(self.K, self.P_rect(col)[:, 3])
        return R_RECT_00 @ VELO_TO_CAM_R, R_RECT_00 @ self.velo_to_cam_t_m + t_m

    @property
    def velo_to_cam(self) -> tuple:
        """``(A 3x3, b 3)`` with ``p_cam2 = A @ p_velo + b`` in metres (camera-2 frame, not pixels)."""
        return self.velo_to_cam_of(P_RECT_02_COL)

    @property
    def centre_in_velo(self) -> np.ndarray:
        """``(3,)`` camera-2 centre in velodyne coordinates, metres."""
        a, b = self.velo_to_cam
        return np.linalg.solve(a, -b)

    def pixel_dirs_cam(self) -> np.ndarray:
        """``H x W x 3`` float64 camera-frame directions with z = 1 (so ray ``t`` is z-depth)."""
        k = self.K
        cols = (np.arange(self.width) - k[0, 2]) / k[0, 0]
        rows = (np.arange(self.height) - k[1, 2]) / k[1, 1]
        d = np.empty((self.height, self.width, 3))
        d[..., 0] = cols[None, :]
        d[..., 1] = rows[:, None]
        d[..., 2] = 1.0
        return d


#: ``depthmt synth --camera-variety``: per scene, the camera's height above the road (m), its focal length
#: as a factor of KITTI's (log-uniform), and its mounting pitch and roll (degrees), each drawn uniformly
VARIETY_HEIGHT_M = (1.2, 2.2)
VARIETY_FX_FACTOR = (0.7, 1.4)
VARIETY_PITCH_DEG = 2.0
VARIETY_ROLL_DEG = 1.5


def varied_camera(rng: np.random.Generator, width: int, height: int) -> Camera:
    """A camera of another car: height, focal length and mounting tilt drawn from ``rng``; the LiDAR
    rides at KITTI's place above it (Virtual KITTI has none)."""
    camera_m = float(rng.uniform(*VARIETY_HEIGHT_M))
    fx = float(KITTI_FX * width / KITTI_WIDTH * np.exp(rng.uniform(*np.log(VARIETY_FX_FACTOR))))
    pitch, roll = np.deg2rad(rng.uniform(-1, 1, 2) * (VARIETY_PITCH_DEG, VARIETY_ROLL_DEG))
    return Camera(width, height, fx, round(camera_m + LIDAR_HEIGHT_M - CAMERA_HEIGHT_M, 6), camera_m,
                  float(pitch), float(roll))


def check_camera_variety(camera_variety: bool, layout: str, fx: float | None, camera_height_m: float) -> None:
    """``--camera-variety`` draws each Virtual KITTI scene's camera, so it needs that layout and no fixed camera.

    Raises:
        ValueError: with the KITTI layout alone, ``--fx`` or ``--camera-height``.
    """
    if camera_variety and (layout == "kitti" or fx is not None or camera_height_m != CAMERA_HEIGHT_M):
        raise ValueError("--camera-variety draws each Virtual KITTI scene's camera: it needs --layout vkitti or both, "
                         "and no --fx or --camera-height")


def check_fx(fx: float | None, width: int) -> None:
    """Refuse a camera focal length (pixels) that is not one for an image ``width`` wide.

    Raises:
        ValueError: not finite, or outside 0.1 .. 10 x the width.
    """
    if fx is not None and not (np.isfinite(fx) and 0.1 * width <= fx <= 10 * width):
        raise ValueError(f"--fx must be a focal length in pixels between 0.1 and 10 x the width ({width}), got {fx:g}")


@dataclass(frozen=True)
class RigPose:
    """The rig (velodyne frame) in the world at one frame: ``p_world = R @ p_velo + origin``."""

    R: np.ndarray
    origin: np.ndarray

    def velo_to_world(self, p_velo: np.ndarray) -> np.ndarray:
        return p_velo @ self.R.T + self.origin

    def world_to_velo(self, p_world: np.ndarray) -> np.ndarray:
        return (p_world - self.origin) @ self.R


def rig_pose(scene, frame: int, lidar_height_m: float = LIDAR_HEIGHT_M) -> RigPose:
    """Rig pose of ``scene`` at ``frame`` (ego trajectory plus small pitch / roll / yaw), with the
    LiDAR ``lidar_height_m`` above the road: KITTI's place moved along the body's up axis, so the
    body (and the camera on it) is where it is for every LiDAR height."""
    ground = scene.ego_position(frame)
    R = rotation_xyz(scene.roll_rad[frame], scene.pitch_rad[frame], scene.yaw_rad[frame])
    origin = ground + np.array([0.0, 0.0, LIDAR_HEIGHT_M]) + R[:, 2] * (lidar_height_m - LIDAR_HEIGHT_M)
    return RigPose(R=R, origin=origin)


def camera_world(camera: Camera, pose: RigPose, col: np.ndarray = P_RECT_02_COL) -> tuple:
    """``(origin (3,), world_to_cam 3x3, dirs H x W x 3 float32)`` of the camera at ``pose``
    (image_02 by default; pass ``P_RECT_03_COL`` for the right camera image_03)."""
    a, b = camera.velo_to_cam_of(col)
    # rotation part (a is a rotation up to rounding); a mounting tilt turns the camera about its centre
    # (body axes x forward, y left: up is a negative turn about y)
    mount = rotation_xyz(camera.mount_roll_rad, -camera.mount_pitch_rad, 0.0)
    cam_to_world = pose.R @ mount @ np.linalg.inv(a)
    origin = pose.velo_to_world(np.linalg.solve(a, -b))
    dirs = (camera.pixel_dirs_cam() @ cam_to_world.T).astype(np.float32)
    return origin, np.linalg.inv(cam_to_world), dirs


def kitti_calib_texts(camera: Camera) -> tuple:
    """``(calib_cam_to_cam.txt, calib_velo_to_cam.txt)`` contents in KITTI's ``key: values`` format."""
    def fmt(values):
        return " ".join(f"{v:.6e}" for v in np.asarray(values, dtype=np.float64).ravel())

    k = camera.K
    cols = {"00": np.zeros(3), "01": np.array([-3.875744e+02, 0, 0]), "02": P_RECT_02_COL, "03": P_RECT_03_COL}
    lines = ["calib_time: 09-Jan-2012 13:57:47 (synthetic: depthmt synth)", "corner_dist: 9.950000e-02"]
    for cam, col in cols.items():
        p = camera.P_rect(col)
        t_m = np.linalg.solve(k, p[:, 3])
        lines += [
            f"S_{cam}: {fmt([camera.width, camera.height])}",
            f"K_{cam}: {fmt(k)}",
            f"D_{cam}: {fmt(np.zeros(5))}",
            f"R_{cam}: {fmt(np.eye(3))}",
            f"T_{cam}: {fmt(t_m)}",
            f"S_rect_{cam}: {fmt([camera.width, camera.height])}",
            f"R_rect_{cam}: {fmt(R_RECT_00 if cam == '00' else np.eye(3))}",
            f"P_rect_{cam}: {fmt(p)}",
        ]
    cam_to_cam = "\n".join(lines) + "\n"
    velo = "\n".join([
        "calib_time: 15-Mar-2012 11:37:16 (synthetic: depthmt synth)",
        f"R: {fmt(VELO_TO_CAM_R)}",
        f"T: {fmt(camera.velo_to_cam_t_m)}",
        "delta_f: 0.000000e+00 0.000000e+00",
        "delta_c: 0.000000e+00 0.000000e+00",
    ]) + "\n"
    return cam_to_cam, velo
