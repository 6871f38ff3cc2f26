"""The training loop: SG + DG end to end with the paper's recipe (section 3).

Read :func:`train` top to bottom: setup -> resume -> data -> model, discriminators, optimisers
-> loop (discriminator step, generator step, log, validate, checkpoint) -> final weights. Each
step is :func:`train_step`; the loss terms are pure functions in :mod:`.losses`, the data in
:mod:`.data`, the files written in :mod:`.run_folder`. Because sample ``i`` is a pure function
of ``(seed, i)`` and the RNG state is checkpointed, 2 + 2 steps give bit-identical weights to
4 steps on CPU.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import torch
import torch.distributed as dist
from torch import nn

from ..config import ModelConfig
from ..data import DataRoots
from ..errors import DataError, DepthmtError
from ..inference import pick_device
from ..io import opencv_for_workers
from ..models import DepthModel, Discriminator
from ..weights import load_resolved
from . import losses
from . import run_folder as run
from .config import TrainConfig
from .data import SampleDataset, StepBatches, build_splits
from .validate import Validator

AMP_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


class TrainingStopped(DepthmtError):
    """Training stopped on purpose (a non-finite loss); the last good checkpoint is kept."""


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


@dataclass
class TrainState:
    """What a checkpoint saves besides the step: the model, both discriminators, both optimisers."""

    model: DepthModel
    discriminators: nn.ModuleDict  # "d_s" (synthetic domain), "d_r" (real domain)
    opt_g: torch.optim.Optimizer
    opt_d: torch.optim.Optimizer

    @classmethod
    def create(cls, model_config: ModelConfig, cfg: TrainConfig, device: torch.device) -> "TrainState":
        """Model first, then the discriminators, under the current torch seed."""
        model = DepthModel(model_config).to(device)
        discriminators = nn.ModuleDict({"d_s": Discriminator(model_config), "d_r": Discriminator(model_config)})
        discriminators = discriminators.to(device)
        betas = (cfg.beta1, cfg.beta2)
        named = list(model.named_parameters())
        refine = [p for name, p in named if name.startswith("sg.refine.")]
        groups = [{"params": [p for name, p in named if not name.startswith("sg.refine.")]}]
        if refine:  # SG's RefineBlocks (ModelConfig.sg_blocks) at their own multiple of the learning rate
            groups.append({"params": refine, "lr_scale": cfg.refine_lr_scale})
        return cls(model, discriminators, torch.optim.Adam(groups, lr=cfg.lr, betas=betas),
                   torch.optim.Adam(discriminators.parameters(), lr=cfg.lr, betas=betas))

    def load(self, checkpoint: dict[str, Any], device: torch.device) -> int:
        """Restore from a training checkpoint (and the RNG); returns its step."""
        self.model.load_state_dict(checkpoint["model"])
        self.discriminators.load_state_dict(checkpoint["discriminators"])
        self.opt_g.load_state_dict(checkpoint["optimizers"]["g"])
        self.opt_d.load_state_dict(checkpoint["optimizers"]["d"])
        run.set_rng_state(checkpoint["rng"], device)
        return int(checkpoint["step"])


@dataclass
class Step:
    """The networks one step runs (DDP-wrapped when distributed) and how (precision, lidar term)."""

    generators: nn.Module
    d_s: nn.Module
    d_r: nn.Module
    autocast: Callable[[], Any]
    scaler: torch.amp.GradScaler
    use_lidar_term: bool
    full: bool


def prepare_step(state: TrainState, cfg: TrainConfig, world: Distributed, device: torch.device) -> Step:
    """Wrap the networks for DDP when distributed; choose autocast and the fp16 loss scaler."""
    generators: nn.Module = Generators(state.model)
    d_s, d_r = state.discriminators["d_s"], state.discriminators["d_r"]
    if world.enabled:
        ids = [device.index] if device.type == "cuda" else None
        generators = nn.parallel.DistributedDataParallel(generators, device_ids=ids)
        if cfg.use_adv:
            d_s = nn.parallel.DistributedDataParallel(d_s, device_ids=ids)
            d_r = nn.parallel.DistributedDataParallel(d_r, device_ids=ids)
    amp_dtype = AMP_DTYPES.get(cfg.amp) if cfg.amp else None
    autocast = (lambda: torch.autocast("cuda", dtype=amp_dtype)) if amp_dtype else contextlib.nullcontext
    full = state.model.config.arch == "full"
    return Step(generators, d_s, d_r, autocast, torch.amp.GradScaler("cuda", enabled=cfg.amp == "fp16"),
                full and cfg.dg_sparse_weight > 0 and cfg.freeze != "dg", full)


def freeze(model: DepthModel, cfg: TrainConfig) -> None:
    """``cfg.freeze == "dg"``: DG's parameters get no gradient and its BatchNorm statistics stay."""
    if cfg.freeze == "dg":
        for parameter in model.dg.parameters():
            parameter.requires_grad_(False)


def set_training_mode(model: DepthModel, cfg: TrainConfig) -> None:
    """Training mode for what learns; a frozen DG stays in eval mode (running BatchNorm statistics)."""
    model.train()
    if cfg.freeze == "dg":
        model.dg.eval()


def train_step(step: int, batch: dict[str, torch.Tensor], cfg: TrainConfig, state: TrainState, nets: Step,
               world: Distributed, device: torch.device, out: Path) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """One optimiser step of the discriminators (when adversarial) and of SG + DG.

    Returns:
        ``(generator loss, discriminator loss, {term name: unweighted value})``.

    Raises:
        TrainingStopped: a non-finite loss (on any rank), before the generators are updated.
    """
    max_depth_m = state.model.config.max_depth_m
    rgb = batch["rgb"].to(device).permute(0, 3, 1, 2).float().div_(255.0)  # B x 3 x h x w
    sparse_target = batch["sparse_m"].to(device).unsqueeze(1)  # B x 1 x h x w metres
    dense_target = batch["dense_m"].to(device).unsqueeze(1)
    dense_valid = batch["dense_valid"].to(device).unsqueeze(1)
    synthetic = batch["synthetic"].to(device).float()  # B, 1 = Virtual KITTI
    for group in (*state.opt_g.param_groups, *state.opt_d.param_groups):
        group["lr"] = cfg.lr_at(step) * group.get("lr_scale", 1.0)
    with nets.autocast():
        sparse, dense, completed = nets.generators(rgb, sparse_target if nets.use_lidar_term else None)

    # 1) discriminators: real (x, y_d) vs fake (x, G(x)); D_S scores synthetic samples, D_R real ones
    loss_d = torch.zeros((), device=device)
    adversarial = cfg.adv_at(step)
    if adversarial:
        fake = dense.detach().float()
        for disc, weight in ((nets.d_s, synthetic), (nets.d_r, 1.0 - synthetic)):
            with nets.autocast():
                logits = disc(torch.cat([rgb, rgb]), torch.cat([dense_target, fake]))
            loss_d = loss_d + losses.discriminator_loss(*logits.float().chunk(2), weight)
        state.opt_d.zero_grad(set_to_none=True)
        nets.scaler.scale(loss_d).backward()
        nets.scaler.step(state.opt_d)

    # 2) generators, end to end: every term reaches SG through DG
    scored_dense, scored_sparse = dense, sparse
    if cfg.real_scale_invariant:  # real samples teach the shape of the depth map, synthetic ones its scale
        scored_dense = losses.scale_aligned(dense, dense_target, dense_valid, 1.0 - synthetic)
        scored_sparse = losses.scale_aligned(sparse, sparse_target, sparse_target > 0, 1.0 - synthetic)
    depth_range = (state.model.config.min_depth_m, max_depth_m)
    terms = {"dg": losses.depth_error(cfg.depth_loss, scored_dense, dense_target, dense_valid, *depth_range)}
    if nets.full:  # the SN ablation has no separate sparse stage to supervise
        terms["sg"] = (losses.depth_error(cfg.depth_loss, scored_sparse, sparse_target, sparse_target > 0, *depth_range)
                       if cfg.sg_loss == "returns" else losses.l1_all(scored_sparse, sparse_target, max_depth_m))
    if adversarial:
        with nets.autocast():
            logits_s, logits_r = nets.d_s(rgb, dense), nets.d_r(rgb, dense)
        terms["adv"] = losses.adversarial_loss(logits_s.float(), logits_r.float(), synthetic)
    if cfg.use_smooth:
        terms["smooth"] = losses.smoothness(dense, rgb, max_depth_m)
    if nets.use_lidar_term:
        terms["dg_sparse"] = losses.depth_error(cfg.depth_loss, completed, dense_target, dense_valid, *depth_range)
    loss = losses.weighted_sum(terms, {"sg": cfg.w_sg, "dg": cfg.w_dg, "adv": cfg.w_adv, "smooth": cfg.w_smooth,
                                       "dg_sparse": cfg.dg_sparse_weight})

    # 3) stop on a non-finite loss everywhere at once, keeping the last good checkpoint
    finite = torch.isfinite(loss.detach() + loss_d.detach()).float()
    if world.enabled:
        dist.all_reduce(finite, op=dist.ReduceOp.MIN)
    if finite.item() < 1.0:
        raise TrainingStopped(
            f"non-finite loss at step {step + 1} (loss {loss.item():.4g}, discriminators {loss_d.item():.4g}); "
            f"stopped; the last good checkpoint {out / run.CHECKPOINT_NAME} is kept. Try a lower --lr or no --amp"
        )
    state.opt_g.zero_grad(set_to_none=True)
    nets.scaler.scale(loss).backward()
    nets.scaler.step(state.opt_g)
    nets.scaler.update()
    return loss, loss_d, terms


def stopped_on_bad_file(exc: DataError, step: int, out: Path) -> DataError:
    """The one line that ends a run stopped by an unreadable file, its checkpoint saved at ``step``.

    A loader worker's error reaches here with the worker's traceback in its text; the last
    line of that is ``module.Class: message``.
    """
    text = str(exc).strip()
    if "Original Traceback" in text:
        text = text.splitlines()[-1].split(": ", 1)[-1]
    return DataError(f"{text}; stopped at step {step} with {out / run.CHECKPOINT_NAME} saved: fix or remove the "
                     "file (or set on_bad_file to skip) and continue with --resume auto")


def training_device(cfg: TrainConfig, world: Distributed) -> torch.device:
    """The device of this process: ``cuda:LOCAL_RANK`` under torchrun on CUDA, else ``cfg.device``."""
    device = pick_device(f"cuda:{world.local_rank}" if world.enabled and cfg.device in ("auto", "cuda")
                         and torch.cuda.is_available() else cfg.device)
    if cfg.amp and device.type != "cuda":
        raise DataError(f"--amp {cfg.amp} needs a CUDA device (training on {device}); drop --amp")
    return device


def check_crop(cfg: TrainConfig, model_config: ModelConfig) -> None:
    """Refuse a crop the network cannot take without padding (training does not pad)."""
    for size in cfg.crop_hw:
        if size % model_config.stride:
            raise DataError(f"--crop {cfg.crop_hw[0]}x{cfg.crop_hw[1]}: height and width must be multiples of "
                            f"the network stride {model_config.stride}")


def starting_point(cfg: TrainConfig, model_config: ModelConfig, checkpoint: dict | None,
                   model_overrides: dict[str, Any] | None) -> tuple[TrainConfig, ModelConfig, dict | None]:
    """``(cfg, model config, initial weights or None)`` of a run.

    Resuming, the checkpoint gives the model config and the seed (data order depends on it).
    Fine-tuning (``cfg.weights``), the verified weights give the model config, with
    ``model_overrides`` applied over it, and the initial state dict.
    """
    if checkpoint is not None:
        cfg = dataclasses.replace(cfg, seed=int(checkpoint["train_config"]["seed"]))
        model_config, initial = ModelConfig.from_dict(checkpoint["config"]), None
    elif cfg.weights is not None:
        model_config, initial, _ = load_resolved(cfg.weights)
        try:
            model_config = ModelConfig.from_dict({**model_config.to_dict(), **(model_overrides or {})})
        except (TypeError, ValueError) as exc:
            raise DataError(f"--model-config over --weights {cfg.weights}: {exc}") from None
    else:
        initial = None
    if cfg.freeze == "dg" and model_config.arch != "full":
        raise DataError("--freeze dg needs the full SG -> DG architecture (the single-network ablation has no DG)")
    return cfg, model_config, initial


def load_initial(model: DepthModel, initial: dict | None, cfg: TrainConfig) -> None:
    """Load the fine-tuning start, if any; a model config that changed a layer's shape fails in one line.

    Blocks that ``ModelConfig.sg_blocks`` adds to SG start as the identity: the run starts from what
    the weights answer."""
    if initial is None:
        return
    # SG grown by ModelConfig.sg_blocks: its new blocks keep their initial values, the identity (RefineBlock)
    grown = {k: v for k, v in model.state_dict().items() if k.startswith("sg.refine.") and k not in initial}
    initial = {**grown, **initial}
    try:
        model.load_state_dict(initial)
    except RuntimeError as exc:
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        first = (lines[1] if len(lines) > 1 else lines[0] if lines else "mismatch")[:200]  # lines[0] is a header
        raise DataError(f"--weights {cfg.weights} do not fit the model config ({first}); "
                        "drop --model-config fields that change layer shapes") from None


def train(cfg: TrainConfig, model_config: ModelConfig, roots: DataRoots, resume: str | None = None,
          on_event: Callable[[str, dict], None] | None = None, model_overrides: dict[str, Any] | None = None,
          overwrite: bool = False) -> dict[str, Any]:
    """Train, writing the run folder ``cfg.out`` (see :mod:`depthcli.train.run_folder`).

    Args:
        resume: None, a checkpoint path, or ``"auto"`` (``out/ckpt.pt`` if it exists).
        on_event: ``(kind, payload)`` callback for progress (``start``, ``step``, ``val``,
            ``checkpoint``, ``done``); rank 0 only.
        model_overrides: with ``cfg.weights``, ModelConfig fields that replace the weights' own
            (e.g. ``max_depth_m``); fields that change a tensor's shape fail to load.
        overwrite: start afresh in a folder holding a run (else refused unless resuming).

    Returns:
        ``{"status": "done" | "interrupted", "step": int, "final": path or None, "val": metrics}``.

    Raises:
        DataError: bad data roots, options, run folder or files. TrainingStopped: a non-finite loss.
    """
    # -- setup: this process's rank and device, the run folder (rank 0 writes it)
    out = Path(cfg.out)
    world = init_distributed(cfg.device)
    main = world.is_main
    emit = on_event if on_event is not None and main else (lambda kind, payload: None)
    device = training_device(cfg, world)

    # -- resume (the checkpoint decides the model shape and the seed) or fine-tune (the weights decide the shape)
    checkpoint = run.read_resume_checkpoint(out, resume)
    run.claim(out, checkpoint is not None, overwrite, resume is not None)  # a run is never replaced unasked
    cfg, model_config, initial = starting_point(cfg, model_config, checkpoint, model_overrides)
    check_crop(cfg, model_config)

    # -- data, model, discriminators, optimisers
    splits = build_splits(cfg, roots)
    torch.manual_seed(cfg.seed)
    state = TrainState.create(model_config, cfg, device)
    load_initial(state.model, initial, cfg)
    freeze(state.model, cfg)
    start_step = state.load(checkpoint, device) if checkpoint is not None else 0
    nets = prepare_step(state, cfg, world, device)
    validator = Validator(cfg, model_config, splits, device, out) if main else None
    loader = torch.utils.data.DataLoader(
        SampleDataset(splits.sources, cfg, model_config.max_depth_m, model_config.stride,
                      model_config.rgb_contrast_std),
        batch_sampler=StepBatches(start_step, cfg.steps, cfg.batch_size, world.rank, world.world),
        num_workers=cfg.workers, persistent_workers=False)

    def save(step: int) -> None:
        run.save(out / run.CHECKPOINT_NAME, step, cfg, model_config, splits, state, device)
        emit("checkpoint", {"step": step, "path": str(out / run.CHECKPOINT_NAME)})

    if main:  # the first file written: every check above has passed
        run.start(out, cfg, fresh=checkpoint is None)
    log = run.Log(out, start_step, enabled=main)

    # -- the loop
    emit("start", {"start_step": start_step, "steps": cfg.steps, "reports": [r.summary() for r in splits.reports],
                   "device": str(device), "world": world.world})
    set_training_mode(state.model, cfg)
    last_val: dict = {}
    step, status = start_step, "done"
    t_last, steps_since = time.perf_counter(), 0
    try:
        with opencv_for_workers():  # loader workers decode in parallel: OpenCV's own pool would contend
            for step, batch in zip(range(start_step, cfg.steps), loader):
                loss, loss_d, terms = train_step(step, batch, cfg, state, nets, world, device, out)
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
                if main and validator.due(done):
                    last_val = validator.run(state, done)
                    set_training_mode(state.model, cfg)
                    log({"step": done, "val": last_val})
                    emit("val", {"step": done, "val": last_val})
                if main and (done % cfg.ckpt_every == 0 or done == cfg.steps):
                    save(done)
                step = done
    except (KeyboardInterrupt, DataError) as exc:  # Ctrl-C, or a file unreadable under on_bad_file "stop"
        status = "interrupted"
        if main:
            save(step)
        if isinstance(exc, DataError):
            raise stopped_on_bad_file(exc, step, out) from None
    finally:
        log.close()

    # -- final weights and the manifest entry
    final = (run.write_final(out, step, cfg, model_config, splits, state, device, last_val)
             if status == "done" and main else None)
    if world.enabled:
        dist.barrier()
        dist.destroy_process_group()
    emit("done", {"status": status, "step": step, "final": str(final) if final else None})
    return {"status": status, "step": step, "final": str(final) if final else None, "val": last_val}
