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


def _smooth_image(seed: int, shape=(64, 96)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:shape[0], 0:shape[1]]
    base = rng.uniform(40, 200, 3) + rng.uniform(-1, 1, 3) * (x[..., None] / shape[1]) * 50
    edges = np.where(x[..., None] > shape[1] // 2, 30.0, 0.0)  # a vertical edge: geometry to keep
    return np.clip(base + edges + rng.normal(0, 3, shape + (3,)), 0, 255).astype(np.uint8)


def test_fourier_style_swaps_the_mean_colour_and_keeps_the_edges():
    rgb, style = _smooth_image(0), _smooth_image(1)
    out = augment.fourier_style(rgb, style, beta=0.0)  # DC term only: the mean colour
    assert out.shape == rgb.shape and out.dtype == np.uint8
    np.testing.assert_allclose(out.reshape(-1, 3).mean(0), style.reshape(-1, 3).mean(0), atol=1.5)
    step = lambda image: image[:, 50:, :].mean() - image[:, :46, :].mean()  # noqa: E731
    assert abs(step(out) - step(rgb)) < 6.0  # the edge survives, whatever the style's contrast
    np.testing.assert_array_equal(augment.fourier_style(rgb, rgb, beta=0.05), rgb)  # own amplitude: identity
    wider = augment.fourier_style(rgb, style, beta=0.1)
    assert not np.array_equal(wider, out)


def test_fourier_style_refuses_different_shapes():
    import pytest

    with pytest.raises(ValueError, match="differ in shape"):
        augment.fourier_style(_smooth_image(0), _smooth_image(1, (32, 96)), beta=0.01)


def test_style_photos_give_deterministic_crops_and_bad_folders_one_line(tmp_path):
    import cv2
    import pytest

    from depthcli.errors import DataError

    for i in range(3):
        cv2.imwrite(str(tmp_path / f"p{i}.jpg"), _smooth_image(i, (120, 300)))
    (tmp_path / "notes.txt").write_text("not a photo")
    photos = augment.StylePhotos(tmp_path)
    assert len(photos) == 3
    crops = [photos.crop((32, 64), np.random.default_rng(5)) for _ in range(2)]
    assert crops[0].shape == (32, 64, 3) and crops[0].dtype == np.uint8
    np.testing.assert_array_equal(crops[0], crops[1])
    styled = augment.real_style(_smooth_image(9), photos, np.random.default_rng(3))
    assert styled.shape == (64, 96, 3)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no PNG or JPEG"):
        augment.StylePhotos(tmp_path / "empty")
    with pytest.raises(DataError, match="not found"):
        augment.StylePhotos(tmp_path / "missing")


def test_photo_detail_adds_fine_texture_and_keeps_the_colours(tmp_path):
    import cv2

    for i in range(2):
        cv2.imwrite(str(tmp_path / f"p{i}.png"), np.random.default_rng(i).integers(0, 256, (80, 200, 3), dtype=np.uint8))
    photos = augment.StylePhotos(tmp_path)
    flat = np.full((64, 96, 3), (120, 90, 60), dtype=np.uint8)
    out = augment.photo_detail(flat, photos, np.random.default_rng(4))
    assert out.shape == flat.shape and out.dtype == np.uint8
    assert out.astype(float).std(axis=(0, 1)).min() > 2.0  # texture where there was none
    np.testing.assert_allclose(out.reshape(-1, 3).mean(0), (120, 90, 60), atol=3.0)  # colours kept on average
    np.testing.assert_array_equal(out, augment.photo_detail(flat, photos, np.random.default_rng(4)))
