"""Procedural textures: the linear-RGB albedo of every visible point, one function per material.

Tiled value noise (the scene's ``noise``) at two scales gives grain; on top of it come window
grids and brickwork on facades, paving joints, lane markings, car wheels and lamps, bark and
leaves. Everything is a pure function of the scene and the hit points, so a frame's colours are
reproducible from its seed.
"""

from __future__ import annotations

import functools

import numpy as np

from .materials import CAR_BODY, CAR_CABIN, FACADE, FENCE, FOLIAGE, GLASS, HEDGE, PERSON, POLE, SIDEWALK, SIGN, TRUNK, TYRE, WALL
from .scene import NOISE_TILE, Scene
from .surface import Surface

DASH_PERIOD_M, DASH_LENGTH_M, LINE_HALF_WIDTH_M = 9.0, 3.0, 0.07  #: lane markings


def tex(noise: np.ndarray, u: np.ndarray, v: np.ndarray, texels_per_m: float) -> np.ndarray:
    """Nearest-texel lookup of the tiled noise at metric coordinates; values in [0, 1].

    Unfiltered: it aliases into sparkle where a texel is smaller than a pixel. Surfaces use
    :class:`Mip` instead; this stays for the sky's clouds and as the reference in the tests.
    """
    iu = np.floor(u * texels_per_m).astype(np.int64) & (NOISE_TILE - 1)
    iv = np.floor(v * texels_per_m).astype(np.int64) & (NOISE_TILE - 1)
    return noise[iv, iu]


class Mip:
    """A tileable square texture (``S x S`` or ``S x S x C``, S a power of two) and its box-filtered
    mip pyramid, sampled trilinearly at metric coordinates with a per-point pixel footprint.

    Level ``l`` averages ``2**l x 2**l`` texels. The level is ``log2(footprint_m * texels_per_m)``:
    a surface whose pixel covers many texels reads their average (no sparkle at distance), a near
    surface whose pixel is smaller than a texel reads the bilinearly interpolated finest level.
    """

    def __init__(self, tile: np.ndarray):
        tile = np.asarray(tile, dtype=np.float32)
        self.channels = 1 if tile.ndim == 2 else tile.shape[2]
        level = tile.reshape(tile.shape[0], tile.shape[1], self.channels)
        size = level.shape[0]
        assert level.shape[1] == size and size & (size - 1) == 0, "tile must be square, a power of two"
        levels = [level]
        while size > 1:
            size //= 2
            level = level.reshape(size, 2, size, 2, self.channels).mean(axis=(1, 3))
            levels.append(level)
        self.n_levels = len(levels)
        self.sizes = np.array([lv.shape[0] for lv in levels], dtype=np.int32)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes.astype(np.int64)**2)[:-1]]).astype(np.int32)
        self.flat = np.concatenate([lv.reshape(-1, self.channels) for lv in levels]).astype(np.float32)
        if self.channels == 1:
            self.flat = self.flat[:, 0]

    def _bilinear(self, x: np.ndarray, y: np.ndarray, level) -> np.ndarray:
        """Bilinear lookup at level-0 texel coordinates ``x, y``; ``level`` an int or ``(N,)`` ints."""
        if np.isscalar(level):
            scale = np.float32(0.5 ** level)
        else:
            scale = np.ldexp(np.float32(1.0), -level.astype(np.int32)).astype(np.float32)
        xs, ys = x * scale - np.float32(0.5), y * scale - np.float32(0.5)
        x0, y0 = np.floor(xs), np.floor(ys)
        fx, fy = xs - x0, ys - y0
        size, off = self.sizes[level], self.offsets[level]
        mask = size - 1
        ix0 = x0.astype(np.int32) & mask
        iy0 = y0.astype(np.int32) & mask
        ix1, iy1 = (ix0 + 1) & mask, (iy0 + 1) & mask
        r0, r1 = off + iy0 * size, off + iy1 * size
        f = self.flat
        if self.channels > 1:
            fx, fy = fx[:, None], fy[:, None]
        top = f[r0 + ix0] * (1 - fx) + f[r0 + ix1] * fx
        bottom = f[r1 + ix0] * (1 - fx) + f[r1 + ix1] * fx
        return top * (1 - fy) + bottom * fy

    def sample(self, u: np.ndarray, v: np.ndarray, texels_per_m, footprint_m: np.ndarray) -> np.ndarray:
        """Filtered value at surface coordinates ``u, v`` (metres). ``texels_per_m`` is a number or
        ``(along u, along v)``; ``footprint_m`` ``(N,)`` is the size of the point's pixel on the surface."""
        tu, tv = (texels_per_m, texels_per_m) if np.isscalar(texels_per_m) else texels_per_m
        x = (u * np.float32(tu)).astype(np.float32)
        y = (v * np.float32(tv)).astype(np.float32)
        lod = np.log2(np.maximum(footprint_m * np.float32(max(tu, tv)), np.float32(1e-6)))
        lod = np.clip(lod, 0, self.n_levels - 1).astype(np.float32)
        if lod.max() <= 0:  # everything magnified: the finest level only
            return self._bilinear(x, y, 0)
        l0 = np.minimum(lod.astype(np.int32), self.n_levels - 2)
        frac = lod - l0
        lo, hi = self._bilinear(x, y, l0), self._bilinear(x, y, l0 + 1)
        if self.channels > 1:
            frac = frac[:, None]
        return lo + (hi - lo) * frac


LEAF_TILE_M = 1.25  #: the leaf tile covers 1.25 x 1.25 m (256 texels, ~5 mm each; leaves 4-7 cm long)
PAVING_TILE_M = 1.6  #: paving tile: 1.6 x 1.6 m (256 texels, ~6 mm)
BRICK_TILE_M = 1.92  #: brick tile: 8 bricks of 0.24 m x 24 courses of 0.08 m
GRAIN_TILE = 256


def _wrap(d: np.ndarray, size: int) -> np.ndarray:
    return (d + size / 2) % size - size / 2


def leaf_tile(rng: np.random.Generator, size: int = 256, cell: int = 8) -> np.ndarray:
    """``size x size x 2`` tileable leaf canopy: channel 0 brightness (dark gaps between leaves,
    each leaf domed with a midrib), channel 1 hue (0 yellow-green .. 1 dark green). Two leaves of
    random orientation per ``cell``; the nearer (random depth order) one wins where they overlap."""
    n = size // cell
    shape = (n, n, 2)
    cx = (np.arange(n)[None, :, None] + rng.random(shape)) * cell
    cy = (np.arange(n)[:, None, None] + rng.random(shape)) * cell
    half_len = rng.uniform(0.5, 0.9, shape) * cell
    half_wid = half_len * rng.uniform(0.35, 0.55, shape)
    angle = rng.uniform(0, np.pi, shape)
    cos, sin = np.cos(angle), np.sin(angle)
    depth = rng.random(shape)
    bright = rng.uniform(0.55, 1.15, shape) * (0.6 + 0.4 * depth)  # leaves further back are darker
    hue = np.clip(rng.beta(2, 2, shape) + 0.25 * (1 - depth) - 0.1, 0, 1)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) + 0.5
    icx, icy = (xx // cell).astype(np.int64), (yy // cell).astype(np.int64)
    best = np.full((size, size), -1.0, dtype=np.float32)
    lum = np.full((size, size), 0.07, dtype=np.float32)  # the dark gaps between leaves
    hue_out = np.full((size, size), 0.9, dtype=np.float32)
    for dj in (-1, 0, 1):
        for di in (-1, 0, 1):
            jy, jx = (icy + dj) % n, (icx + di) % n
            for k in range(2):
                dx = _wrap(xx - cx[jy, jx, k], size)
                dy = _wrap(yy - cy[jy, jx, k], size)
                along = dx * cos[jy, jx, k] + dy * sin[jy, jx, k]
                across = -dx * sin[jy, jx, k] + dy * cos[jy, jx, k]
                a, b = along / half_len[jy, jx, k], across / half_wid[jy, jx, k]
                q = a * a + b * b
                z = depth[jy, jx, k]
                win = (q < 1) & (z > best)
                shade = (0.7 + 0.3 * np.sqrt(np.clip(1 - q, 0, 1))) * (1 - 0.25 * b) * \
                    np.where(np.abs(b) < 0.12, 0.8, 1.0)
                best = np.where(win, z, best)
                lum = np.where(win, bright[jy, jx, k] * shade, lum)
                hue_out = np.where(win, hue[jy, jx, k], hue_out)
    return np.stack([lum, hue_out], axis=-1).astype(np.float32)


def paving_tile(rng: np.random.Generator, style: int, size: int = 256) -> np.ndarray:
    """``size x size`` brightness multiplier of a ``PAVING_TILE_M`` paving tile with dark joints:
    style 0 square slabs (4 or 5 across), 1 small pavers in running bond, 2 cobbles."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) + 0.5
    grain = rng.random((size, size)).astype(np.float32)
    if style == 0:
        n = int(rng.integers(4, 6))
        step = size / n
        fu, fv = np.mod(xx, step) / step, np.mod(yy, step) / step
        stone = rng.uniform(0.85, 1.12, (n, n))[(yy // step).astype(int) % n, (xx // step).astype(int) % n]
        joint = np.minimum(np.minimum(fu, 1 - fu), np.minimum(fv, 1 - fv)) * step  # texels to the joint
        return (stone * (0.92 + 0.16 * grain) * np.where(joint < 1.3, 0.55, 1.0)).astype(np.float32)
    if style == 1:
        rows, cols = 16, 8
        rh, cw = size / rows, size / cols
        row = (yy // rh).astype(int)
        xs = xx + (row % 2) * cw / 2
        col = (xs // cw).astype(int) % cols
        fu, fv = np.mod(xs, cw), np.mod(yy, rh)
        joint = np.minimum(np.minimum(fu, cw - fu), np.minimum(fv, rh - fv))
        stone = rng.uniform(0.8, 1.15, (rows, cols))[row % rows, col]
        return (stone * (0.9 + 0.2 * grain) * np.where(joint < 1.0, 0.5, 1.0)).astype(np.float32)
    n = 16  # cobbles: Voronoi cells of jittered points, dark gaps where two cells meet
    cell = size / n
    px = (np.arange(n)[None, :] + rng.uniform(0.2, 0.8, (n, n))) * cell
    py = (np.arange(n)[:, None] + rng.uniform(0.2, 0.8, (n, n))) * cell
    stone_b = rng.uniform(0.65, 1.2, (n, n))
    icx, icy = (xx // cell).astype(int), (yy // cell).astype(int)
    f1 = np.full((size, size), np.inf, np.float32)
    f2 = np.full((size, size), np.inf, np.float32)
    owner = np.zeros((size, size), np.float32)
    for dj in (-1, 0, 1):
        for di in (-1, 0, 1):
            jy, jx = (icy + dj) % n, (icx + di) % n
            d = np.hypot(_wrap(xx - px[jy, jx], size), _wrap(yy - py[jy, jx], size))
            closer = d < f1
            f2 = np.where(closer, f1, np.minimum(f2, d))
            owner = np.where(closer, stone_b[jy, jx], owner)
            f1 = np.where(closer, d, f1)
    edge = f2 - f1
    dome = 1.0 - 0.25 * np.clip(f1 / (0.7 * cell), 0, 1) ** 2
    gap = np.clip((edge - 1.0) / 2.0, 0, 1)
    return (owner * dome * (0.88 + 0.24 * grain) * (0.35 + 0.65 * gap)).astype(np.float32)


def brick_tile(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """``size x size`` brightness multiplier of a ``BRICK_TILE_M`` brick wall: bricks of varying
    shade in stretcher bond, lighter mortar joints (~1 cm), sand grain."""
    rows, cols = 24, 8
    rh, cw = size / rows, size / cols
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) + 0.5
    row = (yy // rh).astype(int)
    xs = xx + (row % 2) * cw / 2
    col = (xs // cw).astype(int) % cols
    fu, fv = np.mod(xs, cw), np.mod(yy, rh)
    mortar = (np.minimum(fu, cw - fu) < 0.7) | (np.minimum(fv, rh - fv) < 0.6)
    shade = rng.uniform(0.78, 1.12, (rows, cols)) * np.where(rng.random((rows, cols)) < 0.12, 0.7, 1.0)
    brick = shade[row % rows, col] * (0.88 + 0.24 * rng.random((size, size)))
    return np.where(mortar, 1.45 + 0.1 * rng.random((size, size)), brick).astype(np.float32)


@functools.lru_cache(maxsize=1)
def _leaf_mip() -> Mip:
    """The leaf tile is the same for every scene (built once per process from a fixed seed; it
    takes ~0.5 s); objects differ by their offset, scale and colours."""
    return Mip(leaf_tile(np.random.default_rng(20240601)))


def mips(scene: Scene) -> dict:
    """The scene's filtered textures (built once per scene, a pure function of it): the smooth
    noise, white grain (channel 0 uniform, 1 sparse aggregate specks), leaves, paving, bricks."""
    cached = scene.extras.get("mips")
    if cached is None:
        seed = np.frombuffer(scene.noise[:4].tobytes(), dtype=np.uint32).astype(np.uint64)
        rng = np.random.default_rng(seed)
        g = rng.random((GRAIN_TILE, GRAIN_TILE)).astype(np.float32)
        speck = np.where(g > 0.92, 1.0, np.where(g < 0.12, -0.6, 0.0)).astype(np.float32)
        style = int(scene.extras.get("paving_style", rng.integers(0, 3)))
        cached = scene.extras["mips"] = {
            "noise": Mip(scene.noise),
            "grain": Mip(np.stack([rng.random((GRAIN_TILE, GRAIN_TILE)).astype(np.float32), speck], axis=-1)),
            "leaf": _leaf_mip(),
            "paving": Mip(paving_tile(rng, style)),
            "brick": Mip(brick_tile(rng)),
        }
    return cached


def _cell_hash(a: np.ndarray, b: np.ndarray, seed: float) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer cell (a, b)."""
    x = np.sin(a * 12.9898 + b * 78.233 + seed * 37.719) * 43758.5453
    return x - np.floor(x)


def albedo(scene: Scene, s: Surface) -> np.ndarray:
    """``(N, 3)`` linear albedo of the visible points from the materials' procedural textures."""
    m = mips(scene)
    noise = m["noise"]
    fp = s.footprint_m
    out = np.zeros((len(s.prim), 3), dtype=np.float32)
    base = np.zeros_like(out)
    objects = s.prim >= 0
    base[objects] = scene.colour[s.prim[objects]]
    fine = noise.sample(s.uv[:, 0], s.uv[:, 1], 37.0, fp)
    coarse = noise.sample(s.uv[:, 0] * 0.9 + 17.0, s.uv[:, 1] * 0.9, 2.1, fp * 0.9)

    g = np.nonzero(s.material == -1)[0]
    if len(g):
        out[g] = _ground(scene, s, g, fine[g], coarse[g]) * scene.ground_tint
    for material, paint in ((SIDEWALK, _sidewalk), (FACADE, _facade), (CAR_BODY, _car_body), (CAR_CABIN, _car_cabin)):
        k = np.nonzero(s.material == material)[0]
        if len(k):
            out[k] = paint(scene, s, k, base[k], fine[k], coarse[k])
    for material, grain in ((POLE, 0.1), (SIGN, 0.05), (TYRE, 0.3), (PERSON, 0.25)):
        k = np.nonzero(s.material == material)[0]
        if len(k):
            out[k] = base[k] * (1 - grain / 2 + grain * fine[k])[:, None]
    k = np.nonzero(s.material == GLASS)[0]
    if len(k):  # the mesh engine's car windows: dark glass as on the analytic cabins
        out[k] = np.array([0.05, 0.06, 0.07]) * (0.8 + 0.5 * coarse[k])[:, None]
    k = np.nonzero(s.material == SIGN)[0]
    if len(k):
        back = s.n[k, 0] > 0  # signs face the oncoming ego car (-X)
        out[k[back]] = 0.4
    k = np.nonzero(s.material == WALL)[0]
    if len(k):  # low garden walls: brick or rendered, with a sand grain
        brick = m["brick"].sample(s.uv[k, 0], s.uv[k, 1], 256 / BRICK_TILE_M, fp[k])
        grain = m["grain"].sample(s.uv[k, 0], s.uv[k, 1], 160.0, fp[k])[:, 0]
        rendered = scene.param[s.prim[k], 2] < 0.5  # param 2: 0 rendered, 1 brick
        shade = np.where(rendered, 0.85 + 0.3 * grain + 0.2 * (coarse[k] - 0.5), brick * (0.9 + 0.2 * fine[k]))
        out[k] = base[k] * shade[:, None]
    k = np.nonzero(s.material == FENCE)[0]
    if len(k):
        out[k] = _fence(scene, s, k, base[k], fine[k])
    k = np.nonzero(s.material == TRUNK)[0]
    if len(k):
        bark = noise.sample(np.arctan2(s.n[k, 1], s.n[k, 0]) * 3.0, s.p[k, 2] * 0.4, 30.0, fp[k] * 0.4)
        grain = m["grain"].sample(np.arctan2(s.n[k, 1], s.n[k, 0]) * 0.5, s.p[k, 2] * 0.3, 200.0, fp[k] * 0.3)[:, 0]
        out[k] = base[k] * (0.5 + 0.7 * bark + 0.3 * grain)[:, None]
    for material in (FOLIAGE, HEDGE):
        k = np.nonzero(s.material == material)[0]
        if len(k):
            out[k] = _leaves(scene, s, k, base[k], coarse[k], material == HEDGE)
    return out


#: leaf colours, linear RGB: young / sunlit yellow-green and old / shaded dark green
LEAF_LIGHT = np.array([0.30, 0.42, 0.07], dtype=np.float32)
LEAF_DARK = np.array([0.045, 0.12, 0.035], dtype=np.float32)
FOLIAGE_REF = np.array([0.15, 0.30, 0.08], dtype=np.float32)  #: the scene's mean foliage albedo


def _leaves(scene: Scene, s: Surface, k: np.ndarray, base: np.ndarray, coarse: np.ndarray, hedge: bool) -> np.ndarray:
    """Leaf canopy at metric scale: leaves 4-7 cm (hedges a little smaller), dark gaps between
    them, colour from yellow-green to dark green per leaf, each object with its own offset,
    scale and hue. Filtered by the pixel footprint, so a distant bush averages to a flat green."""
    m = mips(scene)
    param = scene.param[s.prim[k]]
    obj = param[:, 0]  # random per object
    scale = np.where(obj % 1.0 < 0.5, 1.0, 1.25).astype(np.float32) * (1.2 if hedge else 1.0)
    off_u, off_v = np.mod(obj * 7.31, 50.0), np.mod(obj * 3.77, 50.0)
    u = s.uv[k, 0] * scale + off_u
    v = s.uv[k, 1] * scale + off_v
    tpm = 256 / LEAF_TILE_M
    leaf = m["leaf"].sample(u, v, tpm, s.footprint_m[k] * scale)
    lum, hue = leaf[:, 0], leaf[:, 1]
    shift = np.mod(obj * 0.618, 1.0) * 0.5 - 0.25  # per-object: some bushes yellower, some darker
    hue = np.clip(hue + shift + 0.5 * (coarse - 0.5), 0, 1)[:, None]
    colour = LEAF_LIGHT * (1 - hue) + LEAF_DARK * hue
    tint = np.clip(base / FOLIAGE_REF, 0.5, 1.8)
    # leaf clusters (~30 cm) with deep shadow between them, as in a real canopy
    clump = m["noise"].sample(u * 0.8 + 5.0, v * 0.8, 12.0, s.footprint_m[k] * scale * 0.8)
    clump = np.clip((clump - 0.35) * 3.0, 0, 1)
    lum = lum * (0.15 + 1.05 * clump)
    return colour * tint * (lum * 1.6)[:, None]


def _fence(scene: Scene, s: Surface, k: np.ndarray, base: np.ndarray, fine: np.ndarray) -> np.ndarray:
    """Wooden board fence: vertical boards with dark gaps (contrast fading with the footprint, a
    box-filtered square wave), wood grain along the boards."""
    period = np.float32(0.14)
    along = s.uv[k, 0]
    f = np.mod(along, period) / period
    gap = (f < 0.12).astype(np.float32)
    fade = np.clip(1.0 - s.footprint_m[k] / (0.12 * period), 0, 1)  # joints thinner than a pixel fade
    joint = gap * fade + 0.12 * (1 - fade)
    grain = mips(scene)["grain"].sample(along * 8.0, s.uv[k, 1] * 0.3, 60.0, s.footprint_m[k] * 8.0)[:, 0]
    shade = (0.85 + 0.2 * fine + 0.15 * grain) * (1 - 0.6 * joint)
    top = s.normal_axis[k] == 2
    shade = np.where(top, 0.8 + 0.2 * fine, shade)
    return base * shade[:, None]


def _ground(scene: Scene, s: Surface, g: np.ndarray, fine: np.ndarray, coarse: np.ndarray) -> np.ndarray:
    """Asphalt on the road and side streets, grass / dirt elsewhere, painted lines."""
    x, y = s.p[g, 0], s.p[g, 1]
    on_road = np.abs(y) < scene.road_half_width_m
    in_side = np.zeros(len(g), dtype=bool)
    for a, c in scene.side_streets:
        in_side |= (x >= a) & (x < c)
    road = on_road | in_side
    m = mips(scene)
    fp = s.footprint_m[g]
    ground = np.empty((len(g), 3), dtype=np.float32)
    r = np.nonzero(road)[0]
    if len(r):  # asphalt: aggregate (~4.5 mm), mottle (~1.7 cm), repairs and stains over metres
        xr, yr, fr = x[r], y[r], fp[r]
        grain = m["grain"].sample(xr, yr, 220.0, fr)
        mottle = m["grain"].sample(xr + 7.0, yr + 3.0, 60.0, fr)[:, 0]
        patch = m["noise"].sample(xr * 0.35 + 40.0, yr * 0.35, 6.0, fr * 0.35)
        level = 0.15 + 0.045 * coarse[r] + 0.03 * fine[r] + 0.06 * (mottle - 0.5) + 0.04 * (grain[:, 0] - 0.5) \
            + 0.05 * grain[:, 1]
        level = level * np.where(patch > 0.72, 0.8, 1.0)
        ground[r] = level[:, None] * np.array([1.0, 1.0, 1.03], dtype=np.float32)
    o = np.nonzero(~road)[0]
    if len(o):  # grass: blades (~1 cm) in clumps (~4 cm), dry / lush patches over metres; bare dirt
        xo, yo, fo, co = x[o], y[o], fp[o], coarse[o]
        blades = m["grain"].sample(xo * 0.9 + 3.0, yo * 1.1, 110.0, fo)[:, 0]
        clumps = m["noise"].sample(xo * 1.7, yo * 1.7 + 9.0, 40.0, fo * 1.7)
        grass_n = m["noise"].sample(xo * 1.3, yo * 1.3 + 5.0, 5.0, fo * 1.3)
        lum = 0.4 + 0.55 * clumps + 0.5 * (blades - 0.5) + 0.3 * grass_n
        dry = np.clip((co - 0.45) * 2.0, 0, 1)[:, None] ** 2
        grass = lum[:, None] * ((1 - dry) * np.array([0.13, 0.22, 0.05]) + dry * np.array([0.28, 0.27, 0.12]))
        dirt = np.array([0.30, 0.25, 0.18]) * (0.65 + 0.3 * fine[o] + 0.3 * blades)[:, None]
        ground[o] = np.where((co > 0.7)[:, None], dirt, grass)
    if scene.lane_markings:
        paint = (np.abs(y) < LINE_HALF_WIDTH_M) & (np.mod(x, DASH_PERIOD_M) < DASH_LENGTH_M) & on_road
        if scene.lane_markings == 2:
            edge = np.abs(np.abs(y) - (scene.road_half_width_m - 0.35)) < LINE_HALF_WIDTH_M
            paint |= edge & ~in_side
        worn = 0.55 + 0.35 * fine
        ground[paint] = (np.array([0.75, 0.75, 0.72]) * worn[paint, None])
    return ground


def _sidewalk(scene: Scene, s: Surface, k: np.ndarray, base: np.ndarray, fine: np.ndarray,
              coarse: np.ndarray) -> np.ndarray:
    """Paving (the scene's slabs, pavers or cobbles; dark joints) on top, kerb stones on the sides."""
    m = mips(scene)
    fp = s.footprint_m[k]
    top = s.normal_axis[k] == 2
    pave = m["paving"].sample(s.p[k, 0], s.p[k, 1], 256 / PAVING_TILE_M, fp)
    grain = m["grain"].sample(s.uv[k, 0], s.uv[k, 1], 200.0, fp)[:, 0]
    shade = pave * (0.88 + 0.12 * fine + 0.15 * (coarse - 0.5))
    kerb = 0.92 + 0.1 * fine + 0.12 * (grain - 0.5)
    return base * np.where(top, shade, kerb)[:, None]


def _facade(scene: Scene, s: Surface, k: np.ndarray, base: np.ndarray, fine: np.ndarray,
            coarse: np.ndarray) -> np.ndarray:
    """Plaster or brick walls with a window grid (shop windows on some ground floors), dark roofs."""
    spacing, floor_h, style, phase = (scene.param[s.prim[k], i] for i in range(4))
    uu, vv = s.uv[k, 0] + phase, s.uv[k, 1]
    fu, fv = np.mod(uu, spacing) / spacing, np.mod(vv, floor_h) / floor_h
    cell_u, cell_v = np.floor(uu / spacing), np.floor(vv / floor_h)
    roof_slab = style == 3
    side = (s.normal_axis[k] != 2) & ~roof_slab
    ground_floor = vv < floor_h
    window = side & (fu > 0.22) & (fu < 0.78) & (fv > 0.28) & (fv < 0.82) & (vv > 0.5)
    shop = side & ground_floor & (style == 1) & (fu > 0.06) & (fu < 0.94) & (fv > 0.12) & (fv < 0.85)
    window |= shop
    frame = side & ~window & (fu > 0.18) & (fu < 0.82) & (fv > 0.24) & (fv < 0.86) & (vv > 0.5)
    m = mips(scene)
    fp = s.footprint_m[k]
    grain = m["grain"].sample(uu, vv, 150.0, fp)[:, 0]  # plaster sand, ~7 mm
    stain = m["noise"].sample(uu * 0.5, vv * 0.5 + 3.0, 12.0, fp * 0.5)
    plaster = base * (0.8 + 0.16 * fine + 0.25 * (coarse - 0.5) + 0.14 * (grain - 0.5) + 0.1 * (stain - 0.5))[:, None]
    brick = (style == 2) & side
    if brick.any():
        bricks = m["brick"].sample(uu[brick], vv[brick], 256 / BRICK_TILE_M, fp[brick])
        plaster[brick] = base[brick] * (bricks * (0.85 + 0.15 * fine[brick] + 0.1 * (stain[brick] - 0.5)))[:, None]
    glass_level = 0.04 + 0.10 * _cell_hash(cell_u, cell_v, phase) + 0.08 * fv
    glass = np.stack([glass_level * 0.9, glass_level, glass_level * 1.15], axis=1)
    colour = np.where(window[:, None], glass, np.where(frame[:, None], plaster * 0.55, plaster))
    roof = ~side & ~roof_slab
    colour[roof] = (0.18 + 0.1 * fine[roof] + 0.04 * (grain[roof] - 0.5))[:, None]
    if roof_slab.any():  # pitched-roof stand-ins: tile courses every 0.3 m (fading with the footprint)
        rows = (np.mod(vv[roof_slab], 0.3) < 0.05) * np.clip(1 - fp[roof_slab] / 0.05, 0, 1)
        colour[roof_slab] = base[roof_slab] * (0.8 + 0.2 * fine[roof_slab] + 0.15 * (grain[roof_slab] - 0.5)
                                               - 0.3 * rows)[:, None]
    return colour


def _car_body(scene: Scene, s: Surface, k: np.ndarray, base: np.ndarray, fine: np.ndarray,
              coarse: np.ndarray) -> np.ndarray:
    """Paint; on analytic boxes, black painted-on wheels and sills and red rear lamps (the mesh
    engine's cars have real wheels and lamps)."""
    colour = base * (0.95 + 0.08 * fine)[:, None]
    j = np.nonzero(s.prim[k] < len(scene.geometry.box_lo))[0]
    prim = s.prim[k[j]]
    lo, hi = scene.geometry.box_lo[prim], scene.geometry.box_hi[prim]
    p = s.p[k[j]]
    along = (p[:, 0] - lo[:, 0]) / (hi[:, 0] - lo[:, 0])  # 0 = rear, 1 = front, along X
    height = p[:, 2] - lo[:, 2]
    wheel = (height < 0.42) & ((np.abs(along - 0.18) < 0.1) | (np.abs(along - 0.82) < 0.1)) & (s.normal_axis[k[j]] == 1)
    sill = height < 0.12
    lamp = (s.normal_axis[k[j]] == 0) & (height > 0.38) & (height < 0.55) & \
        (np.abs(np.abs(p[:, 1] - (lo[:, 1] + hi[:, 1]) / 2) - 0.6) < 0.18)
    colour[j[wheel | sill]] = 0.03
    colour[j[lamp]] = np.array([0.7, 0.15, 0.1])
    return colour


def _car_cabin(scene: Scene, s: Surface, k: np.ndarray, base: np.ndarray, fine: np.ndarray,
               coarse: np.ndarray) -> np.ndarray:
    """Dark glass, painted roof."""
    roof = s.normal_axis[k] == 2
    glass = np.array([0.05, 0.06, 0.07]) * (0.8 + 0.5 * coarse)[:, None]
    return np.where(roof[:, None], base, glass)
