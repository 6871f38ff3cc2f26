"""Bad input on the training surfaces: a run folder is never replaced unasked, configs are checked
for types and ranges before any work, bad style photos and scans are named in one line."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from depthcli.cli import main
from depthcli.config import PRESETS
from depthcli.data import DataRoots
from depthcli.errors import DataError
from depthcli.fields import FRACTION, POSITIVE, check_fields
from depthcli.train import TrainConfig, train
from depthcli.train.data import BadFileWarning
from tests.helpers import make_eigen, make_kitti, write_rgb_png

CROP = (32, 64)


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def one_error_line(result) -> str:
    assert "Traceback" not in result.output, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.output
    return lines[0]


@pytest.fixture(scope="module")
def kitti(tmp_path_factory) -> DataRoots:
    root = tmp_path_factory.mktemp("trees")
    make_kitti(root / "kitti", root / "raw", frames=(5, 6))
    return DataRoots(root / "kitti", root / "raw", None)


def config(out: Path, **overrides) -> TrainConfig:
    base = dict(out=str(out), data=("kitti",), steps=1, batch_size=1, crop_hw=CROP, workers=0, device="cpu",
                log_every=1, val_every=1000, ckpt_every=1000, val_frames=1)
    return TrainConfig(**{**base, **overrides})


def train_args(kitti: DataRoots, out: Path, *extra) -> list:
    return ["train", "--out", out, "--kitti-root", kitti.kitti_root, "--kitti-raw-root", kitti.kitti_raw_root,
            "--data", "kitti", "--config-preset", "tiny", "--crop", "32x64", "--steps", "1", "-b", "1",
            "--workers", "0", "--device", "cpu", "-q", *extra]


# ----------------------------------------------------------------------------- the run folder


def test_a_finished_run_is_refused_without_resume_or_overwrite(tmp_path, kitti):
    out = tmp_path / "run"
    assert run(*train_args(kitti, out)).exit_code == 0
    final, log = (out / "final.pt").read_bytes(), (out / "log.jsonl").read_text()
    result = run(*train_args(kitti, out))
    assert result.exit_code == 2
    line = one_error_line(result)
    assert str(out) in line and "finished run" in line and "--resume auto" in line and "--overwrite" in line
    assert (out / "final.pt").read_bytes() == final and (out / "log.jsonl").read_text() == log  # untouched

    (out / "notes.txt").write_text("mine")
    result = run(*train_args(kitti, out, "--overwrite"))
    assert result.exit_code == 0, result.output
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "val" not in r] == [1]  # the old run's lines are gone, not appended to
    assert (out / "notes.txt").read_text() == "mine"  # only the run's own files are replaced


def test_an_unfinished_run_is_refused_too_and_resume_continues_it(tmp_path, kitti):
    out = tmp_path / "run"
    out.mkdir()
    (out / "log.jsonl").write_text(json.dumps({"step": 1, "loss": 1.0}) + "\n")  # killed before its checkpoint
    with pytest.raises(DataError, match="holds a previous run \\(log.jsonl\\)"):
        train(config(out), PRESETS["tiny"], kitti)
    with pytest.raises(DataError, match="holds a previous run .* no ckpt.pt to resume from; start it over"):
        train(config(out), PRESETS["tiny"], kitti, resume="auto")  # auto finds no checkpoint: a fresh start
    assert train(config(out), PRESETS["tiny"], kitti, overwrite=True)["status"] == "done"
    assert train(config(out, steps=2), PRESETS["tiny"], kitti, resume="auto")["step"] == 2


@pytest.mark.parametrize("where", ["file", "under_file"])
def test_an_out_that_cannot_be_a_run_folder_is_refused_before_any_work(tmp_path, kitti, where):
    (tmp_path / "f").write_text("x")
    out = tmp_path / "f" if where == "file" else tmp_path / "f" / "run"
    result = run(*train_args(kitti, out))
    assert result.exit_code == 2
    line = one_error_line(result)
    assert str(out) in line and ("choose another --out" in line or "give --out a folder" in line), line


def test_train_dg_refuses_a_finished_run_unless_overwrite(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "final.pt").write_bytes(b"weights")
    result = run("train-dg", "--scans", tmp_path, "--out", out, "--steps", "1")
    assert result.exit_code == 2 and "holds a finished run (final.pt)" in one_error_line(result)
    assert (out / "final.pt").read_bytes() == b"weights"
    result = run("train-dg", "--scans", tmp_path, "--out", out, "--steps", "1", "--overwrite")
    assert "holds a finished run" not in result.output  # goes on (and fails on the empty --scans folder)


# ----------------------------------------------------------------------------- configs: types and ranges


@pytest.mark.parametrize("fields, message", [
    ({"steps": "two"}, "steps must be an integer, got 'two'"),
    ({"flip": "no"}, "flip must be true or false, got 'no'"),
    ({"augment": 1}, "augment must be true or false"),
    ({"lr": -0.001}, "lr must be > 0, got -0.001"),
    ({"lr": "1e-4"}, "lr must be a finite number"),
    ({"crop_hw": "256x512"}, "crop_hw must be a list of 2 integers"),
    ({"crop_hw": [0, 0]}, "crop_hw must be >= 1, got 0x0"),
    ({"batch_size": 2.5}, "batch_size must be an integer"),
    ({"data": "kitti"}, "data must be a non-empty list of strings"),
    ({"style_prob": 1.5}, "style_prob must be in [0, 1]"),
    ({"beta1": 1.0}, "beta1 must be in [0, 0.999999]"),
    ({"workers": -1}, "workers must be >= 0"),
    ({"w_sg": None}, "w_sg must be a finite number"),
])
def test_a_config_file_with_a_wrong_type_or_range_is_refused_naming_file_and_field(tmp_path, fields, message):
    path = tmp_path / "options.json"
    path.write_text(json.dumps(fields))
    result = run("train", "--config", path, "--out", tmp_path / "run")
    assert result.exit_code == 2
    line = one_error_line(result)
    assert str(path) in line and message in line, line
    assert not (tmp_path / "run").exists()  # nothing written


@pytest.mark.parametrize("flags, message", [
    (["--lr", "-0.001"], "lr must be > 0"),
    (["--lr", "nan"], "lr must be a finite number"),
    (["--crop", "0x0"], "height and width must be >= 1"),
    (["--w-adv", "-1"], "w_adv must be >= 0"),
])
def test_bad_flags_are_refused_in_one_line(tmp_path, flags, message):
    result = run("train", "--out", tmp_path / "run", *flags)
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("fields, message", [
    ({"base_width": 16.5}, "base_width must be an integer, got 16.5"),
    ({"base_width": "wide"}, "base_width must be an integer"),
    ({"max_depth_m": "far"}, "max_depth_m must be a finite number"),
    ({"disc_layers": 0}, "disc_layers must be >= 1"),
    ({"arch": 3}, "arch must be a string"),
])
def test_a_model_config_with_a_wrong_type_is_refused_naming_the_file(tmp_path, fields, message):
    path = tmp_path / "model.json"
    path.write_text(json.dumps(fields))
    result = run("train", "--out", tmp_path / "run", "--model-config", path)
    assert result.exit_code == 2
    line = one_error_line(result)
    assert str(path) in line and message in line, line


@pytest.mark.parametrize("flags, message", [
    (["--lr", "-0.001"], "lr must be > 0"),
    (["--crop", "0x0"], "height and width must be >= 1"),
])
def test_train_dg_refuses_bad_options_in_one_line(tmp_path, flags, message):
    result = run("train-dg", "--scans", tmp_path, "--out", tmp_path / "run", *flags)
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output


def test_check_fields_checks_annotations_and_ranges_and_normalises_json_values():
    @dataclasses.dataclass(frozen=True)
    class Options:
        name: str
        rate: float = 0.5
        sizes: tuple[int, int] = (1, 2)
        steps: tuple[int, ...] = (1,)
        limit: float | None = None
        on: bool = True

        def __post_init__(self):
            check_fields(self, {"rate": FRACTION, "steps": POSITIVE, "limit": POSITIVE})

    options = Options(name="a", rate=1, sizes=[3, 4], steps=[2, 3])
    assert options.rate == 1.0 and isinstance(options.rate, float)
    assert options.sizes == (3, 4) and options.steps == (2, 3)
    assert Options(name="a", limit=2).limit == 2.0
    for bad, message in [({"name": 1}, "name must be a string"), ({"rate": 2.0}, "rate must be in \\[0, 1\\]"),
                         ({"sizes": [1]}, "sizes must be a list of 2 integers"), ({"steps": []}, "non-empty list"),
                         ({"steps": [1, 0]}, "steps must be > 0"), ({"limit": "x"}, "a finite number or null"),
                         ({"on": "yes"}, "on must be true or false"), ({"rate": True}, "rate must be a finite")]:
        with pytest.raises(ValueError, match=message):
            Options(**{"name": "a", **bad})


# ----------------------------------------------------------------------------- style photos


def _photos(folder: Path, bad: dict[str, bytes]) -> Path:
    folder.mkdir()
    rng = np.random.default_rng(0)
    cv2.imwrite(str(folder / "good.png"), rng.integers(0, 256, (40, 90, 3), dtype=np.uint8))
    for name, data in bad.items():
        (folder / name).write_bytes(data)
    return folder


_ONE_PIXEL = cv2.imencode(".png", np.zeros((1, 1, 3), np.uint8))[1].tobytes()
_NOISE = np.random.default_rng(1).integers(0, 256, 3000, dtype=np.uint8).tobytes()


@pytest.mark.parametrize("name, data, problem", [("corrupt.jpg", _NOISE, "not a readable image"),
                                                 ("tiny.png", _ONE_PIXEL, "1 x 1 px")])
def test_a_bad_style_photo_is_refused_before_training_or_skipped(tmp_path, kitti, name, data, problem):
    photos = _photos(tmp_path / "photos", {name: data})
    with pytest.raises(DataError, match=problem) as caught:
        train(config(tmp_path / "stop", style_photos=str(photos), style_prob=1.0), PRESETS["tiny"], kitti)
    assert name in str(caught.value) and not (tmp_path / "stop").exists()
    with pytest.warns(BadFileWarning, match=name):
        result = train(config(tmp_path / "skip", style_photos=str(photos), style_prob=1.0, detail_prob=1.0,
                              on_bad_file="skip"), PRESETS["tiny"], kitti)
    assert result["status"] == "done" and (tmp_path / "skip" / "final.pt").is_file()


def test_a_style_photo_cut_short_stops_with_a_checkpoint_or_is_skipped(tmp_path, kitti):
    rgb = np.random.default_rng(2).integers(0, 256, (60, 90, 3), dtype=np.uint8)
    jpeg = cv2.imencode(".jpg", rgb)[1].tobytes()
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "cut.jpg").write_bytes(jpeg[: len(jpeg) // 2])  # the header reads, the pixels do not
    options = ["--style-photos", photos, "--config", tmp_path / "o.json"]
    (tmp_path / "o.json").write_text(json.dumps({"style_prob": 1.0}))
    result = run(*train_args(kitti, tmp_path / "stop", *options))
    assert result.exit_code == 2
    line = one_error_line(result)
    assert "cut.jpg" in line and "truncated JPEG" in line and "--resume auto" in line
    assert (tmp_path / "stop" / "ckpt.pt").is_file() and not (tmp_path / "stop" / "final.pt").exists()
    (tmp_path / "o.json").write_text(json.dumps({"style_prob": 1.0, "on_bad_file": "skip"}))
    (photos / "good.png").write_bytes(cv2.imencode(".png", rgb)[1].tobytes())
    result = run(*train_args(kitti, tmp_path / "skip", *options))
    assert result.exit_code == 0, result.output
    assert "cut.jpg" in result.output and "skipped" in result.output and "Traceback" not in result.output


# ----------------------------------------------------------------------------- scans for train-dg


def _scans(tmp_path: Path) -> tuple[Path, Path]:
    raw = tmp_path / "raw"
    make_eigen(raw, frames=((1, 5), (1, 6)))
    return raw, next(raw.rglob("0000000006.bin"))


def _train_dg(raw: Path, out: Path, weights: Path):
    return run("train-dg", "--scans", raw, "--out", out, "--weights", weights, "--steps", "1", "-b", "1",
               "--crop", "16x32", "--device", "cpu", "-q")


def _points(count: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.column_stack([rng.uniform(5, 30, count), rng.uniform(-3, 3, count), rng.uniform(-1, 1, count),
                            np.ones(count)]).astype(np.float32)


@pytest.mark.parametrize("case, problem", [("all_nan", "100 of 100 points are not finite"),
                                           ("some_nan", "10 of 100 points are not finite"),
                                           ("behind", "none of its 100 points falls in image_02"),
                                           ("empty", "empty file")])
def test_train_dg_names_a_nan_or_empty_scan(tmp_path, tiny_weights, case, problem):
    raw, victim = _scans(tmp_path)
    points = _points(100)
    if case == "all_nan":
        points[:] = np.nan
    elif case == "some_nan":
        points[::10, 0] = np.nan
    elif case == "behind":
        points[:, 0] = -points[:, 0]
    victim.write_bytes(b"" if case == "empty" else points.tobytes())
    result = _train_dg(raw, tmp_path / "run", tiny_weights)
    assert result.exit_code == 2
    line = one_error_line(result)
    assert str(victim) in line and problem in line, line
    assert not (tmp_path / "run" / "final.pt").exists()


@pytest.mark.parametrize("name, text, problem", [
    ("calib_cam_to_cam.txt", "P_rect_02: 50 0 40 0 0 50 x 0 0 0 1 0\n", "line 4 ('P_rect_02') is malformed"),
    ("calib_cam_to_cam.txt", "P_rect_02: 50 0 40 0 0 50 nan 0 0 0 1 0\n", "is malformed"),
    ("calib_cam_to_cam.txt", "P_rect_02: 50 0 40\n", "needs 'P_rect_02: ' with 12 numbers, found 3"),
    ("calib_velo_to_cam.txt", "R: 0 -1 0 0 0 -1 1 0 0\n", "needs 'T: ' with 3 numbers, found no such line"),
])
def test_train_dg_names_a_malformed_calibration_file(tmp_path, tiny_weights, name, text, problem):
    raw, _ = _scans(tmp_path)
    calib = next(raw.rglob(name))
    lines = [line for line in calib.read_text().splitlines() if not line.startswith(text.split(":")[0] + ":")]
    if name == "calib_velo_to_cam.txt":
        lines = [line for line in lines if not line.startswith(("R:", "T:"))]
    calib.write_text("\n".join(lines[:3] + [text.strip()] + lines[3:]) + "\n")
    result = _train_dg(raw, tmp_path / "run", tiny_weights)
    assert result.exit_code == 2
    line = one_error_line(result)
    assert str(calib) in line and problem in line, line


def test_train_dg_refuses_a_val_dir_with_nothing_to_score_before_writing_the_run(tmp_path, tiny_weights):
    raw, _ = _scans(tmp_path)
    val = tmp_path / "val"
    (val / "image").mkdir(parents=True)
    write_rgb_png(val / "image" / "2011_09_26_drive_0001_sync_image_0000000005_image_02.png", 48, 96)
    result = run("train-dg", "--scans", raw, "--out", tmp_path / "run", "--weights", tiny_weights, "--steps", "1",
                 "-b", "1", "--crop", "16x32", "--device", "cpu", "--val-dir", val, "-q")
    assert result.exit_code == 2
    line = one_error_line(result)
    assert "--val-dir" in line and "groundtruth_depth" in line, line
    assert not (tmp_path / "run").exists()  # refused before the run folder is written


def test_train_dg_stops_on_a_non_finite_loss_keeping_the_last_checkpoint(tmp_path, tiny_weights, monkeypatch):
    import torch

    from depthcli.train import losses

    raw, _ = _scans(tmp_path)
    monkeypatch.setattr(losses, "scan_loss", lambda *args, **kwargs: torch.tensor(float("nan"), requires_grad=True))
    result = _train_dg(raw, tmp_path / "run", tiny_weights)
    assert result.exit_code == 2
    line = one_error_line(result)
    assert "non-finite loss at step 1" in line and "lower --lr" in line, line
    assert not (tmp_path / "run" / "final.pt").exists()
