"""The Python API: accepted input kinds, lists, validation."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from depthcli import complete, estimate, load_model
from depthcli.errors import InputError, WeightsError
from tests.helpers import write_rgb_png, write_sparse_png


def test_estimate_accepts_arrays_pil_paths_and_lists(tiny_weights, tmp_path):
    rgb = write_rgb_png(tmp_path / "a.png", 30, 41)
    w = str(tiny_weights)
    from_array = estimate(rgb, weights=w, device="cpu")
    assert from_array.shape == (30, 41) and from_array.dtype == np.float32
    np.testing.assert_allclose(estimate(Image.fromarray(rgb), weights=w, device="cpu"), from_array, rtol=1e-5)
    np.testing.assert_allclose(estimate(tmp_path / "a.png", weights=w, device="cpu"), from_array, rtol=1e-5)
    both = estimate([rgb, str(tmp_path / "a.png")], weights=w, device="cpu", batch_size=2)
    assert isinstance(both, list) and len(both) == 2
    np.testing.assert_allclose(both[1], from_array, rtol=1e-5)


def test_complete_accepts_metres_pngs_and_pil(tiny_weights, tmp_path):
    sparse_m = write_sparse_png(tmp_path / "s.png", 24, 40)
    w = str(tiny_weights)
    from_array = complete(sparse_m, weights=w, device="cpu")
    np.testing.assert_allclose(complete(tmp_path / "s.png", weights=w, device="cpu"), from_array, rtol=1e-5)
    pil = Image.fromarray((sparse_m * 256).astype(np.uint16))
    np.testing.assert_allclose(complete(pil, weights=w, device="cpu"), from_array, rtol=1e-5)


@pytest.mark.parametrize("bad, message", [
    (np.full((8, 8), np.nan, np.float32), "NaN"),
    (np.full((8, 8), np.inf, np.float32), "NaN or inf"),
    (np.full((8, 8), -1.0, np.float32), "negative"),
    (np.zeros((8, 8, 3), np.float32), "H x W"),
])
def test_complete_refuses_bad_arrays(tiny_weights, bad, message):
    with pytest.raises(InputError, match=message):
        complete(bad, weights=str(tiny_weights), device="cpu")


def test_estimate_refuses_bad_arrays(tiny_weights):
    with pytest.raises(InputError, match="NaN"):
        estimate(np.full((8, 8, 3), np.nan, np.float32), weights=str(tiny_weights))
    with pytest.raises(InputError, match="H x W x 3"):
        estimate(np.zeros((8, 8, 5), np.uint8), weights=str(tiny_weights))
    with pytest.raises(InputError, match="numpy array, PIL image or path"):
        estimate(42, weights=str(tiny_weights))


def test_model_object_and_missing_default(tiny_weights, no_default_manifest):
    model = load_model(str(tiny_weights), device="cpu")
    rgb = np.zeros((16, 16, 3), np.uint8)
    np.testing.assert_allclose(model.estimate([rgb])[0], estimate(rgb, weights=str(tiny_weights), device="cpu"))
    with pytest.raises(WeightsError, match="no default weights"):
        estimate(rgb)


def test_the_model_object_takes_what_the_functions_take(tiny_weights, tmp_path):
    """``load_model(...).estimate / .complete``: one image or a list, arrays, PIL images or paths; bad input is
    one InputError naming it, as for the module's functions."""
    model = load_model(str(tiny_weights), device="cpu")
    rgb = write_rgb_png(tmp_path / "a.png", 30, 41)
    sparse_m = write_sparse_png(tmp_path / "s.png", 24, 40)
    one = model.estimate(rgb)
    assert isinstance(one, np.ndarray) and one.shape == (30, 41)
    np.testing.assert_allclose(model.estimate(tmp_path / "a.png"), one, rtol=1e-5)
    np.testing.assert_allclose(model.estimate([Image.fromarray(rgb)])[0], one, rtol=1e-5)
    dense = model.complete(sparse_m)
    assert isinstance(dense, np.ndarray) and dense.shape == (24, 40)
    np.testing.assert_allclose(model.complete([str(tmp_path / "s.png"), sparse_m])[1], dense, rtol=1e-5)
    with pytest.raises(InputError, match="input 1: .*negative"):
        model.complete([sparse_m, np.full((8, 8), -1.0, np.float32)])
    with pytest.raises(InputError, match="H x W x 3"):
        model.estimate(np.zeros((8, 8, 5), np.uint8))
    with pytest.raises(InputError, match="missing.png"):
        model.complete(tmp_path / "missing.png")


def test_complete_keeps_the_measured_returns_unless_asked_not_to(tiny_weights, tmp_path):
    sparse_m = write_sparse_png(tmp_path / "s.png", 24, 40)
    returns = sparse_m > 0
    kept = complete(sparse_m, weights=str(tiny_weights), device="cpu")
    np.testing.assert_array_equal(kept[returns], sparse_m[returns])
    raw = complete(sparse_m, weights=str(tiny_weights), device="cpu", keep_input=False)
    assert not np.allclose(raw[returns], sparse_m[returns])  # an untrained DG does not reproduce its input
    np.testing.assert_array_equal(raw[~returns], kept[~returns])


def test_complete_bracket_changes_only_bracketed_pixels(tiny_weights, tmp_path):
    from depthcli.fills import classical_fills
    import torch

    sparse_m = write_sparse_png(tmp_path / "s.png", 24, 40, density=0.5)
    plain = complete(sparse_m, weights=str(tiny_weights), device="cpu", bracket=False)
    bracketed = complete(sparse_m, weights=str(tiny_weights), device="cpu", bracket=True)
    expected = classical_fills(torch.from_numpy(sparse_m)[None, None], torch.from_numpy(plain)[None, None])[0, 0].numpy()
    np.testing.assert_array_equal(bracketed, expected)
    assert (bracketed != plain).any() and (bracketed[sparse_m > 0] == sparse_m[sparse_m > 0]).all()
