"""Performance features pinned by behaviour (never by timing): sharding, threads, compile
fallback, bf16 accuracy and the CLI flags."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from depthcli import inference
from depthcli.batch import Job, UsageError, parse_shard, shard
from depthcli.cli import main
from depthcli.inference import DepthPredictor
from tests.helpers import write_rgb_png


def _jobs(count: int) -> list[Job]:
    names = [f"seq_{i % 3}/frame_{i:05d}.png" for i in range(count)]
    return [Job(Path("/data") / name, Path(name)) for name in names]


@pytest.mark.parametrize("count, n", [(0, 3), (1, 4), (10, 1), (101, 7), (64, 8)])
def test_shards_partition_the_jobs(count, n):
    jobs = _jobs(count)
    shards = [shard(jobs, k, n) for k in range(1, n + 1)]
    seen = [job for part in shards for job in part]
    assert len(seen) == len(set(seen)) == count  # no overlap, nothing lost
    assert set(seen) == set(jobs)
    sizes = [len(part) for part in shards]
    assert max(sizes) - min(sizes) <= 1  # balanced to within one job


def test_shard_ignores_the_order_inputs_come_in():
    jobs = _jobs(50)
    shuffled = list(np.random.default_rng(0).permutation(jobs))
    for k in (1, 2, 3):
        assert shard(jobs, k, 3) == shard(shuffled, k, 3)


@pytest.mark.parametrize("text", ["3", "0/4", "5/4", "a/b", "1/0", "1/2/3", ""])
def test_bad_shard_text_is_a_usage_error(text):
    with pytest.raises(UsageError, match="--shard"):
        parse_shard(text)


def test_parse_shard():
    assert parse_shard("3/8") == (3, 8)
    assert parse_shard("1/1") == (1, 1)


def test_cli_shards_write_disjoint_outputs_covering_the_folder(tmp_path, tiny_weights):
    images = tmp_path / "imgs"
    for i in range(7):
        write_rgb_png(images / f"{i:02d}.png", 17, 23, seed=i)
    out = tmp_path / "out"
    per_shard = []
    for k in (1, 2, 3):
        before = set(out.rglob("*.png")) if out.exists() else set()
        result = CliRunner().invoke(main, ["estimate", str(images), "-o", str(out), "--weights", str(tiny_weights),
                                           "--shard", f"{k}/3", "-q"])
        assert result.exit_code == 0, result.output
        per_shard.append(set(out.rglob("*.png")) - before)
    assert [len(s) for s in per_shard] == [3, 2, 2]
    assert {p.name for s in per_shard for p in s} == {f"{i:02d}.png" for i in range(7)}


def test_cli_bad_shard_exits_2(tmp_path, tiny_weights):
    images = tmp_path / "imgs"
    write_rgb_png(images / "a.png", 17, 23)
    result = CliRunner().invoke(main, ["estimate", str(images), "-o", str(tmp_path / "out"),
                                       "--weights", str(tiny_weights), "--shard", "4/3"])
    assert result.exit_code == 2
    assert "--shard" in result.output


def test_all_cores_uses_every_core_unless_omp_num_threads_is_set(monkeypatch):
    before = torch.get_num_threads()
    try:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
        torch.set_num_threads(1)
        with inference.all_cores():
            cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
            assert torch.get_num_threads() == cores
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        with inference.all_cores():
            assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_compile_failure_falls_back_with_one_warning(monkeypatch, tiny_model):
    def broken_compile(fn, **kwargs):
        def compiled(x):
            raise RuntimeError("inductor: no C++ compiler found\nlong trace ...")
        return compiled

    monkeypatch.setattr(torch, "compile", broken_compile)
    predictor = DepthPredictor(tiny_model, device="cpu", precision="fp32", compile=True)
    rgb = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = predictor.estimate([rgb])[0]
        predictor.estimate([rgb])  # no second warning: the eager path is used from now on
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == 1 and "torch.compile failed" in messages[0] and "\n" not in messages[0]
    assert predictor.compiled is False
    eager = DepthPredictor(tiny_model, device="cpu", precision="fp32").estimate([rgb])[0]
    np.testing.assert_array_equal(got, eager)


def test_auto_precision_is_bf16_only_where_native(monkeypatch):
    cpu = torch.device("cpu")
    monkeypatch.setattr(inference, "cpu_has_native_bf16", lambda: True)
    assert inference.pick_precision("auto", cpu) == torch.bfloat16
    monkeypatch.setattr(inference, "cpu_has_native_bf16", lambda: False)
    assert inference.pick_precision("auto", cpu) == torch.float32


def test_bf16_on_a_cpu_without_it_warns_that_it_is_emulated(monkeypatch):
    cpu = torch.device("cpu")
    monkeypatch.setattr(inference, "cpu_has_native_bf16", lambda: False)
    with pytest.warns(RuntimeWarning, match="no native bf16"):
        assert inference.pick_precision("bf16", cpu) == torch.bfloat16
    monkeypatch.setattr(inference, "cpu_has_native_bf16", lambda: True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert inference.pick_precision("bf16", cpu) == torch.bfloat16


@pytest.mark.parametrize("task", ["estimate", "complete"])
def test_bf16_depth_within_one_percent_of_fp32(tiny_model, task):
    rng = np.random.default_rng(0)
    if task == "estimate":
        items = [rng.integers(0, 256, (40, 56, 3), dtype=np.uint8)]
    else:
        sparse = rng.uniform(2, 60, (40, 56)).astype(np.float32)
        sparse[rng.uniform(size=sparse.shape) > 0.1] = 0
        items = [sparse]
    fp32 = getattr(DepthPredictor(tiny_model, device="cpu", precision="fp32"), task)(items)[0]
    bf16 = getattr(DepthPredictor(tiny_model, device="cpu", precision="bf16"), task)(items)[0]
    assert np.median(np.abs(bf16 - fp32) / fp32) < 0.01


def test_cli_precision_default_is_auto_and_compile_flag_reaches_the_predictor(monkeypatch, tmp_path, tiny_weights):
    from depthcli.cli.predict import estimate_cmd

    assert {p.name: p.default for p in estimate_cmd.params}["precision"] == "auto"
    compiled = []

    def fake_compile(fn, **kwargs):  # real compilation takes tens of seconds; the wiring is what is pinned
        compiled.append(fn.__name__)
        return fn

    monkeypatch.setattr(torch, "compile", fake_compile)
    images = tmp_path / "imgs"
    write_rgb_png(images / "a.png", 17, 23)
    result = CliRunner().invoke(main, ["estimate", str(images), "-o", str(tmp_path / "out"), "--weights",
                                       str(tiny_weights), "--compile", "-q"])
    assert result.exit_code == 0, result.output
    assert compiled == ["estimate", "complete"]
    assert (tmp_path / "out" / "a.png").exists()


_FAULTS_SCRIPT = """
import resource, sys, torch
from depthcli.inference import reuse_freed_memory
applied = reuse_freed_memory() if sys.argv[1] == "reuse" else None
faults = []
for _ in range(5):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    maps = [torch.ones(7_000_000) for _ in range(4)]  # 28 MB each, as the networks' full-resolution maps
    del maps
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(applied, *faults)
"""


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_reuse_freed_memory_stops_the_page_faults_of_each_new_feature_map():
    """Once :func:`reuse_freed_memory` ran, freed feature maps are served again from the heap: four
    28 MB maps made and freed five times page-fault in the first one to three rounds (~27000
    faults each), then none. As glibc comes, its adaptive thresholds decide round by round, and most rounds fault."""
    def faults(mode):
        done = subprocess.run([sys.executable, "-c", _FAULTS_SCRIPT, mode], capture_output=True, text=True, check=True)
        applied, *counts = done.stdout.split()
        return applied, [int(c) for c in counts]

    applied, reused = faults("reuse")
    assert applied == "True"
    assert reused[0] > 20000, reused  # the first maps are new memory
    assert max(reused[3:]) < 500, reused  # the same maps again: the heap kept the memory
    _, plain = faults("default")
    assert sum(plain[1:]) > 20000, plain  # without it, memory is handed back and faulted in again


_CUDA_SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "cuda_timings.py"


@pytest.mark.skipif(not _CUDA_SCRIPT.is_file(), reason="benchmarks/ is not part of an installed package")
def test_the_cuda_timings_say_in_one_line_when_there_is_no_gpu_and_check_their_options():
    bad = subprocess.run([sys.executable, str(_CUDA_SCRIPT), "--size", "352by1216"], capture_output=True, text=True)
    assert bad.returncode == 2 and "expected HEIGHTxWIDTH" in bad.stderr
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is here: the script times it (run it by hand)")
    none = subprocess.run([sys.executable, str(_CUDA_SCRIPT)], capture_output=True, text=True)
    assert none.returncode == 2 and none.stderr.strip().startswith("no CUDA device here")
    assert len(none.stderr.strip().splitlines()) == 1 and not none.stdout
