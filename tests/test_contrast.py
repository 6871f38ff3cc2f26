"""Contrast normalisation of SG's input (``ModelConfig.rgb_contrast_std``): the same in training and inference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from depthcli import augment, data
from depthcli.config import PRESETS, ModelConfig
from depthcli.inference import DepthPredictor
from depthcli.models import DepthModel
from depthcli.train import data as train_data
from depthcli.transforms import normalize_contrast

from .helpers import make_kitti, write_rgb_png


def _smooth_rgb(height: int = 64, width: int = 96, seed: int = 0) -> np.ndarray:
    """A colour image with mid-range values only (no clipping at any contrast used below)."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(90, 160, size=(height // 8, width // 8, 3))
    return np.kron(base, np.ones((8, 8, 1))).astype(np.uint8)


def test_normalize_contrast_sets_the_grey_deviation_and_keeps_mean_and_colours():
    rgb = _smooth_rgb()
    out = normalize_contrast(rgb, 30.0)
    assert out.dtype == np.uint8 and out.shape == rgb.shape
    grey, grey_out = rgb.astype(np.float64).mean(axis=2), out.astype(np.float64).mean(axis=2)
    assert grey_out.std() == pytest.approx(30.0, abs=0.5)
    assert grey_out.mean() == pytest.approx(grey.mean(), abs=0.5)
    # one gain for the three channels: every channel's deviation from the mean scales alike
    gain = 30.0 / grey.std()
    np.testing.assert_allclose(out.astype(np.float64) - grey.mean(), (rgb - grey.mean()) * gain, atol=1.0)
    flat = np.full((8, 8, 3), 77, np.uint8)
    assert normalize_contrast(flat, 50.0) is flat


def test_normalize_contrast_off_and_on_a_flat_image_returns_the_image_itself():
    rgb = _smooth_rgb()
    assert normalize_contrast(rgb, 0.0) is rgb  # the field's "off": no work, no copy
    flat = np.full((8, 8, 3), 120, np.uint8)
    assert normalize_contrast(flat, 50.0) is flat
    assert not np.array_equal(normalize_contrast(rgb, 50.0), rgb)


def test_the_same_scene_at_two_contrasts_is_one_input():
    rgb = _smooth_rgb()
    mean = rgb.astype(np.float32).mean()
    stronger = np.clip((rgb.astype(np.float32) - mean) * 1.4 + mean + 0.5, 0, 255).astype(np.uint8)
    a, b = normalize_contrast(rgb, 40.0), normalize_contrast(stronger, 40.0)
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 2  # two uint8 roundings


def test_model_config_checks_the_contrast():
    assert ModelConfig(rgb_contrast_std=50.0).rgb_contrast_std == 50.0
    assert ModelConfig().rgb_contrast_std == 0.0  # off: checkpoints without the field read as before
    for bad in (0.5, 300.0, -1.0):
        with pytest.raises(ValueError, match="rgb_contrast_std"):
            ModelConfig(rgb_contrast_std=bad)


def _model(contrast_std: float) -> DepthModel:
    torch.manual_seed(0)
    return DepthModel(dataclasses.replace(PRESETS["tiny"], rgb_contrast_std=contrast_std)).eval()


def _predictor(contrast_std: float) -> DepthPredictor:
    return DepthPredictor(_model(contrast_std), "cpu", "fp32")


def test_estimate_sees_every_image_at_the_models_contrast():
    rgb = _smooth_rgb()
    mean = rgb.astype(np.float32).mean()
    weaker = np.clip((rgb.astype(np.float32) - mean) * 0.6 + mean + 0.5, 0, 255).astype(np.uint8)
    normalized = _predictor(40.0)
    a, b = normalized.estimate([rgb, weaker], road_ceiling=False)
    # the same network without the normalisation, given the normalised image: the same answer
    plain = _predictor(0.0)  # the same seed: the same weights
    np.testing.assert_allclose(a, plain.estimate([normalize_contrast(rgb, 40.0)], road_ceiling=False)[0], rtol=1e-5)
    assert np.abs(a - b).max() < 0.02 * a.max()  # the weaker copy is (nearly) the same input
    c, d = plain.estimate([rgb, weaker], road_ceiling=False)
    assert np.abs(c - d).max() > np.abs(a - b).max()  # without it, contrast changes the answer


def test_training_frames_and_style_photos_are_normalised_whole(tmp_path):
    make_kitti(tmp_path / "kitti", tmp_path / "raw", frames=(5,))
    real, _ = data.index_kitti_completion(tmp_path / "kitti", tmp_path / "raw", "train")
    sources = train_data.TrainSources(tuple(real), (), tuple(real))
    frame = data.read_frame(real[0], 80.0)
    height, width = frame.rgb.shape[:2]
    sample = train_data.draw_training_sample(sources, 0, 0, (height, width), 0.5, 80.0, flip=False,
                                             contrast_std=35.0)
    np.testing.assert_array_equal(sample["rgb"], normalize_contrast(frame.rgb, 35.0))
    crop = train_data.draw_training_sample(sources, 0, 0, (height, width // 2), 0.5, 80.0, flip=False,
                                           contrast_std=35.0)["rgb"]
    whole = normalize_contrast(frame.rgb, 35.0)
    assert any(np.array_equal(crop, whole[:, left:left + width // 2]) for left in range(width // 2 + 1))
    write_rgb_png(tmp_path / "photos" / "a.png", 40, 60)
    photos = augment.StylePhotos(tmp_path / "photos", contrast_std=35.0)
    grey = photos.photo(0).astype(np.float64).mean(axis=2)
    assert grey.std() == pytest.approx(35.0, abs=1.0)


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_exported_estimate_normalises_inside_the_graph(tmp_path, fmt):
    from click.testing import CliRunner

    from depthcli.cli import main
    from depthcli.weights import save_checkpoint

    if fmt == "onnx":
        pytest.importorskip("onnx", reason="ONNX export needs the optional 'onnx' package")
        ort = pytest.importorskip("onnxruntime", reason="checking the ONNX file needs 'onnxruntime'")
    model = _model(40.0)
    weights = tmp_path / "w.pt"
    save_checkpoint(weights, model.config, model.state_dict())
    predictor = DepthPredictor(model, "cpu", "fp32")
    out = tmp_path / f"estimate.{fmt}"
    result = CliRunner().invoke(main, ["export", "--weights", str(weights), "--format", fmt, "--task", "estimate",
                                       "-o", str(out)])
    assert result.exit_code == 0, result.output
    rgbs = [_smooth_rgb(37, 50, seed) for seed in (1, 2)]
    x = torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2).float() / 255.0
    if fmt == "onnx":
        session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
        got = session.run(None, {session.get_inputs()[0].name: x.numpy()})[0]
    else:
        got = torch.jit.load(str(out))(x).detach().numpy()
    expected = np.stack(predictor.estimate(rgbs, road_ceiling=False))[:, None]
    np.testing.assert_allclose(got, expected, rtol=1e-3, atol=1e-3)
