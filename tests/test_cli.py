"""The CLI as a user runs it: CliRunner for behaviour, a real subprocess for the console script."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from depthcli.cli import main
from tests.helpers import write_rgb_png, write_sparse_png


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture
def rgb_dir(tmp_path):
    root = tmp_path / "imgs"
    write_rgb_png(root / "a.png", 37, 53, 1)
    write_rgb_png(root / "b.png", 37, 53, 2)
    write_rgb_png(root / "sub" / "c.png", 20, 30, 3)
    (root / "corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"junk" * 10 + b"IEND")
    (root / "readme.txt").write_text("not an image")
    return root


def _depth_png(path: Path) -> np.ndarray:
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw is not None and raw.dtype == np.uint16 and raw.ndim == 2
    return raw


def test_estimate_folder_with_one_corrupt_file(rgb_dir, tmp_path, tiny_weights):
    out = tmp_path / "out"
    result = run("estimate", rgb_dir, "-r", "-o", out, "--weights", tiny_weights, "-b", "2")
    assert result.exit_code == 1
    assert "corrupt.png" in result.output and "Traceback" not in result.output
    assert _depth_png(out / "a.png").shape == (37, 53)
    assert _depth_png(out / "sub" / "c.png").shape == (20, 30)
    assert not (out / "corrupt.png").exists()
    assert "3 written" in result.output and "1 failed" in result.output and "1 non-image" in result.output
    assert sorted(p.name for p in out.rglob("*")) == ["a.png", "b.png", "c.png", "sub"]


def test_complete_folder_with_one_bad_file(tmp_path, tiny_weights):
    lidar = tmp_path / "lidar"
    write_sparse_png(lidar / "0000000005.png", 35, 60, 1)
    write_sparse_png(lidar / "0000000006.png", 35, 60, 2)
    cv2.imwrite(str(lidar / "eight_bit.png"), np.full((35, 60), 9, np.uint8))
    out = tmp_path / "dense"
    result = run("complete", lidar, "-o", out, "--weights", tiny_weights, "--format", "png16", "--format", "npy")
    assert result.exit_code == 1
    assert "eight_bit.png" in result.output and "8-bit" in result.output
    assert _depth_png(out / "0000000005.png").shape == (35, 60)
    assert np.load(out / "0000000006.npy").shape == (35, 60)
    assert not (out / "eight_bit.png").exists()


def test_complete_bracket_option_is_the_api_s(tmp_path, tiny_weights):
    from depthcli import complete

    lidar = tmp_path / "lidar"
    sparse_m = write_sparse_png(lidar / "0000000005.png", 35, 60, 1, density=0.5)
    for flags, out in ((["--bracket"], tmp_path / "on"), (["--no-bracket"], tmp_path / "off"), ([], tmp_path / "auto")):
        assert run("complete", lidar, "-o", out, "--weights", tiny_weights, "--format", "npy", *flags).exit_code == 0
    for bracket, out in ((True, tmp_path / "on"), (False, tmp_path / "off"), (None, tmp_path / "auto")):
        expected = complete(sparse_m, weights=str(tiny_weights), device="cpu", bracket=bracket)
        np.testing.assert_allclose(np.load(out / "0000000005.npy"), expected, rtol=0, atol=1e-6)
    assert not np.array_equal(np.load(tmp_path / "on" / "0000000005.npy"), np.load(tmp_path / "off" / "0000000005.npy"))


def test_rerun_skips_existing_and_overwrite_replaces(rgb_dir, tmp_path, tiny_weights):
    out = tmp_path / "out"
    os.remove(rgb_dir / "corrupt.png")
    assert run("estimate", rgb_dir, "-o", out, "--weights", tiny_weights).exit_code == 0
    (out / "a.png").write_bytes(b"user's own file")
    again = run("estimate", rgb_dir, "-o", out, "--weights", tiny_weights)
    assert again.exit_code == 0 and "2 skipped" in again.output
    assert (out / "a.png").read_bytes() == b"user's own file"
    forced = run("estimate", rgb_dir, "-o", out, "--weights", tiny_weights, "--overwrite")
    assert forced.exit_code == 0 and _depth_png(out / "a.png").shape == (37, 53)


def test_formats_and_globs(rgb_dir, tmp_path, tiny_weights):
    out = tmp_path / "out"
    result = run("estimate", str(rgb_dir / "*.png"), "-o", out, "--weights", tiny_weights,
                 "--format", "color", "--format", "npy", "-q")
    assert result.exit_code == 1  # corrupt.png matches the glob too
    assert (out / "a_color.png").exists() and np.load(out / "b.npy").dtype == np.float32
    assert not (out / "a.png").exists()


def test_usage_errors_exit_2(tmp_path, rgb_dir, tiny_weights):
    missing = run("estimate", tmp_path / "nope", "-o", tmp_path / "o", "--weights", tiny_weights)
    assert missing.exit_code == 2 and "no such file or folder" in missing.output
    (tmp_path / "empty").mkdir()
    empty = run("estimate", tmp_path / "empty", "-o", tmp_path / "o", "--weights", tiny_weights)
    assert empty.exit_code == 2 and "no input files found" in empty.output
    (tmp_path / "afile").write_text("x")
    as_file = run("estimate", rgb_dir, "-o", tmp_path / "afile", "--weights", tiny_weights)
    assert as_file.exit_code == 2 and "not a folder" in as_file.output
    write_rgb_png(tmp_path / "other" / "a.jpg", 8, 8)
    clash = run("estimate", rgb_dir, tmp_path / "other", "-o", tmp_path / "o", "--weights", tiny_weights)
    assert clash.exit_code == 2 and "would both be written" in clash.output
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_missing_default_weights_is_one_line_exit_3(rgb_dir, tmp_path, no_default_manifest):
    result = run("estimate", rgb_dir, "-o", tmp_path / "o")
    assert result.exit_code == 3
    assert "no default weights" in result.output and "Traceback" not in result.output


def test_weights_list_and_verify(tiny_weights):
    listed = run("weights", "list")
    assert listed.exit_code == 0 and "paper" in listed.output and "architecture only" in listed.output
    assert run("weights", "verify").exit_code == 0


def test_weights_list_shows_whole_millimetres_as_they_are():
    from depthcli.cli.weights_cmd import _metrics

    shown = _metrics({"complete": {"rmse_mm": 3286, "mae_mm": 734}, "estimate": {"abs_rel": 0.1504, "split": "x"}})
    assert shown == "complete: rmse_mm 3286, mae_mm 734; estimate: abs_rel 0.15, split x"


def test_help_does_not_import_torch():
    code = ("import sys; from click.testing import CliRunner; from depthcli.cli import main; "
            "r = CliRunner().invoke(main, ['--help']); assert r.exit_code == 0, r.output; "
            "CliRunner().invoke(main, ['estimate', '--help']); "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_installed_console_script_in_a_subprocess(rgb_dir, tmp_path, tiny_weights):
    exe = shutil.which("depthmt", path=str(Path(sys.executable).parent)) or shutil.which("depthmt")
    assert exe, "the depthmt console script is not installed"
    version = subprocess.run([exe, "--version"], capture_output=True, text=True)
    assert version.returncode == 0 and "depthmt" in version.stdout
    out = tmp_path / "o"
    proc = subprocess.run([exe, "estimate", str(rgb_dir), "-o", str(out), "--weights", str(tiny_weights)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr
    assert "corrupt.png" in proc.stderr and _depth_png(out / "a.png").shape == (37, 53)
    module = subprocess.run([sys.executable, "-m", "depthcli", "--version"], capture_output=True, text=True, cwd=tmp_path)
    assert module.returncode == 0 and "depthmt" in module.stdout
