"""Findings of the fourth audit on curation and inspection, each a known answer.

The KITTI cases run on a small synthetic KITTI tree (4 frames, written once per module); the
nuScenes cases on the session's tiny synthetic world (``tests/conftest.py``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from supnerf_bench.cli import main as cli_main
from supnerf_bench.curation.api import curate
from supnerf_bench.curation.recipe import default_recipe
from supnerf_bench.curation.rules import first_failed_rule
from supnerf_bench.curation.table import read_object_table
from supnerf_bench.curation.views import CurationError
from supnerf_bench.datasets.kitti import split_frame_ids
from supnerf_bench.datasets.nuscenes import TABLES
from supnerf_bench.formats.kitti import read_labels
from supnerf_bench.synth.kitti_writer import write_kitti
from supnerf_bench.synth.scales import get_scale

from .test_curation_rules import PASSING


def _quiet(_m: str) -> None:
    """A ``log`` that prints nothing."""


def _curate_kitti(root: Path, out: Path, split: str = "all", **kw) -> dict:
    return curate("kitti", dataroot=root, split=split, out=out, workers=1, progress=False, log=_quiet, **kw)


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory) -> Path:
    """A synthetic KITTI tree of 4 frames (trucks, pedestrians and truncated cars among its labels)."""
    root = tmp_path_factory.mktemp("kitti4")
    write_kitti(root, 0, dataclasses.replace(get_scale("mini"), kitti_frames=4), workers=1, progress=False)
    return root


@pytest.fixture(scope="module")
def kitti_table(kitti_root, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("kitti4-table") / "all"
    return out, _curate_kitti(kitti_root, out)


def _labels(root: Path) -> list:
    """Every label of the tree's frames, in frame order."""
    return [lab for p in sorted((root / "training" / "label_2").glob("*.txt")) for lab in read_labels(p)]


# --- finding 3: each rule counts its own removals --------------------------------------------------------------


def test_max_truncation_is_a_rule_of_its_own():
    kitti = default_recipe("kitti")  # fully_in_image off, max_truncation 0.0
    truncated = dataclasses.replace(PASSING, truncation=0.3, fully_in_image=False)
    assert first_failed_rule(truncated, kitti) == "truncation"
    # A view without a truncation (nuScenes, Waymo) is judged by fully_in_image, as before.
    outside = dataclasses.replace(PASSING, truncation=None, fully_in_image=False)
    assert first_failed_rule(outside, dataclasses.replace(kitti, fully_in_image=True)) == "fully_in_image"


def test_kitti_truncated_cars_are_counted_under_truncation(kitti_table, kitti_root):
    _, manifest = kitti_table
    removed = manifest["counts"]["removed_by_rule"]
    # Truncation is checked right after the category: every Car label with a truncation above
    # 0 is removed by it, and nothing by fully_in_image, which kitti.yaml switches off.
    expected = sum(1 for lab in _labels(kitti_root) if lab.type == "Car" and lab.truncated > 0.0)
    assert expected > 0
    assert removed["truncation"] == expected
    assert removed["fully_in_image"] == 0


# --- findings 1 and 5: an empty table is named, with the rules that emptied it -----------------------------------


@pytest.fixture(scope="module")
def empty_table(kitti_root, tmp_path_factory) -> tuple[Path, list[str], int]:
    """The tree curated with a recipe whose only category is absent: every view removed by ``category``."""
    out = tmp_path_factory.mktemp("kitti4-empty") / "empty"
    logged: list[str] = []
    recipe = dataclasses.replace(default_recipe("kitti"), categories=("Tram",))
    curate(
        "kitti", dataroot=kitti_root, split="all", out=out, recipe=recipe, workers=1, progress=False, log=logged.append
    )
    views = len(_labels(kitti_root))  # every label line of the 4 frames, all in the train or val list
    assert views > 0 and not any(lab.type == "Tram" for lab in _labels(kitti_root))
    return out, logged, views


def test_curate_warns_when_every_object_is_removed(empty_table):
    out, logged, views = empty_table
    warnings = [m for m in logged if m.startswith("warning:")]
    assert warnings == [
        f"warning: {out}: the curated table has no rows: the rules removed all {views} object views "
        f"(category {views}); check --recipe and --masks (supbench run refuses a table with no rows)"
    ]
    # The table is still written: its manifest is what says why it is empty.
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["counts"]["rows"] == 0 and manifest["counts"]["removed_by_rule"]["category"] == views


def test_curate_cli_prints_the_empty_table_warning_and_exits_0(empty_table, kitti_root, tmp_path, capsys):
    _, _, views = empty_table
    recipe = tmp_path / "tram.yaml"
    text = (Path(__file__).resolve().parents[1] / "curation" / "kitti.yaml").read_text()
    recipe.write_text(text.replace("categories: [Car]", "categories: [Tram]"))
    out = tmp_path / "empty"
    argv = ["curate", "kitti", "--dataroot", str(kitti_root), "--split", "all", "--out", str(out), "--quiet"]
    code = cli_main([*argv, "--recipe", str(recipe), "--workers", "1"])
    printed = capsys.readouterr().out
    assert code == 0
    assert f"warning: {out}: the curated table has no rows: the rules removed all {views} object views" in printed


@pytest.mark.parametrize("draw", [False, True])
def test_inspect_of_an_empty_table_prints_its_counts_and_one_error_line(empty_table, tmp_path, capsys, draw):
    out, _, views = empty_table
    png = tmp_path / "object.png"
    code = cli_main(["inspect", str(out), *(["--png", str(png)] if draw else [])])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.out.splitlines() == [
        f"{out}: kitti split all, 0 object views of 0 instances (0 seen in 2+ views); no rows; "
        f"removed by rule: category {views}; 1 shards"
    ]
    assert captured.err.splitlines() == [
        f"supbench inspect: error: {out}: the object table has no rows: the rules removed all {views} object "
        f"views (category {views})"
    ]
    assert not png.exists()


# --- finding 4: KITTI --split all with one list, or none -------------------------------------------------------


def _linked_tree(root: Path, dest: Path, keep_lists: tuple[str, ...]) -> Path:
    """A tree of symlinks to ``root``'s files (no copy of the data) holding only the ImageSets lists ``keep_lists``."""
    shutil.copytree(root, dest, copy_function=os.symlink)
    for p in (dest / "ImageSets").glob("*.txt"):
        if p.stem not in keep_lists:
            p.unlink()
    return dest


def _list_ids(root: Path, name: str) -> set[str]:
    return {line.strip() for line in (root / "ImageSets" / f"{name}.txt").read_text().splitlines() if line.strip()}


@pytest.mark.parametrize("keep", [("train",), ("val",), ()])
def test_kitti_split_all_is_every_listed_frame_or_every_image(kitti_root, tmp_path, keep):
    root = _linked_tree(kitti_root, tmp_path / "k", keep)
    images = {p.stem for p in (kitti_root / "training" / "image_2").glob("*.png")}
    expected = set().union(*(_list_ids(kitti_root, n) for n in keep)) if keep else images
    assert expected and (not keep or expected < images)  # the synthetic tree splits its 4 frames
    assert split_frame_ids(root, "all") == sorted(expected)
    manifest = _curate_kitti(root, tmp_path / "out")
    # Every label line of those frames is a view of the table's counts.
    labels = root / "training" / "label_2"
    assert manifest["counts"]["views"] == sum(len(read_labels(labels / f"{fid}.txt")) for fid in expected)
    frames = set(read_object_table(tmp_path / "out", ["frame_id"]).column("frame_id").to_pylist())
    assert frames <= expected


def test_kitti_split_all_without_lists_or_images_is_named(tmp_path):
    (tmp_path / "k" / "training" / "image_2").mkdir(parents=True)
    with pytest.raises(CurationError) as info:
        split_frame_ids(tmp_path / "k", "all")
    assert str(info.value) == (
        f"{tmp_path / 'k'} [split all]: no ImageSets list (train.txt, val.txt, trainval.txt) and no "
        "training/image_2/<frame>.png image: not a KITTI object root"
    )


def test_kitti_split_val_without_its_list_still_names_the_file(kitti_root, tmp_path):
    root = _linked_tree(kitti_root, tmp_path / "k", ("train",))
    with pytest.raises(CurationError) as info:
        split_frame_ids(root, "val")
    assert str(info.value).startswith(f"{root / 'ImageSets' / 'val.txt'} [val]: ImageSets split file not found")


# --- finding 6: KITTI masks default to training/pred_instance, where the authors' layout keeps them ------------


def test_kitti_without_masks_reads_training_pred_instance(kitti_root, kitti_table, tmp_path):
    from supnerf_bench.masks import read_masks_table, write_pred_instance_layout

    root = _linked_tree(kitti_root, tmp_path / "k", ("train", "val"))
    (root / "masks.jsonl").unlink()
    write_pred_instance_layout(read_masks_table(kitti_root / "masks.jsonl"), root)
    assert sorted(p.name for p in (root / "training" / "pred_instance").glob("*.json"))
    manifest = _curate_kitti(root, tmp_path / "out")  # no masks= given
    assert manifest["source"]["masks"] == str(root / "training" / "pred_instance")
    ids = read_object_table(tmp_path / "out", ["object_id"]).column("object_id").to_pylist()
    # The same masks in the other layout: the same objects as the tree's masks.jsonl gives.
    assert sorted(ids) == sorted(read_object_table(kitti_table[0], ["object_id"]).column("object_id").to_pylist())


def test_kitti_without_any_masks_names_every_place_looked_at(kitti_root, tmp_path, capsys):
    root = _linked_tree(kitti_root, tmp_path / "k", ("train", "val"))
    (root / "masks.jsonl").unlink()
    code = cli_main(["curate", "kitti", "--dataroot", str(root), "--out", str(tmp_path / "out"), "--quiet"])
    assert code == 2
    assert capsys.readouterr().err.splitlines() == [
        f"supbench curate: error: {root} [--masks]: no masks found: no {root}/masks.jsonl, "
        f"{root}/training/pred_instance or {root}/pred_instance; pass --masks with a masks table "
        "(`supbench masks kitti` writes one) or the authors' pred_instance folder"
    ]
    assert not (tmp_path / "out").exists()


# --- finding 11: a split with no scenes here names the splits that have some -----------------------------------


@pytest.fixture(scope="module")
def one_scene_nuscenes(tmp_path_factory) -> Path:
    """A nuScenes tree whose only scene is scene-0103 (a val and mini_val scene of the devkit's lists),
    with no samples: the split check needs the scene table only, and the devkit loads it in a moment."""
    root = tmp_path_factory.mktemp("nus1")
    tables = root / "v1.0-mini"
    tables.mkdir()
    records = {
        "scene": [
            {
                "token": "s0",
                "name": "scene-0103",
                "log_token": "l0",
                "nbr_samples": 0,
                "first_sample_token": "",
                "last_sample_token": "",
                "description": "",
            }
        ],
        "log": [
            {"token": "l0", "logfile": "x", "vehicle": "v", "date_captured": "2018-08-01", "location": "boston-seaport"}
        ],
        "map": [{"token": "m0", "log_tokens": ["l0"], "category": "semantic_prior", "filename": "maps/m0.png"}],
    }
    for name in TABLES:
        (tables / f"{name}.json").write_text(json.dumps(records.get(name, [])))
    (root / "maps").mkdir()
    cv2.imwrite(str(root / "maps" / "m0.png"), np.zeros((16, 16), np.uint8))  # the devkit opens the map image
    return root


def test_empty_split_names_the_splits_present(one_scene_nuscenes, tmp_path, capsys):
    from nuscenes.utils.splits import create_splits_scenes

    lists = create_splits_scenes(verbose=False)
    # The devkit's own lists say which of curate's splits hold the tree's one scene.
    expected = [s for s in ("train", "val", "mini_train", "mini_val") if "scene-0103" in lists[s]]
    assert expected == ["val", "mini_val"]
    root = one_scene_nuscenes
    argv = ["curate", "nuscenes", "--dataroot", str(root), "--split", "train", "--out", str(tmp_path / "o")]
    masks = tmp_path / "none.jsonl"  # never read: the split is refused first
    code = cli_main([*argv, "--masks", str(masks)])
    assert code == 2
    assert capsys.readouterr().err.splitlines() == [
        f"supbench curate: error: {root} [split train]: the nuscenes split 'train' has no scenes, frames or "
        "segments in this dataroot; splits that have some here: val, mini_val"
    ]


# --- finding 7: the --box2d default is in --help and in docs/curation.md ---------------------------------------


def test_curate_help_and_docs_state_the_box2d_default(capsys):
    from supnerf_bench import api
    from supnerf_bench.cli import build_parser

    given = api.given_options(build_parser().parse_args(["curate", "kitti"]), "curate", "kitti")
    assert api._resolve("curate", given, "kitti").box2d == "mask"  # the parser's own defaults are SUPPRESS
    with pytest.raises(SystemExit) as info:
        cli_main(["curate", "kitti", "--help"])
    assert info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps at the terminal's width
    assert "--box2d {gt,mask} box the ROI crop is cut around (default: mask)" in text
    docs = (Path(__file__).resolve().parents[1] / "docs" / "curation.md").read_text()
    row = next(line for line in docs.splitlines() if line.startswith("| `--box2d"))
    assert "`mask` (default)" in row and "`gt`" in row


# --- finding 8: crop pixels outside the image are unknown, and black -------------------------------------------


def test_crop_pixels_outside_the_image_are_unknown_and_black():
    from supnerf_bench.curation.views import ImageMasks, ObjectView, build_row

    h, w = 30, 40
    image = np.full((h, w, 3), 200, np.uint8)
    masks = np.zeros((2, h, w), bool)
    masks[0, 0:10, 0:10] = True  # the target, in the image's top-left corner
    masks[1, 20:30, 20:25] = True  # another instance: unknown
    recipe = default_recipe("kitti")  # crop margin 15 px
    view = ObjectView(
        object_id="000000_0",
        instance_id="000000_0",
        ann_token=None,
        frame_id="000000",
        camera="image_2",
        image_path="training/image_2/000000.png",
        image_hw=(h, w),
        K=np.array([[100.0, 0, 20], [0, 100, 15], [0, 0, 1]]),
        R_o2c=np.eye(3),
        T_o2c=np.array([0.0, 0.0, 10.0]),
        wlh=np.array([1.6, 3.9, 1.5]),
        category_ok=True,
        daytime_ok=True,
        fully_in_image=True,
    )
    box = np.array([0.0, 0.0, 10.0, 10.0])
    extra = {
        "target": 0,
        "box2d_gt": box,
        "box2d_mask": box,
        "mask_area": 100,
        "lidar_uvz": np.zeros((0, 3), np.float32),
        "mask_score": 0.9,
    }
    row = build_row(
        view, image, ImageMasks(["car", "car"], np.array([0.9, 0.9]), masks), PASSING, extra, recipe, "kitti", "val"
    )
    # Side 10 + 2 * 15 = 40 centred on (5, 5): x and y from -15 to 25, the first 15 rows and columns off the image.
    assert row["crop_box"] == [-15, -15, 25, 25]
    occ = cv2.imdecode(np.frombuffer(row["occ_png"], np.uint8), cv2.IMREAD_UNCHANGED)
    rgb = cv2.imdecode(np.frombuffer(row["rgb_png"], np.uint8), cv2.IMREAD_COLOR)
    outside = np.ones((40, 40), bool)
    outside[15:, 15:] = False
    assert (occ[outside] == 2).all() and (rgb[outside] == 0).all()
    inside = occ[15:, 15:]  # image pixels 0..24 in x and y
    assert (inside[0:10, 0:10] == 1).all()  # the target
    assert (inside[20:25, 20:25] == 2).all()  # the other instance
    assert inside[12, 12] == 0 and (rgb[15:, 15:] == 200).all()  # background inside the image keeps its pixels
