"""Bad input, interrupted runs, concurrent runs and fuzzing: depthmt keeps working on the rest,
says in one line what was wrong with which file, and never leaves a partial output."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from depthcli import io
from depthcli.cli import main
from depthcli.config import ModelConfig
from depthcli.errors import InputError, ManifestError
from depthcli.weights import Manifest
from tests.helpers import write_rgb_png, write_sparse_png


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def _valid_depth_png(path: Path, shape) -> bool:
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return raw is not None and raw.dtype == np.uint16 and raw.shape == shape


def _cut(data: bytes) -> bytes:
    return data[: len(data) // 2]


# ----------------------------------------------------------------------------- the matrix


@pytest.fixture
def estimate_matrix(tmp_path):
    """A folder holding every kind of RGB input, good and bad. Returns (folder, {name: expected})."""
    root = tmp_path / "in"
    root.mkdir()
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    png = cv2.imencode(".png", rgb)[1].tobytes()
    jpg = cv2.imencode(".jpg", rgb)[1].tobytes()
    (root / "zero_bytes.png").write_bytes(b"")
    (root / "truncated.png").write_bytes(_cut(png))
    (root / "truncated_jpeg.jpg").write_bytes(_cut(jpg))
    (root / "random_bytes.png").write_bytes(rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    (root / "text.jpg").write_text("definitely not a JPEG\n" * 50)
    cv2.imwrite(str(root / "colour16.png"), (rgb.astype(np.uint16) * 257))
    Image.fromarray(np.dstack([rgb, np.full((40, 60), 128, np.uint8)]), "RGBA").save(root / "rgba.png")
    cv2.imwrite(str(root / "gray.png"), rgb[:, :, 0])
    cv2.imwrite(str(root / "one_pixel.png"), rgb[:1, :1])
    cv2.imwrite(str(root / "too_large.png"), np.zeros((300, 400, 3), np.uint8))
    (root / "name with spaces é ü 深度.png").write_bytes(png)
    expected = {
        "zero_bytes.png": "empty file",
        "truncated.png": "truncated PNG",
        "truncated_jpeg.jpg": "truncated JPEG",
        "random_bytes.png": "not a readable image",
        "text.jpg": "not a readable image",
        "too_large.png": "MP limit",
        "colour16.png": (40, 60),
        "rgba.png": (40, 60),
        "gray.png": (40, 60),
        "one_pixel.png": (1, 1),
        "name with spaces é ü 深度.png": (40, 60),
    }
    return root, expected


def test_estimate_bad_input_matrix(estimate_matrix, tmp_path, tiny_weights):
    root, expected = estimate_matrix
    out = tmp_path / "out"
    result = run("estimate", root, "-o", out, "--weights", tiny_weights, "--max-pixels", 100_000)
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    lines = [line for line in result.output.splitlines() if line.startswith("error:")]
    for name, want in expected.items():
        target = out / (Path(name).stem + ".png")
        if isinstance(want, str):
            matching = [line for line in lines if name in line]
            assert len(matching) == 1 and want in matching[0], (name, lines)
            assert not target.exists()
        else:
            assert _valid_depth_png(target, want), name
    assert len(lines) == sum(isinstance(v, str) for v in expected.values())
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary leftovers


def test_complete_bad_input_matrix(tmp_path, tiny_weights):
    root = tmp_path / "lidar"
    write_sparse_png(root / "good.png", 30, 50)
    cv2.imwrite(str(root / "eight_bit.png"), np.full((30, 50), 7, np.uint8))
    cv2.imwrite(str(root / "three_channel.png"), np.full((30, 50, 3), 7, np.uint16))
    (root / "zero.png").write_bytes(b"")
    out = tmp_path / "out"
    result = run("complete", root, "-o", out, "--weights", tiny_weights)
    assert result.exit_code == 1
    for name, want in [("eight_bit.png", "8-bit"), ("three_channel.png", "3-channel"), ("zero.png", "empty file")]:
        assert any(name in line and want in line for line in result.output.splitlines()), name
        assert not (out / name).exists()
    assert _valid_depth_png(out / "good.png", (30, 50))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -1.0])
def test_api_refuses_non_finite_and_negative_depth(tiny_weights, bad):
    from depthcli import complete

    sparse = np.zeros((16, 16), np.float32)
    sparse[3, 3] = bad
    with pytest.raises(InputError):
        complete(sparse, weights=str(tiny_weights), device="cpu")


def test_usage_error_cases(tmp_path, tiny_weights):
    good = tmp_path / "good"
    write_rgb_png(good / "a.png", 8, 8)
    cases = {
        "missing path": (["estimate", tmp_path / "missing"], "no such file or folder"),
        "empty folder": (["estimate", tmp_path / "empty"], "no input files found"),
        "output is a file": (["estimate", good, "-o", tmp_path / "file.txt"], "not a folder"),
        "output under a file": (["estimate", good, "-o", tmp_path / "file.txt" / "sub"], "output"),
    }
    (tmp_path / "empty").mkdir()
    (tmp_path / "file.txt").write_text("x")
    for label, (args, message) in cases.items():
        if "-o" not in args:
            args = args + ["-o", tmp_path / "o"]
        result = run(*args, "--weights", tiny_weights)
        assert result.exit_code == 2, label
        assert message in result.output and "Traceback" not in result.output, label


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root can write to any folder")
def test_unwritable_output_folder(tmp_path, tiny_weights):
    good = tmp_path / "good"
    write_rgb_png(good / "a.png", 8, 8)
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        result = run("estimate", good, "-o", locked, "--weights", tiny_weights)
        assert result.exit_code == 2 and "not writable" in result.output
    finally:
        locked.chmod(0o700)


def test_unwritable_output_folder_without_needing_a_non_root_user(tmp_path, tiny_weights, monkeypatch):
    import depthcli.batch

    good = tmp_path / "good"
    write_rgb_png(good / "a.png", 8, 8)
    out = tmp_path / "out"
    real_access = os.access
    monkeypatch.setattr(depthcli.batch.os, "access", lambda path, mode: False if Path(path) == out else real_access(path, mode))
    result = run("estimate", good, "-o", out, "--weights", tiny_weights)
    assert result.exit_code == 2 and f"{out}: output folder is not writable" in result.output
    assert "Traceback" not in result.output


def test_a_write_refused_midway_fails_those_files_in_one_line_each(tmp_path, tiny_weights, monkeypatch):
    import depthcli.batch

    good = tmp_path / "good"
    for name in ("a.png", "b.png"):
        write_rgb_png(good / name, 8, 8)

    def refuse(path, data, overwrite=False):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(depthcli.batch, "atomic_write", refuse)
    result = run("estimate", good, "-o", tmp_path / "out", "--weights", tiny_weights)
    assert result.exit_code == 1, result.output
    assert result.output.count("cannot write output (Permission denied)") == 2
    assert "Traceback" not in result.output and not list((tmp_path / "out").rglob("*.png"))


def test_collisions_are_found_before_any_work(tmp_path, tiny_weights):
    root = tmp_path / "in"
    write_rgb_png(root / "frame.png", 8, 8)
    write_rgb_png(root / "frame.jpg", 8, 8)
    out = tmp_path / "out"
    result = run("estimate", root, "-o", out, "--weights", tiny_weights)
    assert result.exit_code == 2 and "would both be written" in result.output
    assert not out.exists() or not any(out.rglob("*"))


def test_symlink_loops_under_recursive(tmp_path, tiny_weights):
    root = tmp_path / "in"
    write_rgb_png(root / "a.png", 8, 8)
    write_rgb_png(root / "sub" / "b.png", 8, 8)
    os.symlink(root, root / "sub" / "loop")
    os.symlink(root / "self_link.png", root / "self_link.png")  # a link to itself
    result = run("estimate", root, "-r", "-o", tmp_path / "out", "--weights", tiny_weights)
    assert result.exit_code == 1 and "self_link.png" in result.output  # reported, not hung
    assert _valid_depth_png(tmp_path / "out" / "a.png", (8, 8))
    assert _valid_depth_png(tmp_path / "out" / "sub" / "b.png", (8, 8))


def test_input_folder_is_never_written_by_default(tmp_path, tiny_weights, monkeypatch):
    root = tmp_path / "in"
    write_rgb_png(root / "a.png", 8, 8)
    monkeypatch.chdir(tmp_path)
    assert run("estimate", root, "--weights", tiny_weights).exit_code == 0
    assert sorted(p.name for p in root.iterdir()) == ["a.png"]
    assert (tmp_path / "depthmt-out" / "a.png").exists()
    clash = run("estimate", root, "-o", root, "--weights", tiny_weights, "--overwrite")
    assert clash.exit_code == 2 and "would overwrite the input" in clash.output


# ----------------------------------------------------------------------------- interrupted and concurrent runs


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "depthcli", *map(str, args)]


def _make_folder(root: Path, count: int, size=(96, 160)) -> None:
    for i in range(count):
        write_rgb_png(root / f"{i:04d}.png", *size, seed=i)


@pytest.mark.slow
def test_sigkill_mid_run_leaves_no_partial_file_and_rerun_completes(tmp_path, tiny_weights):
    root, out = tmp_path / "in", tmp_path / "out"
    total = 200
    _make_folder(root, total, size=(64, 96))
    proc = subprocess.Popen(_cli("estimate", root, "-o", out, "--weights", tiny_weights, "-b", "1", "-q"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        if out.is_dir() and len(list(out.glob("*.png"))) >= 10:
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = sorted(out.glob("*.png"))
    assert 0 < len(done) < total, "the run was not interrupted midway; make the folder larger"
    for path in done:
        assert _valid_depth_png(path, (64, 96)), path.name
    rerun = subprocess.run(_cli("estimate", root, "-o", out, "--weights", tiny_weights), capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{total - len(done)} written" in rerun.stderr and f"{len(done)} skipped" in rerun.stderr
    assert len(list(out.glob("*.png"))) == total
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # stale temporaries cleaned


def test_two_processes_on_one_output_folder(tmp_path, tiny_weights):
    root, out = tmp_path / "in", tmp_path / "out"
    total = 60
    _make_folder(root, total, size=(48, 64))
    procs = [subprocess.Popen(_cli("estimate", root, "-o", out, "--weights", tiny_weights, "-b", "2"),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    written = 0
    for _, err in outputs:
        summary = [line for line in err.splitlines() if line.startswith("estimate:")][-1]
        written += int(summary.split("estimate: ")[1].split(" written")[0])
    assert written == total  # every output was written by exactly one of them
    files = sorted(out.glob("*.png"))
    assert len(files) == total and all(_valid_depth_png(f, (48, 64)) for f in files)


# ----------------------------------------------------------------------------- fuzzing

_FUZZ = settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
_rgb = np.random.default_rng(5).integers(0, 256, (12, 16, 3), dtype=np.uint8)
_SEEDS = [cv2.imencode(ext, _rgb)[1].tobytes() for ext in (".png", ".jpg", ".bmp", ".tiff")]
_DEPTH_SEED = io.encode_kitti_depth(np.random.default_rng(6).uniform(0, 80, (12, 16)).astype(np.float32))


@st.composite
def mutated(draw, seeds):
    data = bytearray(draw(st.sampled_from(seeds)))
    for _ in range(draw(st.integers(0, 8))):
        pos = draw(st.integers(0, len(data) - 1))
        data[pos] = draw(st.integers(0, 255))
    if draw(st.booleans()):
        data = data[: draw(st.integers(0, len(data)))]
    return bytes(data)


@pytest.mark.fuzz
@_FUZZ
@given(st.one_of(st.binary(max_size=2048), mutated(_SEEDS)))
def test_fuzz_rgb_decoder_raises_only_input_error(data):
    try:
        rgb = io.decode_rgb(data, "fuzz")
    except InputError:
        return
    assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3


@pytest.mark.fuzz
@_FUZZ
@given(st.one_of(st.binary(max_size=2048), mutated([_DEPTH_SEED] + _SEEDS)))
def test_fuzz_depth_decoder_raises_only_input_error(data):
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", io.DepthFormatWarning)
            depth = io.decode_kitti_depth(data, "fuzz")
    except InputError:
        return
    assert depth.dtype == np.float32 and depth.ndim == 2 and np.all(depth >= 0)


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=12), children, max_size=4),
    max_leaves=20,
)
_GOOD_ENTRY = {"file": "m.pt", "sha256": "a" * 64, "size": 10, "urls": [], "config": {"base_width": 4},
               "trained_on": "x", "metrics": {}, "license": "MIT"}


@st.composite
def manifests(draw):
    doc = {"format_version": 1, "default": "m", "weights": {"m": dict(_GOOD_ENTRY)}}
    target = doc["weights"]["m"] if draw(st.booleans()) else doc
    key = draw(st.sampled_from(sorted(target)))
    if draw(st.booleans()):
        target[key] = draw(_json)
    else:
        del target[key]
    return json.dumps(doc)


@pytest.mark.fuzz
@_FUZZ
@given(st.one_of(_json.map(json.dumps), manifests(), st.text(max_size=200)))
def test_fuzz_manifest_parser_raises_only_manifest_error(text):
    try:
        manifest = Manifest.parse(text, "fuzz.json")
    except ManifestError:
        return
    # whatever gets through is usable as documented: the parser let nothing malformed in
    assert manifest.default is None or manifest.default in manifest.entries
    for name, entry in manifest.entries.items():
        assert entry.name == name and isinstance(entry.config, ModelConfig)
        assert isinstance(entry.trained_on, str) and isinstance(entry.license, str) and isinstance(entry.metrics, dict)
        if entry.file is not None:
            assert re.fullmatch(r"[0-9a-f]{64}", entry.sha256) and isinstance(entry.size, int) and entry.size > 0
