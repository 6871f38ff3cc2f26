"""The classical fills DG builds on: known values, what they keep, what they ignore."""

from __future__ import annotations

import torch

def test_pyramid_fill_keeps_measurements_fills_everything_and_ignores_density():
    from depthcli.fills import pyramid_fill

    sparse = torch.zeros(1, 1, 16, 16)
    sparse[0, 0, 2, 3], sparse[0, 0, 12, 10] = 10.0, 30.0
    fill, level = pyramid_fill(sparse, 4)
    assert fill[0, 0, 2, 3] == 10.0 and fill[0, 0, 12, 10] == 30.0 and level[0, 0, 2, 3] == 0
    assert (fill > 0).all() and ((fill >= 10.0 - 1e-5) & (fill <= 30.0 + 1e-5)).all()  # an average of the returns
    assert level[0, 0, 7, 7] > level[0, 0, 2, 2] > 0  # farther from a return -> coarser level
    # a constant scene gives the same fill at any density
    for density in (0.02, 0.3, 1.0):
        mask = torch.rand(1, 1, 32, 32, generator=torch.Generator().manual_seed(1)) < density
        mask[0, 0, 0, 0] = True
        const = torch.where(mask, torch.tensor(7.0), torch.tensor(0.0))
        torch.testing.assert_close(pyramid_fill(const, 5)[0], torch.full((1, 1, 32, 32), 7.0))
    empty_fill, empty_level = pyramid_fill(torch.zeros(1, 1, 8, 8), 3)
    assert (empty_fill == 0).all() and (empty_level == 1).all()

def test_scan_top_is_the_top_return_of_each_column_or_its_neighbours():
    from depthcli.fills import scan_top

    sparse = torch.zeros(1, 1, 8, 40)
    sparse[0, 0, 5, 2], sparse[0, 0, 6, 4], sparse[0, 0, 3, 30] = 10.0, 12.0, 20.0
    top = scan_top(sparse, 4)[0, 0, 0]
    assert (top[:7] == 5).all() and (top[7:9] == 6).all()  # columns 0..6 reach row 5 (column 2), 7..8 only row 6
    assert (top[26:35] == 3).all() and (top[10:26] == 8).all()  # no return within 4 columns: H
    assert (scan_top(torch.rand(1, 1, 8, 40) + 1, 4) == 0).all()  # a dense input (SG's output): from row 0
    deep = torch.zeros(1, 1, 384, 16)
    deep[0, 0, 301, 3] = 5.0
    assert (scan_top(deep.bfloat16(), 4)[0, 0, 0, :8] == 301).all()  # exact rows under bf16 too (301 is no bf16 number)

def test_carry_up_repeats_the_top_row_or_continues_it_smoothly_above_the_scan():
    from depthcli.fills import ABOVE_TOP_WIDEST, carry_up

    sparse = torch.zeros(1, 1, 80, 200)
    sparse[0, 0, 60, :] = 1.0  # one ring at row 60 across the frame: every column's top
    depth = torch.full((1, 1, 80, 200), 3.0)
    depth[..., :100] = 10.0  # below and on the top row: 10 m left of column 100, 40 m right of it
    depth[..., 100:] = 40.0
    depth[..., 70:, :] = 5.0
    fallback = torch.full_like(depth, 99.0)
    streak = carry_up(depth, sparse, fallback, 4)
    smooth = carry_up(depth, sparse, fallback, 4, widen=0.5)
    torch.testing.assert_close(smooth[..., 60:, :], depth[..., 60:, :], rtol=0, atol=0)  # the scan itself untouched
    assert (streak[0, 0, :60, :100] == 10.0).all() and (streak[0, 0, :60, 100:] == 40.0).all()  # a step up to row 0
    row_10, row_59 = smooth[0, 0, 10], smooth[0, 0, 59]  # 50 rows above the top: 25 columns either side
    torch.testing.assert_close(row_59[[99, 100]], torch.tensor([10.0, 40.0]))  # just above the top: its own column
    torch.testing.assert_close(row_10[[60, 140]], torch.tensor([10.0, 40.0]))  # out of the window's reach: unchanged
    assert (row_10[80:120].diff() > 0).all()  # across the step: a ramp, not a jump
    torch.testing.assert_close(row_10[100], torch.tensor((10.0 ** 25 * 40.0 ** 26) ** (1 / 51)))  # geometric mean
    wide = carry_up(depth, sparse, fallback, 4, widen=2.0)[0, 0]  # 32 rows above the top and more: the widest
    assert ABOVE_TOP_WIDEST == 64 and (wide[:29] == wide[28]).all() and (wide[28] != wide[29]).any()
    # a column without a return within reach takes the fallback, smoothed or not
    gap = sparse.clone()
    gap[0, 0, 60, 150:] = 0
    for widen in (0.0, 0.5):
        assert (carry_up(depth, gap, fallback, 4, widen=widen)[0, 0, :, 160:] == 99.0).all()
    # a dense input (SG's answer) has its top at row 0: nothing is carried
    dense = torch.rand(1, 1, 16, 40) + 1
    torch.testing.assert_close(carry_up(dense, dense, fallback[..., :16, :40], 4, widen=0.5), dense, rtol=0, atol=0)


def test_a_fill_dg_continues_above_the_scan_as_its_config_says():
    import dataclasses

    import pytest

    from depthcli.config import PRESETS, ModelConfig
    from depthcli.models import DepthModel

    sparse = torch.zeros(1, 1, 64, 96)
    sparse[0, 0, 40::4, ::3] = torch.linspace(5, 30, 32)  # a scan whose top ring is row 40, depth rising left to right
    answers = {}
    for widen in (0.0, 1.0):
        torch.manual_seed(0)
        config = dataclasses.replace(PRESETS["tiny"], dg_input="snap", dg_above_widen=widen)
        answers[widen] = DepthModel(config).eval().dg(sparse).detach()
    streak, smooth = answers[0.0][0, 0], answers[1.0][0, 0]
    torch.testing.assert_close(smooth[40:], streak[40:], rtol=0, atol=0)  # on and below the top ring: the same
    assert (streak[:40] == streak[40]).all()  # the top row repeated upwards
    assert not torch.equal(smooth[:40], streak[:40])  # a mean of the top row within reach, between its extremes
    assert (smooth[:40] >= streak[40].min() - 1e-4).all() and (smooth[:40] <= streak[40].max() + 1e-4).all()
    for bad in (-0.5, 9.0):
        with pytest.raises(ValueError, match="dg_above_widen"):
            ModelConfig(dg_above_widen=bad)


def test_line_channels_are_the_fills_along_each_axis_and_their_spans():
    from depthcli.fills import SPAN_SCALE_PX, line_channels

    sparse = torch.zeros(1, 1, 16, 16)
    sparse[0, 0, 4, 2], sparse[0, 0, 4, 10] = 10.0, 26.0  # two returns on row 4, 8 pixels apart
    sparse[0, 0, 12, 10] = 6.0  # column 10 holds 26 m (row 4) and 6 m (row 12)
    fallback = torch.full_like(sparse, 50.0)
    depths, spans = line_channels(sparse, fallback)
    row, row_nearest, column, column_nearest = depths[0]
    row_span, column_span = spans[0]
    assert depths.shape == (1, 4, 16, 16) and spans.shape == (1, 2, 16, 16)
    assert torch.isclose(row[4, 4], torch.tensor(14.0)) and row_nearest[4, 5] == 10.0 and row_nearest[4, 7] == 26.0
    assert torch.isclose(column[8, 10], torch.tensor(16.0)) and column_nearest[10, 10] == 6.0
    assert row[4, 10] == 26.0 and column[12, 10] == 6.0  # a return keeps its depth
    assert row[0, 0] == 50.0 and column[8, 3] == 50.0  # out of reach: the fallback
    assert torch.isclose(row_span[4, 5], torch.log1p(torch.tensor(8.0)) / torch.log1p(torch.tensor(SPAN_SCALE_PX)))
    assert row_span[4, 2] == 0 and row_span[5, 5] == 0 and column_span[8, 3] == 0
    assert torch.isclose(column_span[8, 10], row_span[4, 5])  # 26 m and 6 m are 8 rows apart


def test_row_bracket_takes_the_row_fill_only_between_close_returns_that_agree():
    from depthcli.fills import row_bracket

    sparse = torch.zeros(1, 1, 3, 48)
    sparse[0, 0, 0, 2], sparse[0, 0, 0, 6] = 10.0, 10.8  # 4 px apart, 8 % apart: bracketed
    sparse[0, 0, 1, 2], sparse[0, 0, 1, 6] = 10.0, 12.0  # 20 % apart: an edge, not bracketed
    sparse[0, 0, 2, 2], sparse[0, 0, 2, 40] = 10.0, 10.0  # 38 px apart: too far
    dense = torch.full_like(sparse, 50.0)
    out = row_bracket(sparse, dense)
    torch.testing.assert_close(out[0, 0, 0, 3:6], torch.tensor([10.2, 10.4, 10.6]))
    assert (out[0, 0, 0, :2] == 50).all() and (out[0, 0, 0, 7:] == 50).all()  # outside the two returns
    assert (out[0, 0, 1:, 3:] == 50).all()
    assert (out[sparse > 0] == 50).all()  # returns keep dense's value (keep_input decides them)
    assert (row_bracket(sparse, dense, max_span_px=38)[0, 0, 2, 3:40] == 10).all()
    assert (row_bracket(sparse, dense, max_disagreement=0.25)[0, 0, 1, 3:6] > 10).all()


def test_row_bracket_takes_lines_one_pixel_long():
    from depthcli.fills import row_bracket

    for shape in ((1, 1), (5, 1), (1, 4)):
        sparse = torch.zeros(1, 1, *shape)
        sparse.view(-1)[0] = 3.0
        dense = torch.full_like(sparse, 5.0)
        out = row_bracket(sparse, dense)
        assert out.shape == dense.shape and torch.equal(out, dense)  # no pixel lies between two returns


def test_row_reach_takes_agreeing_returns_of_the_row_even_on_one_side():
    from depthcli.fills import REACH_PX, row_reach

    assert REACH_PX == 4  # the figures below are for the default reach
    sparse = torch.zeros(1, 1, 3, 40)
    sparse[0, 0, 0, 10], sparse[0, 0, 0, 11] = 10.0, 10.5  # within 5 %: they agree
    sparse[0, 0, 1, 5], sparse[0, 0, 1, 8] = 10.0, 15.0  # an edge: they disagree
    dense = torch.full_like(sparse, 50.0)
    out = row_reach(sparse, dense)
    torch.testing.assert_close(out[0, 0, 0, 12], torch.tensor((10.5 + 10.0 / 4) / 1.25))  # weights 1 / distance**2
    torch.testing.assert_close(out[0, 0, 0, 15], torch.tensor(10.5))  # 4 px from the nearer return, 5 from the other
    assert out[0, 0, 0, 16] == 50.0 and out[0, 0, 0, 5] == 50.0 and out[0, 0, 0, 7] < 50.0  # out of reach; both
    assert (out[0, 0, 1, 4:10] == 50.0).all()  # every pixel that sees both returns of row 1
    torch.testing.assert_close(out[0, 0, 1, 1:4], torch.full((3,), 10.0))  # only the 10 m return within 4 px
    torch.testing.assert_close(out[0, 0, 1, 10:13], torch.full((3,), 15.0))  # only the 15 m one
    assert out[0, 0, 1, 0] == 50.0 and out[0, 0, 1, 13] == 50.0
    assert (out[0, 0, 2] == 50.0).all() and (out[sparse > 0] == 50.0).all()  # no returns; the returns themselves
    assert row_reach(sparse, dense, reach_px=2)[0, 0, 0, 14] == 50.0
    torch.testing.assert_close(row_reach(sparse, dense, max_disagreement=0.6)[0, 0, 1, 6], torch.tensor(11.0))


def test_column_bracket_holds_the_answer_between_the_scan_lines_above_and_below():
    from depthcli.fills import COLUMN_BRACKET_ROWS, column_bracket

    assert COLUMN_BRACKET_ROWS == 16  # the reach below is for the default
    sparse = torch.zeros(1, 1, 44, 12)
    sparse[0, 0, 2, 1], sparse[0, 0, 6, 1] = 10.0, 30.0  # column 1: an edge (they disagree)
    sparse[0, 0, 2, 5], sparse[0, 0, 6, 6] = 10.0, 10.5  # columns 5 / 6: one surface, one column apart
    sparse[0, 0, 2, 9], sparse[0, 0, 40, 9] = 20.0, 20.0  # column 9: 38 rows apart, > 2 x 16
    dense = torch.full_like(sparse, 50.0)
    dense[0, 0, 4, 1] = 20.0
    out = column_bracket(sparse, dense)
    assert out[0, 0, 4, 1] == 20.0  # inside the range of the two: as it was
    assert (out[0, 0, 3:6, 0] == 30.0).all() and out[0, 0, 3, 1] == 30.0  # 50 m, farther than both: held at 30
    low = torch.zeros_like(dense)
    assert (column_bracket(sparse, low)[0, 0, 3:6, 1] == 10.0).all()  # nearer than both: held at 10
    # one surface: the line fill by row distance (above 10 m, 4 rows apart; below 10.5 m), a column off included
    torch.testing.assert_close(out[0, 0, 3:6, 5], torch.tensor([10.125, 10.25, 10.375]))
    torch.testing.assert_close(out[0, 0, 3, 6], torch.tensor(10.125))  # sees both within its 3 columns
    assert out[0, 0, 3, 7] == 50.0 and out[0, 0, 3, 4] == 50.0  # each sees one side only
    assert (out[0, 0, 3:6, 3] == 50.0).all()  # two columns from every return: nothing above or below
    assert (out[0, 0, :, 9] == 50.0).all()  # no pixel has both lines within 16 rows
    assert (out[0, 0, :2] == 50.0).all() and (out[0, 0, 41:] == 50.0).all()  # above and below every line
    assert (out[sparse > 0] == 50.0).all()  # the returns keep dense's value (complete puts them back)
    assert column_bracket(sparse, dense, rows=30)[0, 0, 21, 9] == 20.0
    # a per-map reach within one longer look: the same as looking that far
    two, reach = torch.cat([sparse, sparse]), torch.tensor([16.0, 30.0]).view(2, 1, 1, 1)
    both = column_bracket(two, torch.cat([dense, dense]), rows=30, reach=reach)
    assert torch.equal(both[:1], out) and torch.equal(both[1:], column_bracket(sparse, dense, rows=30))
    torch.testing.assert_close(column_bracket(sparse, dense, agreement=0.0)[0, 0, 4, 5], torch.tensor(10.5))


def test_nearest_return_is_as_near_as_an_exact_distance_transform():
    import numpy as np
    from scipy.ndimage import distance_transform_edt

    from depthcli.fills import nearest_return

    rng = np.random.default_rng(3)
    for share, shape in ((0.2, (40, 70)), (0.01, (33, 90)), (0.0005, (64, 64))):
        returns = rng.random(shape) < share
        returns[0, 0] = True
        ids = np.zeros(shape, dtype=np.float32)
        ids[returns] = np.arange(1, returns.sum() + 1)  # each return's depth names it
        got = nearest_return(torch.from_numpy(ids)[None, None])[0, 0].numpy().astype(np.int64)
        ys, xs = np.nonzero(returns)  # in id order
        rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
        distance = (ys[got - 1] - rows) ** 2 + (xs[got - 1] - cols) ** 2
        np.testing.assert_allclose(distance, distance_transform_edt(~returns) ** 2, atol=1e-6)
    assert (nearest_return(torch.zeros(1, 1, 5, 7)) == 0).all()


def test_line_blend_weights_each_line_by_how_close_its_returns_are():
    from depthcli.fills import line_blend

    sparse = torch.zeros(1, 1, 9, 9)
    sparse[0, 0, 4, 3], sparse[0, 0, 4, 5] = 10.0, 12.0  # the row: 2 px apart, 11 m at (4, 4)
    sparse[0, 0, 0, 4], sparse[0, 0, 8, 4] = 20.0, 20.0  # the column: 8 px apart, 20 m
    out = line_blend(sparse, torch.full_like(sparse, -1.0))
    torch.testing.assert_close(out[0, 0, 4, 4], torch.tensor((11.0 / 2 + 20.0 / 8) / (1 / 2 + 1 / 8)))
    assert out[0, 0, 2, 4] == 20.0 and out[0, 0, 4, 3] == 10.0  # the column alone; a return
    assert out[0, 0, 1, 1] == -1.0  # neither line reaches: the fallback


def test_median_fill_takes_the_middle_answer_and_leaves_returns_to_dense():
    from depthcli.fills import median_fill, median_of_three

    a, b, c = torch.tensor([1.0, 5.0, 3.0]), torch.tensor([2.0, 4.0, 9.0]), torch.tensor([3.0, 1.0, 6.0])
    assert median_of_three(a, b, c).tolist() == [2.0, 4.0, 6.0]
    sparse = torch.zeros(1, 1, 1, 9)
    sparse[0, 0, 0, 0], sparse[0, 0, 0, 8] = 10.0, 30.0
    dense = torch.full_like(sparse, 50.0)
    out = median_fill(sparse, dense)[0, 0, 0]
    assert out[0] == 50.0 and out[8] == 50.0  # returns: dense's value (keep_input decides them)
    # near the 10 m return the row fill lies between it and dense's 50 m; near the 30 m one the return does
    torch.testing.assert_close(out[1:4], torch.tensor([12.5, 15.0, 17.5]))
    torch.testing.assert_close(out[5:8], torch.full((3,), 30.0))
