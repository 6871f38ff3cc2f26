"""The training recipe: loss terms, overfitting, exact resume, interrupts, NaN stop, DDP, the CLI."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from depthcli import train as train_module
from depthcli.cli import main
from depthcli.config import PRESETS
from depthcli.data import DataRoots
from depthcli.errors import DataError
from depthcli.inference import load_model
from depthcli.models import DepthModel, Discriminator
from depthcli.train import TrainConfig, TrainingStopped, losses, train
from depthcli.weights import read_checkpoint, read_sidecar
from tests.helpers import make_kitti, make_val_selection, make_vkitti2

CROP = (32, 64)


@pytest.fixture(scope="module")
def trees(tmp_path_factory) -> DataRoots:
    root = tmp_path_factory.mktemp("trees")
    make_kitti(root / "kitti", root / "raw", frames=(5, 6, 7))
    make_val_selection(root / "kitti", count=1)
    make_vkitti2(root / "vk", frames=3)
    return DataRoots(root / "kitti", root / "raw", root / "vk")


def config(out: Path, **overrides) -> TrainConfig:
    base = dict(out=str(out), steps=4, batch_size=2, crop_hw=CROP, workers=0, device="cpu", log_every=1,
                val_every=1000, ckpt_every=2, val_frames=1)
    base.update(overrides)
    return TrainConfig(**base)


def options_file(folder: Path, **fields) -> Path:
    """A ``--config`` file of training options (no ``out``: the command line gives it)."""
    path = folder / "options.json"
    path.write_text(json.dumps(fields))
    return path


def model_tensors(path: Path) -> dict:
    return read_checkpoint(path, read_sidecar(path))["model"]


@pytest.mark.slow
def test_overfitting_one_batch_drives_the_loss_down(tmp_path):
    make_kitti(tmp_path / "kitti", tmp_path / "raw", frames=(5,))
    roots = DataRoots(tmp_path / "kitti", tmp_path / "raw", None)
    cfg = config(tmp_path / "run", data=("kitti",), steps=150, batch_size=1, crop_hw=(48, 96), flip=False,
                 losses="l1", lr=1e-2, ckpt_every=1000, log_every=1)
    torch.manual_seed(0)
    train(cfg, PRESETS["tiny"], roots)
    records = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    first, last = records[0]["loss_dg"], min(r["loss_dg"] for r in records if "loss_dg" in r)
    assert last < first / 10, (first, last)


@pytest.mark.slow
@pytest.mark.parametrize("sg_loss", ["returns", "all"])
def test_sg_loss_returns_keeps_sg_dense_where_all_collapses_it_to_zero(tmp_path, sg_loss):
    # SG alone (w_dg 0) on one frame: eq. 1 over all pixels is minimised by ~0 wherever the scan
    # has no return (most pixels); taken at the returns only, SG answers depth everywhere
    make_kitti(tmp_path / "kitti", tmp_path / "raw", frames=(5,))
    roots = DataRoots(tmp_path / "kitti", tmp_path / "raw", None)
    cfg = config(tmp_path / "run", data=("kitti",), steps=150, batch_size=1, crop_hw=(48, 96), flip=False,
                 losses="l1", w_dg=0.0, sg_loss=sg_loss, lr=1e-2, ckpt_every=1000)
    torch.manual_seed(0)
    train(cfg, PRESETS["tiny"], roots)
    from depthcli.data import index_kitti_completion, read_frame

    samples, _ = index_kitti_completion(roots.kitti_root, roots.kitti_raw_root, "train")
    frame = read_frame(samples[0], 80.0)
    model = DepthModel(PRESETS["tiny"])
    model.load_state_dict(model_tensors(tmp_path / "run" / "final.pt"))
    model.eval()
    with torch.no_grad():
        rgb = torch.from_numpy(frame.rgb[:48, :96].copy()).permute(2, 0, 1)[None].float() / 255.0
        sparse = model.sg(rgb)[0, 0].numpy()
    no_return = frame.sparse_m[:48, :96] == 0
    median_m = float(np.median(sparse[no_return]))
    if sg_loss == "all":
        assert median_m < 1.0, median_m
    else:
        assert median_m > 3.0, median_m


def test_adv_start_trains_the_discriminators_only_from_that_step(tmp_path, trees):
    train(config(tmp_path / "late", steps=3, adv_start=3, ckpt_every=1000), PRESETS["tiny"], trees)
    def steps_logged() -> list[dict]:
        lines = (tmp_path / "late" / "log.jsonl").read_text().splitlines()
        return [record for record in map(json.loads, lines) if "val" not in record]

    log = steps_logged()
    assert ["loss_adv" in record for record in log] == [False, False, False]
    assert [record["loss_d"] for record in log] == [0.0, 0.0, 0.0]
    # the model is built first under the same seed, then the discriminators: at step 3 they are untouched
    saved = read_checkpoint(tmp_path / "late" / "ckpt.pt", None)["discriminators"]
    torch.manual_seed(0)
    DepthModel(PRESETS["tiny"])
    fresh = torch.nn.ModuleDict({"d_s": Discriminator(PRESETS["tiny"]),
                                        "d_r": Discriminator(PRESETS["tiny"])}).state_dict()
    assert all(torch.equal(saved[key], fresh[key]) for key in fresh)
    train(config(tmp_path / "late", steps=5, adv_start=3, ckpt_every=1000), PRESETS["tiny"], trees, resume="auto")
    log = steps_logged()
    assert ["loss_adv" in record for record in log] == [False, False, False, True, True]
    assert all(record["loss_d"] > 0 for record in log[3:])
    with pytest.raises(DataError, match="--adv-start"):
        config(tmp_path, adv_start=-1)


def test_depth_loss_log_scores_sg_dg_and_dg_on_lidar_by_log_depth(tmp_path, trees, monkeypatch):
    calls = {"log": 0, "l1": 0}
    for kind, name in (("log", "log_l1_masked"), ("l1", "l1_masked")):
        def counted(*args, _f=getattr(losses, name), _kind=kind):
            calls[_kind] += 1
            return _f(*args)
        monkeypatch.setattr(losses, name, counted)
    train(config(tmp_path / "run", steps=2, depth_loss="log", ckpt_every=1000), PRESETS["tiny"], trees)
    assert calls == {"log": 2 * 3, "l1": 0}  # sg, dg and dg_sparse, each step
    records = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert all(math.isfinite(r["loss_dg"]) and r["loss_dg"] > 0 for r in records if "loss_dg" in r)


def test_an_unknown_sg_loss_is_refused(tmp_path):
    with pytest.raises(DataError, match="sg_loss must be one of"):
        config(tmp_path, sg_loss="everywhere")


def test_the_cosine_schedule_is_a_function_of_the_step(tmp_path):
    cfg = config(tmp_path, steps=4, lr=1e-3, lr_schedule="cosine")
    assert [round(cfg.lr_at(s), 12) for s in range(4)] == [1e-3, round(1e-3 * (1 + 2**-0.5) / 2, 12), 5e-4,
                                                            round(1e-3 * (1 - 2**-0.5) / 2, 12)]
    assert config(tmp_path, lr=1e-3).lr_at(3) == 1e-3
    with pytest.raises(DataError, match="--lr-schedule"):
        config(tmp_path, lr_schedule="step")


@pytest.mark.slow
@pytest.mark.parametrize("schedule", ["constant", "cosine"])
def test_resume_two_plus_two_equals_four_steps_exactly(tmp_path, trees, schedule, monkeypatch):
    preset = PRESETS["tiny"]
    train(config(tmp_path / "four", lr_schedule=schedule), preset, trees)
    if schedule == "constant":  # a finished 2-step run, extended to 4
        train(config(tmp_path / "split", steps=2), preset, trees)
    else:  # a 4-step run interrupted (Ctrl-C) between steps 2 and 3: the schedule spans the 4 steps
        real_iter = train_module.StepBatches.__iter__

        def two_then_interrupt(self):
            for number, batch in enumerate(real_iter(self)):
                if number == 2:
                    raise KeyboardInterrupt
                yield batch

        monkeypatch.setattr(train_module.StepBatches, "__iter__", two_then_interrupt)
        assert train(config(tmp_path / "split", lr_schedule=schedule), preset, trees)["status"] == "interrupted"
        monkeypatch.setattr(train_module.StepBatches, "__iter__", real_iter)
    # the seed comes from the checkpoint
    result = train(config(tmp_path / "split", steps=4, seed=123, lr_schedule=schedule), preset, trees, resume="auto")
    assert result["step"] == 4
    four, split = model_tensors(tmp_path / "four" / "final.pt"), model_tensors(tmp_path / "split" / "final.pt")
    assert four.keys() == split.keys()
    for key in four:
        assert torch.equal(four[key], split[key]), key
    ckpt_a = read_checkpoint(tmp_path / "four" / "ckpt.pt", None)
    ckpt_b = read_checkpoint(tmp_path / "split" / "ckpt.pt", None)
    for key in ckpt_a["discriminators"]:
        assert torch.equal(ckpt_a["discriminators"][key], ckpt_b["discriminators"][key]), key
    log = [json.loads(line) for line in (tmp_path / "split" / "log.jsonl").read_text().splitlines()]
    assert [record["step"] for record in log if "val" not in record] == [1, 2, 3, 4]
    cfg = config(tmp_path, lr_schedule=schedule)
    assert [record["lr"] for record in log if "val" not in record] == [cfg.lr_at(step) for step in range(4)]
    assert ckpt_b["optimizers"]["g"]["param_groups"][0]["lr"] == cfg.lr_at(3)


def test_outputs_load_in_the_predictor_and_the_manifest_entry_parses(tmp_path, trees):
    from depthcli.inference import load_model
    from depthcli.weights import Manifest

    cfg = config(tmp_path / "run", steps=2, val_every=2, dg_sparse_weight=1.0)
    result = train(cfg, PRESETS["tiny"], trees)
    assert set(result["val"]) == {"kitti", "vkitti"}
    assert {"estimate_abs_rel", "estimate_rmse", "estimate_delta1", "complete_rmse_mm"} <= set(result["val"]["kitti"])
    predictor = load_model(tmp_path / "run" / "final.pt", device="cpu")
    assert predictor.can_complete
    entry = json.loads((tmp_path / "run" / "manifest_entry.json").read_text())
    manifest = Manifest.parse(json.dumps({"format_version": 1, "default": "run", "weights": entry}))
    assert manifest.entries["run"].sha256 == read_sidecar(tmp_path / "run" / "final.pt")
    assert "loss_dg_sparse" in (tmp_path / "run" / "log.jsonl").read_text()
    assert TrainConfig.read(tmp_path / "run" / "train_config.json") == cfg


def test_ablations_single_arch_and_kitti_only(tmp_path, trees):
    cfg = config(tmp_path / "sn", steps=1, data=("kitti",), losses="l1+adv", val_every=1)
    single = PRESETS["tiny"].__class__(**{**PRESETS["tiny"].to_dict(), "arch": "single"})
    result = train(cfg, single, trees)
    assert "complete_rmse_mm" not in result["val"]["kitti"] and set(result["val"]) == {"kitti"}
    record = json.loads((tmp_path / "sn" / "log.jsonl").read_text().splitlines()[0])
    assert "loss_sg" not in record and "loss_adv" in record and "loss_smooth" not in record


def test_ctrl_c_saves_and_nan_stops_keeping_the_last_good_checkpoint(tmp_path, trees, monkeypatch):
    calls = {"n": 0}
    real_smoothness = losses.smoothness

    def interrupt_on_third(*args):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real_smoothness(*args)

    monkeypatch.setattr(losses, "smoothness", interrupt_on_third)
    result = train(config(tmp_path / "run", ckpt_every=100), PRESETS["tiny"], trees)
    assert result == {"status": "interrupted", "step": 2, "final": None, "val": {}}
    assert read_checkpoint(tmp_path / "run" / "ckpt.pt", None)["step"] == 2
    assert not (tmp_path / "run" / "final.pt").exists()

    monkeypatch.setattr(losses, "smoothness", lambda *args: torch.tensor(float("nan")))
    with pytest.raises(TrainingStopped, match="non-finite loss at step 3"):
        train(config(tmp_path / "run"), PRESETS["tiny"], trees, resume="auto")
    assert read_checkpoint(tmp_path / "run" / "ckpt.pt", None)["step"] == 2


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
def test_ddp_two_cpu_processes(tmp_path, trees):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", str(free_port()),
               "-m", "depthcli", "train", "--out", str(tmp_path / "ddp"), "--kitti-root", str(trees.kitti_root),
               "--kitti-raw-root", str(trees.kitti_raw_root), "--vkitti-root", str(trees.vkitti_root),
               "--config-preset", "tiny", "--crop", "32x64", "--steps", "2", "-b", "1", "--workers", "0",
               "--device", "cpu", "--config", str(options_file(tmp_path, log_every=1, val_every=2, val_frames=1)), "-q"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=180, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    log = [json.loads(line) for line in (tmp_path / "ddp" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if "val" not in r] == [1, 2]  # rank 0 logs, once per step
    assert (tmp_path / "ddp" / "final.pt").is_file() and (tmp_path / "ddp" / "final.pt.sha256").is_file()


@pytest.mark.slow
def test_cli_train_then_eval_and_estimate(tmp_path, trees):
    runner = CliRunner()
    out = tmp_path / "run"
    args = ["train", "--out", str(out), "--kitti-root", str(trees.kitti_root), "--kitti-raw-root",
            str(trees.kitti_raw_root), "--vkitti-root", str(trees.vkitti_root), "--config-preset", "tiny",
            "--crop", "32x64", "--steps", "2", "-b", "1", "--workers", "0", "--device", "cpu", "-q"]
    result = runner.invoke(main, args)
    assert result.exit_code == 0, result.output
    assert (out / "final.pt").is_file() and (out / "manifest_entry.json").is_file()

    result = runner.invoke(main, ["eval", "complete", "--weights", str(out / "final.pt"), "--kitti-root",
                                  str(trees.kitti_root), "--device", "cpu", "--json", str(tmp_path / "c.json"), "-q"])
    assert result.exit_code == 0, result.output
    assert "RMSE [mm]" in result.output and "val_selection_cropped (1 frames)" in result.output
    assert json.loads((tmp_path / "c.json").read_text())["frames"] == 1

    rgb_dir = trees.kitti_raw_root / "2011_09_26" / "2011_09_26_drive_0001_sync" / "image_02" / "data"
    result = runner.invoke(main, ["estimate", "--weights", str(out / "final.pt"), "--device", "cpu", str(rgb_dir),
                                  "-o", str(tmp_path / "est"), "-q"])
    assert result.exit_code == 0, result.output
    assert len(list((tmp_path / "est").rglob("*.png"))) == 3

    result = runner.invoke(main, ["train", "--out", str(tmp_path / "bad"), "--kitti-root", str(tmp_path / "nope"),
                                  "--kitti-raw-root", str(tmp_path), "--data", "kitti", "--config-preset", "tiny",
                                  "--crop", "32x64", "--device", "cpu"])
    assert result.exit_code == 2 and "KITTI depth completion root not found" in result.output


def test_a_corrupt_dataset_file_stops_or_is_skipped_as_chosen(tmp_path, trees):
    import shutil

    from depthcli.train.data import BadFileWarning

    broken = DataRoots(tmp_path / "kitti", trees.kitti_raw_root, tmp_path / "vk")
    shutil.copytree(trees.kitti_root, broken.kitti_root)
    shutil.copytree(trees.vkitti_root, broken.vkitti_root)
    for victim in broken.vkitti_root.rglob("rgb_00000.jpg"):  # the first frame of both cameras
        victim.write_bytes(victim.read_bytes()[:100])
    names = "rgb_00000.jpg"
    cfg = dict(data=("vkitti",), steps=3, batch_size=2)
    with pytest.raises(DataError, match=names):
        train(config(tmp_path / "stop", **cfg), PRESETS["tiny"], broken)
    with pytest.warns(BadFileWarning, match=names):
        result = train(config(tmp_path / "skip", on_bad_file="skip", **cfg), PRESETS["tiny"], broken)
    assert result["status"] == "done" and (tmp_path / "skip" / "final.pt").is_file()


@pytest.mark.slow
def test_sigkill_during_training_then_resume_continues(tmp_path, trees):
    """A run killed with SIGKILL keeps a loadable checkpoint; --resume auto carries on to the end."""
    import signal
    import time

    out = tmp_path / "killed"
    args = ["-m", "depthcli", "train", "--out", str(out), "--kitti-root", str(trees.kitti_root),
            "--kitti-raw-root", str(trees.kitti_raw_root), "--vkitti-root", str(trees.vkitti_root),
            "--config-preset", "tiny", "--crop", "32x64", "-b", "1", "--workers", "0", "--device", "cpu",
            "--config", str(options_file(tmp_path, ckpt_every=1, val_every=1000, val_frames=1)), "-q"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, *args, "--steps", "400"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        ckpt = out / "ckpt.pt"
        if ckpt.exists() and read_checkpoint(ckpt, None)["step"] >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    step = read_checkpoint(out / "ckpt.pt", read_sidecar(out / "ckpt.pt"))["step"]  # loadable, hash intact
    assert 3 <= step < 400 and not (out / "final.pt").exists()
    resumed = subprocess.run([sys.executable, *args, "--steps", str(step + 2), "--resume", "auto"], env=env,
                             capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert read_checkpoint(out / "final.pt", read_sidecar(out / "final.pt"))["config"]["base_width"] == 4
    steps = [json.loads(line)["step"] for line in (out / "log.jsonl").read_text().splitlines()]
    assert max(steps) == step + 2


def test_a_save_killed_midway_leaves_the_previous_checkpoint(tmp_path, monkeypatch):
    from depthcli import atomic as io_module
    from depthcli.weights import save_checkpoint

    model = torch.nn.Conv2d(1, 1, 1)
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, PRESETS["tiny"], model.state_dict(), step=1)

    def dies_before_rename(src, dst):
        raise KeyboardInterrupt  # the process is stopped between writing the temporary file and the rename

    monkeypatch.setattr(io_module.os, "replace", dies_before_rename)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, PRESETS["tiny"], model.state_dict(), step=2)
    monkeypatch.undo()
    assert read_checkpoint(path, read_sidecar(path))["step"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt", "ckpt.pt.sha256"]


def test_a_save_killed_after_the_rename_leaves_a_verifiable_checkpoint(tmp_path, monkeypatch):
    from depthcli import weights as weights_module
    from depthcli.weights import save_checkpoint

    model = torch.nn.Conv2d(1, 1, 1)
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, PRESETS["tiny"], model.state_dict(), step=1)
    real_write, calls = weights_module.write_sidecar, []

    def dies_at_the_last_side_file(*args):
        calls.append(args)
        if len(calls) == 2:  # the new checkpoint is in place, its side file still lists both hashes
            raise KeyboardInterrupt
        real_write(*args)

    monkeypatch.setattr(weights_module, "write_sidecar", dies_at_the_last_side_file)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, PRESETS["tiny"], model.state_dict(), step=2)
    monkeypatch.undo()
    side = tmp_path / "ckpt.pt.sha256"
    assert len(side.read_text().splitlines()) == 2
    assert read_checkpoint(path, read_sidecar(path))["step"] == 2  # the new file, its hash intact
    save_checkpoint(path, PRESETS["tiny"], model.state_dict(), step=3)  # the next save ends the transition
    assert len(side.read_text().splitlines()) == 1 and read_checkpoint(path, read_sidecar(path))["step"] == 3


def test_real_validation_frames_are_scored_at_each_validation_and_select_best(tmp_path, trees):
    from tests.helpers import make_eigen

    split = make_eigen(tmp_path / "real" / "kitti_raw", frames=((1, 5), (2, 6)))
    (tmp_path / "real" / "split.txt").write_text(split.read_text())  # the list beside kitti_raw/, as realval writes it
    runner = CliRunner()
    out = tmp_path / "run"
    result = runner.invoke(main, ["train", "--out", str(out), "--kitti-root", str(trees.kitti_root), "--kitti-raw-root",
                                  str(trees.kitti_raw_root), "--data", "kitti", "--config-preset", "tiny",
                                  "--crop", "32x64", "--steps", "4", "-b", "1", "--workers", "0", "--device", "cpu",
                                  "--config", str(options_file(tmp_path, val_every=2, val_frames=1)),
                                  "--real-val", str(tmp_path / "real" / "split.txt"), "--select-by", "real_abs_rel"])
    assert result.exit_code == 0, result.output
    assert "val step 2 real: estimate_abs_rel" in result.output
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    real = [r["val"]["real"] for r in records if "val" in r]
    assert len(real) == 2 and all(0 <= r["estimate_abs_rel"] and 0 <= r["estimate_delta1"] <= 1 for r in real)
    assert real[0].get("selected") == 1.0  # the first validation is the best so far
    best = [r["estimate_abs_rel"] for r in real if r.get("selected")]
    assert best[-1] == min(r["estimate_abs_rel"] for r in real)
    assert (out / "best.pt").is_file() and load_model(str(out / "best.pt"), "cpu", "fp32").can_complete
    config_file = json.loads((out / "train_config.json").read_text())
    assert config_file["real_val"].endswith("split.txt") and config_file["select_by"] == "real_abs_rel"

    result = runner.invoke(main, ["train", "--out", str(tmp_path / "r2"), "--kitti-root", str(trees.kitti_root),
                                  "--kitti-raw-root", str(trees.kitti_raw_root), "--data", "kitti",
                                  "--config-preset", "tiny", "--crop", "32x64", "--select-by", "real_abs_rel"])
    assert result.exit_code == 2 and "--select-by needs --real-val" in result.output


def test_fine_tuning_from_weights_with_dg_frozen_trains_sg_only(tmp_path, trees):
    import cv2

    first = train(config(tmp_path / "a", steps=2), PRESETS["tiny"], trees)
    photos = tmp_path / "photos"
    photos.mkdir()
    for i in range(2):
        cv2.imwrite(str(photos / f"{i}.png"), np.random.default_rng(i).integers(0, 256, (40, 90, 3), dtype=np.uint8))
    cfg = config(tmp_path / "b", steps=3, weights=first["final"], freeze="dg", style_photos=str(photos),
                 style_prob=1.0, lr=1e-2)
    train(cfg, PRESETS["small"], trees)  # the preset is ignored: the weights decide the shape
    before, after = model_tensors(Path(first["final"])), model_tensors(tmp_path / "b" / "final.pt")
    assert before.keys() == after.keys()
    dg_same = [torch.equal(before[k], after[k]) for k in before if k.startswith("dg.")]
    sg_moved = [not torch.equal(before[k], after[k]) for k in before if k.startswith("sg.") and "weight" in k]
    assert dg_same and all(dg_same)  # parameters and BatchNorm statistics
    assert sum(sg_moved) >= 0.8 * len(sg_moved)
    entry = next(iter(json.loads((tmp_path / "b" / "manifest_entry.json").read_text()).values()))
    assert "started from" in entry["trained_on"] and "DG frozen" in entry["trained_on"]
    assert "Fourier style transfer" in entry["trained_on"]


def test_sg_grown_by_blocks_starts_as_the_weights_and_trains_them(tmp_path, trees):
    """--model-config {"sg_blocks": N} over --weights: the new blocks start as the identity (the grown SG
    answers as the weights' did, bit for bit), then learn; DG frozen stays as it was; the result loads."""
    from depthcli.config import ModelConfig
    from depthcli.models import RefineBlock
    from depthcli.train.loop import load_initial

    four = ModelConfig(base_width=4, max_width=16, num_levels=4, disc_width=4, disc_layers=2)  # a level at 1/16
    first = train(config(tmp_path / "a", steps=2), four, trees)
    start = model_tensors(Path(first["final"]))
    grown = DepthModel(ModelConfig.from_dict({**four.to_dict(), "sg_blocks": 2})).eval()
    load_initial(grown, start, config(tmp_path / "x", weights=first["final"]))
    plain = DepthModel(four).eval()
    plain.load_state_dict(start)
    rgb = torch.rand(1, 3, 32, 64)
    with torch.no_grad():
        assert torch.equal(grown.sg(rgb), plain.sg(rgb))
    assert sum(isinstance(m, RefineBlock) for m in grown.sg.modules()) == 2  # after the 1/16 layer only

    cfg = config(tmp_path / "b", steps=3, weights=first["final"], freeze="dg", lr=1e-2)
    train(cfg, PRESETS["tiny"], trees, model_overrides={"sg_blocks": 2})
    after = model_tensors(tmp_path / "b" / "final.pt")
    assert all(torch.equal(start[k], after[k]) for k in start if k.startswith("dg."))
    scales = [after[k] for k in after if k.startswith("sg.refine.") and k.endswith("body.1.1.weight")]
    assert len(scales) == 2 and all(s.abs().sum() > 0 for s in scales)  # the blocks' last BatchNorm scales left 0
    loaded = load_model(str(tmp_path / "b" / "final.pt"), "cpu", "fp32")
    assert loaded.config.sg_blocks == 2
    # refine_lr_scale: the blocks move that much faster, the rest of SG as before
    moved = {}
    for scale in (1.0, 30.0):
        out = tmp_path / f"s{scale:g}"
        train(config(out, steps=2, weights=first["final"], freeze="dg", lr=1e-3, refine_lr_scale=scale),
              PRESETS["tiny"], trees, model_overrides={"sg_blocks": 2})
        state = model_tensors(out / "final.pt")
        moved[scale] = {  # the blocks' last BatchNorm scales start at 0, the encoder layers at the weights'
            "sg.refine.": sum(float(state[k].abs().sum()) for k in state
                              if k.startswith("sg.refine.") and k.endswith("body.1.1.weight")),
            "sg.down.": sum(float((state[k] - start[k]).abs().sum()) for k in start if k.startswith("sg.down."))}
    assert moved[30.0]["sg.refine."] > 5 * moved[1.0]["sg.refine."]
    assert moved[30.0]["sg.down."] < 3 * moved[1.0]["sg.down."]
    assert loaded.estimate([np.full((32, 64, 3), 90, np.uint8)])[0].shape == (32, 64)


def test_freeze_and_style_options_are_checked(tmp_path, trees):
    with pytest.raises(DataError, match="freeze"):
        config(tmp_path / "x", freeze="sg")
    with pytest.raises(DataError, match="style photo folder not found"):
        train(config(tmp_path / "y", style_photos=str(tmp_path / "nope")), PRESETS["tiny"], trees)


def test_model_overrides_apply_over_the_fine_tuned_weights(tmp_path, trees):
    first = train(config(tmp_path / "a", steps=1), PRESETS["tiny"], trees)
    cfg = config(tmp_path / "b", steps=1, weights=first["final"])
    train(cfg, PRESETS["small"], trees, model_overrides={"max_depth_m": 60.0})
    assert load_model(tmp_path / "b" / "final.pt", device="cpu").model.config.max_depth_m == 60.0
    with pytest.raises(DataError, match="do not fit the model config"):
        train(config(tmp_path / "c", steps=1, weights=first["final"]), PRESETS["tiny"], trees,
              model_overrides={"base_width": PRESETS["tiny"].base_width * 2})


def test_real_scale_invariant_changes_real_samples_only(tmp_path, trees):
    def final(name, data, invariant):
        torch.manual_seed(0)
        cfg = config(tmp_path / name, data=data, steps=2, real_scale_invariant=invariant)
        return model_tensors(Path(train(cfg, PRESETS["tiny"], trees)["final"]))

    synthetic = final("v0", ("vkitti",), False), final("v1", ("vkitti",), True)
    assert all(torch.equal(synthetic[0][k], synthetic[1][k]) for k in synthetic[0])  # nothing real to align
    real = final("k0", ("kitti",), False), final("k1", ("kitti",), True)
    assert not all(torch.equal(real[0][k], real[1][k]) for k in real[0])
    with pytest.raises(DataError, match="real_scale_invariant"):
        config(tmp_path / "x", real_scale_invariant="yes")


def test_real_validation_frames_from_a_raw_tree_elsewhere_via_real_val_root(tmp_path, trees):
    from tests.helpers import make_eigen

    split = make_eigen(tmp_path / "elsewhere" / "raw", frames=((1, 5),))
    (tmp_path / "lists").mkdir()
    (tmp_path / "lists" / "split.txt").write_text(split.read_text())  # no kitti_raw/ beside the list
    common = ["train", "--kitti-root", str(trees.kitti_root), "--kitti-raw-root", str(trees.kitti_raw_root),
              "--data", "kitti", "--config-preset", "tiny", "--crop", "32x64", "--steps", "2", "-b", "1",
              "--workers", "0", "--device", "cpu", "--real-val", str(tmp_path / "lists" / "split.txt")]
    runner = CliRunner()
    options = options_file(tmp_path, val_every=2, val_frames=1)
    result = runner.invoke(main, common + ["--config", str(options), "--out", str(tmp_path / "no_root")])
    assert result.exit_code != 0 and "give it as real_val_root in the --config file" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "no_root").exists()  # refused before any work
    out = tmp_path / "run"
    fields = {**json.loads(options.read_text()), "real_val_root": str(tmp_path / "elsewhere" / "raw")}
    options.write_text(json.dumps(fields))
    result = runner.invoke(main, common + ["--config", str(options), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "val step 2 real: estimate_abs_rel" in result.output
