"""The training's ROI jitter: re-cropped encoder inputs with known pixels, the jittered boxes' bounds,
the card's validation, and a jittered run that resumes exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from supnerf_bench.models.data import ObjectTable, masked_encoder_input
from supnerf_bench.models.methods import TrainConfig
from supnerf_bench.models.train import jittered_rois, load_checkpoint, train

from .test_models_train import tiny


def _one_row_table(crop_box: list[int], rgb: np.ndarray, occ: np.ndarray, input_size: int) -> ObjectTable:
    """An ObjectTable of one row whose decoded crops are given (no Parquet needed for the pixel tests)."""
    table = ObjectTable.__new__(ObjectTable)
    table.rows = [{"crop_box": crop_box}]
    table.input_size = input_size
    table._crops = {0: (rgb, occ)}
    return table


def _red_square_crop() -> tuple[np.ndarray, np.ndarray]:
    """A 10x10 crop: target pixels (occupancy 1) red in rows 3-6, columns 2-5; another object (2) elsewhere."""
    rgb = np.full((10, 10, 3), 90, np.uint8)
    occ = np.full((10, 10), 2, np.uint8)
    rgb[3:7, 2:6] = (255, 0, 0)
    occ[3:7, 2:6] = 1
    return rgb, occ


def test_the_stored_roi_gives_the_stored_input():
    rgb, occ = _red_square_crop()
    table = _one_row_table([100, 50, 110, 60], rgb, occ, input_size=10)
    assert np.array_equal(table.encoder_input_at(0, np.array([100, 50, 110, 60])), table.encoder_input(0))


def test_a_wider_roi_pads_with_background_and_moves_the_target():
    rgb, occ = _red_square_crop()
    # A 20-pixel ROI starting 4 pixels left of and 6 above the stored crop; the input is 20 pixels, no resize.
    table = _one_row_table([100, 50, 110, 60], rgb, occ, input_size=20)
    x = table.encoder_input_at(0, np.array([96, 44, 116, 64]))
    assert x.shape == (4, 20, 20)
    expected_fg = np.zeros((20, 20), np.float32)
    expected_fg[6 + 3 : 6 + 7, 4 + 2 : 4 + 6] = 1.0
    assert np.array_equal(x[3], expected_fg)
    assert np.array_equal(x[0], expected_fg) and not x[1].any() and not x[2].any()  # red target only


def test_a_tighter_roi_cuts_the_crop():
    rgb, occ = _red_square_crop()
    table = _one_row_table([100, 50, 110, 60], rgb, occ, input_size=4)
    # Rows 3-6 and columns 2-5 of the crop are exactly the target: a full-foreground input.
    x = table.encoder_input_at(0, np.array([102, 53, 106, 57]))
    assert np.array_equal(x[3], np.ones((4, 4), np.float32)) and np.array_equal(x[0], np.ones((4, 4), np.float32))
    assert np.array_equal(x, masked_encoder_input(rgb[3:7, 2:6], occ[3:7, 2:6], 4))


def test_an_roi_that_is_not_a_square_is_refused():
    rgb, occ = _red_square_crop()
    table = _one_row_table([100, 50, 110, 60], rgb, occ, input_size=10)
    with pytest.raises(ValueError, match="row 0: the ROI .* not a non-empty square"):
        table.encoder_input_at(0, np.array([100, 50, 112, 60]))


def test_jittered_rois_scale_the_side_and_move_the_centre_within_bounds():
    rois = np.array([[100.0, 50.0, 180.0, 130.0], [0.0, 0.0, 40.0, 40.0]])
    doubled = jittered_rois(rois, TrainConfig(roi_scale=(2.0, 2.0)), np.random.default_rng(0))
    assert np.array_equal(doubled, [[60, 10, 220, 170], [-20, -20, 60, 60]])
    cfg = TrainConfig(roi_scale=(0.9, 1.4), roi_shift=5.0)
    out = np.concatenate([jittered_rois(rois, cfg, np.random.default_rng(s)) for s in range(200)])
    side = out[:, 2] - out[:, 0]
    assert np.array_equal(side, out[:, 3] - out[:, 1]) and np.array_equal(out, np.rint(out))
    base = np.tile([80.0, 40.0], 200)
    assert (side >= np.floor(0.9 * base)).all() and (side <= np.ceil(1.4 * base)).all()
    assert side.min() < 0.95 * 40 and side.max() > 1.35 * 80  # the range is used, not one end of it
    moved = (out[:, :2] + out[:, 2:]) / 2 - np.tile([[140.0, 90.0], [20.0, 20.0]], (200, 1))
    assert np.abs(moved).max() <= 5.0 + 0.5 + 1e-9


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"roi_scale": (1.2, 1.0)}, "roi_scale"),
        ({"roi_scale": (0.0, 1.0)}, "roi_scale"),
        ({"roi_shift": -1.0}, "roi_shift"),
    ],
)
def test_a_bad_jitter_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**kwargs)


def test_a_card_list_becomes_the_tuple():
    assert TrainConfig(roi_scale=[0.9, 1.1]).roi_scale == (0.9, 1.1)


def test_jittered_training_changes_the_run_and_resumes_exactly(nuscenes_table, tmp_path):
    torch.set_num_threads(1)
    cfg = tiny("supnerf")
    cfg.train.roi_scale, cfg.train.roi_shift = (0.9, 1.4), 5.0
    quiet = {"progress": False, "log": lambda _m: None}
    train(cfg, nuscenes_table, tmp_path / "straight", steps=4, **quiet)
    train(cfg, nuscenes_table, tmp_path / "resumed", steps=2, **quiet)
    train(cfg, nuscenes_table, tmp_path / "resumed", steps=4, **quiet)
    plain = tiny("supnerf")
    train(plain, nuscenes_table, tmp_path / "plain", steps=4, **quiet)
    a, b, c = (load_checkpoint(tmp_path / n)[0].state_dict() for n in ("straight", "resumed", "plain"))
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert any(not torch.equal(a[k], c[k]) for k in a if a[k].is_floating_point())
