"""Export: TorchScript / ONNX graphs match the PyTorch predictor at sizes off the stride."""

from __future__ import annotations


import numpy as np
import pytest
import torch
from click.testing import CliRunner

from depthcli.cli import main
from depthcli.config import ModelConfig
from depthcli.errors import DepthmtError
from depthcli.export import PaddedTask, to_onnx
from depthcli.inference import DepthPredictor
from depthcli.models import DepthModel

# two sizes that are not multiples of the tiny model's stride (8), one that is
SIZES = [(37, 50), (21, 9), (16, 24)]


def _inputs(task: str, height: int, width: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    if task == "estimate":
        return [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(2)]
    sparse = rng.uniform(2, 60, (2, height, width)).astype(np.float32)
    sparse[rng.uniform(size=sparse.shape) > 0.1] = 0
    rings = np.zeros_like(sparse[1])  # the second map lies as a scan's rings: column brackets, no row brackets
    rings[::8, ::2] = sparse[0][::8, ::2] + 2
    sparse[1] = rings
    thinned = np.zeros_like(rings)  # the third: a random fifth of such a ring pattern: brackets and the row reach
    ring = thinned[1::4, ::2]
    thinned[1::4, ::2] = np.where(rng.uniform(size=ring.shape) < 0.2, rng.uniform(20, 21, ring.shape), 0)
    coarse = np.zeros_like(rings)  # the fourth: whole rings 3 px apart along each (a VLP-16's): DG's coarse choice
    coarse[2::7, ::3] = sparse[0][2::7, ::3] + 2
    fine = np.zeros_like(rings)  # the fifth: a scan's rings 4 rows apart (a 128-beam LiDAR's): DG's fine choice
    fine[3::4, ::2] = sparse[0][3::4, ::2] + 2
    return list(sparse) + [thinned, coarse, fine]


def _as_tensor(task: str, arrays: list[np.ndarray]) -> torch.Tensor:
    batch = np.stack(arrays)
    if task == "estimate":
        return torch.from_numpy(batch).permute(0, 3, 1, 2).float() / 255.0
    return torch.from_numpy(batch)[:, None]


def _reference(model: DepthModel, task: str, arrays: list[np.ndarray]) -> np.ndarray:
    predictor = DepthPredictor(model, device="cpu", precision="fp32")
    if task == "estimate":  # the graph is the networks' answer; the road ceiling comes after it, in numpy
        return np.stack(predictor.estimate(arrays, road_ceiling=False))[:, None]
    return np.stack(predictor.complete(arrays))[:, None]


def _export(tmp_path, weights, task: str, fmt: str):
    out = tmp_path / f"{task}.{fmt}"
    result = CliRunner().invoke(main, ["export", "--weights", str(weights), "--format", fmt, "--task", task,
                                       "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 0
    return out


@pytest.mark.parametrize("task", ["estimate", "complete"])
def test_torchscript_matches_pytorch_at_any_size(tmp_path, tiny_model, tiny_weights, task):
    module = torch.jit.load(str(_export(tmp_path, tiny_weights, task, "torchscript")))
    for height, width in SIZES:
        arrays = _inputs(task, height, width)
        with torch.no_grad():
            got = module(_as_tensor(task, arrays)).numpy()
        assert got.shape == (len(arrays), 1, height, width)
        np.testing.assert_allclose(got, _reference(tiny_model, task, arrays), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("task", ["estimate", "complete"])
def test_onnx_matches_pytorch_at_any_size(tmp_path, tiny_model, tiny_weights, task):
    pytest.importorskip("onnx", reason="ONNX export needs the optional 'onnx' package (pip install 'depthmt[export]')")
    ort = pytest.importorskip("onnxruntime", reason="checking the ONNX file needs 'onnxruntime' (depthmt[export])")
    path = _export(tmp_path, tiny_weights, task, "onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (feed,) = session.get_inputs()
    assert feed.name == ("rgb" if task == "estimate" else "sparse_m")
    for height, width in SIZES:
        arrays = _inputs(task, height, width, seed=1)
        (got,) = session.run(None, {feed.name: _as_tensor(task, arrays).numpy()})
        assert got.shape == (len(arrays), 1, height, width)
        np.testing.assert_allclose(got, _reference(tiny_model, task, arrays), rtol=1e-4, atol=1e-4)


def test_export_refuses_existing_file_without_overwrite(tmp_path, tiny_weights):
    out = tmp_path / "model.pt"
    out.write_bytes(b"keep me")
    args = ["export", "--weights", str(tiny_weights), "--format", "torchscript", "-o", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and "--overwrite" in result.output
    assert out.read_bytes() == b"keep me"
    assert CliRunner().invoke(main, args + ["--overwrite"]).exit_code == 0
    assert out.read_bytes() != b"keep me"
    exported = torch.jit.load(str(out))  # the replaced file is a working model, not just any file
    assert exported(torch.rand(1, 3, 20, 28)).shape == (1, 1, 20, 28)


def test_single_network_model_cannot_export_complete():
    model = DepthModel(ModelConfig(base_width=4, max_width=16, num_levels=3, arch="single"))
    with pytest.raises(DepthmtError, match="single-network"):
        PaddedTask(model, "complete")


def test_onnx_without_package_is_one_readable_error(monkeypatch, tiny_model):
    import builtins

    real_import = builtins.__import__

    def no_onnx(name, *args, **kwargs):
        if name == "onnx":
            raise ImportError("No module named 'onnx'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_onnx)
    with pytest.raises(DepthmtError, match=r"depthmt\[export\]"):
        to_onnx(tiny_model, "estimate")


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
@pytest.mark.parametrize("dg_input, dg_choice, sg_blocks",
                         [("fill", 0, 0), ("snap", 0, 0), ("snap", 4, 0), ("snap", 4, 1)])
def test_fill_and_snap_dgs_export_at_any_size(tmp_path, fmt, dg_input, dg_choice, sg_blocks):
    """The shipped kinds of model: DG's classical fills (and its learned fill choices) follow each input's
    size; so does an SG grown by residual blocks (``sg_blocks``, on a level at 1/16)."""
    import dataclasses

    from depthcli.config import PRESETS
    from depthcli.weights import save_checkpoint

    if fmt == "onnx":
        pytest.importorskip("onnx", reason="ONNX export needs the optional 'onnx' package")
        ort = pytest.importorskip("onnxruntime", reason="checking the ONNX file needs 'onnxruntime'")
    config = dataclasses.replace(PRESETS["tiny"], dg_input=dg_input, dg_choice=dg_choice, dg_ring_choice=dg_choice,
                                 dg_coarse_choice=dg_choice, dg_fine_choice=dg_choice, sg_blocks=sg_blocks, num_levels=4 if sg_blocks else 3,
                                 dg_choice_median=0.5 if sg_blocks else 0.0,  # the median fill beside the choice
                                 dg_above_widen=0.5 if dg_choice else 0.0)  # a smooth continuation above the scan
    torch.manual_seed(1)
    model = DepthModel(config).eval()
    for name, tensor in model.sg.refine.named_parameters():  # trained blocks: no longer the identity
        if name.endswith("body.1.1.weight"):
            torch.nn.init.normal_(tensor, std=0.5)
    for module in model.dg.modules():  # a trained DG: the residual and the snaps vary with the input
        if isinstance(module, torch.nn.Conv2d) and not module.weight.abs().sum():
            torch.nn.init.normal_(module.weight, std=0.05)
    weights = tmp_path / "fill.pt"
    save_checkpoint(weights, config, model.state_dict())
    for task in ("estimate", "complete"):
        path = _export(tmp_path, weights, task, fmt)
        if fmt == "onnx":
            session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            run = lambda x: session.run(None, {session.get_inputs()[0].name: x.numpy()})[0]  # noqa: E731
        else:
            module = torch.jit.load(str(path))
            run = lambda x: module(x).detach().numpy()  # noqa: E731
        for height, width in SIZES:
            arrays = _inputs(task, height, width, seed=2)
            np.testing.assert_allclose(run(_as_tensor(task, arrays)), _reference(model, task, arrays),
                                       rtol=1e-4, atol=1e-4)


def test_the_complete_inputs_cover_scans_random_returns_thinned_coarse_and_fine_rings():
    from depthcli.fills import (coarse_rings, column_bracket, denser_than_rings, fine_rings, looks_like_scan,
                                thinned_rings, whole_rings)

    maps = torch.from_numpy(np.stack(_inputs("complete", *SIZES[0])))[:, None]
    assert looks_like_scan(maps).tolist() == [False, True, False, False, True]
    assert denser_than_rings(maps).tolist() == [True, False, False, False, False]  # the denser-depth choice's
    assert thinned_rings(maps).tolist() == [False, False, True, False, False]
    assert whole_rings(maps).tolist() == [False, True, False, True, True]  # the column brackets run on these
    assert coarse_rings(maps).tolist() == [False, False, False, True, False]  # DG's coarse choice on the fourth
    assert fine_rings(maps).tolist() == [False, False, False, False, True]  # and its fine choice on the fifth
    for size in SIZES[1:]:  # at every size tested: the two whole-scan choices on their maps
        small = torch.from_numpy(np.stack(_inputs("complete", *size)))[:, None]
        assert coarse_rings(small)[1:].tolist() == [False, False, True, False]
        assert fine_rings(small)[1:].tolist() == [False, False, False, True]
    dense = torch.full_like(maps[1:2], 100.0)
    assert not torch.equal(column_bracket(maps[1:2], dense), dense)
