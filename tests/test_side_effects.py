"""Importing the library changes nothing process-wide; the CLI scopes what it changes."""

from __future__ import annotations

import subprocess
import sys
import warnings

import torch
from click.testing import CliRunner

from depthcli import atomic, io
from depthcli.cli import main
from depthcli.inference import DepthPredictor, all_cores
from tests.helpers import write_rgb_png

IMPORT_EVERYTHING = """
import os, warnings
import cv2, torch
umask_calls = []
real_umask = os.umask
os.umask = lambda mask: umask_calls.append(mask) or real_umask(mask)
cv2.setNumThreads(3)
torch.set_num_threads(2)
level, show = cv2.utils.logging.getLogLevel(), warnings.showwarning
import depthcli, depthcli.io, depthcli.api, depthcli.inference, depthcli.train, depthcli.eigen
import depthcli.cli, depthcli.cli.predict, depthcli.cli.train_cmd, depthcli.synth
assert umask_calls == [], umask_calls
assert cv2.getNumThreads() == 3, cv2.getNumThreads()
assert cv2.utils.logging.getLogLevel() == level
assert torch.get_num_threads() == 2, torch.get_num_threads()
assert warnings.showwarning is show
print("ok")
"""


def test_importing_the_package_changes_no_process_setting():
    done = subprocess.run([sys.executable, "-c", IMPORT_EVERYTHING], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


def test_new_file_mode_reads_the_umask_without_setting_it(monkeypatch):
    monkeypatch.setattr(atomic.os, "umask", lambda mask: (_ for _ in ()).throw(AssertionError("umask set")))
    assert atomic.new_file_mode() & 0o600 == 0o600


def test_new_file_mode_without_proc_falls_back_to_the_usual_umask(monkeypatch):
    real_open = open

    def no_proc(path, *args, **kwargs):
        if str(path) == "/proc/self/status":
            raise FileNotFoundError(path)
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr("builtins.open", no_proc)
    assert atomic.new_file_mode() == 0o666 & ~atomic.FALLBACK_UMASK == 0o644


def test_opencv_settings_are_restored_after_the_block():
    import cv2

    before = cv2.getNumThreads()
    with io.opencv_for_workers(1):
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == before


def test_predictor_leaves_torch_threads_alone(tiny_model):
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        DepthPredictor(tiny_model, device="cpu", precision="fp32")
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_all_cores_is_scoped(monkeypatch):
    before = torch.get_num_threads()
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    try:
        torch.set_num_threads(1)
        with all_cores() as threads:
            assert torch.get_num_threads() == threads >= 1
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_cli_run_restores_showwarning_and_threads(tmp_path, tiny_weights):
    images = tmp_path / "imgs"
    write_rgb_png(images / "a.png", 17, 23)
    show, threads = warnings.showwarning, torch.get_num_threads()
    result = CliRunner().invoke(main, ["estimate", str(images), "-o", str(tmp_path / "out"),
                                       "--weights", str(tiny_weights), "-q"])
    assert result.exit_code == 0, result.output
    assert warnings.showwarning is show
    assert torch.get_num_threads() == threads
