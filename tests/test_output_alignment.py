"""Output-level adversarial alignment (``w_output_adv``): D_O on estimated depth maps, real photos as target."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from depthcli.augment import StylePhotos
from depthcli.config import PRESETS
from depthcli.data import DataRoots, index_kitti_completion, index_vkitti
from depthcli.errors import DataError
from depthcli.models import OutputDiscriminator
from depthcli.sensors import KITTI_CY
from depthcli.train import TrainConfig, losses, train
from depthcli.train import data as train_data
from depthcli.weights import read_checkpoint, read_sidecar
from tests.helpers import make_kitti, make_vkitti2

CROP = (32, 64)


@pytest.fixture(scope="module")
def trees(tmp_path_factory) -> tuple[DataRoots, Path]:
    root = tmp_path_factory.mktemp("trees")
    make_kitti(root / "kitti", root / "raw", frames=(5, 6, 7))
    make_vkitti2(root / "vk", frames=3)
    photos = root / "photos"
    photos.mkdir()
    for i in range(3):
        cv2.imwrite(str(photos / f"{i}.png"), np.random.default_rng(i).integers(0, 256, (40, 90, 3), dtype=np.uint8))
    return DataRoots(root / "kitti", root / "raw", root / "vk"), photos


def config(out: Path, photos: Path, **overrides) -> TrainConfig:
    base = dict(out=str(out), steps=4, batch_size=2, crop_hw=CROP, workers=0, device="cpu", log_every=1,
                val_every=1000, ckpt_every=2, val_frames=1, style_photos=str(photos), w_output_adv=1.0)
    base.update(overrides)
    return TrainConfig(**base)


def test_the_option_is_checked():
    with pytest.raises(DataError, match="needs --style-photos"):
        TrainConfig(out="r", w_output_adv=1.0)
    with pytest.raises(DataError, match="w_output_adv"):
        TrainConfig(out="r", w_output_adv=-1.0, style_photos="p")
    assert not TrainConfig(out="r").use_output_adv


def test_a_framed_photo_is_drawn_last_so_the_sample_is_otherwise_unchanged(trees):
    roots, photos = trees
    real, _ = index_kitti_completion(roots.kitti_root, roots.kitti_raw_root, "train")
    synthetic, _ = index_vkitti(roots.vkitti_root)
    sources = train_data.TrainSources(tuple(real), tuple(synthetic), tuple(real))
    style = StylePhotos(photos)
    for index in range(4):
        plain = train_data.draw_training_sample(sources, index, 0, CROP, 0.5, 80.0, style=style, style_prob=0.5)
        with_photo = train_data.draw_training_sample(sources, index, 0, CROP, 0.5, 80.0, style=style, style_prob=0.5,
                                                     photo=True)
        assert with_photo.keys() - plain.keys() == {"photo"}
        for key in plain:
            np.testing.assert_array_equal(plain[key], with_photo[key])
        assert with_photo["photo"].shape == (*CROP, 3) and with_photo["photo"].dtype == np.uint8


def test_framed_crops_put_the_photo_centre_on_kittis_principal_row(tmp_path):
    # a 621 x 300 photo (half KITTI's width): resized to 1242 x 600, its centre row 300 goes to row 173
    photo = np.zeros((300, 621, 3), np.uint8)
    photo[150:, :, :] = 200  # the lower half bright
    cv2.imwrite(str(tmp_path / "p.png"), photo)
    style = StylePhotos(tmp_path)
    crop = style.framed_crop((384, 128), np.random.default_rng(0))
    column = crop[:, 0, 0].astype(int)
    assert crop.shape == (384, 128, 3)
    first_bright = int(np.argmax(column > 100))
    assert abs(first_bright - round(KITTI_CY)) <= 1, first_bright
    assert (column[first_bright + 2:] > 100).all()  # rows below the photo repeat its bottom row
    # a photo of KITTI's size is a frame as it is: its own rows, top to bottom
    kitti = np.zeros((375, 1242, 3), np.uint8)
    kitti[100:, :, :] = 200
    cv2.imwrite(str(tmp_path / "p.png"), kitti)
    framed = StylePhotos(tmp_path).framed_crop((375, 1242), np.random.default_rng(1))
    assert int(np.argmax(framed[:, 600, 0] > 100)) == 100


def test_d_o_sees_the_structure_not_the_scale():
    disc = OutputDiscriminator(PRESETS["tiny"]).eval()
    depth = torch.rand(2, 1, 32, 64) * 20 + 2
    torch.testing.assert_close(disc(depth), disc(depth * 2.0))


def test_the_domain_losses_have_the_right_optimum():
    logits = torch.tensor([4.0, -4.0]).view(2, 1, 1, 1)  # D_O says: map 0 synthetic, map 1 real
    is_source = torch.tensor([1.0, 0.0])
    assert losses.domain_discriminator_loss(logits, is_source) < 0.05  # D_O is right
    assert losses.output_alignment_loss(logits, is_source) > 3.0  # SG has not fooled it on the real one
    assert losses.output_alignment_loss(-logits, is_source) < 0.05  # the real one now looks synthetic


def test_the_term_trains_d_o_and_moves_sg_not_a_frozen_dg(tmp_path, trees):
    roots, photos = trees
    start = tmp_path / "start"
    train(config(start, photos, steps=1, w_output_adv=0.0, style_photos=None), PRESETS["tiny"], roots)
    # only the output term moves SG (the other generator weights 0)
    cfg = config(tmp_path / "run", photos, steps=2, w_sg=0.0, w_dg=0.0, w_smooth=0.0, losses="l1",
                 dg_sparse_weight=0.0, lr=1e-2, weights=str(start / "final.pt"), freeze="dg")
    train(cfg, PRESETS["tiny"], roots)
    before = read_checkpoint(start / "final.pt", read_sidecar(start / "final.pt"))["model"]
    after = read_checkpoint(tmp_path / "run" / "final.pt", read_sidecar(tmp_path / "run" / "final.pt"))["model"]
    moved = {k for k in before if k.endswith("weight") and not torch.equal(before[k], after[k])}
    assert any(k.startswith("sg.") for k in moved) and not any(k.startswith("dg.") for k in moved), sorted(moved)
    ckpt = read_checkpoint(tmp_path / "run" / "ckpt.pt", None)
    assert any(k.startswith("d_o.") for k in ckpt["discriminators"])
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert all("loss_output_adv" in r and r["loss_d"] > 0 for r in log if "val" not in r)


@pytest.mark.slow
def test_resume_two_plus_two_equals_four_steps_exactly_with_d_o(tmp_path, trees):
    roots, photos = trees
    train(config(tmp_path / "four", photos), PRESETS["tiny"], roots)
    train(config(tmp_path / "split", photos, steps=2), PRESETS["tiny"], roots)
    train(config(tmp_path / "split", photos), PRESETS["tiny"], roots, resume="auto")
    a = read_checkpoint(tmp_path / "four" / "ckpt.pt", None)
    b = read_checkpoint(tmp_path / "split" / "ckpt.pt", None)
    for part in ("model", "discriminators"):
        for key in a[part]:
            assert torch.equal(a[part][key], b[part][key]), key
