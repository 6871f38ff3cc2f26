"""Procedural textures: the linear-RGB albedo of every visible point, one function per material.

Tiled value noise (the scene's ``noise``) at two scales gives grain; on top of it come window
grids and brickwork on facades, paving joints, lane markings, car wheels and lamps, bark and
leaves. Everything is a pure function of the scene and the hit points, so a frame's colours are
reproducible from its seed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .scene import CAR_BODY, CAR_CABIN, FACADE, FOLIAGE, HEDGE, NOISE_TILE, POLE, SIDEWALK, SIGN, TRUNK, WALL, Scene

if TYPE_CHECKING:  # render imports this module
    from .render import Surface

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
        self.sizes = np.array([lv.shape[0] for lv in levels], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes**2)[:-1]]).astype(np.int64)
        self.flat = np.concatenate([lv.reshape(-1, self.channels) for lv in levels]).astype(np.float32)
        if self.channels == 1:
            self.flat = self.flat[:, 0]

    def _bilinear(self, x: np.ndarray, y: np.ndarray, level: np.ndarray) -> np.ndarray:
        scale = np.float32(0.5) ** level.astype(np.float32)
        xs, ys = x * scale - np.float32(0.5), y * scale - np.float32(0.5)
        x0, y0 = np.floor(xs), np.floor(ys)
        fx, fy = xs - x0, ys - y0
        mask = self.sizes[level] - 1
        size, off = self.sizes[level], self.offsets[level]
        ix0 = x0.astype(np.int64) & mask
        iy0 = y0.astype(np.int64) & mask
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
        l0 = np.minimum(lod.astype(np.int64), self.n_levels - 2)
        frac = lod - l0
        if not (frac > 0).any():  # everything magnified: the finest level only
            return self._bilinear(x, y, l0)
        lo, hi = self._bilinear(x, y, l0), self._bilinear(x, y, l0 + 1)
        if self.channels > 1:
            frac = frac[:, None]
        return lo + (hi - lo) * frac


def mips(scene: Scene) -> dict:
    """The scene's filtered textures (built once per scene, a pure function of it)."""
    cached = scene.extras.get("mips")
    if cached is None:
        cached = scene.extras["mips"] = {"noise": Mip(scene.noise)}
    return cached


def _cell_hash(a: np.ndarray, b: np.ndarray, seed: float) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer cell (a, b)."""
    x = np.sin(a * 12.9898 + b * 78.233 + seed * 37.719) * 43758.5453
    return x - np.floor(x)


def albedo(scene: Scene, s: "Surface") -> np.ndarray:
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
    for material, grain in ((POLE, 0.1), (SIGN, 0.05), (WALL, 0.25)):
        k = np.nonzero(s.material == material)[0]
        if len(k):
            out[k] = base[k] * (1 - grain / 2 + grain * fine[k])[:, None]
    k = np.nonzero(s.material == SIGN)[0]
    if len(k):
        back = s.n[k, 0] > 0  # signs face the oncoming ego car (-X)
        out[k[back]] = 0.4
    k = np.nonzero(s.material == TRUNK)[0]
    if len(k):
        bark = noise.sample(np.arctan2(s.n[k, 1], s.n[k, 0]) * 3.0, s.p[k, 2] * 0.4, 30.0, fp[k] * 0.4)
        out[k] = base[k] * (0.6 + 0.7 * bark)[:, None]
    for material in (FOLIAGE, HEDGE):
        k = np.nonzero(s.material == material)[0]
        if len(k):
            p = s.p[k]
            leaf = noise.sample(p[:, 0] * 1.7 + p[:, 2], p[:, 1] * 1.7 - p[:, 2], 14.0, fp[k] * 1.7)
            leaf2 = noise.sample(p[:, 1] * 3.1 + 11, p[:, 2] * 3.1 + p[:, 0], 20.0, fp[k] * 3.1)
            out[k] = base[k] * (0.35 + 0.9 * leaf * leaf2 + 0.3 * leaf)[:, None]
    return out


def _ground(scene: Scene, s: "Surface", g: np.ndarray, fine: np.ndarray, coarse: np.ndarray) -> np.ndarray:
    """Asphalt on the road and side streets, grass / dirt elsewhere, painted lines."""
    x, y = s.p[g, 0], s.p[g, 1]
    on_road = np.abs(y) < scene.road_half_width_m
    in_side = np.zeros(len(g), dtype=bool)
    for a, c in scene.side_streets:
        in_side |= (x >= a) & (x < c)
    road = on_road | in_side
    asphalt = (0.16 + 0.05 * coarse + 0.06 * fine)[:, None] * np.array([1.0, 1.0, 1.02])
    grass_n = mips(scene)["noise"].sample(x * 1.3, y * 1.3 + 5.0, 5.0, s.footprint_m[g] * 1.3)
    grass = (0.55 + 0.6 * grass_n)[:, None] * np.array([0.16, 0.22, 0.08]) + (0.05 * fine)[:, None]
    dirt = np.array([0.30, 0.25, 0.18]) * (0.7 + 0.4 * fine)[:, None]
    ground = np.where(road[:, None], asphalt, np.where((coarse > 0.62)[:, None], dirt, grass))
    if scene.lane_markings:
        paint = (np.abs(y) < LINE_HALF_WIDTH_M) & (np.mod(x, DASH_PERIOD_M) < DASH_LENGTH_M) & on_road
        if scene.lane_markings == 2:
            edge = np.abs(np.abs(y) - (scene.road_half_width_m - 0.35)) < LINE_HALF_WIDTH_M
            paint |= edge & ~in_side
        worn = 0.55 + 0.35 * fine
        ground[paint] = (np.array([0.75, 0.75, 0.72]) * worn[paint, None])
    return ground


def _sidewalk(scene: Scene, s: "Surface", k: np.ndarray, base: np.ndarray, fine: np.ndarray,
              coarse: np.ndarray) -> np.ndarray:
    """Paving tiles with darker joints on top, kerb stones on the sides."""
    top = s.normal_axis[k] == 2
    tile = 0.45
    gu, gv = np.mod(s.p[k, 0], tile) / tile, np.mod(s.p[k, 1], tile) / tile
    joint = (gu < 0.05) | (gv < 0.05)
    shade = 0.85 + 0.25 * fine + 0.15 * (coarse - 0.5)
    shade = np.where(top & joint, shade * 0.7, shade)
    shade = np.where(~top, 0.95 + 0.1 * fine, shade)  # kerb stones
    return base * shade[:, None]


def _facade(scene: Scene, s: "Surface", k: np.ndarray, base: np.ndarray, fine: np.ndarray,
            coarse: np.ndarray) -> np.ndarray:
    """Plaster or brick walls with a window grid (shop windows on some ground floors), dark roofs."""
    spacing, floor_h, style, phase = (scene.param[s.prim[k], i] for i in range(4))
    uu, vv = s.uv[k, 0] + phase, s.uv[k, 1]
    fu, fv = np.mod(uu, spacing) / spacing, np.mod(vv, floor_h) / floor_h
    cell_u, cell_v = np.floor(uu / spacing), np.floor(vv / floor_h)
    side = s.normal_axis[k] != 2
    ground_floor = vv < floor_h
    window = side & (fu > 0.22) & (fu < 0.78) & (fv > 0.28) & (fv < 0.82) & (vv > 0.5)
    shop = side & ground_floor & (style == 1) & (fu > 0.06) & (fu < 0.94) & (fv > 0.12) & (fv < 0.85)
    window |= shop
    frame = side & ~window & (fu > 0.18) & (fu < 0.82) & (fv > 0.24) & (fv < 0.86) & (vv > 0.5)
    plaster = base * (0.82 + 0.2 * fine + 0.25 * (coarse - 0.5))[:, None]
    brick = (style == 2) & side
    if brick.any():
        row = np.floor(vv / 0.075)
        bu = np.mod(uu + 0.12 * np.mod(row, 2), 0.24) / 0.24
        mortar = (bu < 0.06) | (np.mod(vv, 0.075) / 0.075 < 0.12)
        plaster[brick & mortar] *= 1.35
    glass_level = 0.04 + 0.10 * _cell_hash(cell_u, cell_v, phase) + 0.08 * fv
    glass = np.stack([glass_level * 0.9, glass_level, glass_level * 1.15], axis=1)
    colour = np.where(window[:, None], glass, np.where(frame[:, None], plaster * 0.55, plaster))
    roof = ~side
    colour[roof] = (0.18 + 0.1 * fine[roof])[:, None]
    return colour


def _car_body(scene: Scene, s: "Surface", k: np.ndarray, base: np.ndarray, fine: np.ndarray,
              coarse: np.ndarray) -> np.ndarray:
    """Paint with black wheels and sills and red rear lamps."""
    prim = s.prim[k]
    lo, hi = scene.geometry.box_lo[prim], scene.geometry.box_hi[prim]
    p = s.p[k]
    along = (p[:, 0] - lo[:, 0]) / (hi[:, 0] - lo[:, 0])  # 0 = rear, 1 = front, along X
    height = p[:, 2] - lo[:, 2]
    colour = base * (0.95 + 0.08 * fine)[:, None]
    wheel = (height < 0.42) & ((np.abs(along - 0.18) < 0.1) | (np.abs(along - 0.82) < 0.1)) & (s.normal_axis[k] == 1)
    sill = height < 0.12
    lamp = (s.normal_axis[k] == 0) & (height > 0.38) & (height < 0.55) & \
        (np.abs(np.abs(p[:, 1] - (lo[:, 1] + hi[:, 1]) / 2) - 0.6) < 0.18)
    colour[wheel | sill] = 0.03
    colour[lamp] = np.array([0.7, 0.15, 0.1])
    return colour


def _car_cabin(scene: Scene, s: "Surface", k: np.ndarray, base: np.ndarray, fine: np.ndarray,
               coarse: np.ndarray) -> np.ndarray:
    """Dark glass, painted roof."""
    roof = s.normal_axis[k] == 2
    glass = np.array([0.05, 0.06, 0.07]) * (0.8 + 0.5 * coarse)[:, None]
    return np.where(roof[:, None], base, glass)
