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

A scan's rings come from its point order: a spinning LiDAR stores each laser's turn in
azimuth order, so the azimuth jumps back where a new ring starts (KITTI raw scans, and the ones
``depthmt synth`` writes). SG is copied unchanged from the starting weights (``init``), so the
result estimates as before and completes as trained.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..data import DepthSample, index_val_selection
from ..eigen import project_points, projection_matrix
from ..errors import DataError, InputError
from ..evaluate import evaluate_completion
from ..fields import AT_LEAST_ONE, FRACTION, NON_NEGATIVE, POSITIVE, check_fields
from ..inference import DepthPredictor, build_model, pick_device
from ..io import read_calib_file, read_kitti_depth, read_rgb, read_velodyne_points
from ..models import DepthModel
from ..transforms import crop_to, pad_to_stride, rgb_to_tensor
from ..weights import load_resolved, save_checkpoint

#: SG answers kept for SG-output samples (a frame's answer is reused; beyond this many, the oldest go)
SG_CACHE_FRAMES = 512
#: a new ring starts where the azimuth jumps back by more than this (radians; a point step is ~0.003)
RING_BACKSTEP_RAD = 0.5
FINAL_NAME = "final.pt"
#: allowed values of ScanConfig's numeric fields (each element of a tuple)
SCAN_RANGES = {"steps": AT_LEAST_ONE, "batch_size": AT_LEAST_ONE, "lr": POSITIVE, "crop_hw": AT_LEAST_ONE,
               "crop_band": AT_LEAST_ONE, "ring_steps": AT_LEAST_ONE, "keep_range": FRACTION, "full_rings": FRACTION,
               "val_every": AT_LEAST_ONE, "log_every": AT_LEAST_ONE, "dense_fraction": FRACTION,
               "accumulated_fraction": FRACTION, "accumulated_keep": FRACTION, "input_weight": NON_NEGATIVE,
               "annotated_target": FRACTION, "choice_weight": NON_NEGATIVE}


@dataclass(frozen=True)
class ScanConfig:
    """Options of :func:`train_dg_on_scans`.

    Attributes:
        out: run folder. steps, batch_size, lr (Adam, cosine to 0), crop_hw (random crop from
        the bottom ``crop_band`` rows, where a scan has returns), seed. ring_steps: input = every
        k-th ring, k drawn from these. keep_range: then a fraction drawn from this range of the
        input points is kept (1.0 with probability ``full_rings``). val_every: steps between
        scores on ``val_dirs`` (val_selection-layout folders, e.g. realval completion sets).
        dense_fraction: share of samples whose input is SG's output on the scan's image.
        accumulated_fraction: share of the samples of frames with annotated ground truth whose
        input is ``accumulated_keep`` of it (the rest is the target). dg_input: the DG trained
        (``"fill"``, ``"lines"``, ``"snap"`` or ``"gate"``, see ``models.DenseGenerator``; None:
        the starting weights' own, ``"fill"`` for the paper's DG). input_weight: weight of an L1
        term at the input's own returns (DG's answer there should be what it was given). loss:
        on the held-out returns, ``"l1"`` (their mean absolute error) or ``"l1+rmse"`` (that plus
        the batch's root mean squared error: the two figures completion is judged by; L1 alone
        picks one side of a depth edge, which the squared error punishes when it is the wrong one).
        dense_target: what DG learns on SG's dense output: ``"returns"`` (the scan's returns: DG
        corrects SG, and ``estimate`` changes) or ``"input"`` (SG's output itself: DG passes a
        dense input through, so ``estimate`` stays SG's answer whatever the scans teach DG).
        annotated_target: share of the ring / point splits of frames with annotated ground
        truth whose target is that ground truth wherever the input has no return (between the
        rings too) instead of the held-out returns alone.
        choice_weight: weight of :func:`choice_loss` (a snap DG only; 0 = off).
    """

    out: str
    steps: int = 2000
    batch_size: int = 4
    lr: float = 1e-3
    crop_hw: tuple[int, int] = (256, 512)
    crop_band: int = 352
    ring_steps: tuple[int, ...] = (1, 2, 2, 4, 4, 8)
    keep_range: tuple[float, float] = (0.1, 1.0)
    full_rings: float = 0.4
    seed: int = 0
    val_every: int = 500
    log_every: int = 50
    dense_fraction: float = 0.15
    accumulated_fraction: float = 0.25
    accumulated_keep: tuple[float, float] = (0.05, 0.5)
    dg_input: str | None = None
    input_weight: float = 0.2
    loss: str = "l1+rmse"
    dense_target: str = "returns"
    annotated_target: float = 0.0
    choice_weight: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self, SCAN_RANGES, DataError)


@dataclass
class Scan:
    """One scan projected to image_02: flat pixel index, depth (m) and ring of each visible return."""

    shape: tuple[int, int]
    pixel: np.ndarray
    depth_m: np.ndarray
    ring: np.ndarray
    rgb: Path | None = None
    annotated: Path | None = None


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


def _annotated_depth(scan: Scan, cache: dict) -> np.ndarray:
    """``scan``'s annotated depth (metres), read once."""
    if scan.annotated not in cache:
        try:
            cache[scan.annotated] = read_kitti_depth(scan.annotated)
        except InputError as exc:
            raise DataError(str(exc)) from None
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


def fill_model(init: str | None, dg_input: str | None = None) -> tuple[DepthModel, str]:
    """The starting model: ``init``'s weights with a ``dg_input`` DG (``"fill"``, ``"lines"``, ``"snap"`` or ``"gate"``).

    ``dg_input`` None keeps ``init``'s design (``"fill"`` for the paper's DG). ``init``'s own DG
    continues if it already has that input. A fill DG becomes a lines DG whole: its tensors are
    kept and the weights of the six new input channels start at 0, so the new DG answers what
    the old one did; a fill or lines DG becomes a snap DG the same way, the snaps starting at
    ~1 % (see ``models.DenseGenerator``). Otherwise a new DG starts from every tensor of
    ``init``'s DG whose shape fits (the U-Net's inner layers), the rest new.
    """
    config, state, resolved = load_resolved(init)
    dg_input = dg_input or (config.dg_input if config.dg_input != "sparse" else "fill")
    if config.dg_input == dg_input:
        return build_model(config, state, str(resolved.path)), str(resolved.path)
    model = DepthModel(dataclasses.replace(config, dg_input=dg_input))
    model.sg.load_state_dict({k[3:]: v for k, v in state.items() if k.startswith("sg.")})
    dg_state = model.dg.state_dict()
    extend = config.dg_input in ("fill", "lines") and dg_input in ("lines", "snap")
    fits = {}
    for key, value in state.items():
        name = key[3:]
        if not key.startswith("dg.") or name not in dg_state or (key.startswith("dg.head.") and not extend):
            continue
        new = dg_state[name]
        if new.shape == value.shape:
            fits[name] = value
        elif extend and new.dim() == 4 and new.shape[0] == value.shape[0] and new.shape[1] > value.shape[1]:
            fits[name] = torch.cat([value, value.new_zeros(new.shape[0], new.shape[1] - value.shape[1], *new.shape[2:])], dim=1)
    model.dg.load_state_dict({**dg_state, **fits})
    return model, str(resolved.path)


def score_dirs(model: DepthModel, dirs: list[Path], samples_of: Callable[[Path], list[DepthSample]],
               device: torch.device) -> dict[str, dict[str, float]]:
    """Devkit RMSE / MAE (mm) of ``depthmt complete`` with ``model`` on each val_selection-layout folder."""
    predictor = DepthPredictor(model, device, "fp32")  # an eval-mode copy: the inference path itself
    results = {}
    for folder in dirs:
        metrics = evaluate_completion(predictor.complete, samples_of(folder), split=folder.name).metrics
        results[folder.name] = {"rmse_mm": metrics["rmse_mm"], "mae_mm": metrics["mae_mm"]}
    return results


def scan_loss(dense: torch.Tensor, source: torch.Tensor, target: torch.Tensor, input_weight: float,
              kind: str = "l1+rmse") -> torch.Tensor | None:
    """Error (m) on the held-out returns (``kind``: see :class:`ScanConfig`) + ``input_weight`` x L1 on the input's
    returns; None without held-out returns."""
    held_out, given = target > 0, source > 0
    if not held_out.any():
        return None
    error = (dense - target)[held_out]
    loss = error.abs().mean()
    if kind == "l1+rmse":
        loss = loss + error.square().mean().add(1e-6).sqrt()
    measured = given & ~given.flatten(1).all(dim=1).view(-1, 1, 1, 1)  # a dense input (SG's output) is no measurement
    if input_weight > 0 and measured.any():
        loss = loss + input_weight * (dense - source).abs()[measured].mean()
    return loss


#: a snap DG's choice is taught to weigh each candidate by exp(-its relative error / this) (:func:`choice_loss`)
CHOICE_TEMPERATURE = 0.02


def choice_loss(candidates: torch.Tensor, logits: torch.Tensor, source: torch.Tensor, target: torch.Tensor
                ) -> torch.Tensor | None:
    """Cross-entropy of a snap DG's choice (``DenseGenerator.snap_parts``) against its candidates' own errors.

    The blend's loss moves the snap logits only as far as the blend moves, which stays weak
    where one candidate is nearly exact; this scores the choice itself. At each held-out
    return of a sparse input the target weighs each candidate by ``exp(-|c - t| / t /
    CHOICE_TEMPERATURE)``, normalised. None without held-out returns of a sparse input.
    """
    sparse = ~(source > 0).flatten(1).all(dim=1).view(-1, 1, 1, 1)  # a dense input (SG's output): every candidate is it
    held = ((target > 0) & sparse)[:, 0]
    if not held.any():
        return None
    error = (candidates.detach() - target).abs() / target.clamp(min=1e-3)
    wanted = torch.softmax(-error / CHOICE_TEMPERATURE, dim=1)
    return -(wanted * torch.log_softmax(logits, dim=1)).sum(dim=1)[held].mean()


def train_dg_on_scans(cfg: ScanConfig, raw_roots: tuple[Path, ...], init: str | None = None, val_dirs: tuple[Path, ...] = (),
                      device: str = "auto", on_event: Callable[[str, dict], None] | None = None,
                      annotated: tuple[Path, ...] = ()) -> Path:
    """Fit a fill-input DG to the scans under ``raw_roots`` (see the module docstring).

    Writes ``out/final.pt`` (+ ``.sha256``): the full model (SG from ``init``, the new DG).

    Raises:
        DataError: no scans, unreadable files, or a crop larger than the scans' images.
    """
    emit = on_event or (lambda kind, payload: None)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    where = pick_device(device)
    # -- data: every scan projected once
    scans = [dataclasses.replace(load_scan(velodyne, date_dir), annotated=next(
                 (a for a in (annotated_depth(k, velodyne) for k in annotated) if a is not None), None))
             for root in raw_roots for velodyne, date_dir in index_scans(root)]
    gt_cache: dict[Path, np.ndarray] = {}
    if any(s.shape[0] < cfg.crop_hw[0] or s.shape[1] < cfg.crop_hw[1] for s in scans):
        raise DataError(f"--crop {cfg.crop_hw[0]}x{cfg.crop_hw[1]} is larger than some scans' images")
    model, init_path = fill_model(init, cfg.dg_input)
    model = model.to(where).train()
    if cfg.crop_hw[0] % model.config.stride or cfg.crop_hw[1] % model.config.stride:
        raise DataError(f"--crop must be a multiple of the network stride {model.config.stride}")
    optimiser = torch.optim.Adam(model.dg.parameters(), lr=cfg.lr)
    dense = sg_input(model, where)
    samples_of = lambda folder: index_val_selection(folder, layout="folder")[0]  # noqa: E731
    emit("start", {"scans": len(scans), "annotated": sum(s.annotated is not None for s in scans), "init": init_path,
                   "device": str(where)})
    val = score_dirs(model, list(val_dirs), samples_of, where) if val_dirs else {}
    if val:
        emit("val", {"step": 0, "val": val})
    # -- the loop: split, complete, L1 on the held-out returns
    started = time.perf_counter()
    for step in range(cfg.steps):
        for group in optimiser.param_groups:
            group["lr"] = cfg.lr * 0.5 * (1 + math.cos(math.pi * step / cfg.steps))
        pairs = [draw_pair(scans[rng.integers(len(scans))], cfg, rng, dense, gt_cache) for _ in range(cfg.batch_size)]
        source = torch.from_numpy(np.stack([p[0] for p in pairs]))[:, None].to(where)
        target = torch.from_numpy(np.stack([p[1] for p in pairs]))[:, None].to(where)
        choice = cfg.choice_weight > 0 and model.config.dg_input == "snap"
        dense_m, candidates, logits = model.dg.snap_parts(source) if choice else (model.complete(source), None, None)
        loss = scan_loss(dense_m, source, target, cfg.input_weight, cfg.loss)
        chosen = choice_loss(candidates, logits, source, target) if choice else None
        if loss is not None and chosen is not None:
            loss = loss + cfg.choice_weight * chosen
        if loss is not None:
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
        done = step + 1
        if done % cfg.log_every == 0 or done == cfg.steps:
            emit("step", {"step": done, "loss": loss.item() if loss is not None else float("nan"),
                          "seconds": time.perf_counter() - started})
        if val_dirs and (done % cfg.val_every == 0 or done == cfg.steps):
            val = score_dirs(model, list(val_dirs), samples_of, where)
            emit("val", {"step": done, "val": val})
    # -- the full model, SG untouched
    final = out / FINAL_NAME
    meta = {"scan_training": {**dataclasses.asdict(cfg), "raw_roots": [str(r) for r in raw_roots], "init": init_path,
                              "annotated": [str(a) for a in annotated],
                              "scans": len(scans), "val": val}}
    save_checkpoint(final, model.config, model.state_dict(), step=cfg.steps, meta=meta)
    emit("done", {"final": str(final)})
    return final
