"""Shading, lighting variations and the "real camera" look.

Rendering is deferred: the ray caster gives each pixel a primitive and a distance;
:mod:`.surface` describes the visible surface (:class:`~.surface.Surface`), and this module
shades the linear-RGB albedo that :mod:`.texture` gives it with a sun (Lambertian, with cast shadows) plus ambient light, adds
sky and weather, and encodes to sRGB ``uint8``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .texture import tex
from .materials import CAR_BODY, CAR_CABIN, GLASS, SIDEWALK
from .scene import Scene
from .surface import Surface

VARIATIONS = ("clone", "morning", "sunset", "overcast", "fog", "rain")
SHADOW_MAX_M = 45.0  #: shadow rays are followed this far towards the sun
SHADOW_STRIDE = 2  #: shadows are traced on every 2nd pixel in each direction (4x cheaper), then repeated


@dataclass(frozen=True)
class Lighting:
    """One weather / time-of-day preset (linear RGB).

    Attributes:
        sun_elevation_deg: height of the sun; sun_colour: irradiance (0 = no direct light).
        ambient: sky irradiance; sky_zenith / sky_horizon: sky colours.
        fog_m: fog e-folding distance in metres (inf = none); fog_colour; wet: rain look.
    """

    sun_elevation_deg: float
    sun_colour: tuple
    ambient: tuple
    sky_zenith: tuple
    sky_horizon: tuple
    fog_m: float = np.inf
    fog_colour: tuple = (0.7, 0.7, 0.72)
    wet: bool = False
    clouds: float = 0.3


LIGHTING = {
    "clone": Lighting(48, (1.05, 1.0, 0.92), (0.36, 0.40, 0.48), (0.22, 0.40, 0.80), (0.70, 0.80, 0.92)),
    "morning": Lighting(16, (1.0, 0.85, 0.62), (0.34, 0.36, 0.42), (0.35, 0.50, 0.80), (0.95, 0.85, 0.70)),
    "sunset": Lighting(6, (1.0, 0.55, 0.28), (0.26, 0.22, 0.30), (0.25, 0.28, 0.55), (1.0, 0.55, 0.30)),
    "overcast": Lighting(40, (0.0, 0.0, 0.0), (0.78, 0.78, 0.80), (0.62, 0.64, 0.68), (0.80, 0.80, 0.82), clouds=0.6),
    "fog": Lighting(40, (0.0, 0.0, 0.0), (0.74, 0.74, 0.76), (0.72, 0.72, 0.74), (0.78, 0.78, 0.80), fog_m=35.0,
                    fog_colour=(0.76, 0.76, 0.78), clouds=0.0),
    "rain": Lighting(40, (0.0, 0.0, 0.0), (0.55, 0.56, 0.60), (0.42, 0.44, 0.48), (0.60, 0.61, 0.64), fog_m=160.0,
                     fog_colour=(0.58, 0.59, 0.62), wet=True, clouds=0.8),
}


def sun_direction(elevation_deg: float, azimuth_rad: float) -> np.ndarray:
    """Unit world vector towards the sun."""
    el = np.deg2rad(elevation_deg)
    return np.array([np.cos(el) * np.cos(azimuth_rad), np.cos(el) * np.sin(azimuth_rad), np.sin(el)])


def sky_colour(dirs_flat: np.ndarray, lighting: Lighting, noise: np.ndarray, sun: np.ndarray) -> np.ndarray:
    """``(M, 3)`` linear sky radiance for world ray directions ``(M, 3)``."""
    d = dirs_flat / np.linalg.norm(dirs_flat, axis=1, keepdims=True)
    elev = np.clip(d[:, 2], 0.0, 1.0)
    mix = np.clip(elev * 3.0, 0, 1)[:, None] ** 0.7
    colour = (1 - mix) * np.array(lighting.sky_horizon) + mix * np.array(lighting.sky_zenith)
    if lighting.clouds > 0:
        scale = 1.0 / np.maximum(d[:, 2], 0.03)
        cloud = tex(noise, d[:, 0] * scale * 3.0, d[:, 1] * scale * 3.0, 6.0)
        cover = np.clip((cloud - (1 - lighting.clouds)) * 2.5, 0, 1)[:, None] * np.clip(elev * 8, 0, 1)[:, None]
        colour = (1 - cover) * colour + cover * np.array([0.9, 0.9, 0.92]) * max(lighting.ambient)
    if max(lighting.sun_colour) > 0:
        glow = np.clip(d @ sun, 0, 1) ** 64
        colour = colour + glow[:, None] * np.array(lighting.sun_colour) * 0.6
    return colour.astype(np.float32)


def cast_shadows(surface: Surface, geometry, material: np.ndarray, sun: np.ndarray, camera_bounds,
                 shape: tuple) -> np.ndarray:
    """``(N,)`` bool: visible point lies in the shadow of a box, cylinder or ellipsoid.

    Shadow rays start at each visible point and go towards the sun. Each primitive is tested only
    on the screen rectangle of its shadow volume (the primitive swept towards the ground along
    the sun direction, at most ``SHADOW_MAX_M``); kerbs (sidewalk slabs) cast none.
    """
    h, w = shape
    start = _shadow_starts(surface, sun)
    if start is None:
        return np.zeros(len(surface.prim), dtype=bool)
    step = SHADOW_STRIDE
    grid = np.full((3, h * w), np.nan, dtype=np.float32)
    grid[:, surface.index] = start.T
    px, py, pz = (np.ascontiguousarray(grid[k].reshape(h, w)[::step, ::step]) for k in range(3))
    prim_grid = np.full(h * w, -1, dtype=np.int32)
    prim_grid[surface.index] = surface.prim
    prim_grid = np.ascontiguousarray(prim_grid.reshape(h, w)[::step, ::step])
    shadow = np.zeros(px.shape, dtype=bool)
    inv = 1.0 / np.where(np.abs(sun) < 1e-9, 1e-9, sun)
    sun32 = sun.astype(np.float32)

    def block_of(lo, hi):
        sweep = min(SHADOW_MAX_M, max(hi[2], 0.0) / sun[2])
        lo2 = np.minimum(lo, lo - sweep * sun)
        hi2 = np.maximum(hi, hi - sweep * sun)
        lo2[2] = min(lo2[2], 0.0)
        block = camera_bounds(lo2, hi2)
        if block is None:
            return None
        r0, r1, c0, c1 = block
        return slice(-(-r0 // step), -(-r1 // step)), slice(-(-c0 // step), -(-c1 // step))

    for k in range(len(geometry.box_lo)):
        if material[k] == SIDEWALK:
            continue
        lo, hi = geometry.box_lo[k], geometry.box_hi[k]
        sl = block_of(lo, hi)
        if sl is None:
            continue
        tmin = np.zeros(shadow[sl].shape, dtype=np.float32)
        tmax = np.full_like(tmin, np.inf)
        for axis, pa in enumerate((px, py, pz)):
            t1 = (np.float32(lo[axis]) - pa[sl]) * np.float32(inv[axis])
            t2 = (np.float32(hi[axis]) - pa[sl]) * np.float32(inv[axis])
            np.maximum(tmin, np.minimum(t1, t2), out=tmin)
            np.minimum(tmax, np.maximum(t1, t2), out=tmax)
        shadow[sl] |= (tmax >= tmin) & (prim_grid[sl] != k)
    n_box = len(geometry.box_lo)
    for k in range(len(geometry.cyl)):
        cx, cy, radius, z0, z1 = geometry.cyl[k]
        sl = block_of(np.array([cx - radius, cy - radius, z0]), np.array([cx + radius, cy + radius, z1]))
        if sl is None:
            continue
        ox, oy = px[sl] - np.float32(cx), py[sl] - np.float32(cy)
        a = sun32[0] ** 2 + sun32[1] ** 2
        b = sun32[0] * ox + sun32[1] * oy
        c = ox * ox + oy * oy - np.float32(radius * radius)
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            root = np.sqrt(disc)
            t_out = (-b + root) / a
            t_in = np.maximum((-b - root) / a, 0)
        z_in = pz[sl] + t_in * sun32[2]
        shadow[sl] |= (disc > 0) & (t_out > 0) & (z_in <= z1) & (prim_grid[sl] != n_box + k)
    n_cyl = len(geometry.cyl)
    for k in range(len(geometry.ell_c)):
        centre, radii = geometry.ell_c[k], geometry.ell_r[k]
        sl = block_of(centre - radii, centre + radii)
        if sl is None:
            continue
        o = [(pa[sl] - np.float32(centre[i])) / np.float32(radii[i]) for i, pa in enumerate((px, py, pz))]
        sd = (sun / radii).astype(np.float32)
        a = sd @ sd
        b = o[0] * sd[0] + o[1] * sd[1] + o[2] * sd[2]
        c = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - 1.0
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            t_out = (-b + np.sqrt(disc)) / a
        shadow[sl] |= (disc > 0) & (t_out > 0) & (prim_grid[sl] != n_box + n_cyl + k)
    full = np.repeat(np.repeat(shadow, step, axis=0), step, axis=1)[:h, :w]
    return full.ravel()[surface.index]


def _shadow_starts(surface: Surface, sun: np.ndarray) -> np.ndarray | None:
    """Where each visible point's shadow ray starts (just off the surface, against self-shadowing),
    or None when nothing can be shadowed (no points, or the sun at or below the horizon)."""
    if len(surface.prim) == 0 or sun[2] <= 0:
        return None
    return surface.p + surface.n * np.float32(0.02)


def mesh_shadows(surface: Surface, world, material: np.ndarray, sun: np.ndarray, shape: tuple) -> np.ndarray:
    """``(N,)`` bool: visible point lies in shadow, on the mesh engine (``world``: an
    :class:`~.embree_cast.FrameWorld`), by the same rules as :func:`cast_shadows`: traced every
    ``SHADOW_STRIDE``-th pixel, up to ``SHADOW_MAX_M`` towards the sun, kerbs (sidewalk slabs) casting none."""
    h, w = shape
    start = _shadow_starts(surface, sun)
    if start is None:
        return np.zeros(len(surface.prim), dtype=bool)
    step = SHADOW_STRIDE
    grid = np.full((h * w, 3), np.nan, dtype=np.float32)
    grid[surface.index] = start
    sub = grid.reshape(h, w, 3)[::step, ::step].reshape(-1, 3)
    rows = np.nonzero(np.isfinite(sub[:, 0]))[0]
    origins = sub[rows]
    dirs = np.broadcast_to(sun.astype(np.float32), origins.shape)
    shadow_sub = np.zeros(len(sub), dtype=bool)
    left = np.full(len(rows), np.float32(SHADOW_MAX_M))
    for _ in range(4):  # a kerb in the way casts nothing: go on behind it
        t, prim = world.intersect(origins, dirs, left)
        hit = np.isfinite(t) & (t <= left)
        kerb = hit & (prim >= 0) & (material[np.maximum(prim, 0)] == SIDEWALK)
        shadow_sub[rows[hit & ~kerb]] = True
        if not kerb.any():
            break
        step_on = t[kerb] + np.float32(0.01)
        origins, dirs, left, rows = origins[kerb] + step_on[:, None] * dirs[kerb], dirs[kerb], left[kerb] - step_on, rows[kerb]
    full = np.repeat(np.repeat(shadow_sub.reshape(-(-h // step), -(-w // step)), step, axis=0), step, axis=1)[:h, :w]
    return full.ravel()[surface.index]


def _f32(values) -> np.ndarray:
    return np.asarray(values, dtype=np.float32)


class _ShadeCache:
    """Variation-independent shading terms of one frame, computed once and reused."""

    def __init__(self, surface: Surface, dirs_flat: np.ndarray):
        n = surface.n
        up = np.clip(n[:, 2], 0, 1)
        # cheap ambient occlusion: vertical faces see less sky, points near the ground less still
        self.ao = ((0.75 + 0.25 * up) * (0.7 + 0.3 * np.clip(surface.p[:, 2] / 1.5, 0, 1)) ** (1.0 - up)).astype(np.float32)
        cos_v = np.clip(np.einsum("ij,ij->i", n, surface.view), 0, 1)
        self.fresnel = (0.04 + 0.96 * (1 - cos_v) ** 5).astype(np.float32)
        self.glossy = (surface.material == CAR_BODY) | (surface.material == CAR_CABIN) | (surface.material == GLASS)
        self.ground = surface.material == -1
        self.wet_glossy = self.glossy | self.ground | ((surface.material == SIDEWALK) & (surface.normal_axis == 2))
        self.distance_m = (surface.depth_m * np.linalg.norm(dirs_flat[surface.index], axis=1)).astype(np.float32)
        sky = np.ones(len(dirs_flat), dtype=bool)
        sky[surface.index] = False
        self.sky = sky
        d = dirs_flat[sky]
        self.sky_dirs = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def shade(surface: Surface, cache: _ShadeCache, albedo_rgb: np.ndarray, shadow: np.ndarray, lighting: Lighting,
          sun: np.ndarray) -> np.ndarray:
    """``(N, 3)`` linear radiance: ``albedo * (ambient * ao + sun * max(n.l, 0) * lit)`` + sheen."""
    irradiance = cache.ao[:, None] * _f32(lighting.ambient)[None, :]
    if max(lighting.sun_colour) > 0:
        lambert = np.clip(surface.n @ sun.astype(np.float32), 0, 1)
        lambert[shadow] = 0
        irradiance += lambert[:, None] * _f32(lighting.sun_colour)[None, :]
    radiance = albedo_rgb * irradiance
    if lighting.wet:
        radiance[cache.ground] *= np.float32(0.65)
    # a sky-coloured reflection that grows at grazing angles (Schlick), for paint, glass and wet roads
    glossy = cache.wet_glossy if lighting.wet else cache.glossy
    sheen = cache.fresnel[glossy] * np.float32(0.6 if lighting.wet else 0.35)
    radiance[glossy] = radiance[glossy] * (1 - sheen[:, None]) + sheen[:, None] * _f32(lighting.sky_horizon)[None, :]
    return radiance


def render(scene: Scene, surface: Surface, albedo_rgb: np.ndarray, shadow: np.ndarray, dirs: np.ndarray,
           lighting: Lighting, sun: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Compose one ``H x W x 3`` float32 linear-RGB image (before tone mapping)."""
    h, w = dirs.shape[:2]
    cache = getattr(surface, "_shade_cache", None)
    if cache is None:
        cache = surface._shade_cache = _ShadeCache(surface, dirs.reshape(-1, 3))
    image = np.empty((h * w, 3), dtype=np.float32)
    sky_rgb = sky_colour(cache.sky_dirs, lighting, scene.noise, sun)
    radiance = shade(surface, cache, albedo_rgb, shadow, lighting, sun)
    if np.isfinite(lighting.fog_m):
        keep = np.exp(-cache.distance_m / np.float32(lighting.fog_m))[:, None]
        radiance = radiance * keep + (1 - keep) * _f32(lighting.fog_colour)[None, :]
        sky_rgb = sky_rgb * np.float32(0.3) + np.float32(0.7) * _f32(lighting.fog_colour)[None, :]
    image[cache.sky] = sky_rgb
    image[surface.index] = radiance
    image = image.reshape(h, w, 3)
    if lighting.wet:
        image = _rain_streaks(image, rng)
    return image


def _rain_streaks(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    h, w = image.shape[:2]
    n_drops = int(h * w / 900)
    length = max(3, h // 40)
    rows = rng.integers(0, h - length, n_drops)
    cols = rng.integers(0, w, n_drops)
    out = image.copy()
    for i in range(length):
        c = np.clip(cols + i // 3, 0, w - 1)
        out[rows + i, c] = out[rows + i, c] * 0.75 + 0.25 * 0.85
    return out


_TONE_STEPS = 4096
_TONE_MAX = 4.0  #: linear values above this saturate


def _tone_table() -> np.ndarray:
    x = np.linspace(0, _TONE_MAX, _TONE_STEPS)
    x = x / (1 + 0.25 * x)  # soft shoulder so bright sky does not clip hard
    return np.clip(np.power(x * 1.25, 1 / 2.2) * 255 + 0.5, 0, 255).astype(np.uint8)


_TONE_LUT = _tone_table()


def to_srgb_uint8(linear: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """Linear RGB -> ``H x W x 3 uint8`` sRGB (filmic shoulder, then gamma 2.2; via a look-up table)."""
    scale = np.float32(exposure * (_TONE_STEPS - 1) / _TONE_MAX)
    index = np.clip(linear * scale, 0, _TONE_STEPS - 1).astype(np.int32)
    return _TONE_LUT[index]


# ----------------------------------------------------------------------------- "real camera" look


_DCT8 = np.array([[np.sqrt((1 if k == 0 else 2) / 8) * np.cos((2 * n + 1) * k * np.pi / 16) for n in range(8)]
                  for k in range(8)], dtype=np.float32)
_JPEG_LUMA_Q = np.array([
    [16, 11, 10, 16, 24, 40, 51, 61], [12, 12, 14, 19, 26, 58, 60, 55], [14, 13, 16, 24, 40, 57, 69, 56],
    [14, 17, 22, 29, 51, 87, 80, 62], [18, 22, 37, 56, 68, 109, 103, 77], [24, 35, 55, 64, 81, 104, 113, 92],
    [49, 64, 78, 87, 103, 121, 120, 101], [72, 92, 95, 98, 112, 100, 103, 99]], dtype=np.float32)


def _blockwise_quantise(channel: np.ndarray, q: np.ndarray) -> np.ndarray:
    h, w = channel.shape
    ph, pw = (-h) % 8, (-w) % 8
    x = np.pad(channel, ((0, ph), (0, pw)), mode="edge")
    hb, wb = x.shape[0] // 8, x.shape[1] // 8
    blocks = x.reshape(hb, 8, wb, 8).transpose(0, 2, 1, 3) - 128.0
    coeff = _DCT8 @ blocks @ _DCT8.T
    coeff = np.round(coeff / q) * q
    back = _DCT8.T @ coeff @ _DCT8 + 128.0
    return back.transpose(0, 2, 1, 3).reshape(x.shape)[:h, :w]


def jpeg_like(rgb: np.ndarray, quality: int) -> np.ndarray:
    """JPEG-style artefacts in numpy: YCbCr, 4:2:0 chroma, 8x8 DCT quantisation (``H x W x 3 uint8``)."""
    scale = (5000 / quality if quality < 50 else 200 - 2 * quality) / 100
    q_luma = np.clip(np.floor(_JPEG_LUMA_Q * scale + 0.5), 1, 255)
    q_chroma = np.clip(q_luma * 1.6, 1, 255)
    x = rgb.astype(np.float32)
    y = 0.299 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2]
    cb = 128 - 0.168736 * x[..., 0] - 0.331264 * x[..., 1] + 0.5 * x[..., 2]
    cr = 128 + 0.5 * x[..., 0] - 0.418688 * x[..., 1] - 0.081312 * x[..., 2]
    y = _blockwise_quantise(y, q_luma)
    h, w = y.shape
    out_c = []
    for c in (cb, cr):
        small = c[: h - h % 2, : w - w % 2].reshape(h // 2, 2, w // 2, 2).mean(axis=(1, 3))
        small = _blockwise_quantise(small, q_chroma)
        up = np.repeat(np.repeat(small, 2, axis=0), 2, axis=1)
        full = np.pad(up, ((0, h - up.shape[0]), (0, w - up.shape[1])), mode="edge")
        out_c.append(full)
    cb, cr = out_c
    r = y + 1.402 * (cr - 128)
    g = y - 0.344136 * (cb - 128) - 0.714136 * (cr - 128)
    b = y + 1.772 * (cb - 128)
    return np.clip(np.stack([r, g, b], axis=-1) + 0.5, 0, 255).astype(np.uint8)


def _blur121(x: np.ndarray, axis: int) -> np.ndarray:
    """``[1 2 1] / 4`` filter along ``axis`` (edge pixels repeated)."""
    out = x * np.float32(0.5)
    a = [slice(None)] * x.ndim
    b = [slice(None)] * x.ndim
    a[axis], b[axis] = slice(1, None), slice(None, -1)
    out[tuple(a)] += np.float32(0.25) * x[tuple(b)]
    out[tuple(b)] += np.float32(0.25) * x[tuple(a)]
    first, last = [slice(None)] * x.ndim, [slice(None)] * x.ndim
    first[axis], last[axis] = slice(0, 1), slice(-1, None)
    out[tuple(first)] += np.float32(0.25) * x[tuple(first)]
    out[tuple(last)] += np.float32(0.25) * x[tuple(last)]
    return out


def camera_look(linear: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The "real" domain's sensor: white balance / exposure shift, vignetting, slight blur,
    signal-dependent noise and JPEG-like compression. ``H x W x 3`` linear in, uint8 sRGB out."""
    h, w = linear.shape[:2]
    gains = np.array([1.06, 1.0, 0.90]) * (1 + rng.normal(0, 0.03, 3))
    exposure = 2 ** rng.normal(-0.1, 0.15)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (w / 2)) ** 2
    vignette = 1 - 0.35 * r2
    x = linear * (gains * exposure).astype(np.float32) * vignette[..., None]
    x = _blur121(_blur121(x, axis=1), axis=0)  # optical softness, about 0.7 px sigma
    noise = rng.standard_normal(x.shape, dtype=np.float32)
    x += noise * np.sqrt(np.float32(0.0004) * np.maximum(x, 0) + np.float32(0.00002))
    # a little lower contrast and different tone curve than the clean renderer
    srgb = to_srgb_uint8(x * 0.95 + 0.01)
    return jpeg_like(srgb, quality=int(rng.integers(60, 80)))
