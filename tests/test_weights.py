"""Manifest parsing, resolution order, sha256 verification and safe checkpoint loading."""

from __future__ import annotations

import http.server
import json
import shutil
import threading
from pathlib import Path

import pytest
import torch

from depthcli import manifest as M
from depthcli import weights as W
from depthcli.errors import ManifestError, WeightsError
from depthcli.inference import load_model


def _entry(path: Path, config: dict, urls=()) -> dict:
    return {
        "file": path.name, "sha256": W.sha256_file(path), "size": path.stat().st_size, "urls": list(urls),
        "config": config, "trained_on": "test", "metrics": {}, "license": "MIT",
    }


def _manifest(entries: dict, default=None) -> str:
    return json.dumps({"format_version": 1, "default": default, "weights": entries})


def test_package_manifest_is_valid_and_shipped_at_top_level():
    manifest = W.Manifest.parse(M.PACKAGE_MANIFEST.read_text(), "package")
    assert "paper" in manifest.entries and manifest.entries["paper"].file is None
    top = Path(__file__).resolve().parents[1] / "weights_manifest.json"
    assert json.loads(top.read_text()) == json.loads(M.PACKAGE_MANIFEST.read_text())


@pytest.mark.parametrize("mutate, message", [
    (lambda m: "{not json", "not valid JSON"),
    (lambda m: json.dumps({k: v for k, v in m.items() if k != "default"}), "missing field 'default'"),
    (lambda m: json.dumps({**m, "weights": {"x": {**m["weights"]["x"], "sha256": "abc"}}}), "'sha256'"),
    (lambda m: json.dumps({**m, "weights": {"x": {k: v for k, v in m["weights"]["x"].items() if k != "license"}}}),
     "missing field 'license'"),
    (lambda m: json.dumps({**m, "weights": {"x": {**m["weights"]["x"], "file": "../../etc/passwd"}}}), "plain file name"),
    (lambda m: json.dumps({**m, "weights": {"x": {**m["weights"]["x"], "config": {"bogus": 1}}}}), "config"),
    (lambda m: json.dumps({**m, "default": "nope"}), "not an entry"),
    (lambda m: json.dumps({**m, "format_version": 99}), "format_version"),
])
def test_bad_manifests_are_refused_naming_the_field(tiny_weights, tiny_config, mutate, message):
    good = json.loads(_manifest({"x": _entry(tiny_weights, tiny_config.to_dict())}, default="x"))
    with pytest.raises(ManifestError, match=message):
        W.Manifest.parse(mutate(good), "m.json")


def test_resolution_prefers_home_and_loads(tiny_weights, tiny_config, isolated_home):
    shutil.copy(tiny_weights, isolated_home / "tiny.pt")
    (isolated_home / W.MANIFEST_NAME).write_text(_manifest({"tiny": _entry(tiny_weights, tiny_config.to_dict())}, "tiny"))
    resolved = W.resolve(None)
    assert resolved.path == isolated_home / "tiny.pt" and resolved.entry.name == "tiny"
    assert load_model("tiny", device="cpu").config == tiny_config


def test_explicit_path_needs_a_known_sha256(tiny_weights, tmp_path):
    assert W.resolve(str(tiny_weights)).sha256 == W.sha256_file(tiny_weights)  # side file written by save
    bare = tmp_path / "copy.pt"
    shutil.copy(tiny_weights, bare)
    with pytest.raises(WeightsError, match="no sha256 known"):
        W.resolve(str(bare))


def test_tampered_and_truncated_files_are_refused(tiny_weights, tmp_path, tiny_config, isolated_home):
    tampered = tmp_path / "tiny.pt"
    data = bytearray(tiny_weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    tampered.write_bytes(bytes(data))
    shutil.copy(W.sidecar_path(tiny_weights), W.sidecar_path(tampered))
    with pytest.raises(WeightsError, match="sha256 mismatch") as info:
        load_model(str(tampered), device="cpu")
    assert W.sha256_file(tiny_weights) in str(info.value) and W.sha256_file(tampered) in str(info.value)

    (isolated_home / "tiny.pt").write_bytes(tiny_weights.read_bytes()[:1000])
    (isolated_home / W.MANIFEST_NAME).write_text(_manifest({"tiny": _entry(tiny_weights, tiny_config.to_dict())}))
    with pytest.raises(WeightsError, match="truncated"):
        W.resolve("tiny")


class _Payload:
    """Pickles to a call that would create a file if it were ever executed."""

    target = ""

    def __reduce__(self):
        return (Path.touch, (Path(self.target),))


def test_pickled_objects_are_refused_and_never_run(tmp_path, tiny_model, tiny_config):
    marker = tmp_path / "pwned"
    _Payload.target = str(marker)
    evil = tmp_path / "evil.pt"
    torch.save({"format": W.CHECKPOINT_FORMAT, "format_version": 1, "config": tiny_config.to_dict(),
                "model": tiny_model.state_dict(), "hook": _Payload()}, evil)
    W.write_sidecar(evil, W.sha256_file(evil))
    with pytest.raises(WeightsError, match="pickled Python objects"):
        load_model(str(evil), device="cpu")
    assert not marker.exists()


def test_missing_weights_message_says_where_and_how(tiny_weights, tiny_config, isolated_home):
    (isolated_home / W.MANIFEST_NAME).write_text(_manifest({"tiny": _entry(tiny_weights, tiny_config.to_dict())}, "tiny"))
    with pytest.raises(WeightsError) as info:
        W.resolve(None)
    text = str(info.value)
    assert "tiny.pt" in text and str(isolated_home) in text and "depthmt train" in text
    with pytest.raises(WeightsError, match="unknown weights"):
        W.resolve("no-such-name")
    with pytest.raises(WeightsError, match="architecture only"):
        W.resolve("paper")


class _Server:
    """A local HTTP server on 127.0.0.1 serving one file, optionally cut off midway."""

    def __init__(self, data: bytes, cut_at: int | None = None):
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802
                self.send_response(200)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data if outer.cut_at is None else data[: outer.cut_at])
                self.wfile.flush()
                self.close_connection = True

            def log_message(self, *args):
                pass

        self.cut_at = cut_at
        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/tiny.pt"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()


def test_download_verifies_and_an_interrupted_one_leaves_nothing(tiny_weights, tiny_config, isolated_home):
    data = tiny_weights.read_bytes()
    with _Server(data, cut_at=len(data) // 3) as server:
        (isolated_home / W.MANIFEST_NAME).write_text(
            _manifest({"tiny": _entry(tiny_weights, tiny_config.to_dict(), [server.url])}, "tiny"))
        with pytest.raises(WeightsError, match="could not download"):
            W.resolve(None)
        assert sorted(p.name for p in isolated_home.iterdir()) == [W.MANIFEST_NAME]
        server.cut_at = None
        seen = []
        resolved = W.resolve(None, progress=lambda done, total: seen.append((done, total)))
        assert resolved.path == isolated_home / "tiny.pt" and resolved.path.read_bytes() == data
        assert seen and seen[-1] == (len(data), len(data))


def test_checkpoint_round_trip_carries_training_state(tmp_path, tiny_model, tiny_config):
    path = tmp_path / "ck.pt"
    digest = W.save_checkpoint(path, tiny_config, tiny_model.state_dict(), step=7, optimizers={"g": {"lr": 1e-4}})
    payload = W.read_checkpoint(path, digest)
    assert payload["step"] == 7 and payload["optimizers"]["g"]["lr"] == 1e-4
    assert W.read_sidecar(path) == digest
