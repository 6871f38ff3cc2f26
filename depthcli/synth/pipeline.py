"""Frame jobs, the worker pool and the statistics of a ``depthmt synth`` run.

Every random draw comes from a generator seeded by ``(seed, domain, scene, frame, purpose)``,
so the files are identical for a seed whatever the number of workers or the job order.

Work happens in two passes. Pass 1 renders every frame (RGB, dense depth, LiDAR sweep) and
writes everything that depends on that frame alone. Pass 2 builds the KITTI-style annotated
ground truth of each frame from the stored sweeps of its neighbours (needs pass 1 of the whole
drive) and the val_selection_cropped files.
"""

from __future__ import annotations

import json
import multiprocessing
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .. import io
from ..atomic import atomic_write
from ..road import check_camera_height
from ..sensors import (CAMERA_HEIGHT_M, DEFAULT_LIDAR, KITTI_HEIGHT, KITTI_WIDTH, LIDAR_HEIGHT_M, check_lidar_height,
                       lidar_spec)
from . import lidar as lidar_mod
from . import engines, raycast, render, rig, texture, writer
from .materials import (CAR_BODY, CAR_CABIN, FACADE, FENCE, FOLIAGE, GLASS, HEDGE, PERSON, POLE, SIDEWALK, SIGN, TRUNK,
                        TYRE, WALL)
from .scene import Scene, make_scene
from .surface import Surface

VKITTI, KITTI = 0, 1  #: domain codes (part of every seed)
LAYOUTS = ("kitti", "vkitti", "both")
GT_NEIGHBOURS = 5  #: annotated ground truth accumulates frames i-5 .. i+5 (11 sweeps), as KITTI did
GT_TOLERANCE_M = 0.3  #: an accumulated point is kept when |d - dense| < max(0.3 m, 3 % of dense)
GT_TOLERANCE_REL = 0.03
MIN_LINE_POINTS = 20  #: a laser counts as a visible scan line with at least this many points in the crop
DEPTH_HIST_BIN_M = 0.01
DEPTH_HIST_BINS = 25600  #: 0 .. 256 m in 1 cm bins
VAL_FRACTION = 0.2
TMP_DIR = writer.TMP_DIR

#: LiDAR return strength per material (ground = asphalt) and the chance a return is lost
REFLECTANCE = {-1: 0.22, FACADE: 0.45, SIDEWALK: 0.35, CAR_BODY: 0.55, CAR_CABIN: 0.08, POLE: 0.5, SIGN: 0.95,
               TRUNK: 0.3, FOLIAGE: 0.3, HEDGE: 0.3, WALL: 0.4, FENCE: 0.35, GLASS: 0.08, TYRE: 0.1, PERSON: 0.35}
DROPOUT = {CAR_CABIN: 0.45, FOLIAGE: 0.2, HEDGE: 0.08, GLASS: 0.45}


@dataclass(frozen=True)
class Settings:
    """Everything that defines a run's output (all jobs carry it)."""

    out: str
    n_scenes: int
    n_frames: int
    seed: int
    width: int
    height: int
    layout: str
    variations: tuple
    fx: float | None = None
    lidar: str = DEFAULT_LIDAR  #: a ``depthcli.sensors.LIDARS`` name
    lidar_height_m: float = LIDAR_HEIGHT_M
    camera_height_m: float = CAMERA_HEIGHT_M
    camera_variety: bool = False  #: each Virtual KITTI scene its own camera (``rig.varied_camera``)
    geometry: str = "analytic"  #: one of ``engines.GEOMETRIES``

    @property
    def camera(self) -> rig.Camera:
        """The KITTI-layout camera, with the LiDAR at ``lidar_height_m``."""
        return self.camera_of(KITTI)

    def camera_of(self, domain: int, index: int = 0) -> rig.Camera:
        """The camera of ``domain`` (scene ``index``); Virtual KITTI has no LiDAR, so its rig's sits at KITTI's
        place above the camera."""
        if self.camera_variety and domain == VKITTI:
            return rig.varied_camera(_rng(self, VKITTI, index, 0, 7), self.width, self.height)
        lidar_m = self.lidar_height_m if domain == KITTI else round(self.camera_height_m + LIDAR_HEIGHT_M - CAMERA_HEIGHT_M, 6)
        return rig.Camera(self.width, self.height, self.fx, lidar_m, self.camera_height_m)

    def split(self, scene_index: int) -> str:
        """``train`` or ``val`` for a KITTI-style drive (the last ~20 %, at least one, are val)."""
        n_val = max(1, int(round(self.n_scenes * VAL_FRACTION)))
        return "val" if scene_index >= self.n_scenes - n_val else "train"

    def gt_frames(self) -> range:
        """Frames that get annotated ground truth: 5 .. n-6 like KITTI, or all when the drive is shorter than 11."""
        if self.n_frames >= 2 * GT_NEIGHBOURS + 1:
            return range(GT_NEIGHBOURS, self.n_frames - GT_NEIGHBOURS)
        return range(self.n_frames)


def _rng(settings: Settings, domain: int, scene: int, frame: int, purpose: int) -> np.random.Generator:
    return np.random.default_rng([settings.seed, domain, scene, frame, purpose])


_SCENES: dict = {}


def get_scene(settings: Settings, domain: int, index: int) -> Scene:
    """The scene (cached per process); depends only on the seed, domain, index and frame count."""
    key = (settings.seed, domain, index, settings.n_frames, settings.geometry)
    if key not in _SCENES:
        if len(_SCENES) > 8:
            _SCENES.clear()
        _SCENES[key] = make_scene(_rng(settings, domain, index, 0, 0), settings.n_frames, mesh=settings.geometry == "mesh")
    return _SCENES[key]


def _sun_azimuth(settings: Settings, domain: int, index: int) -> float:
    return float(_rng(settings, domain, index, 0, 1).uniform(-np.pi, np.pi))


def _lookup_table(table: dict, default: float, scene: Scene) -> Callable:
    values = np.array([table.get(int(m), default) for m in scene.material] + [table.get(-1, default)], dtype=np.float32)

    def lookup(prim: np.ndarray) -> np.ndarray:
        return values[np.where(prim >= 0, prim, len(values) - 1)]

    return lookup


class _Frame:
    """Ray-cast camera view of one frame: hits, surface, albedo and z-depth."""

    def __init__(self, settings: Settings, domain: int, index: int, frame: int):
        self.scene = get_scene(settings, domain, index)
        self.camera = settings.camera_of(domain, index)
        self.pose = rig.rig_pose(self.scene, frame, self.camera.lidar_height_m)
        self.geometry = self.scene.geometry_at(frame)
        world = engines.mesh_world(settings.geometry, (settings.seed, domain, index, settings.n_frames), self.scene)
        self.world = None if world is None else world.frame(self.geometry)  #: the mesh engine's, or None
        self.origin, self.world_to_cam, self.dirs = rig.camera_world(self.camera, self.pose)
        k = self.camera.K
        self.bounds = raycast.pinhole_bounds(self.origin, self.world_to_cam, k[0, 0], k[1, 1], k[0, 2], k[1, 2],
                                             self.camera.width, self.camera.height)
        self.hits = self.cast(self.origin, self.dirs, self.bounds)
        self.surface = Surface(self.scene, self.geometry, self.hits, self.origin, self.dirs)
        self.albedo = texture.albedo(self.scene, self.surface)
        self.sky = self.hits.prim == raycast.SKY_ID
        self.depth_m = np.where(self.sky, 0.0, self.hits.t).astype(np.float32)  # camera z-depth

    def cast(self, origin: np.ndarray, dirs: np.ndarray, bounds) -> raycast.Hits:
        """Camera rays into this frame, on its engine (:func:`.raycast.cast` or the mesh world's)."""
        if self.world is None:
            return raycast.cast(origin, dirs, self.geometry, bounds)
        return self.world.cast(origin, dirs, bounds)

    def image(self, lighting: render.Lighting, sun_azimuth: float, rng) -> np.ndarray:
        """``H x W x 3`` float32 linear RGB under ``lighting``."""
        sun = render.sun_direction(lighting.sun_elevation_deg, sun_azimuth)
        if max(lighting.sun_colour) > 0 and self.world is not None:
            shadow = render.mesh_shadows(self.surface, self.world, self.scene.material, sun,
                                         (self.camera.height, self.camera.width))
        elif max(lighting.sun_colour) > 0:
            shadow = render.cast_shadows(self.surface, self.geometry, self.scene.material, sun, self.bounds,
                                             (self.camera.height, self.camera.width))
        else:
            shadow = np.zeros(len(self.surface.prim), dtype=bool)
        return render.render(self.scene, self.surface, self.albedo, shadow, self.dirs, lighting, sun, rng)


def _crop_stats(depth_crop: np.ndarray) -> dict:
    valid = depth_crop > 0
    rows = np.nonzero(valid.any(axis=1))[0]
    hist = np.bincount(np.clip((depth_crop[valid] / DEPTH_HIST_BIN_M).astype(np.int64), 0, DEPTH_HIST_BINS - 1),
                       minlength=DEPTH_HIST_BINS)
    return {"coverage": float(valid.mean()), "empty_top": float(rows[0] / depth_crop.shape[0]) if len(rows) else 1.0,
            "hist": hist}


def _crop(a: np.ndarray, camera: rig.Camera) -> np.ndarray:
    top, left, h, w = camera.crop
    return a[top:top + h, left:left + w]


def vkitti_job(settings: Settings, index: int, frame: int) -> dict:
    """Pass 1, Virtual KITTI domain: clean RGB for each variation and the dense depth."""
    f = _Frame(settings, VKITTI, index, frame)
    paths = writer.VkittiPaths(Path(settings.out), index)
    depth_png = io.encode_vkitti_depth(f.depth_m, sky=f.sky)
    sun_az = _sun_azimuth(settings, VKITTI, index)
    for v, variation in enumerate(settings.variations):
        linear = f.image(render.LIGHTING[variation], sun_az, _rng(settings, VKITTI, index, frame, 10 + v))
        writer.write(paths.rgb(variation, frame), io.encode_rgb_jpeg(render.to_srgb_uint8(linear)))
        writer.write(paths.depth(variation, frame), depth_png)
    return {"domain": VKITTI, "images": len(settings.variations)}


def _kitti_lighting(settings: Settings, index: int) -> render.Lighting:
    """KITTI was recorded on bright days: a clone-like sun at a random height, a touch of haze."""
    rng = _rng(settings, KITTI, index, 0, 2)
    base = render.LIGHTING["clone" if rng.random() < 0.7 else "morning"]
    return render.Lighting(float(rng.uniform(25, 60)), base.sun_colour, base.ambient, base.sky_zenith, base.sky_horizon,
                           fog_m=float(rng.uniform(250, 600)), fog_colour=base.sky_horizon, clouds=float(rng.uniform(0, 0.5)))


def _right_depth(f: _Frame) -> np.ndarray:
    """``H x W`` float32 z-depth seen by the right camera (image_03), 0 = sky; for the stereo check."""
    origin, world_to_cam, dirs = rig.camera_world(f.camera, f.pose, rig.P_RECT_03_COL)
    k = f.camera.K
    bounds = raycast.pinhole_bounds(origin, world_to_cam, k[0, 0], k[1, 1], k[0, 2], k[1, 2], f.camera.width,
                                    f.camera.height)
    if f.world is not None:
        t = f.world.depth(origin, dirs, bounds)
        return np.where(np.isfinite(t), t, 0.0).astype(np.float32)
    hits = f.cast(origin, dirs, bounds)
    return np.where(hits.prim == raycast.SKY_ID, 0.0, hits.t).astype(np.float32)


def _consistent(pts_velo: np.ndarray, camera: rig.Camera, col: np.ndarray, dense_m: np.ndarray) -> tuple:
    """Project velodyne points into a camera; ``(keep (M,) bool, pixel (M,), z (M,))`` where
    ``keep`` marks points in the image that agree with that camera's dense depth."""
    a, b = camera.velo_to_cam_of(col)
    p_cam = pts_velo @ a.T.astype(np.float32) + b.astype(np.float32)
    k = camera.K
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(np.float32(k[0, 0]) * p_cam[:, 0] / z + np.float32(k[0, 2]))
        v = np.rint(np.float32(k[1, 1]) * p_cam[:, 1] / z + np.float32(k[1, 2]))
    inside = (z > 0.1) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    pix = np.where(inside, v * camera.width + u, 0).astype(np.int64)
    dense = dense_m.ravel()[pix]
    keep = inside & (dense > 0) & (np.abs(z - dense) < np.maximum(GT_TOLERANCE_M, GT_TOLERANCE_REL * dense))
    return keep, pix, z


def kitti_job(settings: Settings, index: int, frame: int) -> dict:
    """Pass 1, KITTI domain: raw RGB with the camera look, the sweep (.bin) and velodyne_raw."""
    f = _Frame(settings, KITTI, index, frame)
    paths = writer.KittiPaths(Path(settings.out), index, settings.split(index))
    linear = f.image(_kitti_lighting(settings, index), _sun_azimuth(settings, KITTI, index),
                     _rng(settings, KITTI, index, frame, 10))
    rgb = render.camera_look(linear, _rng(settings, KITTI, index, frame, 11))
    writer.write(paths.raw_image(frame), io.encode_rgb_png(rgb))

    sensor = lidar_mod.make_lidar(_rng(settings, KITTI, index, 0, 3), lidar_spec(settings.lidar))
    sweep = lidar_mod.scan(sensor, f.pose, f.geometry, _lookup_table(REFLECTANCE, 0.4, f.scene),
                           _lookup_table(DROPOUT, sensor.spec.dropout, f.scene), _rng(settings, KITTI, index, frame, 12),
                           world=f.world)
    points = np.concatenate([sweep.points_velo, sweep.reflectance[:, None]], axis=1).astype(np.float32)
    writer.write(paths.velodyne_bin(frame), points.tobytes())
    # project what was written (float32), so readers of the .bin reproduce velodyne_raw exactly
    sparse_m, index_px = lidar_mod.project(points[:, :3], f.camera)
    writer.write(paths.velodyne_raw(frame), io.encode_kitti_depth(sparse_m))
    tmp = Path(settings.out) / TMP_DIR / paths.drive / f"{frame:010d}.npy"
    writer.write(tmp, io.encode_npy(f.depth_m))
    writer.write(tmp.with_suffix(".right.npy"), io.encode_npy(_right_depth(f)))

    crop_index = _crop(index_px, f.camera)
    beams = sweep.beam[crop_index[crop_index >= 0]]
    stats = _crop_stats(_crop(sparse_m, f.camera))
    lines = np.bincount(beams, minlength=sensor.spec.n_beams) >= MIN_LINE_POINTS
    stats.update(domain=KITTI, images=1, lines=int(lines.sum()), points_per_sweep=len(points))
    return stats


def accumulate_gt(settings: Settings, index: int, frame: int, dense_m: np.ndarray,
                  right_m: Optional[np.ndarray] = None) -> np.ndarray:
    """``H x W`` float32 annotated ground truth of ``frame``: the sweeps of frames ``frame +- 5``
    (those that exist) moved into this frame, kept where they agree with the dense depth of the
    left camera (and of the right camera, ``right_m``, when given), nearest point per pixel;
    0 = no ground truth."""
    scene = get_scene(settings, KITTI, index)
    camera = settings.camera
    paths = writer.KittiPaths(Path(settings.out), index, settings.split(index))
    here = rig.rig_pose(scene, frame, settings.lidar_height_m)
    clouds = []
    for j in range(max(0, frame - GT_NEIGHBOURS), min(settings.n_frames, frame + GT_NEIGHBOURS + 1)):
        pts = np.frombuffer(paths.velodyne_bin(j).read_bytes(), dtype=np.float32).reshape(-1, 4)[:, :3]
        there = rig.rig_pose(scene, j, settings.lidar_height_m)
        clouds.append(here.world_to_velo(there.velo_to_world(pts.astype(np.float64))))
    pts = np.concatenate(clouds).astype(np.float32)
    # KITTI kept accumulated points only where stereo agreed: a point must match the dense depth
    # of the left camera and be seen, at the same depth, by the right camera too
    keep, pix, z = _consistent(pts, camera, rig.P_RECT_02_COL, dense_m)
    if right_m is not None:
        keep &= _consistent(pts, camera, rig.P_RECT_03_COL, right_m)[0]
    pix, z = pix[keep], z[keep]
    chosen, where = lidar_mod.nearest_per_pixel(pix, z)
    gt = np.zeros(camera.height * camera.width, dtype=np.float32)
    gt[where] = z[chosen]
    return gt.reshape(camera.height, camera.width)


def gt_job(settings: Settings, index: int, frame: int) -> dict:
    """Pass 2, KITTI domain: annotated ground truth and, for val drives, val_selection_cropped."""
    paths = writer.KittiPaths(Path(settings.out), index, settings.split(index))
    camera = settings.camera
    tmp = Path(settings.out) / TMP_DIR / paths.drive / f"{frame:010d}.npy"
    gt = accumulate_gt(settings, index, frame, io.read_npy_depth(tmp), io.read_npy_depth(tmp.with_suffix(".right.npy")))
    writer.write(paths.groundtruth(frame), io.encode_kitti_depth(gt))
    if paths.split == "val":
        top, left, h, w = camera.crop
        rgb = io.read_rgb(paths.raw_image(frame))
        sparse = io.read_kitti_depth(paths.velodyne_raw(frame))
        writer.write(paths.selection("image", frame), io.encode_rgb_png(_crop(rgb, camera)))
        writer.write(paths.selection("velodyne_raw", frame), io.encode_kitti_depth(_crop(sparse, camera)))
        writer.write(paths.selection("groundtruth_depth", frame), io.encode_kitti_depth(_crop(gt, camera)))
        k = camera.K.copy()
        k[0, 2] -= left
        k[1, 2] -= top
        writer.write(paths.selection("intrinsics", frame, ".txt"), writer.intrinsics_text(k).encode())
    stats = _crop_stats(_crop(gt, camera))
    return {"domain": "gt", "gt_coverage": stats["coverage"], "gt_hist": stats["hist"]}


def _run_job(job: tuple) -> dict:
    kind, settings, index, frame = job
    fn = {"vkitti": vkitti_job, "kitti": kitti_job, "gt": gt_job}[kind]
    start = time.process_time()
    result = fn(settings, index, frame)
    result["cpu_s"] = time.process_time() - start
    return result


def _median_from_hist(hist: np.ndarray) -> Optional[float]:
    total = hist.sum()
    if total == 0:
        return None
    return float((np.searchsorted(np.cumsum(hist), total / 2) + 0.5) * DEPTH_HIST_BIN_M)


def _write_scene_files(settings: Settings) -> None:
    out, camera = Path(settings.out), settings.camera
    if settings.layout in ("vkitti", "both"):
        for index in range(settings.n_scenes):
            scene = get_scene(settings, VKITTI, index)
            extrinsics = []
            vkitti_camera = settings.camera_of(VKITTI, index)
            for frame in range(settings.n_frames):
                pose = rig.rig_pose(scene, frame, vkitti_camera.lidar_height_m)
                origin, world_to_cam, _ = rig.camera_world(vkitti_camera, pose)
                m = np.eye(4)
                m[:3, :3] = world_to_cam
                m[:3, 3] = -world_to_cam @ origin
                extrinsics.append(m)
            paths = writer.VkittiPaths(out, index)
            for variation in settings.variations:
                writer.write(paths.intrinsic(variation), writer.vkitti_intrinsic_text(settings.n_frames, vkitti_camera.K).encode())
                writer.write(paths.extrinsic(variation), writer.vkitti_extrinsic_text(extrinsics).encode())
    if settings.layout in ("kitti", "both"):
        cam_to_cam, velo_to_cam = rig.kitti_calib_texts(camera)
        cc, vc = writer.KittiPaths(out, 0, "train").calib_files()
        writer.write(cc, cam_to_cam.encode())
        writer.write(vc, velo_to_cam.encode())


def generate(out, scenes: int, frames: int, seed: int = 0, layout: str = "both",
             size: tuple = (KITTI_WIDTH, KITTI_HEIGHT),
             workers: int = 2, variations: tuple = render.VARIATIONS, progress: Optional[Callable] = None,
             preview: bool = True, fx: float | None = None, lidar: str = DEFAULT_LIDAR,
             lidar_height_m: float | None = None, camera_height_m: float = CAMERA_HEIGHT_M,
             camera_variety: bool = False, geometry: str = "analytic") -> dict:
    """Write a synthetic KITTI / Virtual KITTI 2 dataset under ``out`` and return its statistics.

    Args:
        out: output folder (created). KITTI-style trees go to ``out/kitti`` and ``out/kitti_raw``,
            Virtual KITTI 2 to ``out/vkitti``; ``out/stats.json`` and ``out/preview.png`` beside them.
        scenes: scenes (drives) per domain; frames: frames per scene; seed: the run's seed.
        layout: ``kitti``, ``vkitti`` or ``both``.
        size: ``(width, height)`` in pixels; intrinsics are scaled from KITTI's 1242 x 375.
        fx: another camera's focal length in pixels (square pixels, principal point at KITTI's
            relative place); None = KITTI's intrinsics scaled to ``size``.
        workers: processes (1 = in this process). The output does not depend on it.
        variations: Virtual KITTI variations rendered per scene (see ``render.VARIATIONS``).
        progress: called as ``progress(done, total)`` after each frame job.
        preview: also write ``out/preview.png`` (RGB, LiDAR overlay, dense depth of one frame).
        lidar: the simulated LiDAR, a ``depthcli.sensors.LIDARS`` name; lidar_height_m: its height
            above the road, metres (None: KITTI's place, 0.08 m above the camera). Both shape the
            KITTI layout only. camera_height_m: the camera's height above the road (both layouts).
        camera_variety: each Virtual KITTI scene gets another car's camera (``rig.varied_camera``:
            height, focal length, mounting pitch and roll); the KITTI layout keeps its one camera.
        geometry: ``analytic`` (boxes, cylinders and ellipsoids, cast by :mod:`.raycast`) or ``mesh``
            (triangle meshes on Embree, :mod:`.embree_cast`: cars with glass and wheels, vans, trucks,
            leaf clusters, people, cyclists, poles and signs near the drive; needs ``depthmt[mesh]``).

    Returns:
        The statistics dict also written to ``out/stats.json`` (LiDAR / ground-truth numbers are
        measured on the val_selection-style bottom crops; None where the layout has no KITTI part).

    Raises:
        ValueError: bad layout, variation, size, counts, LiDAR name or height, or geometry.
        DepthmtError: ``geometry="mesh"`` without embreex installed (before anything is written).
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    unknown = [v for v in variations if v not in render.LIGHTING]
    if unknown:
        raise ValueError(f"unknown variation(s) {', '.join(unknown)}; choose from {', '.join(render.VARIATIONS)}")
    if scenes < 1 or frames < 1:
        raise ValueError("need at least one scene and one frame")
    width, height = size
    if width < 16 or height < 16:
        raise ValueError(f"size must be at least 16x16 pixels, got {width}x{height}")
    rig.check_fx(fx, width)
    check_camera_height(camera_height_m)
    rig.check_camera_variety(camera_variety, layout, fx, camera_height_m)
    lidar_height_m = round(camera_height_m + LIDAR_HEIGHT_M - CAMERA_HEIGHT_M, 6) if lidar_height_m is None else lidar_height_m
    lidar_spec(lidar)
    check_lidar_height(lidar_height_m)
    engines.check_geometry(geometry)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    settings = Settings(str(out), scenes, frames, seed, width, height, layout, tuple(variations), fx, lidar,
                        float(lidar_height_m), float(camera_height_m), bool(camera_variety), geometry)
    start = time.perf_counter()

    pass1, pass2 = [], []
    for index in range(scenes):
        for frame in range(frames):
            if layout in ("kitti", "both"):
                pass1.append(("kitti", settings, index, frame))
            if layout in ("vkitti", "both"):
                pass1.append(("vkitti", settings, index, frame))
    if layout in ("kitti", "both"):
        pass2 = [("gt", settings, index, frame) for index in range(scenes) for frame in settings.gt_frames()]
    total = len(pass1) + len(pass2)
    results = []

    def run_all(pool_map):
        for jobs in (pass1, pass2):
            for result in pool_map(jobs):
                results.append(result)
                if progress:
                    progress(len(results), total)

    _write_scene_files(settings)
    if workers > 1:
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            chunk = engines.chunk_size(geometry, len(pass1), len(pass1) // scenes, workers)
            run_all(lambda jobs: pool.imap_unordered(_run_job, jobs, chunksize=chunk if jobs is pass1 else 1))
    else:
        run_all(lambda jobs: map(_run_job, jobs))
    elapsed = time.perf_counter() - start

    stats = _summarise(settings, results, elapsed)
    if preview:
        writer.write_preview(settings, out / "preview.png")
    shutil.rmtree(out / TMP_DIR, ignore_errors=True)
    stats["tree_sha256"] = writer.tree_sha256(out)
    atomic_write(out / "stats.json", (json.dumps(stats, indent=2) + "\n").encode(), overwrite=True)
    return stats


def _summarise(settings: Settings, results: list, elapsed: float) -> dict:
    kitti = [r for r in results if r["domain"] == KITTI]
    gts = [r for r in results if r["domain"] == "gt"]
    n_vkitti = sum(1 for r in results if r["domain"] == VKITTI)
    crop = settings.camera.crop

    def mean(key, rows, scale=1.0):
        return round(float(np.mean([r[key] for r in rows])) * scale, 3) if rows else None

    hist = np.sum([r["hist"] for r in kitti], axis=0) if kitti else np.zeros(1)
    gt_hist = np.sum([r["gt_hist"] for r in gts], axis=0) if gts else np.zeros(1)
    median = _median_from_hist(hist)
    gt_median = _median_from_hist(gt_hist)
    rendered = len(kitti) + n_vkitti
    return {
        "seed": settings.seed, "scenes": settings.n_scenes, "frames_per_scene": settings.n_frames,
        "layout": settings.layout, "geometry": settings.geometry, "size": [settings.width, settings.height],
        "crop": [crop[3], crop[2]],
        "lidar": settings.lidar, "lidar_height_m": settings.lidar_height_m, "camera_height_m": settings.camera_height_m,
        "variations": list(settings.variations) if settings.layout != "kitti" else [],
        "vkitti_cameras": [settings.camera_of(VKITTI, i).facts() for i in range(settings.n_scenes)]
        if settings.camera_variety else None,
        "kitti_frames": len(kitti), "vkitti_frames": n_vkitti, "gt_frames": len(gts),
        "images_written": int(sum(r.get("images", 0) for r in results)),
        "velodyne_coverage_pct": mean("coverage", kitti, 100),
        "visible_scan_lines": mean("lines", kitti),
        "empty_top_fraction": mean("empty_top", kitti),
        "gt_coverage_pct": mean("gt_coverage", gts, 100),
        "median_velodyne_depth_m": None if median is None else round(median, 2),
        "median_gt_depth_m": None if gt_median is None else round(gt_median, 2),
        "points_per_sweep_in_window": mean("points_per_sweep", kitti),
        "wall_s": round(elapsed, 2),
        "cpu_s": round(float(sum(r["cpu_s"] for r in results)), 2),
        "cpu_s_per_kitti_frame": round(float(sum(r["cpu_s"] for r in results if r["domain"] in (KITTI, "gt"))
                                             / len(kitti)), 3) if kitti else None,
        "cpu_s_per_vkitti_frame": round(float(sum(r["cpu_s"] for r in results if r["domain"] == VKITTI)
                                              / n_vkitti), 3) if n_vkitti else None,
        "frames_per_s": round(rendered / elapsed, 2) if elapsed > 0 else None,
        "frames_per_s_note": "rendered camera poses (each KITTI frame: RGB + dense depth + LiDAR; each vKITTI "
                             "frame: dense depth + one RGB per variation) / wall time, including pass 2 and writing",
    }
