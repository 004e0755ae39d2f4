"""``curate`` and ``inspect`` end to end on genuine KITTI and nuScenes files, checked against their labels.

The files live beside the clone, in ``../shared/real`` (``README.md`` there): KITTI frame 000008 (six
cars) and 000000 (one pedestrian), one nuScenes v1.0-mini sample of scene-0061 (``mini_train``), and
"oracle" instance masks drawn as the visible silhouettes of the ground-truth boxes. They are read in
place, never copied into the repository (non-commercial licences); every test skips when they are absent.

What the rules keep is reasoned out from the labels (each test says how), and the geometry of each kept
row is checked against what the dataset itself records: KITTI's label 2D boxes, the nuScenes devkit's
own projection of its boxes.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from supnerf_bench.cli import main as cli_main
from supnerf_bench.curation.api import curate
from supnerf_bench.curation.recipe import default_recipe
from supnerf_bench.curation.table import read_object_table
from supnerf_bench.curation.views import box_iou
from supnerf_bench.formats.kitti import read_calib, read_labels
from supnerf_bench.geometry import box_corners, project_points, projected_box_extent

REAL_DIR = Path(__file__).resolve().parents[2] / "shared" / "real"

pytestmark = pytest.mark.skipif(
    not (REAL_DIR / "README.md").is_file(),
    reason=f"the real KITTI and nuScenes samples {REAL_DIR} are absent (they live beside the clone, in ../shared)",
)

# Projected 3D label box against KITTI's label 2D box, per kept car. The two are separate annotations
# (the 2D box is drawn around the visible pixels); ../shared/real/README.md measured IoU 0.965-0.993 on
# these labels, and the four cars kept here give 0.965-0.979. Omitting the 6 cm offset of camera 2 from
# the rect origin (K^-1 P2[:, 3]) would give 0.936-0.947, so the bound catches a frame error of that size.
KITTI_MIN_IOU = 0.96
# Our projection of a kept nuScenes row against the devkit's (Box.corners + view_points): the same box
# through two implementations, equal up to floating point.
NUSCENES_DEVKIT_MIN_IOU = 0.999
# The row's projected box against the extent of its oracle mask: the mask is the box's silhouette drawn
# on the pixel grid from mmdet3d's camera boxes, so the extents differ by the rasterisation, under a
# pixel per edge on the smaller kept car (73 x 72 px): IoU above (1 - 1.8 / 73) ** 2 ~ 0.95.
NUSCENES_MASK_MIN_IOU = 0.95


def _project(row: dict) -> np.ndarray:
    """``[4]`` extent of the row's 3D box projected with its ``K`` (the project's one projection)."""
    R = np.reshape(row["R_o2c"], (3, 3))
    corners = box_corners(np.asarray(row["wlh"]), R, np.asarray(row["T_o2c"]))
    uv, _ = project_points(corners, np.reshape(row["K"], (3, 3)))
    return projected_box_extent(uv)


def _decode(png: bytes, flags: int) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(png, np.uint8), flags)


def _quiet(_m: str) -> None:
    """A ``log`` that prints nothing."""


# --- KITTI ---------------------------------------------------------------------------------------------------


def _curate_real(out: Path, dataset: str, root: str, split: str, masks: str) -> tuple[Path, dict, list[dict]]:
    """One real dataset curated with its oracle masks: the table folder, its manifest and its rows."""
    manifest = curate(
        dataset,
        dataroot=REAL_DIR / root,
        split=split,
        masks=REAL_DIR / "masks" / masks,
        out=out,
        workers=1,
        progress=False,
        log=_quiet,
    )
    return out, manifest, read_object_table(out).to_pylist()


@pytest.fixture(scope="module")
def kitti(tmp_path_factory) -> tuple[Path, dict, list[dict]]:
    return _curate_real(tmp_path_factory.mktemp("real-kitti") / "all", "kitti", "kitti", "all", "kitti-oracle.jsonl")


def _kitti_labels() -> dict[str, list]:
    return {
        fid: read_labels(REAL_DIR / "kitti" / "training" / "label_2" / f"{fid}.txt") for fid in ("000000", "000008")
    }


def test_kitti_keeps_the_cars_the_rules_keep(kitti):
    _, manifest, rows = kitti
    recipe = default_recipe("kitti")
    labels = _kitti_labels()
    # The rules that read the labels alone: category Car, truncation 0, occlusion <= 2, centre depth > 3 m
    # and distance <= 40 m (the bottom centre's distance is within 1 m of the box centre's; the farthest
    # car is at 34 m). 000000 holds a pedestrian, 000008 four DontCare regions and six cars, two of them
    # truncated (0.88 and 0.34, at the image's left and right edges).
    by_labels = {
        f"{fid}_{k}"
        for fid, labs in labels.items()
        for k, lab in enumerate(labs)
        if lab.type in recipe.categories
        and lab.truncated <= recipe.max_truncation
        and lab.occluded <= recipe.max_occlusion
        and lab.location[2] > recipe.min_depth
        and np.linalg.norm(lab.location) <= recipe.max_distance - 1.0
    }
    assert by_labels == {"000008_1", "000008_3", "000008_4", "000008_5"}
    # The mask rules do not remove any of them: each oracle mask is the car's visible silhouette, so its
    # box is the label box to a few pixels (IoU >= 0.5) and it fills its box (>= 0.5); the smallest car
    # (000008_4, 51 x 40 px, unoccluded) still has more than 1600 mask pixels, and every car has 10 or
    # more lidar returns inside (the 33 m one fewest).
    ids = sorted(r["object_id"] for r in rows)
    assert ids == sorted(by_labels)
    views = sum(len(labs) for labs in labels.values())
    assert manifest["counts"]["views"] == views == 11
    removed = {k: v for k, v in manifest["counts"]["removed_by_rule"].items() if v}
    assert removed == {"category": 5, "truncation": 2}  # 4 DontCare + 1 Pedestrian; the two truncated cars
    for r in rows:
        assert r["mask_area"] > recipe.min_roi_pixels and r["num_lidar_in_mask"] >= recipe.min_lidar_in_mask
        assert r["mask_iou"] >= recipe.min_mask_iou and r["mask_fill"] >= recipe.min_mask_fill


def test_kitti_projected_boxes_sit_on_the_label_boxes(kitti):
    _, _, rows = kitti
    labels = _kitti_labels()
    calib = read_calib(REAL_DIR / "kitti" / "training" / "calib" / "000008.txt")
    for r in rows:
        frame, k = r["object_id"].split("_")
        label = labels[frame][int(k)]
        np.testing.assert_allclose(r["box2d_gt"], label.bbox)  # the GT 2D box is the label's
        np.testing.assert_allclose(np.reshape(r["K"], (3, 3)), calib.P2[:, :3])
        iou = box_iou(_project(r), np.asarray(label.bbox))
        assert iou > KITTI_MIN_IOU, (r["object_id"], iou)


def test_kitti_lidar_points_lie_in_the_box_and_the_mask(kitti):
    _, _, rows = kitti
    for r in rows:
        uvz = np.reshape(r["lidar_uvz"], (-1, 3))
        assert len(uvz) == r["num_lidar_in_mask"] >= 10
        h, w = r["image_hw"]
        assert (uvz[:, 0] >= 0).all() and (uvz[:, 0] < w).all() and (uvz[:, 1] >= 0).all() and (uvz[:, 1] < h).all()
        # Inside the box: the camera depth within half the box's ground diagonal of its centre's.
        half_diagonal = 0.5 * np.hypot(r["wlh"][0], r["wlh"][1])
        assert (np.abs(uvz[:, 2] - r["T_o2c"][2]) <= half_diagonal + 1e-3).all()
        # Inside the target mask: occupancy 1 at every point's pixel of the crop.
        occ = _decode(r["occ_png"], cv2.IMREAD_UNCHANGED)
        x0, y0 = r["crop_box"][:2]
        assert (occ[uvz[:, 1].astype(int) - y0, uvz[:, 0].astype(int) - x0] == 1).all()


def test_kitti_crop_past_the_image_border_is_unknown(kitti):
    _, _, rows = kitti
    # 000008_1, the nearest car (8 m), reaches the image's bottom row: its 320 px square crop runs 61 rows
    # past the 375-row image.
    row = next(r for r in rows if r["object_id"] == "000008_1")
    x0, y0, x1, y1 = row["crop_box"]
    h = row["image_hw"][0]
    assert y1 > h
    occ = _decode(row["occ_png"], cv2.IMREAD_UNCHANGED)
    rgb = _decode(row["rgb_png"], cv2.IMREAD_COLOR)
    assert (occ[h - y0 :] == 2).all() and (rgb[h - y0 :] == 0).all()
    assert (occ[: h - y0] == 1).any() and (occ[: h - y0] == 0).any()


def test_kitti_inspect_prints_the_counts_and_draws_an_object(kitti, tmp_path, capsys):
    out, _, rows = kitti
    png = tmp_path / "o.png"
    assert cli_main(["inspect", str(out), "--object", "000008_4", "--png", str(png)]) == 0
    lines = capsys.readouterr().out.splitlines()
    dist = sorted(r["distance"] for r in rows)  # 8.0, 14.5, 21.7, 34.0 m
    assert lines == [
        f"{out}: kitti split all, 4 object views of 4 instances (0 seen in 2+ views); "
        f"distance {dist[0]:.1f}-{dist[-1]:.1f} m (median {np.median(dist):.1f}); "
        "removed by rule: category 5, truncation 2; 1 shards",
        f"drew 000008_4 -> {png}",
    ]
    assert re.search(r"distance 8\.0-34\.0 m \(median 18\.1\)", lines[0])
    row = next(r for r in rows if r["object_id"] == "000008_4")
    side = row["crop_box"][2] - row["crop_box"][0]
    assert cv2.imread(str(png)).shape == (side, 3 * side, 3)  # crop, occupancy, crop with box and points


# --- nuScenes ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nuscenes(tmp_path_factory) -> tuple[Path, dict, list[dict]]:
    out = tmp_path_factory.mktemp("real-nuscenes") / "mini_train"
    return _curate_real(out, "nuscenes", "nuscenes-mini", "mini_train", "nuscenes-oracle.jsonl")


def _devkit():
    from nuscenes.nuscenes import NuScenes

    return NuScenes("v1.0-mini", str(REAL_DIR / "nuscenes-mini"), verbose=False)


def test_nuscenes_keeps_the_cars_the_rules_keep(nuscenes):
    from nuscenes.utils.geometry_utils import BoxVisibility

    _, manifest, rows = nuscenes
    recipe = default_recipe("nuscenes")
    nusc = _devkit()
    (sample,) = nusc.sample
    # From the annotations and the devkit alone: car views whose box lies wholly in the image
    # (BoxVisibility.ALL), whose centre is within 40 m of the camera, with at least 5 lidar points in the
    # whole box (the rule counts those in the mask and the box's upper 90 %, never more). The sample is
    # at 11 am (daytime). Nine car views are fully in an image; five are 71-80 m away, one at 40.05 m;
    # e17c0821 (35 m) has 4 lidar points: two views remain.
    by_labels = set()
    for channel, sd in sample["data"].items():
        if not channel.startswith("CAM"):
            continue
        _, boxes, _ = nusc.get_sample_data(sd, box_vis_level=BoxVisibility.ALL)
        for box in boxes:
            ann = nusc.get("sample_annotation", box.token)
            if (
                ann["category_name"] in recipe.categories
                and np.linalg.norm(box.center) <= recipe.max_distance
                and ann["num_lidar_pts"] >= recipe.min_lidar_in_mask
            ):
                by_labels.add(f"{box.token}_{channel}")
    assert len(by_labels) == 2
    assert sorted(r["object_id"] for r in rows) == sorted(by_labels)
    # Removals, first failed rule each: 74 views of other categories; 2 car views not wholly in their
    # image; 574a325f (80 m) in two cameras with no lidar point inside it in the image, so no mask is
    # matched; 3 views at 71-78 m with masks under 2500 px; 5fcad51c at 40.05 m; e17c0821's 3 points.
    assert manifest["counts"]["views"] == 85
    removed = {k: v for k, v in manifest["counts"]["removed_by_rule"].items() if v}
    assert removed == {
        "category": 74,
        "fully_in_image": 2,
        "mask_matched": 2,
        "roi_pixels": 3,
        "distance": 1,
        "lidar_in_mask": 1,
    }


def test_nuscenes_projected_boxes_match_the_devkit_and_the_masks(nuscenes):
    from nuscenes.utils.geometry_utils import view_points

    _, _, rows = nuscenes
    nusc = _devkit()
    for r in rows:
        token, channel = r["ann_token"], r["camera"]
        sd = nusc.get("sample", r["frame_id"])["data"][channel]
        _, boxes, K = nusc.get_sample_data(sd, selected_anntokens=[token])
        uv = view_points(boxes[0].corners(), K, normalize=True)[:2].T
        devkit = projected_box_extent(uv)
        ours = _project(r)
        assert box_iou(ours, devkit) > NUSCENES_DEVKIT_MIN_IOU
        np.testing.assert_allclose(r["box2d_gt"], ours, atol=1e-6)  # nuScenes' GT 2D box is this projection
        assert box_iou(ours, np.asarray(r["box2d_mask"])) > NUSCENES_MASK_MIN_IOU, r["object_id"]


def test_nuscenes_inspect_prints_the_counts(nuscenes, capsys):
    out, _, rows = nuscenes
    assert cli_main(["inspect", str(out)]) == 0
    dist = sorted(r["distance"] for r in rows)
    assert [round(d, 1) for d in dist] == [20.7, 37.7]
    assert capsys.readouterr().out.splitlines() == [
        f"{out}: nuscenes split mini_train, 2 object views of 2 instances (0 seen in 2+ views); "
        f"distance 20.7-37.7 m (median {np.median(dist):.1f}); removed by rule: category 74, fully_in_image 2, "
        "mask_matched 2, roi_pixels 3, distance 1, lidar_in_mask 1; 1 shards"
    ]


# --- run, report and export on the genuine files ---------------------------------------------------------


def _run_cli(*args: str) -> int:
    return cli_main(list(args))


def test_kitti_run_from_the_pred_detections_report_and_mesh_export(kitti, tmp_path, capsys):
    """The demo SUP-NeRF on the real KITTI cars, started from the authors' KITTI `training/pred` layout: every
    curated car is matched, its FF start within the simulated detector's noise of the label's pose, the report
    shows the row, and a mesh of one car is exported."""
    table, _, rows = kitti
    out = tmp_path / "run"
    ckpt = Path(__file__).resolve().parents[1] / "models" / "supnerf-demo.pt"
    args = ["run", "--method", "supnerf", "--data", str(table), "--checkpoint", str(ckpt), "--iters", "2"]
    args += ["--record", "0,2", "--init", "detections", "--detections", str(REAL_DIR / "kitti" / "training" / "pred")]
    assert _run_cli(*args, "--sampling", "box", "--out", str(out), "--quiet") == 0
    record = json.loads((out / "run.json").read_text())
    assert record["unmatched_objects"] == 0 and record["summary"][str(0)]["objects"] == len(rows)
    assert math.isfinite(record["summary"]["2"]["trans_error_m"])
    report = tmp_path / "report"
    assert _run_cli("report", "--results", str(out), "--out", str(report), "--paper-reference", "off") == 0
    assert "SUP-NeRF" in (report / "README.md").read_text()
    meshes = tmp_path / "meshes"
    args = ["export", "--format", "mesh", "--results", str(out), "--out", str(meshes), "--max-objects", "1"]
    assert _run_cli(*args, "--resolution", "16") == 0
    index = json.loads((meshes / "export.json").read_text())
    assert index["complete"] and len(index["objects"]) == 1 and (meshes / index["objects"][0]["folder"]).is_dir()


def test_nuscenes_run_report_and_detection_export_of_the_real_sample(nuscenes, tmp_path, capsys):
    """The demo AutoRF+FCOS3D on the real nuScenes sample from the simulated detections shipped with it, the
    report, and its boxes exported as nuScenes detection results whose sample and annotation tokens are the
    real ones; the devkit's DetectionEval scores them against the sample's own ground truth."""
    table, _, rows = nuscenes
    out = tmp_path / "run"
    ckpt = Path(__file__).resolve().parents[1] / "models" / "autorf-demo.pt"
    dets = REAL_DIR / "detections" / "nuscenes-simulated-fcos3d.json"
    args = ["run", "--method", "autorf-fcos", "--data", str(table), "--checkpoint", str(ckpt), "--iters", "2"]
    args += ["--record", "0,2", "--detections", str(dets)]
    # The car 37.7 m away has its simulated detection 2.57 m off (the detector's depth noise grows with the
    # distance): nuScenes' 2 m leaves it unmatched, and the run says so; 3 m matches both.
    assert _run_cli(*args, "--out", str(tmp_path / "tight"), "--quiet") == 0
    assert json.loads((tmp_path / "tight" / "run.json").read_text())["unmatched_objects"] == 1
    assert "note: 1 object(s) had no detection within 2 m" in capsys.readouterr().out
    assert _run_cli(*args, "--match-radius", "3", "--out", str(out), "--quiet") == 0
    record = json.loads((out / "run.json").read_text())
    assert record["summary"]["0"]["objects"] == len(rows) and record["unmatched_objects"] == 0
    # The simulated detector's noise (about 10 deg, 1-3 m at these distances) bounds the start's error.
    assert record["summary"]["0"]["trans_error_m"] < 3.0
    report = tmp_path / "report"
    assert _run_cli("report", "--results", str(out), "--out", str(report), "--paper-reference", "off") == 0
    results = tmp_path / "boxes.json"
    assert _run_cli("export", "--results", str(out), "--iteration", "FF", "--out", str(results)) == 0
    exported = json.loads(results.read_text())
    tokens = {r["frame_id"] for r in rows}
    assert set(exported["results"]) == tokens
    assert {b["ann_token"] for b in exported["meta"]["supbench"]["boxes"]} == {r["ann_token"] for r in rows}
    metrics = tmp_path / "metrics.json"
    args = ["evaluate-detections", "--detections", str(results), "--dataroot", str(REAL_DIR / "nuscenes-mini")]
    args += ["--eval-set", "mini_train", "--restrict", str(table), "--out", str(metrics)]
    assert _run_cli(*args) == 0
    car = json.loads(metrics.read_text())["car"]
    # Restricted to the curated cars, each exported once at its FF box (the detections' starts: 1.0 and 2.6 m
    # off): both are found at the devkit's 4 m threshold, the far one is missed at 2 m.
    assert car["ground_truth_boxes"] == len({r["ann_token"] for r in rows}) == 2
    assert car["ap_by_distance"]["4.0"] == pytest.approx(1.0) and car["ap_by_distance"]["2.0"] < 0.5
