"""Videos in: frames as outputs, stride, the colour video, resuming, broken videos failing alone."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from depthcli import atomic
from depthcli.batch import Job
from depthcli.cli import main
from depthcli.video import frame_name, run_video
from depthcli.videoio import VideoReader, write_video
from tests.helpers import write_rgb_png

HEIGHT, WIDTH = 48, 64


def make_video(path: Path, frames: int = 6, fourcc: str = "mp4v", fps: float = 10.0) -> list[np.ndarray]:
    """A small video written with OpenCV: smooth frames, each of its own colour (codecs are lossy)."""
    ramp = np.linspace(0, 60, WIDTH, dtype=np.float32)[None, :, None]
    rgbs = [np.clip(ramp + np.array([20 + 30 * (i % 7), 200 - 25 * (i % 7), 90], np.float32), 0, 255)
            .repeat(HEIGHT, axis=0).astype(np.uint8) for i in range(frames)]
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (WIDTH, HEIGHT))
    assert writer.isOpened(), f"this OpenCV cannot write {fourcc}"
    for rgb in rgbs:
        writer.write(rgb[:, :, ::-1].copy())
    writer.release()
    return rgbs


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def video_info(path: Path) -> tuple[int, float, tuple[int, int]]:
    capture = cv2.VideoCapture(str(path))
    frames = 0
    while capture.read()[0]:
        frames += 1
    fps = capture.get(cv2.CAP_PROP_FPS)
    size = (int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)), int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)))
    capture.release()
    return frames, fps, size


def test_every_frame_in_every_format_and_the_colour_video(tmp_path, tiny_weights):
    make_video(tmp_path / "clip.mp4")
    out = tmp_path / "out"
    result = run("estimate", tmp_path / "clip.mp4", "-o", out, "--weights", tiny_weights, "-b", "4",
                 "--format", "png16", "--format", "npy", "--format", "color", "--format", "ply")
    assert result.exit_code == 0, result.output
    assert "6 written (6 video frames)" in result.output and "frames/s" in result.output
    names = sorted(p.name for p in (out / "clip").iterdir())
    assert names == sorted(f"{i:06d}{suffix}" for i in range(6) for suffix in (".png", ".npy", "_color.png", ".ply"))
    depth = cv2.imread(str(out / "clip" / "000005.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (HEIGHT, WIDTH)
    assert video_info(out / "clip_color.mp4") == (6, 10.0, (HEIGHT, WIDTH))
    assert sorted(p.name for p in out.iterdir()) == ["clip", "clip_color.mp4"]  # no temporary file left


def test_stride_keeps_frame_numbers_and_the_video_rate_follows(tmp_path, tiny_weights):
    make_video(tmp_path / "clip.avi", frames=7, fourcc="MJPG")
    out = tmp_path / "out"
    result = run("estimate", tmp_path / "clip.avi", "-o", out, "--weights", tiny_weights, "--stride", "3",
                 "--format", "color")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (out / "clip").iterdir()) == ["000000_color.png", "000003_color.png",
                                                               "000006_color.png"]
    assert video_info(out / "clip_color.mp4")[:2] == (3, pytest.approx(10.0 / 3, rel=1e-3))


def test_frames_go_through_the_model_in_batches_of_batch_size(tmp_path):
    rgbs = make_video(tmp_path / "clip.avi", frames=7, fourcc="MJPG")
    sizes: list[int] = []

    def predict(frames):
        sizes.append(len(frames))
        return [frame.mean(axis=2).astype(np.float32) / 10 + 1 for frame in frames]

    def encode(depth_m, rgb, src):
        return rgb.tobytes()

    out = tmp_path / "out"
    report = run_video(Job(tmp_path / "clip.avi", Path("clip.avi")), out, ["npy"], predict, {"npy": encode},
                       batch_size=3)
    assert report.error is None and (report.written, report.skipped) == (7, 0)
    assert sizes == [3, 3, 1]
    # MJPG is lossy: the frames given to the model are close to the ones written, in order
    for index, rgb in enumerate(rgbs):
        seen = np.frombuffer((out / "clip" / f"{frame_name(index)}.npy").read_bytes(), np.uint8).reshape(rgb.shape)
        assert np.abs(seen.astype(int) - rgb).mean() < 8


def test_an_interrupted_run_resumes_at_the_first_missing_frame(tmp_path, tiny_weights):
    make_video(tmp_path / "clip.mp4")
    out = tmp_path / "out"
    args = ("estimate", tmp_path / "clip.mp4", "-o", out, "--weights", tiny_weights, "--format", "png16",
            "--format", "color")
    assert run(*args).exit_code == 0
    # as if killed after frame 2: later frames and the colour video never written
    for index in range(3, 6):
        (out / "clip" / f"{index:06d}.png").unlink()
        (out / "clip" / f"{index:06d}_color.png").unlink()
    (out / "clip_color.mp4").unlink()
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in (out / "clip").iterdir()}
    again = run(*args)
    assert again.exit_code == 0, again.output
    assert "3 written (3 video frames), 3 skipped" in again.output
    for name, (mtime, data) in before.items():
        path = out / "clip" / name
        assert path.stat().st_mtime_ns == mtime and path.read_bytes() == data
    assert video_info(out / "clip_color.mp4")[0] == 6
    # nothing left to do: the weights are not even loaded
    done = run("estimate", tmp_path / "clip.mp4", "-o", out, "--weights", tmp_path / "missing.pt",
               "--format", "png16", "--format", "color")
    assert done.exit_code == 0 and "6 skipped" in done.output
    (out / "clip_color.mp4").write_bytes(b"user's file")
    assert run(*args).exit_code == 0 and (out / "clip_color.mp4").read_bytes() == b"user's file"
    forced = run(*args, "--overwrite")
    assert forced.exit_code == 0 and "6 written" in forced.output
    assert video_info(out / "clip_color.mp4")[0] == 6


def test_broken_videos_fail_alone_in_one_line(tmp_path, tiny_weights):
    inputs = tmp_path / "in"
    make_video(inputs / "good.mp4", frames=3)
    (inputs / "junk.mp4").write_bytes(b"not a video" * 20)
    (inputs / "empty.avi").write_bytes(b"")
    make_video(tmp_path / "long.avi", frames=30, fourcc="MJPG")
    data = (tmp_path / "long.avi").read_bytes()
    (inputs / "cut.avi").write_bytes(data[: len(data) // 2])
    write_rgb_png(inputs / "photo.png", 20, 30)
    out = tmp_path / "out"
    result = run("estimate", inputs, "-o", out, "--weights", tiny_weights)
    assert result.exit_code == 1
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 3 and "Traceback" not in result.output
    assert any("junk.mp4: not a readable video" in line for line in errors)
    assert any("empty.avi: not a readable video" in line for line in errors)
    assert any("cut.avi: decoding stopped at frame" in line and "truncated" in line for line in errors)
    assert "3 failed" in result.output
    assert (out / "photo.png").exists() and len(list((out / "good").iterdir())) == 3
    assert not (out / "junk").exists() and not (out / "empty").exists()
    cut = sorted(p.name for p in (out / "cut").iterdir())  # the frames before the cut are whole files
    assert cut and cut == [f"{i:06d}.png" for i in range(len(cut))]
    assert all(cv2.imread(str(out / "cut" / name), cv2.IMREAD_UNCHANGED).shape == (HEIGHT, WIDTH) for name in cut)


def test_videos_in_folders_mirror_the_structure_and_collisions_are_refused(tmp_path, tiny_weights):
    make_video(tmp_path / "in" / "day" / "clip.avi", frames=2, fourcc="MJPG")
    write_rgb_png(tmp_path / "in" / "day" / "still.jpg", 20, 30)
    out = tmp_path / "out"
    result = run("estimate", tmp_path / "in", "-r", "-o", out, "--weights", tiny_weights)
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (out / "day" / "clip").iterdir()) == ["000000.png", "000001.png"]
    assert (out / "day" / "still.png").exists()
    make_video(tmp_path / "in" / "day" / "clip.mp4", frames=2)
    clash = run("estimate", tmp_path / "in", "-r", "-o", tmp_path / "o2", "--weights", tiny_weights)
    assert clash.exit_code == 2 and "would both be written to" in clash.output
    assert not (tmp_path / "o2" / "day").exists()
    (tmp_path / "in" / "day" / "clip.mp4").unlink()
    # outputs next to the inputs: a second run would take clip_color.mp4 for an input and overwrite it
    args = ("estimate", tmp_path / "in" / "day", "-o", tmp_path / "in" / "day", "--weights", tiny_weights,
            "--format", "color")
    assert run(*args).exit_code == 0 and (tmp_path / "in" / "day" / "clip_color.mp4").exists()
    again = run(*args)
    assert again.exit_code == 2 and "clip_color.mp4 would overwrite the input" in again.output


def test_too_large_frames_fail_the_video(tmp_path, tiny_weights):
    make_video(tmp_path / "clip.mp4", frames=2)
    result = run("estimate", tmp_path / "clip.mp4", "-o", tmp_path / "out", "--weights", tiny_weights,
                 "--max-pixels", "1000")
    assert result.exit_code == 1 and "clip.mp4: 64 x 48 frames are more than" in result.output


def test_write_video_is_atomic_and_stale_temporaries_are_found(tmp_path):
    frames = [np.full((HEIGHT, WIDTH, 3), 40 * i, np.uint8) for i in range(3)]
    assert write_video(tmp_path / "v.mp4", iter(frames), fps=5.0)
    assert not write_video(tmp_path / "v.mp4", iter(frames), fps=5.0)  # exists: left alone
    with VideoReader(tmp_path / "v.mp4") as reader:
        assert (reader.frame_count, reader.fps, reader.width, reader.height) == (3, 5.0, WIDTH, HEIGHT)
        assert [index for index, rgb in reader.frames(lambda i: True)] == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]
    # a temporary video of a killed process (a pid that cannot be running) is removed on the next run
    stale = atomic.temp_path(tmp_path / "w.mp4")
    dead = stale.with_name(stale.name.replace(f"-{os.getpid()}.", "-999999999."))
    stale.rename(dead)
    assert dead.name.endswith(".tmp.mp4") and atomic.remove_stale_temps(tmp_path) == 1


@pytest.mark.slow
def test_console_shows_one_line_per_broken_video_and_no_decoder_chatter(tmp_path, tiny_weights):
    make_video(tmp_path / "good.mp4", frames=2)
    (tmp_path / "bad.mkv").write_bytes(b"\x1a\x45\xdf\xa3" + b"broken" * 50)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    env.pop("OPENCV_FFMPEG_LOGLEVEL", None)
    done = subprocess.run([sys.executable, "-m", "depthcli", "estimate", str(tmp_path / "good.mp4"),
                           str(tmp_path / "bad.mkv"), "-o", str(tmp_path / "out"), "--weights", str(tiny_weights), "-q"],
                          capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [f"error: {tmp_path / 'bad.mkv'}: not a readable video (corrupt, "
                                                "truncated, or a format this OpenCV cannot decode); re-copy or "
                                                "re-encode it, e.g. to H.264 .mp4"]
    assert len(list((tmp_path / "out" / "good").iterdir())) == 2


def test_weights_load_when_a_video_turns_out_to_need_them(tmp_path, tiny_weights, monkeypatch):
    # as for a video whose header announces fewer frames than it holds, all of them done already
    from depthcli import video

    make_video(tmp_path / "clip.mp4", frames=3)
    monkeypatch.setattr(video, "probe", lambda *args, **kwargs: (3, False))
    result = run("estimate", tmp_path / "clip.mp4", "-o", tmp_path / "out", "--weights", tiny_weights)
    assert result.exit_code == 0 and "3 written" in result.output
