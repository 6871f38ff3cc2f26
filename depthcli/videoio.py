"""Video files <-> numpy frames through OpenCV (FFmpeg): the video half of :mod:`depthcli.io`.

Frames are ``H x W x 3 uint8`` **RGB**, numbered from 0 in decoding order. Which frames to
predict, and where their outputs go, is :mod:`depthcli.video`'s business; this module only
decodes and encodes.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Callable, Iterable, Iterator

import cv2
import numpy as np

from .atomic import discard, place, temp_path
from .errors import DepthmtError, InputError

#: what folders are searched for (a file named on the command line is tried whatever its name)
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv",
                    ".ts", ".mts", ".m2ts", ".3gp", ".ogv")
#: frames per second assumed where the container does not say
DEFAULT_FPS = 25.0
#: a video is reported as truncated only when it ends more than this many frames before the count
#: its header gives: some containers (Matroska) only estimate the count, from duration x rate
FRAME_COUNT_SLACK = 1
#: the codec of written videos: MPEG-4 part 2, which every OpenCV build with FFmpeg can encode
VIDEO_FOURCC = "mp4v"


class VideoReader:
    """Sequential frames of one video file; use as a context manager.

    Attributes:
        frame_count: frames the container announces (None when it does not say).
        fps: frames per second (:data:`DEFAULT_FPS` when unknown).
        width, height: frame size in pixels.
        decoded_to: one past the last frame index reached by :meth:`frames` (grabbed or decoded).

    Raises:
        InputError: the file is missing or no video OpenCV can decode.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: file not found" if not self.path.exists()
                             else f"{self.path}: is a folder, expected a video file")
        self._capture = cv2.VideoCapture(str(self.path))
        if not self._capture.isOpened():
            self._capture.release()
            raise InputError(f"{self.path}: not a readable video (corrupt, truncated, or a format this "
                             "OpenCV cannot decode); re-copy or re-encode it, e.g. to H.264 .mp4")
        count = self._capture.get(cv2.CAP_PROP_FRAME_COUNT)
        self.frame_count = int(count) if math.isfinite(count) and count > 0 else None
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if math.isfinite(fps) and fps > 0 else DEFAULT_FPS
        self.width = int(self._capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(self._capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.decoded_to = 0

    def __enter__(self) -> "VideoReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._capture.release()

    def frames(self, want: Callable[[int], bool]) -> Iterator[tuple[int, np.ndarray | None]]:
        """Every frame in order as ``(index, rgb)``; ``rgb`` is None where ``want(index)`` is False.

        Unwanted frames are only grabbed (demuxed and decoded, but never converted to RGB or
        copied), which is how a resumed run passes the frames it has done.
        """
        index = self.decoded_to
        while True:
            if not want(index):
                if not self._capture.grab():
                    return
                self.decoded_to = index + 1
                yield index, None
            else:
                ok, bgr = self._capture.read()
                if not ok or bgr is None:
                    return
                self.decoded_to = index + 1
                yield index, np.ascontiguousarray(bgr[:, :, ::-1])
            index += 1

    def truncated(self) -> bool:
        """True when decoding ended well before the frame count the container announced."""
        return self.frame_count is not None and self.decoded_to + FRAME_COUNT_SLACK < self.frame_count


def write_video(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float, overwrite: bool = False) -> bool:
    """Encode ``H x W x 3 uint8`` RGB frames (all one size) as an MPEG-4 video (atomic).

    The frames go to a hidden temporary file next to ``path`` that is moved into place when
    the last one is written, so an interrupted run never leaves a partial video.

    Returns:
        True when written; False when ``path`` exists and ``overwrite`` is False, or there are no frames.

    Raises:
        DepthmtError: this OpenCV cannot encode MPEG-4, or the frames change size.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        return False
    tmp = temp_path(path)
    writer = None
    try:
        for rgb in frames:
            height, width = rgb.shape[:2]
            if writer is None:
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*VIDEO_FOURCC), float(fps), (width, height))
                if not writer.isOpened():
                    raise DepthmtError(f"{path}: this OpenCV build cannot encode {VIDEO_FOURCC} video; "
                                       "use the PNG frames, or install opencv-python-headless with FFmpeg")
                size = (height, width)
            if (height, width) != size:
                raise DepthmtError(f"{path}: frames of {size[1]} x {size[0]} and {width} x {height} cannot share a video")
            writer.write(np.ascontiguousarray(rgb[:, :, ::-1]))
        if writer is None:
            return False
        writer.release()
        writer = None
        return place(tmp, path, overwrite)
    finally:
        if writer is not None:
            writer.release()
        discard(tmp)
