"""Training SG + DG with the paper's recipe (section 3; SPEC section 5).

Read :func:`train` top to bottom: data -> model, discriminators, optimisers -> resume ->
loop (discriminator step, generator step, log, validate, checkpoint) -> final weights.

Data order is a pure function of ``(seed, sample index)`` (:func:`data.draw_training_sample`):
step ``s`` on rank ``r`` of ``W`` uses sample indices ``(s * W + r) * B ... + B - 1``. Samples
are drawn with replacement (the paper draws every sample at random from the synthetic or the
real set), the ranks' shards are disjoint, and resuming at step ``s`` needs no sampler state:
2 + 2 steps give bit-identical weights to 4 steps on CPU.

The checkpoint is the same plain dict that :mod:`depthcli.weights` reads for inference
(``config`` + ``model``), plus the training state (optimisers, discriminators, step, RNG,
the training config).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from . import data as datasets
from .config import ModelConfig
from .errors import DataError, DepthmtError
from .inference import pick_device
from .losses import l1_all, l1_masked, smoothness, weighted_bce
from .metrics import MetricAverager, completion_metrics, estimation_metrics
from .models import DepthModel, Discriminator
from .transforms import depth_to_tensor, rgb_to_tensor
from .weights import read_checkpoint, read_sidecar, save_checkpoint

LOSS_SETS = ("l1", "l1+adv", "all")
SG_LOSSES = ("returns", "all")
LR_SCHEDULES = ("constant", "cosine")
DATA_CHOICES = ("kitti", "vkitti")
AMP_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}
CHECKPOINT_NAME, FINAL_NAME, LOG_NAME, ENTRY_NAME = "ckpt.pt", "final.pt", "log.jsonl", "manifest_entry.json"
HOLDOUT_FRACTION = 0.05  #: per sequence, when a domain has no separate validation split


class TrainingStopped(DepthmtError):
    """Training stopped on purpose (a non-finite loss); the last good checkpoint is kept."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything about a run except the model's shape (:class:`ModelConfig`) and the data roots.

    Loss weights are the paper's (150, 100, 10, 1). ``sg_loss`` says where eq. 1 compares SG's
    output with ``y_s``: ``"returns"`` (default) only at pixels where the scan has a return,
    ``"all"`` at every pixel, as eq. 1 is printed. With random real scan masks the target is 0 at
    ~95 % of pixels, so under ``"all"`` the per-pixel L1 optimum is 0 and SG collapses to ~0
    output, leaving DG nothing to estimate from. ``dg_sparse_weight`` > 0 (default 100) adds an
    L1 term ``|DG(y_s) - y_d|`` (masked), training DG on the LiDAR-like input it gets in
    ``depthmt complete``; 0 keeps the paper's recipe (DG trained only through SG's output).
    """

    out: str
    data: tuple[str, ...] = DATA_CHOICES
    steps: int = 10000
    batch_size: int = 4
    crop_hw: tuple[int, int] = (256, 512)
    synthetic_ratio: float = 0.5
    losses: str = "all"
    sg_loss: str = "returns"
    w_sg: float = 150.0
    w_dg: float = 100.0
    w_adv: float = 10.0
    w_smooth: float = 1.0
    adv_start: int = 0
    dg_sparse_weight: float = 100.0
    lr: float = 1e-4
    lr_schedule: str = "constant"
    beta1: float = 0.5
    beta2: float = 0.999
    flip: bool = True
    augment: bool = False
    on_bad_file: str = "stop"
    seed: int = 0
    log_every: int = 10
    val_every: int = 500
    val_frames: int = 20
    ckpt_every: int = 500
    workers: int = 2
    device: str = "auto"
    amp: str | None = None

    def __post_init__(self) -> None:
        if self.losses not in LOSS_SETS:
            raise DataError(f"--losses must be one of {', '.join(LOSS_SETS)}, got '{self.losses}'")
        if self.sg_loss not in SG_LOSSES:
            raise DataError(f"--sg-loss must be one of {', '.join(SG_LOSSES)}, got '{self.sg_loss}'")
        if self.lr_schedule not in LR_SCHEDULES:
            raise DataError(f"--lr-schedule must be one of {', '.join(LR_SCHEDULES)}, got '{self.lr_schedule}'")
        if not self.data or any(d not in DATA_CHOICES for d in self.data):
            raise DataError(f"--data must be kitti, vkitti or kitti,vkitti, got '{','.join(self.data)}'")
        if not 0.0 <= self.synthetic_ratio <= 1.0:
            raise DataError(f"--synthetic-ratio must be in [0, 1], got {self.synthetic_ratio}")
        if self.amp not in (None, *AMP_DTYPES):
            raise DataError(f"--amp must be bf16 or fp16, got '{self.amp}'")
        if self.on_bad_file not in datasets.ON_BAD_FILE:
            raise DataError(f"--on-bad-file must be stop or skip, got '{self.on_bad_file}'")
        if self.adv_start < 0:
            raise DataError(f"--adv-start must be >= 0, got {self.adv_start}")
        if self.steps < 1 or self.batch_size < 1:
            raise DataError("--steps and --batch-size must be >= 1")

    @property
    def use_adv(self) -> bool:
        return self.losses in ("l1+adv", "all") and self.w_adv > 0

    @property
    def use_smooth(self) -> bool:
        return self.losses == "all" and self.w_smooth > 0

    def adv_at(self, step: int) -> bool:
        """Whether step ``step`` (0-based) trains the discriminators and has the adversarial term."""
        return self.use_adv and step >= self.adv_start

    def lr_at(self, step: int) -> float:
        """Learning rate of step ``step`` (0-based): constant (paper) or cosine from ``lr`` to 0.

        A pure function of the step, so a resumed run follows the same schedule exactly.
        """
        if self.lr_schedule == "cosine":
            return self.lr * 0.5 * (1.0 + math.cos(math.pi * step / self.steps))
        return self.lr

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


# ----------------------------------------------------------------------------- data


@dataclass
class Splits:
    """Training sources, validation samples per domain, and what the indexers reported."""

    sources: datasets.TrainSources
    val: dict[str, list[datasets.DepthSample]]
    reports: list[datasets.IndexReport] = field(default_factory=list)


def build_splits(cfg: TrainConfig, roots: datasets.DataRoots) -> Splits:
    """Index the requested datasets and choose held-out validation frames.

    KITTI validates on ``data_depth_*/val`` when present, else on val_selection_cropped, else on
    a held-out tail of each training drive; Virtual KITTI on a held-out tail of each sequence.
    """
    real, synthetic, val, reports = [], [], {}, []
    if "kitti" in cfg.data:
        real, report = datasets.index_kitti_completion(roots.kitti_root, roots.kitti_raw_root, "train")
        reports.append(report)
        if (roots.kitti_root / "data_depth_velodyne" / "val").is_dir():
            val["kitti"], report = datasets.index_kitti_completion(roots.kitti_root, roots.kitti_raw_root, "val")
            reports.append(report)
        elif (roots.kitti_root / "depth_selection" / "val_selection_cropped").is_dir():
            val["kitti"], report = datasets.index_val_selection(roots.kitti_root)
            reports.append(report)
        else:
            real, val["kitti"] = datasets.split_holdout(real, HOLDOUT_FRACTION)
    if "vkitti" in cfg.data:
        synthetic, report = datasets.index_vkitti(roots.vkitti_root)
        reports.append(report)
        synthetic, val["vkitti"] = datasets.split_holdout(synthetic, HOLDOUT_FRACTION)
    for domain, pool in (("kitti", real), ("vkitti", synthetic)):
        if domain in cfg.data and not pool:
            raise DataError(f"no {domain} training frames left after holding out validation frames; "
                            "the dataset needs at least two frames per sequence")
    val = {domain: _evenly(samples, cfg.val_frames) for domain, samples in val.items()}
    val = {domain: samples for domain, samples in val.items() if samples}
    masks = tuple(s.sparse for s in real)
    return Splits(datasets.TrainSources(tuple(real), tuple(synthetic), masks), val, reports)


def _evenly(items: list, count: int) -> list:
    if len(items) <= count:
        return list(items)
    return [items[int(i * len(items) / count)] for i in range(count)]


class SampleDataset(torch.utils.data.Dataset):
    """Sample index -> dict of tensors (see :func:`data.draw_training_sample`)."""

    def __init__(self, sources: datasets.TrainSources, cfg: TrainConfig, max_depth_m: float):
        self.sources, self.cfg, self.max_depth_m = sources, cfg, max_depth_m

    def __len__(self) -> int:  # indices are unbounded; the batch sampler chooses them
        return 2**62

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        sample = datasets.draw_training_sample(self.sources, index, self.cfg.seed, self.cfg.crop_hw,
                                               self.cfg.synthetic_ratio, self.max_depth_m, self.cfg.flip,
                                               self.cfg.augment, self.cfg.on_bad_file)
        return {key: torch.from_numpy(value) for key, value in sample.items()}


class StepBatches(torch.utils.data.Sampler):
    """Yields, for steps ``start..stop-1``, this rank's ``batch_size`` sample indices."""

    def __init__(self, start: int, stop: int, batch_size: int, rank: int, world: int):
        self.start, self.stop, self.batch_size, self.rank, self.world = start, stop, batch_size, rank, world

    def __len__(self) -> int:
        return self.stop - self.start

    def __iter__(self):
        for step in range(self.start, self.stop):
            first = (step * self.world + self.rank) * self.batch_size
            yield list(range(first, first + self.batch_size))


# ----------------------------------------------------------------------------- model pieces


class Generators(nn.Module):
    """What DDP wraps: G = DG(SG(x)) and, optionally, DG on a LiDAR-like sparse input.

    ``forward(rgb, lidar)`` -> ``(SG(rgb), G(rgb), DG(lidar) or None)``, all ``B x 1 x H x W`` metres.
    With ``lidar``, DG runs once on ``[SG(rgb); lidar]`` stacked along the batch: its BatchNorm
    layers then normalise training batches with the same mixture of the two inputs that their
    running statistics (used at inference, for both tasks) accumulate.
    """

    def __init__(self, model: DepthModel):
        super().__init__()
        self.model = model

    def forward(self, rgb: torch.Tensor, lidar: torch.Tensor | None = None):
        if lidar is None:
            sparse, dense = self.model(rgb)
            return sparse, dense, None
        sparse = self.model.sg(rgb)
        dense, completed = self.model.dg(torch.cat([sparse, lidar.to(sparse.dtype)])).chunk(2)
        return sparse, dense, completed


@dataclass
class Distributed:
    """This process's place in a ``torchrun`` job (rank 0 of 1 when not distributed)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device_name: str) -> Distributed:
    """Join the ``torchrun`` process group (gloo on CPU, NCCL on CUDA) when WORLD_SIZE > 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Distributed()
    rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = device_name != "cpu" and torch.cuda.is_available()
    if not dist.is_initialized():
        dist.init_process_group("nccl" if use_cuda else "gloo")
    return Distributed(rank, world, local_rank)


def _rng_state(device: torch.device) -> dict[str, torch.Tensor]:
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, torch.Tensor], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


# ----------------------------------------------------------------------------- validation


@torch.no_grad()
def validate(model: DepthModel, val: dict[str, list[datasets.DepthSample]], sources: datasets.TrainSources,
             crop_hw: tuple[int, int], device: torch.device) -> dict[str, dict[str, float]]:
    """Both tasks on held-out frames (bottom-centre crops of the training crop size).

    Estimation: AbsRel, RMSE (m), delta1 on pixels with 1e-3 < gt < 80 m. Completion (full
    arch only): RMSE, MAE in mm on gt > 0, input = real velodyne_raw (KITTI) or the eq. 2
    sparse depth (Virtual KITTI, fixed mask per frame). Virtual KITTI sky is not scored.

    Returns:
        ``{domain: {metric: value}}``.
    """
    was_training = model.training
    model.eval()
    max_depth_m = model.config.max_depth_m
    results = {}
    for domain, samples in val.items():
        estimate = MetricAverager(("abs_rel", "rmse", "delta1"))
        complete = MetricAverager(("rmse_mm", "mae_mm"))
        for number, sample in enumerate(samples):
            frame = datasets.read_frame(sample, max_depth_m)
            height = min(crop_hw[0], frame.rgb.shape[0]) // model.config.stride * model.config.stride
            width = min(crop_hw[1], frame.rgb.shape[1]) // model.config.stride * model.config.stride
            if frame.sparse_m is not None:
                lidar = frame.sparse_m
            else:
                rng = np.random.default_rng([number])
                mask = (datasets.fit_to_shape(datasets.read_lidar_mask(sources.lidar_masks[number % len(sources.lidar_masks)]),
                                              frame.dense_m.shape)
                        if sources.lidar_masks else datasets.simulated_scan_mask(frame.dense_m.shape, rng))
                lidar = datasets.synthetic_sparse(frame.dense_m, mask, frame.sky)
            gt = np.where(frame.sky, 0.0, frame.dense_m) if frame.sky is not None else frame.dense_m
            rgb, gt, lidar = (datasets.bottom_centre_crop(a, height, width) for a in (frame.rgb, gt, lidar))
            pred = model.estimate(rgb_to_tensor([rgb]).to(device))[0, 0].float().cpu().numpy()
            estimate.add(estimation_metrics(gt, pred))
            if model.can_complete:
                done = model.complete(depth_to_tensor([lidar]).to(device))[0, 0].float().cpu().numpy()
                complete.add(completion_metrics(gt, done))
        results[domain] = {f"estimate_{k}": v for k, v in estimate.result().items()}
        if model.can_complete:
            results[domain].update({f"complete_{k}": v for k, v in complete.result().items()})
    model.train(was_training)
    return results


# ----------------------------------------------------------------------------- the loop


def train(cfg: TrainConfig, model_config: ModelConfig, roots: datasets.DataRoots, resume: str | None = None,
          on_event: Callable[[str, dict], None] | None = None) -> dict[str, Any]:
    """Train, writing ``ckpt.pt``, ``log.jsonl``, ``final.pt`` (+ ``.sha256``) and
    ``manifest_entry.json`` into ``cfg.out``.

    Args:
        resume: None, a checkpoint path, or ``"auto"`` (``out/ckpt.pt`` if it exists). The
            model config and the seed come from the checkpoint.
        on_event: ``(kind, payload)`` callback for progress (``start``, ``step``, ``val``,
            ``checkpoint``, ``done``); rank 0 only.

    Returns:
        ``{"status": "done" | "interrupted", "step": int, "final": path or None, "val": metrics}``.

    Raises:
        DataError: bad data roots or options. TrainingStopped: a non-finite loss.
    """
    out = Path(cfg.out)
    dist_info = init_distributed(cfg.device)
    emit = on_event if on_event is not None and dist_info.is_main else (lambda kind, payload: None)
    device = pick_device(f"cuda:{dist_info.local_rank}" if dist_info.enabled and cfg.device in ("auto", "cuda")
                         and torch.cuda.is_available() else cfg.device)
    if cfg.amp and device.type != "cuda":
        raise DataError(f"--amp {cfg.amp} needs a CUDA device (training on {device}); drop --amp")
    main = dist_info.is_main
    if main:
        out.mkdir(parents=True, exist_ok=True)

    # resume: the checkpoint decides the model shape and the seed (data order depends on it)
    checkpoint = None
    resume_path = out / CHECKPOINT_NAME if resume == "auto" else Path(resume) if resume else None
    if resume_path is not None and resume_path.is_file():
        checkpoint = read_checkpoint(resume_path, read_sidecar(resume_path))
        model_config = ModelConfig.from_dict(checkpoint["config"])
        cfg = dataclasses.replace(cfg, seed=int(checkpoint["train_config"]["seed"]))
    elif resume_path is not None and resume != "auto":
        raise DataError(f"{resume_path}: checkpoint to resume from not found; use --resume auto to start fresh")
    for size in cfg.crop_hw:
        if size % model_config.stride:
            raise DataError(f"--crop {cfg.crop_hw[0]}x{cfg.crop_hw[1]}: height and width must be multiples of "
                            f"the network stride {model_config.stride}")

    splits = build_splits(cfg, roots)
    torch.manual_seed(cfg.seed)
    model = DepthModel(model_config).to(device)
    generators: nn.Module = Generators(model)
    full = model_config.arch == "full"
    use_lidar_term = full and cfg.dg_sparse_weight > 0
    discriminators = nn.ModuleDict({"d_s": Discriminator(model_config), "d_r": Discriminator(model_config)}).to(device)
    opt_g = torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=(cfg.beta1, cfg.beta2))
    opt_d = torch.optim.Adam(discriminators.parameters(), lr=cfg.lr, betas=(cfg.beta1, cfg.beta2))
    start_step = 0
    if checkpoint is not None:
        model.load_state_dict(checkpoint["model"])
        discriminators.load_state_dict(checkpoint["discriminators"])
        opt_g.load_state_dict(checkpoint["optimizers"]["g"])
        opt_d.load_state_dict(checkpoint["optimizers"]["d"])
        start_step = int(checkpoint["step"])
        _set_rng_state(checkpoint["rng"], device)
    d_s, d_r = discriminators["d_s"], discriminators["d_r"]
    if dist_info.enabled:
        ids = [device.index] if device.type == "cuda" else None
        generators = nn.parallel.DistributedDataParallel(generators, device_ids=ids)
        if cfg.use_adv:
            d_s = nn.parallel.DistributedDataParallel(d_s, device_ids=ids)
            d_r = nn.parallel.DistributedDataParallel(d_r, device_ids=ids)
    amp_dtype = AMP_DTYPES.get(cfg.amp) if cfg.amp else None
    autocast = (lambda: torch.autocast("cuda", dtype=amp_dtype)) if amp_dtype else contextlib.nullcontext
    scaler = torch.amp.GradScaler("cuda", enabled=cfg.amp == "fp16")
    max_depth_m = model_config.max_depth_m

    loader = torch.utils.data.DataLoader(
        SampleDataset(splits.sources, cfg, max_depth_m),
        batch_sampler=StepBatches(start_step, cfg.steps, cfg.batch_size, dist_info.rank, dist_info.world),
        num_workers=cfg.workers, persistent_workers=False,
    )

    def save(path: Path, step: int, training_state: bool = True) -> str:
        meta = {"train_config": cfg.to_dict(), "data": data_description(splits), "step": step}
        extra = {}
        if training_state:
            extra = {"optimizers": {"g": opt_g.state_dict(), "d": opt_d.state_dict()},
                     "discriminators": discriminators.state_dict(), "rng": _rng_state(device),
                     "train_config": cfg.to_dict()}
        return save_checkpoint(path, model_config, model.state_dict(), step=step, meta=meta, **extra)

    if main and start_step > 0 and (out / LOG_NAME).is_file():
        # a run killed after its last checkpoint logged steps that will now be redone: drop them
        kept = [line for line in (out / LOG_NAME).read_text(encoding="utf-8").splitlines()
                if line.strip() and json.loads(line).get("step", 0) <= start_step]
        (out / LOG_NAME).write_text("".join(line + "\n" for line in kept), encoding="utf-8")
    log_file = open(out / LOG_NAME, "a", encoding="utf-8") if main else None

    def log(record: dict) -> None:
        if log_file is not None:
            log_file.write(json.dumps(record) + "\n")
            log_file.flush()

    emit("start", {"start_step": start_step, "steps": cfg.steps, "reports": [r.summary() for r in splits.reports],
                   "device": str(device), "world": dist_info.world})
    model.train()
    last_val: dict = {}
    step = start_step
    status = "done"
    t_last, steps_since = time.perf_counter(), 0
    try:
        for step, batch in zip(range(start_step, cfg.steps), loader):
            rgb = batch["rgb"].to(device).permute(0, 3, 1, 2).float().div_(255.0)  # B x 3 x h x w
            sparse_target = batch["sparse_m"].to(device).unsqueeze(1)  # B x 1 x h x w metres
            dense_target = batch["dense_m"].to(device).unsqueeze(1)
            dense_valid = batch["dense_valid"].to(device).unsqueeze(1)
            synthetic = batch["synthetic"].to(device).float()  # B, 1 = Virtual KITTI
            real = 1.0 - synthetic

            for group in (*opt_g.param_groups, *opt_d.param_groups):
                group["lr"] = cfg.lr_at(step)
            with autocast():
                sparse, dense, completed = generators(rgb, sparse_target if use_lidar_term else None)

            # 1) discriminators: real (x, y_d) vs fake (x, G(x)); D_S scores synthetic samples, D_R real ones
            loss_d = torch.zeros((), device=device)
            adversarial = cfg.adv_at(step)
            if adversarial:
                fake = dense.detach().float()
                for disc, weight in ((d_s, synthetic), (d_r, real)):
                    with autocast():
                        logits = disc(torch.cat([rgb, rgb]), torch.cat([dense_target, fake]))
                    real_logits, fake_logits = logits.float().chunk(2)
                    loss_d = loss_d + 0.5 * (weighted_bce(real_logits, True, weight)
                                             + weighted_bce(fake_logits, False, weight))
                opt_d.zero_grad(set_to_none=True)
                scaler.scale(loss_d).backward()
                scaler.step(opt_d)

            # 2) generators, end to end: every term reaches SG through DG
            terms = {"dg": l1_masked(dense, dense_target, dense_valid, max_depth_m)}
            if full:  # the SN ablation has no separate sparse stage to supervise
                terms["sg"] = (l1_masked(sparse, sparse_target, sparse_target > 0, max_depth_m)
                               if cfg.sg_loss == "returns" else l1_all(sparse, sparse_target, max_depth_m))
            if adversarial:
                with autocast():
                    logits_s, logits_r = d_s(rgb, dense), d_r(rgb, dense)
                terms["adv"] = (weighted_bce(logits_s.float(), True, synthetic)
                                + weighted_bce(logits_r.float(), True, real))
            if cfg.use_smooth:
                terms["smooth"] = smoothness(dense, rgb, max_depth_m)
            if use_lidar_term:
                terms["dg_sparse"] = l1_masked(completed, dense_target, dense_valid, max_depth_m)
            weights = {"sg": cfg.w_sg, "dg": cfg.w_dg, "adv": cfg.w_adv, "smooth": cfg.w_smooth,
                       "dg_sparse": cfg.dg_sparse_weight}
            loss = sum(weights[name] * value for name, value in terms.items())

            finite = torch.isfinite(loss.detach() + loss_d.detach()).float()
            if dist_info.enabled:
                dist.all_reduce(finite, op=dist.ReduceOp.MIN)
            if finite.item() < 1.0:
                raise TrainingStopped(
                    f"non-finite loss at step {step + 1} (loss {loss.item():.4g}, discriminators {loss_d.item():.4g}); "
                    f"stopped; the last good checkpoint {out / CHECKPOINT_NAME} is kept. Try a lower --lr or no --amp"
                )
            opt_g.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt_g)
            scaler.update()

            done = step + 1
            steps_since += 1
            if done % cfg.log_every == 0 or done == cfg.steps:
                now = time.perf_counter()
                record = {"step": done, "loss": loss.item(), "loss_d": loss_d.item(),
                          **{f"loss_{k}": v.item() for k, v in terms.items()}, "lr": cfg.lr_at(step),
                          "it_per_s": steps_since / max(now - t_last, 1e-9), "time": time.time()}
                t_last, steps_since = now, 0
                log(record)
                emit("step", record)
            if main and splits.val and (done % cfg.val_every == 0 or done == cfg.steps):
                last_val = validate(model, splits.val, splits.sources, cfg.crop_hw, device)
                log({"step": done, "val": last_val})
                emit("val", {"step": done, "val": last_val})
            if main and (done % cfg.ckpt_every == 0 or done == cfg.steps):
                save(out / CHECKPOINT_NAME, done)
                emit("checkpoint", {"step": done, "path": str(out / CHECKPOINT_NAME)})
            step = done
    except KeyboardInterrupt:
        status = "interrupted"
        if main:
            save(out / CHECKPOINT_NAME, step)
            emit("checkpoint", {"step": step, "path": str(out / CHECKPOINT_NAME)})
    finally:
        if log_file is not None:
            log_file.close()

    final = None
    if status == "done" and main:
        final = out / FINAL_NAME
        sha256 = save(final, step, training_state=False)
        entry = manifest_entry(out.name, final, sha256, model_config, splits, last_val)
        (out / ENTRY_NAME).write_text(json.dumps(entry, indent=2) + "\n", encoding="utf-8")
    if dist_info.enabled:
        dist.barrier()
        dist.destroy_process_group()
    emit("done", {"status": status, "step": step, "final": str(final) if final else None})
    return {"status": status, "step": step, "final": str(final) if final else None, "val": last_val}


# ----------------------------------------------------------------------------- outputs


def data_description(splits: Splits) -> str:
    """e.g. ``kitti train (/data/kitti): 85898 frames; vkitti 2 (/data/vkitti): 21260 frames``."""
    return "; ".join(report.summary() for report in splits.reports)


def manifest_entry(name: str, final: Path, sha256: str, model_config: ModelConfig, splits: Splits,
                   val: dict[str, dict[str, float]]) -> dict[str, dict]:
    """A ``{name: entry}`` object ready to paste into ``weights_manifest.json``'s ``weights``.

    ``file`` is a content-addressed name: copy ``final.pt`` to ``$DEPTHMT_HOME/<file>``.
    """
    metrics = {domain: {k: (None if isinstance(v, float) and math.isnan(v) else round(v, 6)) for k, v in m.items()}
               for domain, m in val.items()}
    return {
        name: {
            "file": f"depthmt-{name}-{sha256[:8]}.pt",
            "sha256": sha256,
            "size": final.stat().st_size,
            "urls": [],
            "config": model_config.to_dict(),
            "trained_on": data_description(splits),
            "metrics": {"validation": metrics},
            "license": "MIT (weights); the training data's own terms apply (KITTI, Virtual KITTI: CC BY-NC-SA 3.0)",
            "description": f"depthmt train run '{name}'; copy {final} to $DEPTHMT_HOME under 'file'",
        }
    }

