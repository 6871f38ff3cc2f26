"""TrainConfig is the one source of training options: JSON round trip, refusals, CLI defaults and overrides."""

from __future__ import annotations

import dataclasses
import json

import pytest
from click.testing import CliRunner

from depthcli.cli import main
from depthcli.cli import train_cmd
from depthcli.errors import DataError
from depthcli.train import TrainConfig
from depthcli.train.config import CONFIG_NAME, defaults


def test_a_config_survives_a_json_round_trip(tmp_path):
    cfg = TrainConfig(out=str(tmp_path / "run"), data=("kitti",), crop_hw=(64, 128), lr=3e-4, augment=True, amp="bf16")
    path = tmp_path / "cfg.json"
    path.write_text(cfg.to_json())
    assert TrainConfig.read(path) == cfg
    assert TrainConfig.from_dict(json.loads(cfg.to_json())) == cfg


def test_an_unknown_key_is_refused_naming_it(tmp_path):
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps({"out": "run", "stpes": 10}))
    with pytest.raises(DataError, match=r"cfg.json: unknown training config keys: stpes \(known: out, data"):
        TrainConfig.read(path)
    with pytest.raises(DataError, match="no 'out'"):
        TrainConfig.from_dict({"steps": 3})


def test_cli_defaults_are_the_dataclass_defaults():
    params = {p.name: p for p in train_cmd.train_cmd.params}
    fields = defaults()
    for name in ("steps", "batch_size", "lr", "lr_schedule", "losses", "w_adv", "adv_start", "augment", "seed",
                 "device", "amp", "workers"):
        assert params[name].default == fields[name], name
    assert params["crop"].default == "x".join(map(str, fields["crop_hw"]))
    assert params["data_spec"].default == ",".join(fields["data"])
    # about 14 knobs on the command line (the recipe's), plus real-frame validation and selection, plus
    # fine-tuning for transfer (--weights, --freeze, --style-photos); the rest lives in --config files
    assert params["freeze"].default == fields["freeze"]
    assert len([p for p in params.values() if p.name in fields or p.name in ("crop", "data_spec")]) <= 19


def cli_config(monkeypatch, args):
    """The TrainConfig that `depthmt train ARGS` would train with (the loop itself is not run)."""
    seen = {}

    def fake_train(cfg, model_config, roots, resume, on_event, model_overrides=None, overwrite=False):
        seen["cfg"] = cfg
        return {"status": "done", "step": cfg.steps, "final": None, "val": {}}

    monkeypatch.setattr("depthcli.train.loop.train", fake_train)
    result = CliRunner().invoke(main, ["train", *args])
    assert result.exit_code == 0, result.output
    return seen["cfg"]


def test_flags_given_override_the_file_and_the_rest_comes_from_it(tmp_path, monkeypatch):
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps({"steps": 50, "lr": 5e-4, "w_sg": 3.0, "crop_hw": [64, 128], "augment": True}))
    cfg = cli_config(monkeypatch, ["--config", str(path), "--out", str(tmp_path / "run"), "--steps", "7",
                                   "--no-augment"])
    assert cfg.steps == 7 and cfg.augment is False  # typed on the command line
    assert cfg.lr == 5e-4 and cfg.w_sg == 3.0 and cfg.crop_hw == (64, 128)  # from the file
    assert cfg.batch_size == defaults()["batch_size"]  # neither: the dataclass default
    assert cfg.out == str(tmp_path / "run")


def test_without_a_file_the_cli_gives_the_dataclass_defaults(tmp_path, monkeypatch):
    cfg = cli_config(monkeypatch, ["--out", str(tmp_path / "run")])
    assert cfg == TrainConfig(out=str(tmp_path / "run"))


def test_cli_refuses_an_unknown_key_in_one_line(tmp_path):
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps({"learning_rate": 1}))
    result = CliRunner().invoke(main, ["train", "--config", str(path), "--out", str(tmp_path / "run")])
    assert result.exit_code == 2
    assert "unknown training config keys: learning_rate" in result.output and "Traceback" not in result.output


def test_the_example_config_is_the_shipped_recipe():
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "examples" / "train_default.json"
    cfg = TrainConfig.read(example, out="runs/default2")
    assert dataclasses.replace(cfg, out="x") == dataclasses.replace(TrainConfig(
        out="x", crop_hw=(256, 384), batch_size=4, steps=2100, lr=5e-4, lr_schedule="cosine", w_adv=1.0,
        adv_start=1500, val_every=300, ckpt_every=100, log_every=10, workers=1, device="cpu", augment=True,
        dg_sparse_weight=100.0, seed=0), out="x")


def test_the_run_folder_gets_train_config_json(tmp_path):
    from depthcli.train import run_folder

    cfg = TrainConfig(out=str(tmp_path), steps=3)
    run_folder.write_config(tmp_path, cfg)
    assert TrainConfig.read(tmp_path / CONFIG_NAME) == cfg


def test_fine_tuning_flags_reach_the_config(tmp_path, monkeypatch):
    photos = tmp_path / "photos"
    photos.mkdir()
    cfg = cli_config(monkeypatch, ["--out", str(tmp_path / "run"), "--weights", "small-synth-fill", "--freeze", "dg",
                                   "--style-photos", str(photos)])
    assert (cfg.weights, cfg.freeze, cfg.style_photos) == ("small-synth-fill", "dg", str(photos))
    result = CliRunner().invoke(main, ["train", "--out", str(tmp_path / "r"), "--freeze", "sg"])
    assert result.exit_code == 2 and "Traceback" not in result.output


def test_the_transfer_example_is_the_run_that_made_the_default():
    """examples/train_transfer.json + the flags of examples/train_transfer.sh = phase 1's train_config.json."""
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "examples" / "train_transfer.json"
    cfg = TrainConfig.read(example, out="x", style_photos="PHOTOS", real_val="LIST", select_by="real_abs_rel")
    assert cfg == TrainConfig(
        out="x", data=("kitti",), weights="small-synth-fill", freeze="dg", crop_hw=(384, 384), batch_size=4,
        steps=800, lr=2e-4, lr_schedule="cosine", adv_start=100000, augment=True, style_photos="PHOTOS",
        style_prob=0.5, detail_prob=0.5, seed=0, log_every=10, val_every=100, val_frames=12, ckpt_every=100,
        workers=1, device="cpu", real_val="LIST", select_by="real_abs_rel")


def test_refusals_name_the_flag_where_there_is_one_and_the_config_field_otherwise():
    params = {p.name for p in train_cmd.train_cmd.params}
    flagged = {train_cmd._TO_FIELD.get(name, (name,))[0] for name in params}
    assert TrainConfig.CONFIG_ONLY == {f.name for f in dataclasses.fields(TrainConfig)} - flagged
    with pytest.raises(DataError, match=r"^sg_loss must be one of returns, all, got 'x'$"):
        TrainConfig.from_dict({"out": "run", "sg_loss": "x"})
    with pytest.raises(DataError, match=r"^depth_loss must be one of l1, log, got 'l2'$"):
        TrainConfig.from_dict({"out": "run", "depth_loss": "l2"})
    with pytest.raises(DataError, match=r'^depth_loss "log" needs sg_loss "returns"'):
        TrainConfig.from_dict({"out": "run", "depth_loss": "log", "sg_loss": "all"})
    with pytest.raises(DataError, match=r"^on_bad_file must be one of stop, skip"):
        TrainConfig.from_dict({"out": "run", "on_bad_file": "never"})
    with pytest.raises(DataError, match=r"^--lr-schedule must be one of constant, cosine"):
        TrainConfig.from_dict({"out": "run", "lr_schedule": "linear"})
    with pytest.raises(DataError, match=r"^synthetic_ratio must be in \[0, 1\], got 1.5$"):
        TrainConfig.from_dict({"out": "run", "synthetic_ratio": 1.5})
