"""Filtered texture lookups and the procedural materials of the synthetic renderer."""

import numpy as np

from depthcli.synth import texture
from depthcli.synth.scene import NOISE_TILE, smooth_noise


def _plane(distance_m: float, n: int = 200, fx: float = 721.5377):
    """Metric coordinates of an n x n pixel patch of a fronto-parallel plane at distance_m, and its footprint."""
    step = distance_m / fx
    u, v = np.meshgrid(np.arange(n) * step + 3.3, np.arange(n) * step + 1.7)
    return u.ravel().astype(np.float32), v.ravel().astype(np.float32), np.full(n * n, step, np.float32)


def test_mip_levels_are_box_averages_and_level_zero_returns_the_texels():
    tile = np.random.default_rng(0).random((16, 16)).astype(np.float32)
    mip = texture.Mip(tile)
    assert mip.n_levels == 5 and np.isclose(mip.flat[-1], tile.mean())
    # texel centres at a tiny footprint read the tile itself (bilinear weights 1/0)
    iu, iv = np.meshgrid(np.arange(16), np.arange(16))
    got = mip.sample((iu.ravel() + 0.5) / 10.0, (iv.ravel() + 0.5) / 10.0, 10.0, np.full(256, 1e-4, np.float32))
    assert np.allclose(got, tile[iv.ravel(), iu.ravel()], atol=1e-5)


def test_footprint_filter_removes_the_sparkle_of_a_distant_plane_but_keeps_near_detail():
    # a fine-grained tile (white noise, as the asphalt grain) and the scenes' smooth noise
    for noise, bound in ((np.random.default_rng(3).random((NOISE_TILE, NOISE_TILE)).astype(np.float32), 0.3),
                         (smooth_noise(np.random.default_rng(3)), 1.2)):  # smooth noise barely aliases
        _check_filter(noise, bound)


def _check_filter(noise, bound):
    mip = texture.Mip(noise)
    texels_per_m = 37.0
    u, v, fp = _plane(120.0)  # a pixel covers ~6 texels
    nearest = texture.tex(noise, u, v, texels_per_m)
    filtered = mip.sample(u, v, texels_per_m, fp)
    # what the pixel should show: the average of the texture over its footprint (8 x 8 supersamples)
    offsets = (np.arange(8) + 0.5) / 8 - 0.5
    truth = np.mean([texture.tex(noise, u + a * fp, v + b * fp, texels_per_m) for a in offsets for b in offsets], axis=0)
    err_nearest = np.sqrt(np.mean((nearest - truth) ** 2))
    err_filtered = np.sqrt(np.mean((filtered - truth) ** 2))
    assert err_filtered < bound * err_nearest
    assert filtered.var() < nearest.var()  # the sparkle's extra variance is gone
    u, v, fp = _plane(4.0)  # a texel covers ~5 pixels: both agree up to interpolation
    near = mip.sample(u, v, texels_per_m, fp)
    assert near.std() > 0.6 * texture.tex(noise, u, v, texels_per_m).std()


def test_the_scene_noise_is_a_seamless_tile_that_lookups_repeat():
    noise = smooth_noise(np.random.default_rng(5))
    assert noise.shape == (NOISE_TILE, NOISE_TILE) and noise.min() == 0.0 and noise.max() == 1.0
    texels_per_m = 37.0
    centres = (np.arange(NOISE_TILE) + 0.5) / texels_per_m  # one coordinate per texel centre
    u, v = (a.ravel() for a in np.meshgrid(centres, centres))
    np.testing.assert_array_equal(texture.tex(noise, u, v, texels_per_m), noise.ravel())
    period_m = NOISE_TILE / texels_per_m
    np.testing.assert_array_equal(texture.tex(noise, u + period_m, v - 3 * period_m, texels_per_m), noise.ravel())
    # seamless: across the tile's edge the noise steps no more than between neighbouring texels inside it
    inside = np.abs(np.diff(noise, axis=1)).mean()
    assert np.abs(noise[:, 0] - noise[:, -1]).mean() < 2.0 * inside
    assert np.abs(noise[0, :] - noise[-1, :]).mean() < 2.0 * inside
    white = np.random.default_rng(5).random((NOISE_TILE, NOISE_TILE))  # what a non-tiling field does there
    assert np.abs(white[:, 0] - white[:, -1]).mean() > 10.0 * inside


def test_multichannel_mip_filters_every_channel():
    tile = np.random.default_rng(1).random((32, 32, 2)).astype(np.float32)
    mip = texture.Mip(tile)
    u, v, _ = _plane(50.0, n=20)
    far = mip.sample(u, v, 10.0, np.full(len(u), 100.0, np.float32))  # beyond the coarsest level
    assert far.shape == (len(u), 2) and np.allclose(far, tile.reshape(-1, 2).mean(axis=0), atol=1e-5)


def test_residential_scenes_have_vegetation_gaps_and_keep_every_primitive_type():
    from depthcli.synth.materials import FACADE, FOLIAGE, HEDGE
    from depthcli.synth.scene import make_scene
    res = make_scene(np.random.default_rng(7), 4, residential=True)
    city = make_scene(np.random.default_rng(7), 4, residential=False)
    assert res.extras["residential"] and not city.extras["residential"]
    n_box = len(res.geometry.box_lo)
    veg = np.isin(res.material, (FOLIAGE, HEDGE)).sum()
    assert veg > 2 * np.isin(city.material, (FOLIAGE, HEDGE)).sum() and veg > 40
    assert (res.material[n_box + len(res.geometry.cyl):] == FOLIAGE).sum() > 30  # bushes and tree masses are ellipsoids
    # tree masses come down low: some canopy ellipsoids reach below 1.5 m
    low = (res.geometry.ell_c[:, 2] - res.geometry.ell_r[:, 2]) < 1.5
    assert low.sum() > 5
    # front-row houses on the left stand 3-10 m back with gaps between them
    facades = np.nonzero(res.material[:n_box] == FACADE)[0]
    lo, hi = res.geometry.box_lo[facades], res.geometry.box_hi[facades]
    walls = (lo[:, 1] > 0) & (lo[:, 2] == 0)
    near = walls & (lo[:, 1] < res.road_half_width_m + 20)
    assert near.sum() >= 3
    x0 = np.sort(lo[near, 0])
    order = np.argsort(lo[near, 0])
    gaps = x0[1:] - hi[near, 0][order][:-1]
    assert (gaps > 2.0).mean() > 0.8


def test_the_lidar_hits_the_new_vegetation():
    from depthcli.synth import lidar, pipeline
    from depthcli.synth.materials import FOLIAGE, HEDGE
    settings = pipeline.Settings("unused", 1, 1, 3, 621, 188, "kitti", ())
    for index in range(6):
        scene = pipeline.get_scene(settings, pipeline.KITTI, index)
        if scene.extras["residential"]:
            break
    frame = pipeline._Frame(settings, pipeline.KITTI, index, 0)
    sweep = lidar.scan(lidar.make_lidar(np.random.default_rng(0)), frame.pose, frame.geometry,
                       lambda prim: np.full(len(prim), 0.5), lambda prim: np.zeros(len(prim)), np.random.default_rng(1))
    hit = sweep.prim[sweep.prim >= 0]
    assert np.isin(scene.material[hit], (FOLIAGE, HEDGE)).sum() > 100
