"""Selection rules and per-view measurements on hand-made cases with known answers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from supnerf_bench.curation.masks_index import _label_from_pred_instance
from supnerf_bench.curation.recipe import RECIPE_DIR, RULE_ORDER, default_recipe, load_recipe
from supnerf_bench.curation.rules import ViewMeasurements, first_failed_rule
from supnerf_bench.curation.views import (
    ImageMasks,
    ObjectView,
    measure_view,
    occupancy_crop,
    points_in_box,
    square_crop_box,
)

PASSING = ViewMeasurements(
    category_ok=True,
    daytime_ok=True,
    fully_in_image=True,
    truncation=None,  # no truncation recorded (nuScenes): the truncation twin sets one
    occlusion=0,
    mask_matched=True,
    roi_pixels=3000.0,
    mask_iou=0.8,
    mask_fill=0.6,
    distance=20.0,
    depth=19.0,
    lidar_in_mask=12,
)

# For each rule: the twin that differs from PASSING only in that rule's quantity.
TWINS = {
    "category": {"category_ok": False},
    "daytime": {"daytime_ok": False},
    "fully_in_image": {"fully_in_image": False},
    "truncation": {"truncation": 0.6},
    "occlusion": {"occlusion": 3},
    "mask_matched": {"mask_matched": False},
    "roi_pixels": {"roi_pixels": 2499.0},
    "mask_iou": {"mask_iou": 0.49},
    "mask_fill": {"mask_fill": 0.49},
    "distance": {"distance": 40.01},
    "lidar_in_mask": {"lidar_in_mask": 4},
}


@pytest.mark.parametrize("rule", RULE_ORDER)
def test_each_rule_keeps_one_twin_and_drops_the_other(rule):
    recipe = dataclasses.replace(default_recipe("nuscenes"), max_occlusion=2, max_truncation=0.5)
    assert first_failed_rule(PASSING, recipe) is None
    assert first_failed_rule(dataclasses.replace(PASSING, **TWINS[rule]), recipe) == rule


def test_thresholds_at_the_edge_follow_the_release_and_the_paper():
    release = default_recipe("nuscenes")
    edge = dataclasses.replace(PASSING, roi_pixels=2500.0, mask_iou=0.5, mask_fill=0.5, distance=40.0, lidar_in_mask=5)
    # The release keeps mask pixels > 2500: 2500 exactly is dropped, 2501 kept; the other
    # thresholds are inclusive.
    assert first_failed_rule(edge, release) == "roi_pixels"
    assert first_failed_rule(dataclasses.replace(edge, roi_pixels=2501.0), release) is None
    # The paper's "no less than 2500 pixels" keeps 2500.
    paper = load_recipe(RECIPE_DIR / "nuscenes-paper.yaml")
    assert first_failed_rule(edge, paper) is None


def test_waymo_fill_upper_bound_is_exclusive():
    recipe = default_recipe("waymo")
    ok = dataclasses.replace(PASSING, mask_fill=0.6999, lidar_in_mask=10)
    assert first_failed_rule(ok, recipe) is None
    assert first_failed_rule(dataclasses.replace(ok, mask_fill=0.7), recipe) == "mask_fill"


def test_recipe_rejects_unknown_readings(tmp_path):
    path = tmp_path / "r.yaml"
    path.write_text("dataset: nuscenes\ncategories: [vehicle.car]\nroi_measure: box\n")
    with pytest.raises(ValueError, match=r"r\.yaml: .*roi_measure must be one of"):
        load_recipe(path)


def test_detector_box_is_used_where_the_source_has_one():
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    view = _view(K, [0.0, 0.0, 10.0], [2.0, 6.0, 4.0])
    masks = np.zeros((1, 100, 100), dtype=bool)
    masks[0, 30:70, 20:80] = True  # 60 x 40 = 2400 pixels
    lidar = np.array([[x, 0.0, 10.0] for x in (-1.0, 0.0, 1.0)])
    recipe = dataclasses.replace(default_recipe("nuscenes"), lidar_bottom_crop=0.0)
    det = np.array([[18.0, 28.0, 82.0, 72.0]])  # 64 x 44: 2 px out on every side
    with_box = ImageMasks(labels=["car"], scores=np.array([0.9]), masks=masks, boxes=det)
    meas, extra = measure_view(view, with_box, lidar, recipe)
    assert extra["box2d_mask"].tolist() == det[0].tolist() and meas.roi_pixels == 2400
    assert meas.mask_fill == pytest.approx(2400 / (64 * 44))
    # No box in the source (NaN row), or the paper's "mask outbox": the mask's extent.
    no_box = ImageMasks(labels=["car"], scores=np.array([0.9]), masks=masks, boxes=np.full((1, 4), np.nan))
    for im, r in ((no_box, recipe), (with_box, dataclasses.replace(recipe, mask_box="extent"))):
        meas, extra = measure_view(view, im, lidar, r)
        assert extra["box2d_mask"].tolist() == [20.0, 30.0, 80.0, 70.0] and meas.mask_fill == 1.0
    # The paper's ROI reading is the box's area.
    meas, _ = measure_view(view, with_box, lidar, dataclasses.replace(recipe, roi_measure="box_area"))
    assert meas.roi_pixels == 64 * 44
    # No score cut when the recipe says none.
    low = ImageMasks(labels=["car"], scores=np.array([0.2]), masks=masks, boxes=det)
    assert measure_view(view, low, lidar, recipe)[1]["target"] is None
    assert measure_view(view, low, lidar, dataclasses.replace(recipe, min_mask_score=None))[1]["target"] == 0


def test_switched_off_rule_keeps_everything():
    recipe = dataclasses.replace(default_recipe("nuscenes"), min_lidar_in_mask=None, max_distance=None)
    far = dataclasses.replace(PASSING, lidar_in_mask=0, distance=90.0)
    assert first_failed_rule(far, recipe) is None


def test_recipe_file_rejects_unknown_keys(tmp_path):
    path = tmp_path / "r.yaml"
    path.write_text("dataset: nuscenes\ncategories: [vehicle.car]\nmin_mask_pixels: 3\n")
    with pytest.raises(ValueError, match=r"r\.yaml: unknown recipe keys \['min_mask_pixels'\]"):
        load_recipe(path)


def test_points_in_box_removes_the_bottom_tenth():
    # Identity pose: the box frame is the camera frame; a 2 m tall box spans z in [-1, 1] (its "up" axis).
    wlh = np.array([2.0, 4.0, 2.0])
    pts = np.array([[0.0, 0.0, -0.85], [0.0, 0.0, -0.75], [1.9, 0.0, 0.0], [2.1, 0.0, 0.0], [0.0, 0.0, 1.0]])
    inside = points_in_box(pts, np.eye(3), np.zeros(3), wlh, bottom_crop=0.1)
    # -0.85 is in the bottom 10 % (below -1 + 0.2 = -0.8); x = 2.1 is beyond l/2 = 2.
    assert inside.tolist() == [False, True, True, False, True]


def _view(K, T, wlh):
    # Object x (length) along camera x, object z (up) against camera y (down), object y towards camera z.
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    return ObjectView(
        object_id="o",
        instance_id="i",
        ann_token=None,
        frame_id="f",
        camera="c",
        image_path="x.jpg",
        image_hw=(100, 100),
        K=K,
        R_o2c=R,
        T_o2c=np.asarray(T, float),
        wlh=np.asarray(wlh, float),
        category_ok=True,
        daytime_ok=True,
        fully_in_image=True,
    )


def test_target_mask_is_the_one_with_most_lidar_points_in_the_box():
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    view = _view(K, [0.0, 0.0, 10.0], [2.0, 6.0, 4.0])  # box spans x in [-3, 3], y in [-2, 2] at z ~ 10
    masks = np.zeros((2, 100, 100), dtype=bool)
    masks[0, 20:80, 20:50] = True  # left half of the car
    masks[1, 20:80, 50:80] = True  # right half
    # Points at z = 10: u = 50 + 10 x, v = 50 + 10 y. 3 on the left, 7 on the right, 2 outside the box.
    left = [[-1.5, 0.0, 10.0], [-1.0, 0.5, 10.0], [-2.0, -0.5, 10.0]]
    right = [[x, 0.0, 10.0] for x in (0.5, 1.0, 1.5, 2.0, 2.5)] + [[1.0, 1.0, 10.0], [1.0, -1.0, 10.0]]
    outside = [[-1.0, 0.0, 20.0], [1.0, 0.0, 2.0]]
    lidar = np.array(left + right + outside)
    im = ImageMasks(labels=["car", "car"], scores=np.array([0.9, 0.8]), masks=masks)
    recipe = dataclasses.replace(default_recipe("nuscenes"), lidar_bottom_crop=0.0)
    meas, extra = measure_view(view, im, lidar, recipe)
    assert extra["target"] == 1 and meas.lidar_in_mask == 7
    assert extra["box2d_mask"].tolist() == [50.0, 20.0, 80.0, 80.0]
    # GT box: corners at x = +-3, y = +-2 (camera), z = 10 +- 1 -> u in [20, 80], v in [30, 70] at
    # the near face (z = 9: u = 50 +- 33.3) ... the extent is set by the near face.
    np.testing.assert_allclose(extra["box2d_gt"], [50 - 300 / 9, 50 - 200 / 9, 50 + 300 / 9, 50 + 200 / 9])
    assert meas.roi_pixels == 30 * 60 and meas.mask_fill == 1.0
    assert np.allclose(extra["lidar_uvz"][:, 2], 10.0) and len(extra["lidar_uvz"]) == 7
    # A carrot is not a car: labels are parsed as whole words.
    im2 = ImageMasks(labels=["carrot", "car"], scores=np.array([0.9, 0.8]), masks=masks)
    _, extra2 = measure_view(view, im2, lidar, recipe)
    assert extra2["target"] == 1
    assert _label_from_pred_instance("carrot 61%", 51) == "carrot"
    assert _label_from_pred_instance("car 97%", 2) == "car"


def test_occupancy_crop_marks_other_instances_and_the_outside_unknown():
    masks = np.zeros((3, 4, 4), dtype=bool)
    masks[0, 0, :] = True
    masks[1, 1, :] = True
    masks[2, 1:3, 0] = True  # overlaps the target at (1, 0): the target wins there
    occ = occupancy_crop(ImageMasks(["car"] * 3, np.ones(3), masks), 1, np.array([0, 0, 4, 4]))
    assert occ.tolist() == [[2, 2, 2, 2], [1, 1, 1, 1], [2, 0, 0, 0], [0, 0, 0, 0]]
    # A crop reaching one pixel past the top-left corner: that row and column are outside (2).
    occ = occupancy_crop(ImageMasks(["car"] * 3, np.ones(3), list(masks)), 1, np.array([-1, -1, 2, 2]))
    assert occ.tolist() == [[2, 2, 2], [2, 2, 2], [2, 1, 1]]
    # Column-major masks (a decoded RLE's order) give the same crop.
    fortran = [np.asfortranarray(m) for m in masks]
    crop = np.array([-1, 0, 3, 4])
    assert np.array_equal(
        occupancy_crop(ImageMasks(["car"] * 3, np.ones(3), fortran), 1, crop),
        occupancy_crop(ImageMasks(["car"] * 3, np.ones(3), masks), 1, crop),
    )
    # A crop wholly outside the image is all unknown.
    assert (occupancy_crop(ImageMasks(["car"] * 3, np.ones(3), masks), 1, np.array([5, 5, 7, 7])) == 2).all()


def test_square_crop_is_centred_with_margin():
    assert square_crop_box(np.array([10.0, 20.0, 30.0, 60.0]), margin=5).tolist() == [-5, 15, 45, 65]
