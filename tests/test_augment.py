"""Training augmentations: shapes, determinism, and that LiDAR changes only remove or jitter returns."""

from __future__ import annotations

import numpy as np

from depthcli import augment


def test_camera_keeps_layout_and_is_deterministic():
    rgb = np.random.default_rng(0).integers(0, 256, (48, 80, 3), dtype=np.uint8)
    outs = [augment.camera(rgb, np.random.default_rng(7)) for _ in range(2)]
    assert outs[0].shape == rgb.shape and outs[0].dtype == np.uint8
    np.testing.assert_array_equal(outs[0], outs[1])
    changed = [not np.array_equal(augment.camera(rgb, np.random.default_rng(s)), rgb) for s in range(10)]
    assert sum(changed) >= 8


def test_lidar_only_removes_and_jitters_returns():
    rng = np.random.default_rng(1)
    sparse = np.where(rng.random((64, 128)) < 0.08, rng.uniform(2, 70, (64, 128)), 0).astype(np.float32)
    densities = []
    for seed in range(30):
        out = augment.lidar(sparse, np.random.default_rng(seed))
        assert out.shape == sparse.shape and np.all(out[sparse == 0] == 0) and np.all(out >= 0)
        kept = out > 0
        assert np.all(np.abs(out[kept] - sparse[kept]) < 0.5)
        densities.append(kept.mean())
    assert min(densities) < 0.8 * (sparse > 0).mean() and max(densities) == (sparse > 0).mean()


def test_box_blur_is_a_mean_filter():
    row = np.array([[0, 0, 3, 0, 0]], np.float32)
    np.testing.assert_allclose(augment._box_blur_rows(row, 1, axis=1), [[0, 1, 1, 1, 0]])
