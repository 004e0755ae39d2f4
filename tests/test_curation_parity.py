"""Parity with the authors' preprocess on a hand-built KITTI dataroot whose kept set is known in advance.

One frame, six cars, masks in the release's KITTI layout (``training/pred_instance/<frame>.json``
+ ``<frame>_<k>.png``). Each car sits on one of the differences between the release's rules
(``curation/kitti.yaml``, the default) and the paper's reading (``curation/kitti-paper.yaml``):

====  ==========================================================  =========  ======  ==========
car   what it tests                                               release    paper   release +
                                                                                     mask extent
====  ==========================================================  =========  ======  ==========
0     1500 mask pixels (<= 1600) in a 60 x 44 box (>= 2500)       roi        kept    roi
1     mask extent IoU 0.52 with the label box, the detector's     mask_iou   roi     kept
      box (4 px further left, 2 px taller) IoU 0.47
2     mask extent IoU 0.49, the detector's box (2 px wider) 0.51  kept       roi     mask_iou
3     7 lidar points deep inside + 3 points 1 mm inside a face    kept       kept    kept
      (10 >= 10), 3 points 1 mm outside, 3 in the bottom 10 %
4     9 points inside + 3 points 1 mm outside faces (9 < 10)      lidar      lidar   lidar
5     its only mask is labelled "carrot 91%" (not a car)          matched    matched matched
====  ==========================================================  =========  ======  ==========
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from supnerf_bench.curation.api import curate
from supnerf_bench.curation.recipe import RECIPE_DIR, default_recipe, load_recipe
from supnerf_bench.curation.views import CurationError
from supnerf_bench.formats.kitti import (
    KittiCalib,
    KittiLabel,
    label_to_pose,
    read_labels,
    write_calib,
    write_labels,
    write_velodyne,
)

W, H = 640, 240
F, CX, CY = 400.0, 320.0, 120.0
DEPTH = 16.0  # every car's centre camera z
WLH = (1.6, 3.6, 1.5)  # width, length, height: 90 x 37.5 px at 16 m
CENTRES_U = (70, 195, 320, 445, 570, 320)  # car 5 stands behind car 2's column, further down
FRAME = "000000"
# Velodyne (x fwd, y left, z up) to camera (x right, y down, z fwd): no offset, so the chain is exact.
VELO_TO_CAM = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])


def _calib() -> KittiCalib:
    K = np.array([[F, 0.0, CX], [0.0, F, CY], [0.0, 0.0, 1.0]])
    P = np.hstack([K, np.zeros((3, 1))])
    return KittiCalib(
        P0=P,
        P1=P,
        P2=P,
        P3=P,
        R0_rect=np.eye(3),
        Tr_velo_to_cam=VELO_TO_CAM.copy(),
        Tr_imu_to_velo=np.hstack([np.eye(3), np.zeros((3, 1))]),
    )


def _rect(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    m = np.zeros((H, W), dtype=bool)
    m[y0:y1, x0:x1] = True
    return m


def _cars() -> list[dict]:
    """Label box, mask, detector box, label and lidar plan (object-frame points) of each car."""
    cars = []
    for k, uc in enumerate(CENTRES_U):
        vc = 120 if k < 5 else 200
        gt = (uc - 45, vc - 20, uc + 45, vc + 20)  # 90 x 40 label bbox
        cars.append({"uc": uc, "vc": vc, "gt": gt, "label": "car 95%", "cls": 2, "du": 0.0})
    # Car 0: a 60 x 44 extent holding 1500 pixels: a solid 30 x 30 core plus a sparse rim.
    u, v = CENTRES_U[0], 120
    m = _rect(u - 30, v - 22, u + 30, v + 22)
    rim = m & ~_rect(u - 15, v - 15, u + 15, v + 15)
    ys, xs = np.nonzero(rim)
    drop = np.zeros(len(ys), dtype=bool)
    keep_rim = 1500 - 900
    # Keep the rim's extreme rows and columns (so the extent stays 60 x 44) and enough others.
    edge = (ys == v - 22) | (ys == v + 21) | (xs == u - 30) | (xs == u + 29)
    order = np.flatnonzero(~edge)
    drop[order[: len(order) - (keep_rim - int(edge.sum()))]] = True
    m[ys[drop], xs[drop]] = False
    cars[0].update(mask=m, box=(u - 31.0, v - 23.0, u + 31.0, v + 23.0), lidar=12)
    # Car 1: extent 47 x 40 at the label box's left edge (IoU 1880 / 3600 = 0.52); the detector's
    # box reaches 4 px further left and 1 px up and down, its right side 2 px short (IoU 0.47).
    x0, y0 = cars[1]["gt"][0], cars[1]["gt"][1]
    cars[1].update(
        mask=_rect(x0, y0, x0 + 47, y0 + 40),
        box=(x0 - 4.0, y0 - 1.0, x0 + 45.0, y0 + 41.0),
        lidar=12,
        du=x0 + 23.5 - cars[1]["uc"],
    )  # its lidar lands on the mask's middle
    # Car 2: extent 44 x 40 (IoU 0.489); the detector's box 2 px wider (IoU 0.511).
    x0, y0 = cars[2]["gt"][0], cars[2]["gt"][1]
    cars[2].update(
        mask=_rect(x0, y0, x0 + 44, y0 + 40),
        box=(float(x0), float(y0), x0 + 46.0, y0 + 40.0),
        lidar=12,
        du=x0 + 22.0 - cars[2]["uc"],
    )
    # Cars 3 and 4: solid 80 x 36 masks; their lidar is decided at the faces (see _lidar_points).
    for k in (3, 4, 5):
        uc, vc = cars[k]["uc"], cars[k]["vc"]
        cars[k].update(
            mask=_rect(uc - 40, vc - 18, uc + 40, vc + 18), box=(uc - 41.0, vc - 19.0, uc + 41.0, vc + 19.0), lidar=12
        )
    cars[3]["lidar"] = "faces_kept"
    cars[4]["lidar"] = "faces_dropped"
    cars[5].update(label="carrot 91%", cls=51)
    return cars


def _label(car: dict) -> KittiLabel:
    """A label whose 3D box projects onto the car's column, its centre at camera z = DEPTH."""
    x = (car["uc"] - CX) * DEPTH / F
    yc = (car["vc"] - CY) * DEPTH / F
    w, l, h = WLH
    return KittiLabel(
        type="Car",
        truncated=0.0,
        occluded=0,
        alpha=0.0,
        bbox=car["gt"],
        dimensions=(h, w, l),
        location=(round(x, 2), round(yc + h / 2, 2), DEPTH),
        rotation_y=0.0,
    )


def _lidar_points(car: dict, label: KittiLabel) -> np.ndarray:
    """``[N, 3]`` camera-frame points of one car, placed in the box's object frame.

    Object frame: x forward (length), y left (width), z up; the faces at +-w/2 in y face the
    camera and away from it. Points near a face sit 1 mm from it, far more than float32
    rounding (about 1 um at 16 m), so the answer is decided by the rules, not by rounding.
    """
    R, T, wlh = label_to_pose(label)
    w, l, h = wlh
    grid = [(dx, dz) for dx in (-0.2, 0.0, 0.2) for dz in (-0.15, 0.0, 0.15)]  # 9 spots near the centre
    inside: list[tuple[float, float, float]] = []
    outside: list[tuple[float, float, float]] = []
    bottom = [(0.1 * i, 0.0, -h / 2 + 0.05 * h) for i in range(3)]  # in the bottom 10 %: never counted
    plan = car["lidar"]
    if plan == "faces_kept":
        inside = [(dx, 0.0, dz) for dx, dz in grid[:7]]
        inside += [(dx, s * (w / 2 - 0.001), 0.0) for dx, s in ((-0.1, 1), (0.1, -1), (0.3, 1))]
        outside = [(dx, s * (w / 2 + 0.001), 0.05) for dx, s in ((-0.1, 1), (0.1, -1), (0.3, -1))]
    elif plan == "faces_dropped":
        inside = [(dx, 0.0, dz) for dx, dz in grid]
        outside = [(dx, s * (w / 2 + 0.001), 0.0) for dx, s in ((-0.1, 1), (0.1, -1), (0.3, 1))]
    else:
        inside = [(dx, 0.1 * (i // 9) - 0.05, dz) for i, (dx, dz) in enumerate(grid + grid)][:plan]
    obj = np.array(inside + outside + bottom, dtype=np.float64)
    obj[:, 0] += car["du"] * DEPTH / F  # towards the mask's middle where the mask is off-centre
    return obj @ R.T + T


def _write_frame(root: Path, cars: list[dict]) -> None:
    for sub in ("image_2", "label_2", "calib", "velodyne", "pred_instance"):
        (root / "training" / sub).mkdir(parents=True, exist_ok=True)
    (root / "ImageSets").mkdir(exist_ok=True)
    (root / "ImageSets" / "val.txt").write_text(FRAME + "\n")
    (root / "ImageSets" / "train.txt").write_text("")
    img = np.full((H, W, 3), 90, dtype=np.uint8)
    cv2.imwrite(str(root / "training" / "image_2" / f"{FRAME}.png"), img)
    calib = _calib()
    write_calib(root / "training" / "calib" / f"{FRAME}.txt", calib)
    labels = [_label(c) for c in cars]
    write_labels(root / "training" / "label_2" / f"{FRAME}.txt", labels)
    # Velodyne points from the labels as a reader parses them back (2-decimal fields).
    parsed = read_labels(root / "training" / "label_2" / f"{FRAME}.txt")
    cam = np.concatenate([_lidar_points(c, lab) for c, lab in zip(cars, parsed)])
    velo = cam @ VELO_TO_CAM[:, :3]  # the inverse of the axis swap is its transpose
    write_velodyne(
        root / "training" / "velodyne" / f"{FRAME}.bin",
        np.hstack([velo, np.full((len(velo), 1), 0.5)]).astype(np.float32),
    )
    folder = root / "training" / "pred_instance"
    js = {"boxes": [], "scores": [], "classes": [], "labels": []}
    for k, c in enumerate(cars):
        cv2.imwrite(str(folder / f"{FRAME}_{k}.png"), c["mask"].astype(np.uint8) * 255)
        js["boxes"].append(list(c["box"]))
        js["scores"].append(float(c["label"].split()[-1].rstrip("%")) / 100)
        js["classes"].append(c["cls"])
        js["labels"].append(c["label"])
    (folder / f"{FRAME}.json").write_text(json.dumps(js))


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("kitti_parity")
    _write_frame(root, _cars())
    return root


def test_the_hand_built_case_is_what_it_claims() -> None:
    """The premises of the table above, measured on the masks themselves."""
    cars = _cars()
    m0 = cars[0]["mask"]
    ys, xs = np.nonzero(m0)
    extent = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    area = (extent[2] - extent[0]) * (extent[3] - extent[1])
    assert int(m0.sum()) == 1500 <= 1600 and area == 60 * 44 >= 2500 and m0.sum() / area >= 0.5
    for k, (iou_extent, iou_det) in {1: (0.522, 0.467), 2: (0.489, 0.511)}.items():
        ys, xs = np.nonzero(cars[k]["mask"])
        ext = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        assert _iou(ext, cars[k]["gt"]) == pytest.approx(iou_extent, abs=1e-3)
        assert _iou(cars[k]["box"], cars[k]["gt"]) == pytest.approx(iou_det, abs=1e-3)
        assert 1600 < cars[k]["mask"].sum() < 2500


def _kept(root: Path, out: Path, recipe) -> tuple[set[int], dict]:
    m = curate(
        "kitti",
        dataroot=root,
        split="val",
        masks=root / "training" / "pred_instance",
        out=out,
        recipe=recipe,
        workers=1,
        progress=False,
        log=lambda _m: None,
    )
    ids = set()
    for shard in m["shards"]:
        ids |= {int(i.split("_")[1]) for i in pq.read_table(out / shard["file"]).column("object_id").to_pylist()}
    return ids, {k: v for k, v in m["counts"]["removed_by_rule"].items() if v}


def test_release_rules_keep_the_release_set(dataroot, tmp_path) -> None:
    kept, removed = _kept(dataroot, tmp_path / "release", None)  # the default recipe: the release's rules
    assert kept == {2, 3}
    assert removed == {"roi_pixels": 1, "mask_iou": 1, "lidar_in_mask": 1, "mask_matched": 1}


def test_paper_reading_keeps_the_paper_set(dataroot, tmp_path) -> None:
    kept, removed = _kept(dataroot, tmp_path / "paper", RECIPE_DIR / "kitti-paper.yaml")
    assert kept == {0, 3}
    assert removed == {"roi_pixels": 2, "lidar_in_mask": 1, "mask_matched": 1}


def test_the_detector_box_alone_changes_the_iou_outcome(dataroot, tmp_path) -> None:
    extent = dataclasses.replace(default_recipe("kitti"), mask_box="extent")
    kept, removed = _kept(dataroot, tmp_path / "extent", extent)
    assert kept == {1, 3}
    assert removed == {"roi_pixels": 1, "mask_iou": 1, "lidar_in_mask": 1, "mask_matched": 1}


def test_kept_rows_record_the_release_measurements(dataroot, tmp_path) -> None:
    out = tmp_path / "rows"
    _kept(dataroot, out, None)
    table = pq.read_table(out / "data").to_pandas().set_index("object_id")
    cars = _cars()
    row = table.loc[f"{FRAME}_2"]
    assert list(row.box2d_mask) == list(cars[2]["box"])  # the detector's box, not the mask's extent
    assert row.mask_area == 44 * 40 and row.mask_fill == pytest.approx(1760 / (46 * 40))
    assert table.loc[f"{FRAME}_3"].num_lidar_in_mask == 10


def test_paper_recipes_differ_from_the_defaults_only_where_the_paper_reads_otherwise() -> None:
    allowed = {"min_roi_pixels", "roi_measure", "roi_strict", "mask_box", "max_mask_fill", "min_depth"}
    for name in ("nuscenes", "kitti", "waymo"):
        release = default_recipe(name).to_dict()
        paper = load_recipe(RECIPE_DIR / f"{name}-paper.yaml").to_dict()
        changed = {k for k in release if release[k] != paper[k]}
        assert changed <= allowed and {"roi_measure", "roi_strict", "mask_box"} <= changed, name
        assert (paper["roi_measure"], paper["roi_strict"], paper["mask_box"]) == ("box_area", False, "extent")
        assert (release["roi_measure"], release["roi_strict"], release["mask_box"]) == ("mask_pixels", True, "detector")
    assert default_recipe("kitti").min_roi_pixels == 1600 and default_recipe("kitti").min_depth == 3.0
    assert default_recipe("waymo").max_mask_fill == 0.7


def test_a_masks_folder_in_another_layout_is_an_error_not_zero_rows(dataroot, tmp_path) -> None:
    wrong = tmp_path / "elsewhere" / "pred_instance" / "CAM_FRONT"
    wrong.mkdir(parents=True)
    (wrong / "x.json").write_text(json.dumps({"boxes": [], "scores": [], "classes": [], "labels": []}))
    with pytest.raises(CurationError, match="no mask at all"):
        curate(
            "kitti",
            dataroot=dataroot,
            split="val",
            masks=wrong.parent,
            out=tmp_path / "o1",
            workers=1,
            progress=False,
            log=lambda _m: None,
        )
    # Masks of images the dataset does not have: an error even under --on-error skip.
    nus = tmp_path / "nus" / "pred_instance" / "CAM_FRONT"
    nus.mkdir(parents=True)
    cv2.imwrite(str(nus / "img_0.png"), np.full((H, W), 255, np.uint8))
    (nus / "img.json").write_text(
        json.dumps({"boxes": [[0, 0, W, H]], "scores": [0.9], "classes": [2], "labels": ["car 90%"]})
    )
    with pytest.raises(CurationError, match="none of the 1 masked image"):
        curate(
            "kitti",
            dataroot=dataroot,
            split="val",
            masks=nus.parent,
            out=tmp_path / "o2",
            on_error="skip",
            workers=1,
            progress=False,
            log=lambda _m: None,
        )


def test_kitti_root_given_as_masks_finds_the_release_layout(dataroot, tmp_path) -> None:
    m = curate(
        "kitti",
        dataroot=dataroot,
        split="val",
        masks=dataroot,
        out=tmp_path / "root",
        workers=1,
        progress=False,
        log=lambda _m: None,
    )
    assert m["counts"]["rows"] == 2
