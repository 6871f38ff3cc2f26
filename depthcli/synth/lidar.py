"""A spinning LiDAR model (the Velodyne HDL-64E by default) and its projection into the camera (KITTI ``velodyne_raw``).

The sensor is one of :data:`depthcli.sensors.LIDARS`: the HDL-64E's 64 lasers sit in two blocks
like the real sensor (:func:`depthcli.sensors.beam_elevations_deg`: 32 upper lasers from +2.0 to
about -8.3 degrees, 1/3 degree apart, and 32 lower lasers from about -8.8 to -24.9 degrees, 1/2
degree apart); the VLP-16, VLP-32C and OS1-128 patterns are listed there too. Each laser has a
small fixed calibration offset. Beams are cast from the LiDAR's own position, so points the
camera cannot see (behind a pole, under a car) still land in the image, as in real velodyne_raw.
Only the azimuth window that can reach the camera's field of view is cast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sensors import HDL_64E, LidarSpec
from . import raycast
from .rig import Camera, RigPose

AZIMUTH_WINDOW_DEG = 47.0  #: half-width of the cast window around the forward axis (camera hFOV is ~40.3)
#: the HDL-64E's figures (``depthcli.sensors.HDL_64E``), for code that knows that sensor only
AZIMUTH_STEP_DEG = HDL_64E.azimuth_step_deg
RANGE_NOISE_M = HDL_64E.range_noise_m
BEAM_OFFSET_DEG = HDL_64E.beam_offset_deg
REFLECTANCE_NOISE = 0.03  #: 1-sigma noise of the reported reflectance
#: a laser's two neighbouring beams straddle a depth edge where their ranges differ by more than
#: max(MIXED_EDGE_M, MIXED_EDGE_REL x the nearer); one of the two then returns a mixed range with
#: probability MIXED_PIXEL_P (see :func:`mixed_pixels`)
MIXED_EDGE_M = 1.0
MIXED_EDGE_REL = 0.1
MIXED_PIXEL_P = 0.08


@dataclass(frozen=True)
class Lidar:
    """Beam geometry: ``elevations_rad`` (n_beams,) sorted descending and the azimuth grid (radians),
    and the sensor it is an instance of (``spec``: ranges, noise, dropout)."""

    elevations_rad: np.ndarray
    azimuths_rad: np.ndarray
    spec: LidarSpec = HDL_64E

    @property
    def azimuth_step_rad(self) -> float:
        return float(self.azimuths_rad[1] - self.azimuths_rad[0])

    def dirs_velo(self) -> np.ndarray:
        """``n_beams x A x 3`` unit directions in the velodyne frame (so ray ``t`` is range in metres)."""
        el = self.elevations_rad[:, None]
        az = self.azimuths_rad[None, :]
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], axis=-1)


def make_lidar(rng: np.random.Generator, spec: LidarSpec = HDL_64E, azimuth_step_deg: float | None = None) -> Lidar:
    """One unit of the sensor ``spec``, with per-laser calibration offsets drawn from ``rng``.

    ``azimuth_step_deg`` overrides the sensor's horizontal step (None: ``spec.azimuth_step_deg``).
    """
    azimuth_step_deg = spec.azimuth_step_deg if azimuth_step_deg is None else azimuth_step_deg
    elevations = spec.elevations() + rng.normal(0, spec.beam_offset_deg, spec.n_beams)
    elevations = np.sort(elevations)[::-1]
    n_az = int(round(2 * AZIMUTH_WINDOW_DEG / azimuth_step_deg)) + 1
    azimuths = np.deg2rad(-AZIMUTH_WINDOW_DEG + azimuth_step_deg * np.arange(n_az))
    return Lidar(np.deg2rad(elevations), azimuths, spec)


@dataclass
class Scan:
    """One sweep: ``points_velo`` (N x 3 float32 metres, velodyne frame), ``reflectance`` (N,) in
    [0, 1], ``beam`` (N,) laser index 0 (top) .. n_beams - 1, ``prim`` (N,) primitive hit."""

    points_velo: np.ndarray
    reflectance: np.ndarray
    beam: np.ndarray
    prim: np.ndarray


def mixed_pixels(range_m: np.ndarray, rng: np.random.Generator, probability: float = MIXED_PIXEL_P) -> np.ndarray:
    """Mixed returns at depth edges: a beam whose footprint covers two surfaces reports a range between them.

    Where two neighbouring beams of one laser (``range_m``: lasers x azimuths, inf = no hit) hit
    surfaces far apart (:data:`MIXED_EDGE_M`, :data:`MIXED_EDGE_REL`), with ``probability`` one of
    the two, at random, returns ``near + w (far - near)`` with ``w`` uniform in [0.1, 0.9]: a
    point floating between the foreground and the background, as real scans have at edges.
    """
    near, far = np.fmin(range_m[:, :-1], range_m[:, 1:]), np.fmax(range_m[:, :-1], range_m[:, 1:])
    both = np.isfinite(far)  # near <= far: both beams hit something
    gap = np.zeros_like(far)
    np.subtract(far, near, out=gap, where=both)  # not inf - inf where neither hit
    edge = both & (gap > np.maximum(MIXED_EDGE_M, MIXED_EDGE_REL * near))
    lasers, left = np.nonzero(edge & (rng.random(edge.shape) < probability))
    mixed = range_m.copy()
    weight = rng.uniform(0.1, 0.9, left.size)
    mixed[lasers, left + rng.integers(0, 2, left.size)] = near[lasers, left] + weight * gap[lasers, left]
    return mixed


def scan(lidar: Lidar, pose: RigPose, geometry, material_of, dropout_of, rng: np.random.Generator, world=None) -> Scan:
    """Cast all beams from the LiDAR at ``pose``; add mixed returns at depth edges, range noise and dropouts
    (the sensor's: ``lidar.spec``).

    Args:
        material_of: ``prim (N,) -> reflectance (N,)`` in [0, 1].
        dropout_of: ``prim (N,) -> dropout probability (N,)``.
        world: the mesh engine's :class:`~.embree_cast.FrameWorld` of this frame, or None to cast
            ``geometry`` analytically (:func:`.raycast.cast`).
    """
    spec = lidar.spec
    dirs_v = lidar.dirs_velo()
    dirs_w = (dirs_v @ pose.R.T).astype(np.float32)
    bounds = raycast.spherical_bounds(pose.origin, pose.R.T, lidar.elevations_rad, float(lidar.azimuths_rad[0]),
                                      lidar.azimuth_step_rad, len(lidar.azimuths_rad), spec.max_range_m)
    if world is None:
        hits = raycast.cast(pose.origin, dirs_w, geometry, bounds, max_ground_t=spec.max_range_m)
    else:
        hits = world.cast(pose.origin, dirs_w, bounds, max_ground_t=spec.max_range_m)
    range_m = mixed_pixels(hits.t, rng)
    beam = np.broadcast_to(np.arange(len(lidar.elevations_rad))[:, None], range_m.shape)
    ok = np.isfinite(range_m) & (range_m > spec.min_range_m) & (range_m < spec.max_range_m)
    prim = hits.prim[ok]
    keep = rng.random(prim.shape) >= dropout_of(prim)
    r = range_m[ok][keep] + rng.normal(0, spec.range_noise_m, int(keep.sum())).astype(np.float32)
    d = dirs_v[ok][keep]
    points = (d * r[:, None]).astype(np.float32)
    reflect = np.clip(material_of(prim[keep]) + rng.normal(0, REFLECTANCE_NOISE, len(r)), 0, 1).astype(np.float32)
    return Scan(points, reflect, beam[ok][keep].astype(np.int16), prim[keep])


def project(points_velo: np.ndarray, camera: Camera) -> tuple:
    """Project velodyne points into image_02 as KITTI does (nearest point wins per pixel).

    ``p = P_rect_02 @ R_rect_00 @ [R|T] @ x``; points with depth <= 0 or outside the image are
    dropped; pixel = ``round(u), round(v)`` with 0-based pixel centres.

    Returns:
        ``(depth_m H x W float32 (0 = none), index H x W int64 (-1 = none))``, the camera z
        depth of the nearest point per pixel and that point's row in ``points_velo``.
    """
    a, b = camera.velo_to_cam
    p_cam = points_velo.astype(np.float64) @ a.T + b
    k = camera.K
    z = p_cam[:, 2]
    front = z > 0.1
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(k[0, 0] * p_cam[:, 0] / z + k[0, 2])
        v = np.rint(k[1, 1] * p_cam[:, 1] / z + k[1, 2])
    inside = front & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    idx = np.nonzero(inside)[0]
    pix = v[idx].astype(np.int64) * camera.width + u[idx].astype(np.int64)
    n_pixels = camera.height * camera.width
    chosen, where = nearest_per_pixel(pix, z[idx])
    depth = np.zeros(n_pixels, dtype=np.float32)
    index = np.full(n_pixels, -1, dtype=np.int64)
    depth[where] = z[idx[chosen]]
    index[where] = idx[chosen]
    return depth.reshape(camera.height, camera.width), index.reshape(camera.height, camera.width)


_DEPTH_KEY_SCALE = 1e5  #: nearest-point keys order depths to 10 micrometres
_DEPTH_KEY_BITS = 32


def nearest_per_pixel(pix: np.ndarray, z_m: np.ndarray) -> tuple:
    """For points at flat pixel ``pix`` (M,) with depth ``z_m`` (M,), pick the nearest per pixel.

    Returns:
        ``(chosen (K,), pixels (K,))``: indices into the inputs of the winners, and their pixels.
        Ties go to the lower input index, so the result is deterministic.
    """
    if len(pix) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    z_key = np.clip(np.rint(z_m * _DEPTH_KEY_SCALE), 0, 2**_DEPTH_KEY_BITS - 1).astype(np.int64)
    order = np.argsort((pix.astype(np.int64) << _DEPTH_KEY_BITS) | z_key, kind="stable")
    pix_sorted = pix[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = pix_sorted[1:] != pix_sorted[:-1]
    return order[first], pix_sorted[first]
