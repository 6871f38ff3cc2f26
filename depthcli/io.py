"""Disk <-> numpy. The only module that touches OpenCV and Pillow (video files: :mod:`depthcli.videoio`).

Conventions (see the README's "Formats" section):

* RGB images are ``H x W x 3 uint8`` in **RGB** order (not OpenCV's BGR).
* Depth maps are ``H x W float32`` in **metres**; ``0`` means "no measurement / invalid".
* KITTI depth PNGs are single-channel uint16, ``metres = value / 256``, 0 = invalid.
* Virtual KITTI depth PNGs are single-channel uint16 centimetres, 65535 = sky / no hit.

Every writer is atomic (:func:`depthcli.atomic.atomic_write`): bytes go to a temporary file in
the target folder which is then renamed into place, so a killed process never leaves a partial
output, and an existing file is only replaced when the caller asks for it.
"""

from __future__ import annotations

import contextlib
import io as _io
import os
import warnings
from pathlib import Path

import cv2
import numpy as np

from .atomic import atomic_write
from .errors import InputError
from .imgproc import upright

KITTI_DEPTH_SCALE = 256.0  #: KITTI depth PNG value per metre
VKITTI_DEPTH_SCALE = 100.0  #: Virtual KITTI depth PNG value per metre (centimetres)
VKITTI_SKY = 65535  #: Virtual KITTI "sky / no hit" value
UINT16_MAX = 65535
KITTI_MAX_DEPTH_M = UINT16_MAX / KITTI_DEPTH_SCALE  #: 255.996 m, the largest encodable depth

RGB_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
DEPTH_EXTENSIONS = (".png",)

#: zlib level for depth PNGs. 1 is about twice as fast as OpenCV's default 3 for a few
#: per cent larger files, and the output is the same valid KITTI PNG.
DEFAULT_PNG_COMPRESSION = 1


class DepthFormatWarning(UserWarning):
    """A depth file is readable but looks wrong (e.g. an 8-bit map stored as 16-bit)."""


@contextlib.contextmanager
def opencv_for_workers(threads: int = 1):
    """Within the block: OpenCV uses ``threads`` threads and prints no libpng/libjpeg chatter.

    For callers that decode in their own worker threads or processes (batch prediction, the
    training loader), where OpenCV's own pool would only contend. Both settings are
    process-wide, so they are restored on exit; importing this module changes neither.
    """
    old_threads = cv2.getNumThreads()
    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    old_level = logging.getLogLevel() if logging is not None else None
    cv2.setNumThreads(threads)
    if logging is not None:  # we report unreadable files ourselves
        logging.setLogLevel(logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.setNumThreads(old_threads)
        if logging is not None:
            logging.setLogLevel(old_level)


# ----------------------------------------------------------------------------- reading


def _read_bytes(path: Path) -> bytes:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, expected an image file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not data:
        raise InputError(f"{path}: empty file (0 bytes); re-export or re-download it")
    return data


def _check_complete(path: Path, data: bytes) -> None:
    """Refuse truncated PNG/JPEG files that decoders would otherwise half-decode silently."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        if b"IEND" not in data[-64:]:
            raise InputError(f"{path}: truncated PNG (no IEND chunk); the file was cut short, re-copy it")
    elif data[:3] == b"\xff\xd8\xff":
        if b"\xff\xd9" not in data[-4096:]:
            raise InputError(f"{path}: truncated JPEG (no end-of-image marker); the file was cut short, re-copy it")


def image_size(path: str | os.PathLike) -> tuple[int, int] | None:
    """``(width, height)`` from the file header without decoding the pixels; None if unknown."""
    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # PIL's decompression-bomb warning: we judge size ourselves
            with Image.open(path) as image:
                return image.size
    except Exception:  # unreadable header: the decoder reports the real problem
        return None


def _check_pixels(path: Path, max_pixels: int | None) -> None:
    if max_pixels is None:
        return
    size = image_size(path)
    if size is not None and size[0] * size[1] > max_pixels:
        raise InputError(
            f"{path}: {size[0]} x {size[1]} = {size[0] * size[1] / 1e6:.1f} MP is more than the "
            f"{max_pixels / 1e6:.1f} MP limit; downscale it or raise --max-pixels"
        )


def _decode(path: Path | str, data: bytes, flags: int) -> np.ndarray:
    _check_complete(path, data)
    try:
        image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    except cv2.error:
        image = None
    if image is None or image.size == 0:
        raise InputError(f"{path}: not a readable image (corrupt, or not PNG/JPEG/BMP/TIFF)")
    return image


EXIF_ORIENTATION_TAG = 0x0112


def exif_orientation(data: bytes) -> int:
    """The EXIF orientation (1-8, 1 = as stored) of JPEG or TIFF bytes; 1 for other formats or no tag."""
    if data[:3] != b"\xff\xd8\xff" and data[:4] not in (b"II*\x00", b"MM\x00*"):
        return 1
    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # PIL's decompression-bomb warning: size is judged elsewhere
            value = Image.open(_io.BytesIO(data)).getexif().get(EXIF_ORIENTATION_TAG, 1)  # the header only
    except Exception:  # a damaged header: the decoder reports the real problem, or the pixels stand
        return 1
    return value if isinstance(value, int) and 1 <= value <= 8 else 1


def read_image_file(path: str | os.PathLike) -> np.ndarray:
    """Decode any image file without conversion (OpenCV channel order, original bit depth)."""
    path = Path(path)
    return _decode(path, _read_bytes(path), cv2.IMREAD_UNCHANGED)


def decode_rgb(data: bytes, name: str = "<bytes>") -> np.ndarray:
    """Encoded image bytes -> ``H x W x 3 uint8`` RGB. Raises :class:`InputError` only."""
    if not data:
        raise InputError(f"{name}: empty file (0 bytes); re-export or re-download it")
    return rgb_from_decoded(upright(_decode(name, data, cv2.IMREAD_UNCHANGED), exif_orientation(data)), name)


def _to_uint8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.uint16:
        return ((image.astype(np.float32) + 128.0) / 257.0).astype(np.uint8)
    if image.dtype in (np.float32, np.float64):
        finite = np.nan_to_num(image.astype(np.float32), nan=0.0, posinf=1.0, neginf=0.0)
        scale = 255.0 if finite.max(initial=0.0) <= 1.0 else 1.0
        return np.clip(finite * scale + 0.5, 0, 255).astype(np.uint8)
    raise InputError(f"unsupported pixel type {image.dtype}")


def rgb_from_decoded(image: np.ndarray, name: str = "<array>") -> np.ndarray:
    """OpenCV-decoded image (gray, BGR or BGRA, any bit depth) -> ``H x W x 3 uint8`` RGB."""
    try:
        image = _to_uint8(image)
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim == 3 and image.shape[2] == 1:
        return np.repeat(image, 3, axis=2)
    if image.ndim == 3 and image.shape[2] == 2:  # gray + alpha
        return np.repeat(image[:, :, :1], 3, axis=2)
    if image.ndim == 3 and image.shape[2] == 3:
        return np.ascontiguousarray(image[:, :, ::-1])
    if image.ndim == 3 and image.shape[2] == 4:
        return np.ascontiguousarray(image[:, :, 2::-1])
    raise InputError(f"{name}: unsupported image shape {image.shape}")


def read_rgb(path: str | os.PathLike, max_pixels: int | None = None) -> np.ndarray:
    """Read a PNG/JPEG/BMP/TIFF colour image as ``H x W x 3 uint8`` RGB.

    Grayscale is repeated to three channels, alpha is dropped, 16-bit colour is scaled to 8 bits,
    and a JPEG / TIFF is turned upright as its EXIF orientation says (a phone's portrait photo).

    Args:
        max_pixels: refuse images with more pixels than this (checked from the header,
            before decoding); None = no limit.

    Raises:
        InputError: the file is missing, empty, truncated, too large or not a decodable image.
    """
    path = Path(path)
    _check_pixels(path, max_pixels)
    data = _read_bytes(path)
    return rgb_from_decoded(upright(_decode(path, data, cv2.IMREAD_UNCHANGED), exif_orientation(data)), str(path))


def rgb_from_pil(image) -> np.ndarray:
    """A ``PIL.Image`` -> ``H x W x 3 uint8`` RGB (any mode; alpha dropped; EXIF orientation applied)."""
    from PIL import ImageOps

    image = ImageOps.exif_transpose(image)
    if image.mode in ("I;16", "I;16B", "I;16L", "I"):
        array = np.asarray(image).astype(np.uint16 if image.mode.startswith("I;16") else np.int64)
        array = np.clip(array, 0, UINT16_MAX).astype(np.uint16)
        return rgb_from_decoded(array, "<PIL image>")
    return np.asarray(image.convert("RGB"), dtype=np.uint8).copy()


def _decode_depth_png(path: Path | str, what: str, data: bytes | None = None) -> np.ndarray:
    if data is None:
        data = _read_bytes(Path(path))
    elif not data:
        raise InputError(f"{path}: empty file (0 bytes)")
    raw = _decode(path, data, cv2.IMREAD_UNCHANGED)
    if raw.ndim == 3:
        raise InputError(
            f"{path}: {raw.shape[2]}-channel image given as {what}; expected a single-channel "
            "16-bit depth PNG such as KITTI velodyne_raw (for RGB photos use `depthmt estimate`; "
            "a colourised depth picture cannot be read back as depth)"
        )
    if raw.dtype == np.uint8:
        raise InputError(
            f"{path}: 8-bit image given as {what}; expected a single-channel 16-bit PNG "
            "(an 8-bit map has lost the metric depth)"
        )
    if raw.dtype != np.uint16:
        raise InputError(f"{path}: {raw.dtype} image given as {what}; expected a 16-bit PNG")
    peak = int(raw.max(initial=0))
    if 0 < peak <= 255:
        warnings.warn(
            f"{path}: 16-bit depth PNG whose largest value is {peak}; "
            "this looks like an 8-bit depth map saved as 16-bit",
            DepthFormatWarning,
            stacklevel=3,
        )
    return raw


def read_kitti_depth(path: str | os.PathLike, max_pixels: int | None = None) -> np.ndarray:
    """Read a KITTI depth PNG (velodyne_raw, groundtruth, or our output).

    Returns:
        ``H x W float32`` metres, 0 where there is no measurement.

    Raises:
        InputError: unreadable file, too large, or an 8-bit / multi-channel image.
    """
    path = Path(path)
    _check_pixels(path, max_pixels)
    raw = _decode_depth_png(path, "KITTI depth")
    return raw.astype(np.float32) / np.float32(KITTI_DEPTH_SCALE)


def decode_kitti_depth(data: bytes, name: str = "<bytes>") -> np.ndarray:
    """KITTI depth PNG bytes -> ``H x W float32`` metres. Raises :class:`InputError` only."""
    raw = _decode_depth_png(name, "KITTI depth", data)
    return raw.astype(np.float32) / np.float32(KITTI_DEPTH_SCALE)


def read_vkitti_depth(path: str | os.PathLike, sky_m: float = 0.0) -> np.ndarray:
    """Read a Virtual KITTI (1.3.1 or 2) centimetre depth PNG.

    Args:
        sky_m: value given to sky / no-hit pixels (65535 in the file); 0 marks them invalid.

    Returns:
        ``H x W float32`` metres.
    """
    path = Path(path)
    raw = _decode_depth_png(path, "Virtual KITTI depth")
    depth_m = raw.astype(np.float32) / np.float32(VKITTI_DEPTH_SCALE)
    depth_m[raw == VKITTI_SKY] = sky_m
    return depth_m


def read_npy_depth(path: str | os.PathLike) -> np.ndarray:
    """Read a ``.npy`` depth map written by :func:`write_npy` (float arrays only, no pickle)."""
    path = Path(path)
    data = _read_bytes(path)
    try:
        array = np.load(_io.BytesIO(data), allow_pickle=False)
    except ValueError as exc:
        raise InputError(f"{path}: not a numpy array file ({exc})") from None
    if array.ndim != 2 or not np.issubdtype(array.dtype, np.floating):
        raise InputError(f"{path}: expected an H x W float array, found {array.dtype} {array.shape}")
    return array.astype(np.float32, copy=False)


# ----------------------------------------------------------------------------- encoding


def encode_kitti_depth(depth_m: np.ndarray, compression: int = DEFAULT_PNG_COMPRESSION) -> bytes:
    """``H x W`` metres -> KITTI depth PNG bytes: ``uint16(clip(round(d * 256), 0, 65535))``.

    Non-finite and non-positive values are written as 0 (invalid); values beyond
    255.996 m are capped at the largest encodable depth.
    """
    depth_m = np.asarray(depth_m, dtype=np.float32)
    if depth_m.ndim != 2:
        raise InputError(f"depth must be H x W, got shape {depth_m.shape}")
    clean = np.nan_to_num(depth_m, nan=0.0, posinf=KITTI_MAX_DEPTH_M, neginf=0.0)
    value = np.clip(np.rint(clean * KITTI_DEPTH_SCALE), 0, UINT16_MAX).astype(np.uint16)
    ok, buf = cv2.imencode(".png", value, [cv2.IMWRITE_PNG_COMPRESSION, int(compression)])
    if not ok:  # pragma: no cover - OpenCV only fails here on absurd sizes
        raise InputError("PNG encoding failed")
    return buf.tobytes()


def encode_vkitti_depth(depth_m: np.ndarray, sky: np.ndarray | None = None, compression: int = 1) -> bytes:
    """``H x W`` metres -> Virtual KITTI centimetre PNG bytes; ``sky`` pixels get 65535."""
    depth_m = np.asarray(depth_m, dtype=np.float32)
    value = np.clip(np.rint(np.nan_to_num(depth_m) * VKITTI_DEPTH_SCALE), 0, UINT16_MAX - 1).astype(np.uint16)
    if sky is not None:
        value[sky] = VKITTI_SKY
    ok, buf = cv2.imencode(".png", value, [cv2.IMWRITE_PNG_COMPRESSION, int(compression)])
    return buf.tobytes()


def encode_npy(depth_m: np.ndarray) -> bytes:
    """``H x W`` metres -> ``.npy`` bytes holding float32."""
    out = _io.BytesIO()
    np.save(out, np.asarray(depth_m, dtype=np.float32), allow_pickle=False)
    return out.getvalue()


def colorize_depth(depth_m: np.ndarray, max_depth_m: float = 80.0) -> np.ndarray:
    """``H x W`` metres -> ``H x W x 3 uint8`` RGB visualisation (near = warm, far = cold).

    Inverse depth is mapped through the turbo colour map, which spreads the near range where
    most detail is; invalid (<= 0) pixels are black.
    """
    depth_m = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(depth_m) & (depth_m > 0)
    min_depth_m = 1.0
    inv = np.zeros_like(depth_m)
    inv[valid] = 1.0 / np.clip(depth_m[valid], min_depth_m, max_depth_m)
    lo, hi = 1.0 / max_depth_m, 1.0 / min_depth_m
    level = np.clip((inv - lo) / (hi - lo), 0.0, 1.0)
    level = np.sqrt(level)  # perceptually spreads mid-range distances
    index = np.rint(level * 255).astype(np.uint8)
    bgr = cv2.applyColorMap(index, cv2.COLORMAP_TURBO)
    bgr[~valid] = 0
    return np.ascontiguousarray(bgr[:, :, ::-1])


def encode_color(depth_m: np.ndarray, max_depth_m: float = 80.0, compression: int = DEFAULT_PNG_COMPRESSION) -> bytes:
    """``H x W`` metres -> PNG bytes of its :func:`colorize_depth` visualisation."""
    return encode_rgb_png(colorize_depth(depth_m, max_depth_m), compression)


def encode_rgb_png(rgb: np.ndarray, compression: int = DEFAULT_PNG_COMPRESSION) -> bytes:
    """``H x W x 3 uint8`` RGB -> PNG bytes."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, int(compression)])
    return buf.tobytes()


def encode_rgb_jpeg(rgb: np.ndarray, quality: int = 95) -> bytes:
    """``H x W x 3 uint8`` RGB -> JPEG bytes."""
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return buf.tobytes()


# ----------------------------------------------------------------------------- writing


def write_kitti_depth(path, depth_m: np.ndarray, overwrite: bool = False,
                      compression: int = DEFAULT_PNG_COMPRESSION) -> bool:
    """Write ``H x W`` metres as a KITTI 16-bit depth PNG (atomic). See :func:`encode_kitti_depth`."""
    return atomic_write(path, encode_kitti_depth(depth_m, compression), overwrite)


def write_npy(path, depth_m: np.ndarray, overwrite: bool = False) -> bool:
    """Write ``H x W`` metres as a float32 ``.npy`` file (atomic)."""
    return atomic_write(path, encode_npy(depth_m), overwrite)


def write_color(path, depth_m: np.ndarray, max_depth_m: float = 80.0, overwrite: bool = False,
                compression: int = DEFAULT_PNG_COMPRESSION) -> bool:
    """Write a colourised visualisation PNG of ``H x W`` metres (atomic)."""
    return atomic_write(path, encode_color(depth_m, max_depth_m, compression), overwrite)


def write_rgb(path, rgb: np.ndarray, overwrite: bool = False) -> bool:
    """Write ``H x W x 3 uint8`` RGB as PNG or JPEG by the file's extension (atomic)."""
    path = Path(path)
    data = encode_rgb_jpeg(rgb) if path.suffix.lower() in (".jpg", ".jpeg") else encode_rgb_png(rgb)
    return atomic_write(path, data, overwrite)


# ----------------------------------------------------------------------------- KITTI raw files
# (added for `depthmt train` / `depthmt eval`: velodyne scans, calibration, nearest-neighbour fill)

VELODYNE_FIELDS = 4  #: float32 values per velodyne point: x forward, y left, z up (metres), reflectance


def read_velodyne_points(path: str | os.PathLike) -> np.ndarray:
    """Read a KITTI raw velodyne scan (``velodyne_points/data/<frame>.bin``).

    Returns:
        ``N x 4 float32``: x forward, y left, z up (metres), reflectance.

    Raises:
        InputError: missing or empty file, a size that is not a whole number of float32 x 4
            points, or points that are not finite (NaN / inf: a corrupt or mis-exported scan).
    """
    path = Path(path)
    data = _read_bytes(path)
    if len(data) % (4 * VELODYNE_FIELDS):
        raise InputError(f"{path}: {len(data)} bytes is not a whole number of float32 x 4 velodyne points")
    points = np.frombuffer(data, dtype=np.float32).reshape(-1, VELODYNE_FIELDS).copy()
    if not np.isfinite(points).all():
        bad = int(np.count_nonzero(~np.isfinite(points).all(axis=1)))
        raise InputError(f"{path}: {bad} of {len(points)} points are not finite (NaN or inf); re-export or remove it")
    return points


def _number(token: str) -> float | None:
    try:
        return float(token)
    except ValueError:
        return None


def read_calib_file(path: str | os.PathLike, required: dict[str, int] | None = None) -> dict[str, np.ndarray]:
    """Read a KITTI ``key: v1 v2 ...`` calibration text file (e.g. ``calib_cam_to_cam.txt``).

    Args:
        required: key -> how many numbers it must hold (e.g. ``{"P_rect_02": 12}``).

    Returns:
        key -> 1-D float64 array; entries without any number (``calib_time``) are skipped.

    Raises:
        InputError: unreadable file, no numeric entries, a line mixing numbers with text or
            holding NaN / inf, or a ``required`` key missing or of the wrong length.
    """
    path = Path(path)
    text = _read_bytes(path).decode("utf-8", errors="replace")
    out: dict[str, np.ndarray] = {}
    for number, line in enumerate(text.splitlines(), 1):
        key, sep, values = line.partition(":")
        parsed = [_number(v) for v in values.split()]
        if not sep or all(v is None for v in parsed):
            continue  # not an entry, or a text one such as calib_time
        if None in parsed or not np.isfinite(parsed).all():
            raise InputError(f"{path}: line {number} ('{key.strip()}') is malformed: expected 'key: numbers', "
                             f"got '{line.strip()[:80]}'; restore the file from the dataset")
        out[key.strip()] = np.array(parsed, dtype=np.float64)
    if not out:
        raise InputError(f"{path}: no 'key: numbers' lines found; expected a KITTI calibration file")
    for key, count in (required or {}).items():
        if key not in out or out[key].size != count:
            found = f"{out[key].size} numbers" if key in out else "no such line"
            raise InputError(f"{path}: needs '{key}: ' with {count} numbers, found {found}; "
                             "restore the file from the dataset")
    return out


def read_text_lines(path: str | os.PathLike) -> list[str]:
    """Read a text file (split list, intrinsics) as stripped, non-empty lines."""
    path = Path(path)
    text = _read_bytes(path).decode("utf-8", errors="replace")
    return [line.strip() for line in text.splitlines() if line.strip()]
