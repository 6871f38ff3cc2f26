"""DG from LiDAR scans alone: hold rings or points out of each scan and learn to predict them.

No ground truth is needed, only raw scans with their calibration, so the owner of any LiDAR
(64, 32 or 16 beams) can fit DG to it. Each step draws a scan, splits its returns into an input
(every k-th laser ring from a random phase, k in ``ring_steps``, then a random ``keep`` fraction
of those points) and the held-out rest, and trains DG with L1 on the held-out returns::

    scans (KITTI raw: velodyne .bin + calib) -> rings -> [input | held out] -> DG -> L1

Inputs denser than one scan (accumulated scans, KITTI's annotated depth) need their own
samples: with ``annotated`` ground truth (a KITTI depth-completion root), an
``accumulated_fraction`` of the samples of frames that have it take a random 5-50 % of its
pixels as input and the rest as the target. The held-out returns of a scan lie on its laser
rings, so ring and point splits alone never teach DG the pixels between rings; an
``annotated_target`` share of those frames' scan splits is scored on the annotated depth of
every pixel the input does not measure instead.

So that ``estimate`` (DG on SG's dense output) stays sound, a ``dense_fraction`` of the samples
gives DG the frozen SG's output on the scan's camera image instead (where ``image_02/data``
has it; SG sees the whole frame, as in ``estimate``). Their target is every return of the crop
(DG learns to correct SG) or, with ``dense_target="input"``, SG's output itself (DG passes it
through, and ``estimate`` stays SG's answer).

A fill-choice run (``fill_choice`` ``"denser"`` or ``"rings"``) trains one of DG's learned fill
choices and nothing else (:func:`dg_answers`): DG answers a few seeded inputs per frame once, on the
whole frame, and the choice learns to weigh that answer and the classical fills per pixel.

A scan's rings come from its point order: a spinning LiDAR stores each laser's turn in
azimuth order, so the azimuth jumps back where a new ring starts (KITTI raw scans, and the ones
``depthmt synth`` writes). SG is copied unchanged from the starting weights (``init``), so the
result estimates as before and completes as trained.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import torch

from ..config import ModelConfig
from ..data import DepthSample, index_val_selection
from ..eigen import project_points, projection_matrix
from ..fills import coarse_rings, completion_fills, fine_rings, row_fills
from ..errors import DataError, InputError
from ..evaluate import evaluate_completion
from ..inference import DepthPredictor, build_model, pick_device
from ..io import read_calib_file, read_kitti_depth, read_rgb, read_velodyne_points
from ..legacy import convert_dg
from ..models import DepthModel
from ..transforms import crop_to, pad_to_stride, rgb_to_tensor
from ..weights import load_resolved, save_checkpoint
from . import losses
from . import run_folder as run
from .scan_config import FILL_CHOICE_VAL_SHARE, FILL_CHOICE_WIDTH, SCAN_CONFIG_NAME, WHOLE_SCAN_CHOICES, ScanConfig

#: SG answers kept for SG-output samples (a frame's answer is reused; beyond this many, the oldest go)
SG_CACHE_FRAMES = 512
#: a new ring starts where the azimuth jumps back by more than this (radians; a point step is ~0.003)
RING_BACKSTEP_RAD = 0.5


@dataclass
class Scan:
    """One scan projected to image_02: flat pixel index, depth (m) and ring of each visible return."""

    shape: tuple[int, int]
    pixel: np.ndarray
    depth_m: np.ndarray
    ring: np.ndarray
    rgb: Path | None = None
    annotated: Path | None = None


def scan_map(scan: Scan) -> np.ndarray:
    """``scan`` as an ``H x W`` float32 depth map (metres, 0 = no return)."""
    depth = np.zeros(scan.shape, np.float32)
    depth.reshape(-1)[scan.pixel] = scan.depth_m
    return depth


def scan_rings(points: np.ndarray) -> np.ndarray:
    """Ring index of every point of a scan stored in firing order (``N x >=3``, x fwd, y left).

    Within a laser's turn the azimuth moves steadily one way (gaps from missing returns only
    skip ahead); a new turn starts where it jumps back by more than ``RING_BACKSTEP_RAD``: the
    +-pi wrap of a full turn, or the start of the next laser in a scan of a window.
    """
    step = np.diff(np.arctan2(points[:, 1], points[:, 0]))
    direction = np.sign(np.median(step)) or 1.0
    starts = step * direction < -RING_BACKSTEP_RAD
    return np.concatenate([[0], np.cumsum(starts)]).astype(np.int32)


def load_scan(velodyne: Path, date_dir: Path, camera: int = 2, shape: tuple[int, int] | None = None) -> Scan:
    """Read a KITTI raw scan and project its returns to ``image_0{camera}`` (nearest per pixel).

    Raises:
        DataError: unreadable, non-finite or empty scan (no return in the image), or
            calibration without the entries the projection needs.
    """
    try:
        points = read_velodyne_points(velodyne)
        cam_to_cam = read_calib_file(date_dir / "calib_cam_to_cam.txt",
                                     {"R_rect_00": 9, f"P_rect_0{camera}": 12, **({} if shape else {f"S_rect_0{camera}": 2})})
        velo_to_cam = read_calib_file(date_dir / "calib_velo_to_cam.txt", {"R": 9, "T": 3})
    except InputError as exc:
        raise DataError(str(exc)) from None
    projection, default_shape = projection_matrix(cam_to_cam, velo_to_cam, camera)
    height, width = shape or default_shape
    pixel, depth, rows = project_points(points, projection, (height, width))
    if not len(pixel):
        raise DataError(f"{velodyne}: none of its {len(points)} points falls in image_0{camera}; "
                        "an empty scan, or the calibration beside it is wrong")
    rgb = velodyne.parents[2] / f"image_0{camera}" / "data" / f"{velodyne.stem}.png"
    return Scan((int(height), int(width)), pixel, depth, scan_rings(points)[rows], rgb if rgb.is_file() else None)


def annotated_depth(kitti_root: Path | None, velodyne: Path, camera: int = 2) -> Path | None:
    """The KITTI annotated depth PNG of a raw scan's frame, if ``kitti_root`` has one."""
    if kitti_root is None:
        return None
    drive, frame = velodyne.parents[2].name, velodyne.stem
    for split in ("train", "val"):
        path = (Path(kitti_root) / "data_depth_annotated" / split / drive / "proj_depth" / "groundtruth"
                / f"image_0{camera}" / f"{frame}.png")
        if path.is_file():
            return path
    return None


def index_scans(raw_root: Path) -> list[tuple[Path, Path]]:
    """``(velodyne .bin, date folder)`` of every scan under a KITTI raw root.

    Raises:
        DataError: no scan found.
    """
    found = [(path, path.parents[3]) for path in sorted(Path(raw_root).glob("*/*_sync/velodyne_points/data/*.bin"))]
    if not found:
        raise DataError(f"{raw_root}: no scans found; expected <root>/<date>/<date>_drive_<id>_sync/"
                        "velodyne_points/data/<frame>.bin and <root>/<date>/calib_*.txt")
    return found


def split_scan(scan: Scan, cfg: ScanConfig, rng: np.random.Generator,
               dense_input: Callable[[Scan, tuple[slice, slice]], np.ndarray] | None = None,
               accumulated: np.ndarray | None = None, ground_truth: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """A random ``(input, held-out)`` pair of ``crop_hw`` depth maps (metres, 0 = none) from one scan.

    With ``dense_input`` (``(scan, crop) -> H x W`` metres) the input is that map and every
    return of the crop is the target. With ``accumulated`` (the frame's ``H x W`` annotated
    depth) a random share of its pixels is the input and the rest the target. With
    ``ground_truth`` (the same map) the input is a ring / point split of the scan as usual and
    the target is ``ground_truth`` at every pixel the input does not measure.
    """
    height, width = scan.shape
    crop_h, crop_w = cfg.crop_hw
    band = min(cfg.crop_band, height)
    top = height - band + int(rng.integers(0, band - crop_h + 1))
    left = int(rng.integers(0, width - crop_w + 1))
    cut = (slice(top, top + crop_h), slice(left, left + crop_w))
    if accumulated is not None:
        crop = accumulated[cut]
        keep = (crop > 0) & (rng.random(crop.shape) < rng.uniform(*cfg.accumulated_keep))
        return np.where(keep, crop, 0.0).astype(np.float32), np.where(keep, 0.0, crop).astype(np.float32)
    if dense_input is not None:
        chosen = np.zeros(len(scan.pixel), bool)
    else:
        k = int(rng.choice(cfg.ring_steps))
        chosen = (scan.ring % k) == rng.integers(k)
        # all rings in full would hold nothing out: k = 1 always drops points
        keep = 1.0 if k > 1 and rng.random() < cfg.full_rings else rng.uniform(*cfg.keep_range)
        chosen &= rng.random(len(chosen)) < keep
    source, target = np.zeros(height * width, np.float32), np.zeros(height * width, np.float32)
    source[scan.pixel[chosen]] = scan.depth_m[chosen]
    target[scan.pixel[~chosen]] = scan.depth_m[~chosen]
    source = dense_input(scan, cut) if dense_input is not None else source.reshape(height, width)[cut]
    if ground_truth is not None and dense_input is None:
        return source, np.where(source > 0, 0.0, ground_truth[cut]).astype(np.float32)
    return source, target.reshape(height, width)[cut]


def sg_input(model: DepthModel, device: torch.device) -> Callable[[Scan, tuple[slice, slice]], np.ndarray]:
    """``(scan, crop) -> SG's depth on that crop of the scan's image`` (frozen SG, no gradient).

    SG sees the whole frame, padded as ``estimate`` pads it, and its answer is then cut to the
    crop: SG reads depth from where a pixel sits in the frame, so SG on a crop alone would be a
    different input from the one ``estimate`` gives DG. SG is frozen, so each frame's answer is
    computed once and kept (float16; the ``SG_CACHE_FRAMES`` most recently used, ~0.9 MB each at KITTI's size).
    """
    cache: OrderedDict[Path, np.ndarray] = OrderedDict()

    @torch.no_grad()
    def dense(scan: Scan, cut: tuple[slice, slice]) -> np.ndarray:
        if scan.rgb not in cache:
            was_training = model.sg.training
            model.sg.eval()
            try:
                rgb = read_rgb(scan.rgb)
            except InputError as exc:
                raise DataError(str(exc)) from None
            padded, size = pad_to_stride(rgb_to_tensor([rgb]), model.config.stride, "replicate")
            depth = crop_to(model.sg(padded.to(device)), size)[0, 0].float().cpu().numpy()
            model.sg.train(was_training)
            cache[scan.rgb] = depth.astype(np.float16)
            if len(cache) > SG_CACHE_FRAMES:
                cache.popitem(last=False)
        cache.move_to_end(scan.rgb)
        return cache[scan.rgb][cut].astype(np.float32)

    return dense


#: a fill-choice run's inputs per frame (a seeded share of its annotated depth or of its scan), DG's answer computed once
CHOICE_DRAWS = 4
#: a fill-choice sample's maps reach this far around its crop (its line fills and nearest return see past the crop)
CHOICE_MARGIN_PX = 32


class ChoiceSample(NamedTuple):
    """One fill-choice training sample: crops of the input, DG's answer to the whole frame's input, and the target."""

    source: np.ndarray
    answer: np.ndarray
    target: np.ndarray


def dg_answers(model: DepthModel, device: torch.device, cfg: ScanConfig, gt_cache: dict
               ) -> Callable[[int, Scan, np.random.Generator], ChoiceSample]:
    """``(scan number, scan, rng) -> ChoiceSample``: a fill-choice run's samples.

    Each frame has ``CHOICE_DRAWS`` inputs drawn from a generator seeded by ``(cfg.seed, scan
    number, draw)``: for ``fill_choice="denser"`` an ``accumulated_keep`` share of its annotated
    depth (the rest of it the target), for ``"rings"`` a ``ring_keep`` share of its scan's returns
    (the held-out returns the target), for ``"coarse"`` and ``"fine"`` the whole scan (one input a frame; its
    annotated depth the target). DG answers each on the whole frame (padded as ``complete`` pads it; DG is frozen): DG on a crop
    alone would answer otherwise than ``complete`` does; for those two with the fills ``complete``
    puts on it before that choice (:func:`~depthcli.fills.completion_fills` with DG's other choices). Every answer is kept (~3.7 MB an
    input at KITTI's size, both maps). A sample is a random ``crop_hw`` crop of the frame's band
    with ``CHOICE_MARGIN_PX`` more on each side, where the frame has them: the fills the choice
    weighs reach past a crop, so they are computed on the wider maps, and the target is the
    crop's alone.
    """
    cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray | None]] = {}

    @torch.no_grad()
    def sample(number: int, scan: Scan, rng: np.random.Generator) -> ChoiceSample:
        draw = int(rng.integers(CHOICE_DRAWS))
        draw = 0 if cfg.fill_choice in WHOLE_SCAN_CHOICES else draw  # one input a frame: its whole scan
        if (number, draw) not in cache:
            made = np.random.default_rng([cfg.seed, number, draw])
            if cfg.fill_choice == "denser":
                truth = _annotated_depth(scan, gt_cache)
                keep = (truth > 0) & (made.random(truth.shape) < made.uniform(*cfg.accumulated_keep))
            elif cfg.fill_choice in WHOLE_SCAN_CHOICES:
                truth = scan_map(scan)
                keep = truth > 0
            else:  # a random share of the scan's returns in, the rest held out
                truth = scan_map(scan)
                keep = (truth > 0) & (made.random(truth.shape) < made.uniform(*cfg.ring_keep))
            source = np.where(keep, truth, 0.0).astype(np.float32)
            padded, size = pad_to_stride(torch.from_numpy(source)[None, None], model.config.stride, "zeros")
            answer = crop_to(model.complete(padded.to(device)), size)
            if cfg.fill_choice in WHOLE_SCAN_CHOICES:  # as complete gives it to that choice
                given = torch.from_numpy(source)[None, None].to(device)
                answer = completion_fills(given, answer.float(), *[None if c is None else c.weight_list()
                                                                    for c in (model.dg.choice, model.dg.ring_choice)],
                                          choice_median=model.config.dg_choice_median)
            answer = answer[0, 0].float().cpu().numpy()
            cache[number, draw] = source, answer, (np.where(keep, 0.0, truth).astype(np.float32)
                                                  if cfg.fill_choice == "rings" else None)
        source, answer, held_out = cache[number, draw]
        height, width = scan.shape
        crop_h, crop_w = cfg.crop_hw
        band = min(cfg.crop_band, height)
        top = height - band + int(rng.integers(0, band - crop_h + 1))
        left = int(rng.integers(0, width - crop_w + 1))
        # the maps reach CHOICE_MARGIN_PX beyond the crop on each side (shifted to stay in the frame), so
        # that the fills the choice weighs see what they see on the whole frame; only the crop is scored
        outer_h, outer_w = min(crop_h + 2 * CHOICE_MARGIN_PX, height), min(crop_w + 2 * CHOICE_MARGIN_PX, width)
        y0 = min(max(top - CHOICE_MARGIN_PX, 0), height - outer_h)
        x0 = min(max(left - CHOICE_MARGIN_PX, 0), width - outer_w)
        cut = (slice(y0, y0 + outer_h), slice(x0, x0 + outer_w))
        scored = np.zeros((outer_h, outer_w), bool)
        scored[top - y0:top - y0 + crop_h, left - x0:left - x0 + crop_w] = True
        truth = _annotated_depth(scan, gt_cache)[cut] if held_out is None else held_out[cut]
        target = np.where(scored & (source[cut] <= 0), truth, 0.0).astype(np.float32)
        return ChoiceSample(source[cut], answer[cut], target)

    return sample


def _annotated_depth(scan: Scan, cache: dict) -> np.ndarray:
    """``scan``'s annotated depth (metres), read once."""
    if scan.annotated not in cache:
        try:
            depth = read_kitti_depth(scan.annotated)
        except InputError as exc:
            raise DataError(str(exc)) from None
        if depth.shape != scan.shape:
            raise DataError(f"{scan.annotated}: annotated depth is {depth.shape[0]}x{depth.shape[1]} but its scan's "
                            f"image is {scan.shape[0]}x{scan.shape[1]}; give the --annotated root of this raw tree")
        cache[scan.annotated] = depth
    return cache[scan.annotated]


def draw_pair(scan: Scan, cfg: ScanConfig, rng: np.random.Generator, dense, gt_cache: dict) -> tuple[np.ndarray, np.ndarray]:
    """One training pair of ``scan``: accumulated, SG-dense or ring/point split, by the fractions in ``cfg``."""
    ground_truth = None
    if scan.annotated is not None:
        if rng.random() < cfg.accumulated_fraction:
            return split_scan(scan, cfg, rng, accumulated=_annotated_depth(scan, gt_cache))
        # with annotated_target 0 no number is drawn: a seed gives the samples it gave before the option
        if cfg.annotated_target > 0 and rng.random() < cfg.annotated_target:
            ground_truth = _annotated_depth(scan, gt_cache)
    use_sg = scan.rgb is not None and rng.random() < cfg.dense_fraction
    source, target = split_scan(scan, cfg, rng, dense if use_sg else None, ground_truth=ground_truth)
    return (source, source.copy()) if use_sg and cfg.dense_target == "input" else (source, target)


def score_dirs(model: DepthModel, dirs: list[Path], samples_of: Callable[[Path], list[DepthSample]],
               device: torch.device, denser_share: float | None = None) -> dict[str, dict[str, float]]:
    """Devkit RMSE / MAE (mm) of ``depthmt complete`` with ``model`` on each val_selection-layout
    folder: on its scans, or with ``denser_share`` on that share of its ground truth (the rest scored)."""
    predictor = DepthPredictor(model, device, "fp32")  # an eval-mode copy: the inference path itself
    results = {}
    for folder in dirs:
        metrics = evaluate_completion(predictor.complete, samples_of(folder), split=folder.name,
                                      denser_share=denser_share).metrics
        results[folder.name] = {"rmse_mm": metrics["rmse_mm"], "mae_mm": metrics["mae_mm"]}
    return results




def starting_model(init: str | None, dg_input: str | None = None) -> tuple[DepthModel, str]:
    """The starting model and where its weights came from: ``init``'s weights with a ``dg_input`` DG.

    ``dg_input`` None keeps ``init``'s design (``"fill"`` for the paper's DG). ``init``'s own DG
    continues if it already has that design; otherwise :func:`depthcli.legacy.convert_dg` grows
    a new one from it (a fill DG into a snap DG that answers about the same).
    """
    config, state, resolved = load_resolved(init)
    dg_input = dg_input or (config.dg_input if config.dg_input != "sparse" else "fill")
    if config.dg_input == dg_input:
        return build_model(config, state, str(resolved.path)), str(resolved.path)
    return convert_dg(config, state, dg_input), str(resolved.path)


#: a whole-scan ``--fill-choice`` -> (the detector of its scans, what they are, how to make some)
WHOLE_SCAN_KINDS = {
    "coarse": (coarse_rings, "returns pixels apart along each ring, as a VLP-16's or VLP-32C's",
               "depthmt synth --lidar vlp-16"),
    "fine": (fine_rings, "rings a few rows apart on the road, as a 128-beam LiDAR's", "depthmt synth --lidar os1-128"),
}
#: ``--fill-choice`` kind -> (its ModelConfig field, its DenseGenerator attribute)
CHOICE_PARTS = {"denser": ("dg_choice", "choice"), "rings": ("dg_ring_choice", "ring_choice"),
                "coarse": ("dg_coarse_choice", "coarse_choice"), "fine": ("dg_fine_choice", "fine_choice")}


def fill_choice_of(model: DepthModel, kind: str) -> "torch.nn.Module | None":
    """DG's learned fill choice ``kind`` (a key of :data:`CHOICE_PARTS`); None if it has none."""
    return getattr(model.dg, CHOICE_PARTS[kind][1])


def with_fill_choice(model: DepthModel, kind: str = "denser", width: int = FILL_CHOICE_WIDTH) -> DepthModel:
    """``model`` itself if its DG has the learned fill choice ``kind`` (a key of :data:`CHOICE_PARTS`),
    else a copy with a new one of ``width`` channels (every other weight as it was)."""
    field, attribute = CHOICE_PARTS[kind]
    if getattr(model.config, field):
        return model
    grown = DepthModel(dataclasses.replace(model.config, **{field: width}))
    missing, unexpected = grown.load_state_dict(model.state_dict(), strict=False)
    assert not unexpected and all(key.startswith(f"dg.{attribute}.") for key in missing), (missing, unexpected)
    return grown


def _shared_parts(a: Path, b: Path) -> int:
    """How many leading path components the two folders share (after resolving them)."""
    count = 0
    for x, y in zip(a.resolve().parts, b.resolve().parts):
        if x != y:
            break
        count += 1
    return count


def load_scans(raw_roots: tuple[Path, ...], annotated: tuple[Path, ...]) -> list[Scan]:
    """Every scan under ``raw_roots``, projected once, with its frame's annotated depth from ``annotated`` if any.

    Where several ``annotated`` roots hold a frame of that drive and number (``depthmt synth``
    trees all name their drives alike), the one nearest to the scan's raw root in the file tree
    is taken (``OUT/kitti`` for ``OUT/kitti_raw``); ties in the order given.
    """
    scans = []
    for root in raw_roots:
        ordered = sorted(annotated, key=lambda k: -_shared_parts(root, k))  # stable: ties keep their order
        for velodyne, date_dir in index_scans(root):
            found = next((a for a in (annotated_depth(k, velodyne) for k in ordered) if a is not None), None)
            scans.append(dataclasses.replace(load_scan(velodyne, date_dir), annotated=found))
    return scans


@dataclass
class ScanRun:
    """What a train-dg checkpoint holds besides the step: the model, DG's optimiser, the sampling RNG."""

    model: DepthModel
    optimiser: torch.optim.Optimizer
    rng: np.random.Generator

    def save(self, path: Path, step: int, cfg: ScanConfig, meta: dict, device: torch.device,
             training_state: bool = True) -> str:
        """Write ``path`` (a checkpoint :mod:`depthcli.weights` reads; with the training state to resume)."""
        extra = {}
        if training_state:
            extra = {"optimizers": {"dg": self.optimiser.state_dict()}, "rng": run.rng_state(device),
                     "scan_rng": self.rng.bit_generator.state, "scan_config": cfg.to_dict()}
        return save_checkpoint(path, self.model.config, self.model.state_dict(), step=step, meta=meta, **extra)

    def load(self, checkpoint: dict, device: torch.device) -> int:
        """Continue from a train-dg checkpoint; returns its step."""
        self.optimiser.load_state_dict(checkpoint["optimizers"]["dg"])
        self.rng.bit_generator.state = checkpoint["scan_rng"]
        run.set_rng_state(checkpoint["rng"], device)
        return int(checkpoint["step"])


def _start(cfg: ScanConfig, init: str | None, checkpoint: dict | None, where: torch.device
           ) -> tuple[ScanRun, str, int]:
    """``(run state, where the starting weights came from, first step)``: from ``init``, or resumed."""
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    if checkpoint is not None:
        if "scan_rng" not in checkpoint:
            raise DataError("--resume: the checkpoint is not one of depthmt train-dg (no scan sampling state)")
        model = build_model(ModelConfig.from_dict(checkpoint["config"]), checkpoint["model"], "--resume checkpoint")
        init_path = str(checkpoint.get("meta", {}).get("scan_training", {}).get("init", "the resumed checkpoint"))
    else:
        model, init_path = starting_model(init, cfg.dg_input)
        model = with_fill_choice(model, cfg.fill_choice) if cfg.fill_choice else model
    # a fill-choice run leaves DG as it is: eval mode, so that its BatchNorm statistics stay too
    model = model.to(where).train(not cfg.fill_choice)
    if not cfg.fill_choice and (cfg.crop_hw[0] % model.config.stride or cfg.crop_hw[1] % model.config.stride):
        raise DataError(f"--crop must be a multiple of the network stride {model.config.stride}")
    trained = fill_choice_of(model, cfg.fill_choice) if cfg.fill_choice else model.dg
    state = ScanRun(model, torch.optim.Adam(trained.parameters(), lr=cfg.lr), rng)
    return state, init_path, state.load(checkpoint, where) if checkpoint is not None else 0


def scan_step(state: ScanRun, cfg: ScanConfig, step: int, pairs: list[tuple[np.ndarray, ...]],
              device: torch.device) -> torch.Tensor | None:
    """One optimiser step on ``pairs`` (``H x W`` metres): of DG on (input, held-out target) pairs,
    or of DG's fill choice on :class:`ChoiceSample` samples. Its loss, or None."""
    for group in state.optimiser.param_groups:
        group["lr"] = cfg.lr_at(step)
    source = torch.from_numpy(np.stack([p[0] for p in pairs]))[:, None].to(device)
    target = torch.from_numpy(np.stack([p[-1] for p in pairs]))[:, None].to(device)
    if cfg.fill_choice:  # DG's answer with the fills before the choice, as complete gives it to the choice
        answer = torch.from_numpy(np.stack([p.answer for p in pairs]))[:, None].to(device)
        # the whole-scan choices' fills were made per frame
        given = answer if cfg.fill_choice in WHOLE_SCAN_CHOICES else row_fills(source, answer)
        chosen = fill_choice_of(state.model, cfg.fill_choice)(source, given)
        loss = losses.scan_loss(chosen, source, target, 0.0, cfg.loss)
    else:
        loss = losses.scan_loss(state.model.complete(source), source, target, cfg.input_weight, cfg.loss)
    if loss is not None and not torch.isfinite(loss):
        raise DataError(f"non-finite loss at step {step + 1} ({loss.item():.4g}); stopped before that update, the last "
                        f"checkpoint ({run.CHECKPOINT_NAME}) is kept; try a lower --lr")
    if loss is not None:
        state.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        state.optimiser.step()
    return loss


def train_dg_on_scans(cfg: ScanConfig, raw_roots: tuple[Path, ...], init: str | None = None, val_dirs: tuple[Path, ...] = (),
                      device: str = "auto", on_event: Callable[[str, dict], None] | None = None,
                      annotated: tuple[Path, ...] = (), resume: str | None = None, overwrite: bool = False) -> Path:
    """Fit DG to the scans under ``raw_roots`` (see the module docstring), writing the run folder ``cfg.out``.

    The run folder is :mod:`depthcli.train.run_folder`'s: ``scan_config.json`` (this run's
    :class:`ScanConfig`), ``log.jsonl``, ``ckpt.pt`` (every ``ckpt_every`` steps, with DG's
    optimiser and the RNGs; ``resume`` ``"auto"`` or a path continues it exactly) and
    ``final.pt`` (+ ``.sha256``): the full model, SG from ``init`` unchanged, the new DG.

    A folder holding a run is refused unless resuming it or ``overwrite`` (which deletes that
    run's files when training starts).

    Raises:
        DataError: no scans, unreadable files, a crop larger than the scans' images or not a
            multiple of the network stride, a checkpoint to resume that is not train-dg's, a
            run folder holding a run (neither resumed nor ``overwrite``), a ``val_dirs`` folder
            with nothing to score, or a non-finite loss (the last checkpoint is kept).
    """
    emit = on_event or (lambda kind, payload: None)
    out = Path(cfg.out)
    checkpoint = run.read_resume_checkpoint(out, resume)
    run.claim(out, checkpoint is not None, overwrite, resume is not None)  # a run is never replaced unasked
    where = pick_device(device)
    scans = load_scans(raw_roots, annotated)
    if cfg.fill_choice in ("denser",) + WHOLE_SCAN_CHOICES:  # these train on annotated depth
        scans = [scan for scan in scans if scan.annotated is not None]
        if not scans:
            raise DataError(f"--fill-choice {cfg.fill_choice} trains on annotated depth: no scan under --scans has a "
                            "frame in an --annotated root; give the KITTI depth-completion root(s) of those frames")
    if cfg.fill_choice in WHOLE_SCAN_CHOICES:
        detector, what, example = WHOLE_SCAN_KINDS[cfg.fill_choice]
        scans = [scan for scan in scans if bool(detector(torch.from_numpy(scan_map(scan))[None, None])[0])]
        if not scans:
            raise DataError(f"--fill-choice {cfg.fill_choice} trains the choice complete puts on whole scans of "
                            f"{cfg.fill_choice} rings ({what}): no scan under --scans is one; give such scans ({example})")
    if any(s.shape[0] < cfg.crop_hw[0] or s.shape[1] < cfg.crop_hw[1] for s in scans):
        raise DataError(f"--crop {cfg.crop_hw[0]}x{cfg.crop_hw[1]} is larger than some scans' images")
    state, init_path, start_step = _start(cfg, init, checkpoint, where)
    gt_cache: dict[Path, np.ndarray] = {}
    dense = sg_input(state.model, where)
    choice_sample = dg_answers(state.model, where, cfg, gt_cache)
    val_samples = {folder: index_val_selection(folder, layout="folder") for folder in val_dirs}
    for folder, (samples, report) in val_samples.items():  # before the run folder is written
        if not samples:
            raise DataError(f"--val-dir {folder}: no frame with its velodyne_raw and groundtruth_depth "
                            f"({report.summary()}); give a folder in the val_selection_cropped layout")
    samples_of = lambda folder: val_samples[folder][0]  # noqa: E731
    run.start(out, cfg, fresh=checkpoint is None, name=SCAN_CONFIG_NAME)
    log = run.Log(out, start_step)
    meta = lambda val: {"scan_training": {**dataclasses.asdict(cfg), "raw_roots": [str(r) for r in raw_roots],  # noqa: E731
                                          "init": init_path, "annotated": [str(a) for a in annotated],
                                          "scans": len(scans), "val": val}}
    emit("start", {"scans": len(scans), "annotated": sum(s.annotated is not None for s in scans), "init": init_path,
                   "device": str(where), "start_step": start_step})
    share = FILL_CHOICE_VAL_SHARE if cfg.fill_choice == "denser" else None
    val = score_dirs(state.model, list(val_dirs), samples_of, where, share) if val_dirs and start_step == 0 else {}
    if val:
        emit("val", {"step": 0, "val": val})
    # -- the loop: split, complete, loss on the held-out returns
    started, completed, before = time.perf_counter(), start_step, state.rng.bit_generator.state
    try:
        for step in range(start_step, cfg.steps):
            before = state.rng.bit_generator.state  # an interrupted step is redone from the same samples
            if cfg.fill_choice:
                numbers = [int(state.rng.integers(len(scans))) for _ in range(cfg.batch_size)]
                pairs = [choice_sample(number, scans[number], state.rng) for number in numbers]
            else:
                pairs = [draw_pair(scans[state.rng.integers(len(scans))], cfg, state.rng, dense, gt_cache)
                         for _ in range(cfg.batch_size)]
            loss = scan_step(state, cfg, step, pairs, where)
            done = completed = step + 1
            if done % cfg.log_every == 0 or done == cfg.steps:
                record = {"step": done, "loss": loss.item() if loss is not None else float("nan"), "lr": cfg.lr_at(step),
                          "seconds_per_step": (time.perf_counter() - started) / (done - start_step), "time": time.time()}
                log(record)
                emit("step", record)
            if val_dirs and (done % cfg.val_every == 0 or done == cfg.steps):
                val = score_dirs(state.model, list(val_dirs), samples_of, where, share)
                log({"step": done, "val": val})
                emit("val", {"step": done, "val": val})
            if done % cfg.ckpt_every == 0 or done == cfg.steps:
                state.save(out / run.CHECKPOINT_NAME, done, cfg, meta(val), where)
    except KeyboardInterrupt:
        if completed < cfg.steps and completed == step:
            state.rng.bit_generator.state = before
        state.save(out / run.CHECKPOINT_NAME, completed, cfg, meta(val), where)
        emit("interrupted", {"step": completed, "path": str(out / run.CHECKPOINT_NAME)})
        raise
    finally:
        log.close()
    # -- the full model, SG untouched
    final = out / run.FINAL_NAME
    state.save(final, cfg.steps, cfg, meta(val), where, training_state=False)
    emit("done", {"final": str(final)})
    return final
