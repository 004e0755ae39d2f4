"""Auto-labels: ``supbench export --format nuscenes-detection`` and ``supbench evaluate-detections``.

Known answers: a hand-made run folder exports to the JSON worked out by hand below; two views of
one box fuse to the view with the larger mask; ground-truth boxes score AP 1 and zero ATE, ASE and
AOE on the restricted set; a 1 m shift along x gives ATE 1; and the commands run end to end on the
tiny synthetic world (a real run, exported, scored and reported).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from supnerf_bench.cli import main as cli_main
from supnerf_bench.curation.schema import rows_to_table
from supnerf_bench.export.detection_eval import DetectionEvalError, car_nds, evaluate_detections
from supnerf_bench.export.detections import (
    TABLE_COLUMNS,
    ExportError,
    ViewBox,
    export_run,
    fuse_views,
    parse_iteration,
    score_from_psnr,
    view_box,
)
from supnerf_bench.fileio import sha256_file
from supnerf_bench.formats.nuscenes_results import detection_record
from supnerf_bench.geometry import rotation_about_z
from supnerf_bench.run.folder import (
    FORMAT_VERSION,
    RESULTS_SCHEMA,
    RUN_SETTINGS,
    settings_fingerprint,
    write_result_part,
)

VERSION = "v1.0-synth-mini"
EVAL_SET = "mini_val"  # the tiny world's day scene, scene-0103, is in mini_val

# Hand-made cameras (world_from_camera): CAM_FRONT at (10, 20, 1.5) looking along world +x,
# CAM_BACK at (27, 20, 1.5) looking along world -x (OpenCV axes: x right, y down, z forward).
FRONT_R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
BACK_R = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _world_from(R: np.ndarray, t) -> list[float]:
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, t
    return M.ravel().tolist()


FRONT = _world_from(FRONT_R, [10.0, 20.0, 1.5])
BACK = _world_from(BACK_R, [27.0, 20.0, 1.5])


def _object_row(
    object_id: str,
    ann: str,
    sample: str,
    camera: str,
    world_from_camera,
    mask_area: int,
    wlh=(1.9, 4.6, 1.7),
    dataset: str = "nuscenes",
) -> dict:
    """An object-table row with what the export reads; the rest are valid placeholders."""
    return {
        "dataset": dataset,
        "split": "val",
        "object_id": object_id,
        "instance_id": f"inst-{ann}",
        "ann_token": ann,
        "frame_id": sample,
        "camera": camera,
        "image_path": f"samples/{camera}/{sample}.jpg",
        "image_hw": [900, 1600],
        "K": [1266.0, 0.0, 800.0, 0.0, 1266.0, 450.0, 0.0, 0.0, 1.0],
        "world_from_camera": world_from_camera,
        "R_o2c": np.eye(3).ravel().tolist(),
        "T_o2c": [0.0, 0.0, 10.0],
        "wlh": list(wlh),
        "box2d_gt": [0.0, 0.0, 10.0, 10.0],
        "box2d_mask": [0.0, 0.0, 10.0, 10.0],
        "mask_iou": 0.9,
        "mask_area": mask_area,
        "mask_fill": 0.8,
        "mask_score": 0.9,
        "distance": 10.0,
        "num_lidar_in_mask": 20,
        "visibility": 4,
        "occlusion": None,
        "truncation": None,
        "crop_box": [0, 0, 10, 10],
        "rgb_png": b"",
        "occ_png": b"",
        "lidar_uvz": [],
    }


def write_table(folder: Path, rows: list[dict], dataset: str = "nuscenes") -> Path:
    """An object table folder (one shard and its manifest) as curation writes it."""
    (folder / "data").mkdir(parents=True)
    shard = folder / "data" / "shard-00000.parquet"
    pq.write_table(rows_to_table(rows), shard)
    manifest = {
        "dataset": dataset,
        "recipe": {"categories": ["vehicle.car"]},
        "shards": [
            {
                "file": "data/shard-00000.parquet",
                "unit": "scene-x",
                "rows": len(rows),
                "sha256": sha256_file(shard),
                "bytes": shard.stat().st_size,
            }
        ],
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def write_run(folder: Path, table: Path, results: list[dict], method: str = "supnerf") -> Path:
    """A finished ``supbench run`` folder: run_settings.json, one stamped results part, run.json."""
    manifest = json.loads((table / "manifest.json").read_text())
    settings = {
        "method": method,
        "data_manifest": manifest["shards"],
        "record": sorted({r["iteration"] for r in results}),
        "protocol": "toolkit",
        "format_version": FORMAT_VERSION,
    }
    (folder / "results").mkdir(parents=True)
    (folder / RUN_SETTINGS).write_text(json.dumps(settings))
    full = [
        {
            **{f.name: None for f in RESULTS_SCHEMA},
            "method": method,
            "dataset": "nuscenes",
            "split": "val",
            "instance_id": "i",
            "protocol": "toolkit",
            **r,
        }
        for r in results
    ]
    write_result_part(folder / "results" / "part-000000.parquet", full, settings_fingerprint(settings), 8)
    (folder / "run.json").write_text(json.dumps({**settings, "data": str(table)}))
    return folder


# The hand-made run. Annotation A (sample S1) is seen by CAM_FRONT (mask 5000 px, PSNR 20 dB)
# and CAM_BACK (mask 3000 px, PSNR 30 dB); annotation B (sample S2) by CAM_FRONT only.
# At iteration 50:
#   A/front: R_o2c = FRONT_R^T (box axes = world axes), T_o2c = (0, 0.5, 8)
#            -> global centre FRONT_R @ (0, 0.5, 8) + (10, 20, 1.5) = (18, 20, 1), rotation identity.
#   A/back:  R_o2c = BACK_R^T, T_o2c = (0, 0.5, 8.7) -> global (18.3, 20, 1); not chosen: smaller mask
#            (although its score is higher).
#   B/front: R_o2c = FRONT_R^T @ Rz(90 deg), T_o2c = (1, 0.5, 12) -> global (22, 19, 1), rotation
#            Rz(90 deg): quaternion (cos 45, 0, 0, sin 45).
# Scores 1 - 10^(-PSNR/10): A 20 dB -> 0.99, B 10 dB -> 0.9.
# At FF every view sits 5 m further along its camera's z axis: the export must take iteration 50.
def _hand_made(tmp_path: Path) -> Path:
    table = write_table(
        tmp_path / "table",
        [
            _object_row("annA_CAM_FRONT", "annA", "S1", "CAM_FRONT", FRONT, 5000),
            _object_row("annA_CAM_BACK", "annA", "S1", "CAM_BACK", BACK, 3000),
            _object_row("annB_CAM_FRONT", "annB", "S2", "CAM_FRONT", FRONT, 4000, wlh=(1.8, 4.5, 1.6)),
        ],
    )
    views = {
        "annA_CAM_FRONT": (FRONT_R.T, [0.0, 0.5, 8.0], 20.0),
        "annA_CAM_BACK": (BACK_R.T, [0.0, 0.5, 8.7], 30.0),
        "annB_CAM_FRONT": (FRONT_R.T @ rotation_about_z(math.pi / 2), [1.0, 0.5, 12.0], 10.0),
    }
    results = []
    for oid, (R, T, psnr) in views.items():
        for k, dz in ((0, 5.0), (50, 0.0)):
            results.append(
                {
                    "object_id": oid,
                    "iteration": k,
                    "psnr": psnr - (3.0 if k == 0 else 0.0),
                    "R_o2c": np.asarray(R).ravel().tolist(),
                    "T_o2c": [T[0], T[1], T[2] + dz],
                }
            )
    return write_run(tmp_path / "run", table, results)


EXPECTED_RESULTS = {
    "S1": [
        {
            "sample_token": "S1",
            "translation": [18.0, 20.0, 1.0],
            "size": [1.9, 4.6, 1.7],
            "rotation": [1.0, 0.0, 0.0, 0.0],
            "velocity": [0.0, 0.0],
            "detection_name": "car",
            "detection_score": 0.99,
            "attribute_name": "vehicle.parked",
        }
    ],
    "S2": [
        {
            "sample_token": "S2",
            "translation": [22.0, 19.0, 1.0],
            "size": [1.8, 4.5, 1.6],
            "rotation": [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)],
            "velocity": [0.0, 0.0],
            "detection_name": "car",
            "detection_score": 0.9,
            "attribute_name": "vehicle.parked",
        }
    ],
}


def assert_json_close(got, expected, path="") -> None:
    """Equal structure and strings; numbers within 1e-9."""
    if isinstance(expected, dict):
        assert isinstance(got, dict) and set(got) == set(expected), f"{path}: keys {sorted(got)} != {sorted(expected)}"
        for k in expected:
            assert_json_close(got[k], expected[k], f"{path}.{k}")
    elif isinstance(expected, list):
        assert isinstance(got, list) and len(got) == len(expected), f"{path}: {got} != {expected}"
        for i, (g, e) in enumerate(zip(got, expected)):
            assert_json_close(g, e, f"{path}[{i}]")
    elif isinstance(expected, float):
        assert got == pytest.approx(expected, abs=1e-9), f"{path}: {got} != {expected}"
    else:
        assert got == expected, f"{path}: {got!r} != {expected!r}"


def test_export_of_a_hand_made_run_folder_gives_the_expected_json(tmp_path):
    run = _hand_made(tmp_path)
    done = export_run(run, "50", tmp_path / "out" / "results.json")
    assert done == {
        "out": str(tmp_path / "out" / "results.json"),
        "boxes": 2,
        "views": 3,
        "samples": 2,
        "method": "supnerf",
        "iteration": 50,
        "unmatched_views": 0,
    }
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert_json_close(data["results"], EXPECTED_RESULTS)
    meta = data["meta"]
    assert {k: meta[k] for k in ("use_camera", "use_lidar", "use_radar", "use_map", "use_external")} == {
        "use_camera": True,
        "use_lidar": False,
        "use_radar": False,
        "use_map": False,
        "use_external": False,
    }
    ours = meta["supbench"]
    assert (ours["source"], ours["method"], ours["iteration"], ours["iteration_name"]) == ("run", "supnerf", 50, "50it")
    assert (ours["views"], ours["annotations"], ours["data"]) == (3, 2, str(tmp_path / "table"))
    assert ours["boxes"] == [
        {
            "sample_token": "S1",
            "ann_token": "annA",
            "object_id": "annA_CAM_FRONT",
            "views": ["annA_CAM_BACK", "annA_CAM_FRONT"],
        },
        {"sample_token": "S2", "ann_token": "annB", "object_id": "annB_CAM_FRONT", "views": ["annB_CAM_FRONT"]},
    ]
    assert "ground truth" in ours["size"] and "ASE" in ours["size"] and "PSNR" in ours["score"]
    assert ours["unmatched_views"] == []  # every view's start was found (or none was asked for)
    # FF is another iteration: each box 5 m further along its camera's z axis (world +x for CAM_FRONT).
    export_run(run, "FF", tmp_path / "ff.json")
    ff = json.loads((tmp_path / "ff.json").read_text())["results"]
    assert ff["S1"][0]["translation"] == pytest.approx([23.0, 20.0, 1.0])
    assert ff["S1"][0]["detection_score"] == pytest.approx(1 - 10**-1.7)


def test_two_views_of_one_box_fuse_to_the_view_with_the_larger_mask():
    row = _object_row("a_CAM_FRONT", "a", "S1", "CAM_FRONT", FRONT, 5000)
    front = view_box(row, FRONT_R.T, [0.0, 0.5, 8.0], 20.0)
    np.testing.assert_allclose(front.T, [18.0, 20.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(front.R, np.eye(3), atol=1e-12)
    back = view_box(
        {**row, "object_id": "a_CAM_BACK", "camera": "CAM_BACK", "world_from_camera": BACK, "mask_area": 3000},
        BACK_R.T @ rotation_about_z(math.pi),
        [0.0, 0.5, 8.7],
        30.0,
    )
    # The back view saw the car turned by 180 degrees: fusion picks one view, never an average of the two.
    np.testing.assert_allclose(back.T, [18.3, 20.0, 1.0], atol=1e-12)
    assert fuse_views([back, front]) is front
    # Equal masks: the higher score (PSNR 30 dB against 20 dB) decides, then the first object_id.
    same = ViewBox(**{**back.__dict__, "mask_area": 5000})
    assert fuse_views([front, same]) is same
    tie = ViewBox(**{**front.__dict__, "object_id": "a_CAM_A"})
    assert fuse_views([front, tie]) is tie
    with pytest.raises(ValueError, match="several annotations"):
        fuse_views([front, ViewBox(**{**front.__dict__, "ann_token": "b"})])


def test_car_nds_is_the_devkit_formula_on_one_class():
    from nuscenes.eval.common.config import config_factory

    # Scores 1 - min(1, error): 0.5, 1, 0 (clamped), 0 (NaN), 0.75; (5 * 0.5 + 2.25) / 10.
    errors = {"trans_err": 0.5, "scale_err": 0.0, "orient_err": 2.0, "vel_err": float("nan"), "attr_err": 0.25}
    assert car_nds(0.5, errors, config_factory("detection_cvpr_2019")) == pytest.approx(0.475)


def test_iteration_names_and_score_rule():
    assert [parse_iteration(x) for x in ("FF", "ff", "0", "20", "50it", "50IT")] == [0, 0, 0, 20, 50, 50]
    with pytest.raises(ExportError, match="FF, or a number"):
        parse_iteration("last")
    assert score_from_psnr(10.0) == pytest.approx(0.9)
    assert score_from_psnr(float("nan")) == 0.0 and score_from_psnr(float("inf")) == 1.0
    assert score_from_psnr(100.0) == pytest.approx(1.0) and score_from_psnr(-5.0) == 0.0


def test_export_bad_input_names_the_file_and_record(tmp_path):
    run = _hand_made(tmp_path)
    with pytest.raises(ExportError, match=r"did not record iteration 20; it recorded FF, 50it"):
        export_run(run, "20", tmp_path / "x.json")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ExportError, match="no run_settings.json"):
        export_run(empty, "FF", tmp_path / "x.json")
    (empty / RUN_SETTINGS).write_text(json.dumps({"format_version": FORMAT_VERSION}))
    with pytest.raises(ExportError, match=r"empty/results: no result parts"):
        export_run(empty, "FF", tmp_path / "x.json")
    with pytest.raises(ExportError, match="no such run folder"):
        export_run(tmp_path / "absent", "FF", tmp_path / "x.json")
    other = write_table(tmp_path / "other", [_object_row("annA_CAM_FRONT", "annA", "S1", "CAM_FRONT", FRONT, 1)])
    with pytest.raises(ExportError, match=r"other: not the object table .* evaluated"):
        export_run(run, "FF", tmp_path / "x.json", data=other)
    (run / "run.json").unlink()
    with pytest.raises(ExportError, match=r"run.json: missing: the run did not finish"):
        export_run(run, "FF", tmp_path / "x.json")
    assert not (tmp_path / "x.json").exists()


@pytest.fixture(scope="module")
def truth_results(nuscenes_table, tmp_path_factory) -> tuple[Path, Path]:
    """Results files made from the table's ground truth (one box per annotation), exact and moved 1 m along x."""
    from supnerf_bench.curation.table import read_object_table

    rows = read_object_table(nuscenes_table, TABLE_COLUMNS + ["R_o2c", "T_o2c"]).to_pylist()
    by_ann: dict[str, list[ViewBox]] = {}
    for r in rows:
        by_ann.setdefault(r["ann_token"], []).append(view_box(r, r["R_o2c"], r["T_o2c"], 100.0))
    folder = tmp_path_factory.mktemp("truth")
    paths = []
    for name, shift in (("truth", 0.0), ("shifted", 1.0)):
        results: dict[str, list[dict]] = {}
        for views in by_ann.values():
            b = fuse_views(views)
            results.setdefault(b.sample_token, []).append(
                detection_record(b.T + [shift, 0.0, 0.0], b.R, b.wlh, b.score, "car", b.sample_token)
            )
        path = folder / f"{name}.json"
        path.write_text(json.dumps({"meta": {"use_camera": True}, "results": results}))
        paths.append(path)
    return paths[0], paths[1]


def test_ground_truth_boxes_score_ap_1_and_zero_errors_on_the_restricted_set(
    nuscenes_root, nuscenes_table, truth_results, tmp_path
):
    m = evaluate_detections(
        truth_results[0], nuscenes_root, VERSION, EVAL_SET, restrict=nuscenes_table, out=tmp_path / "m.json"
    )
    car = m["car"]
    assert car["ap"] == pytest.approx(1.0)
    assert all(v == pytest.approx(1.0) for v in car["ap_by_distance"].values())
    assert car["trans_err"] == pytest.approx(0.0, abs=1e-9)
    assert car["scale_err"] == pytest.approx(0.0, abs=1e-9)
    assert car["orient_err"] == pytest.approx(0.0, abs=1e-9)
    assert car["nds"] == pytest.approx(1.0)  # the synthetic cars are parked: AVE and AAE are 0 too
    n = m["restrict"]["annotations_in_eval_set"]
    assert car["ground_truth_boxes"] == car["predicted_boxes"] == n > 5
    assert m["restrict"]["dont_care_predictions"] == 0
    assert json.loads((tmp_path / "m.json").read_text())["car"]["ap"] == pytest.approx(1.0)
    # On all ground truth the same boxes miss every car the table left out: recall, hence AP, drops.
    everything = evaluate_detections(truth_results[0], nuscenes_root, VERSION, EVAL_SET, out=tmp_path / "all.json")
    assert everything["car"]["ground_truth_boxes"] > n and everything["car"]["ap"] < 0.9


def test_a_box_moved_1m_along_x_gives_ate_1(nuscenes_root, nuscenes_table, truth_results, tmp_path):
    m = evaluate_detections(
        truth_results[1], nuscenes_root, VERSION, EVAL_SET, restrict=nuscenes_table, out=tmp_path / "m.json"
    )
    car = m["car"]
    assert car["trans_err"] == pytest.approx(1.0, abs=1e-9)
    assert car["scale_err"] == pytest.approx(0.0, abs=1e-9) and car["orient_err"] == pytest.approx(0.0, abs=1e-9)
    # Matched at the 2 and 4 m thresholds, never at 0.5 m.
    assert car["ap_by_distance"]["0.5"] == 0.0
    assert car["ap_by_distance"]["2.0"] == pytest.approx(1.0) and car["ap_by_distance"]["4.0"] == pytest.approx(1.0)


def test_the_simulated_detector_is_scored_on_both_scopes(nuscenes_root, nuscenes_table, tmp_path, capsys):
    sim = nuscenes_root / "detections" / "fcos3d_simulated.json"
    code = cli_main(_evaluate_argv(sim, nuscenes_root, tmp_path / "all.json"))
    assert code == 0 and "car: AP" in capsys.readouterr().out
    code = cli_main(_evaluate_argv(sim, nuscenes_root, tmp_path / "restricted.json", "--restrict", str(nuscenes_table)))
    out = capsys.readouterr().out
    assert code == 0 and "annotations of" in out
    everything = json.loads((tmp_path / "all.json").read_text())
    restricted = json.loads((tmp_path / "restricted.json").read_text())
    assert 0.0 < everything["car"]["ap"] < 1.0 and 0.0 < restricted["car"]["ap"] < 1.0
    assert everything["results_meta"]["simulated"] is True and everything["scope"] == "all"
    # Detections of objects outside the table are don't-care on the restricted set, not false positives.
    assert restricted["restrict"]["dont_care_predictions"] > 0
    assert restricted["car"]["predicted_boxes"] < everything["car"]["predicted_boxes"]
    # The simulated errors (about 0.85 m, 10 degrees) show in the TP errors.
    assert 0.1 < everything["car"]["trans_err"] < 2.0 and 0.02 < everything["car"]["orient_err"] < 1.0


def _bad(tmp_path: Path, name: str, data) -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_evaluation_bad_input_names_the_file_and_record(nuscenes_root, nuscenes_table, truth_results, tmp_path):
    def run(results, **kw):
        return evaluate_detections(
            results,
            kw.pop("dataroot", nuscenes_root),
            kw.pop("version", VERSION),
            kw.pop("eval_set", EVAL_SET),
            out=tmp_path / "m.json",
            **kw,
        )

    box = json.loads(truth_results[0].read_text())["results"]
    token, boxes = next(iter(box.items()))
    with pytest.raises(DetectionEvalError, match=r"bad1.json: not nuScenes detection results"):
        run(_bad(tmp_path, "bad1.json", {"results": []}))
    with pytest.raises(DetectionEvalError, match=r"bad2.json: not valid JSON"):
        run(_bad(tmp_path, "bad2.json", "{"))
    no_size = [{k: v for k, v in boxes[0].items() if k != "size"}]
    with pytest.raises(DetectionEvalError, match=rf"bad3.json: results\['{token}'\]\[0\]: missing size"):
        run(_bad(tmp_path, "bad3.json", {"meta": {}, "results": {token: no_size}}))
    nan = [{**boxes[0], "translation": [float("nan"), 0.0, 0.0]}]
    with pytest.raises(DetectionEvalError, match=r"translation must be 3 finite numbers"):
        run(_bad(tmp_path, "bad4.json", {"meta": {}, "results": {token: nan}}))
    with pytest.raises(DetectionEvalError, match=r"bad5.json: boxes in the camera frame"):
        run(_bad(tmp_path, "bad5.json", {"meta": {"frame": "camera"}, "results": {}}))
    with pytest.raises(DetectionEvalError, match=r"bad6.json: sample 'nope' .* is not in"):
        run(_bad(tmp_path, "bad6.json", {"meta": {}, "results": {"nope": []}}))
    with pytest.raises(DetectionEvalError, match=r"--eval-set val: the devkit scores it on a version ending in"):
        run(truth_results[0], eval_set="val")
    with pytest.raises(DetectionEvalError, match=r"none of its \d+ samples is in --eval-set mini_train"):
        run(truth_results[0], eval_set="mini_train")
    kitti = write_table(
        tmp_path / "kitti", [_object_row("o", "a", "s", "CAM", FRONT, 1, dataset="kitti")], dataset="kitti"
    )
    with pytest.raises(DetectionEvalError, match=r"--restrict .*kitti: a table of kitti, not nuScenes"):
        run(truth_results[0], restrict=kitti)
    foreign = write_table(tmp_path / "foreign", [_object_row("annA_CAM_FRONT", "annA", "S1", "CAM_FRONT", FRONT, 1)])
    with pytest.raises(DetectionEvalError, match=r"\[annA_CAM_FRONT\]: annotation 'annA' is not in .*another dataset"):
        run(truth_results[0], restrict=foreign)
    assert not (tmp_path / "m.json").exists()


def _evaluate_argv(results: Path, nuscenes_root: Path, out: Path, *extra: str) -> list[str]:
    """``supbench evaluate-detections`` of ``results`` on the tiny world's eval set, into ``out``."""
    return [
        "evaluate-detections",
        "--detections",
        str(results),
        "--dataroot",
        str(nuscenes_root),
        "--version",
        VERSION,
        "--eval-set",
        EVAL_SET,
        *extra,
        "--out",
        str(out),
    ]


def _tiny_supnerf_run(nuscenes_table: Path, tmp_path: Path) -> Path:
    """A real (tiny) SUP-NeRF checkpoint, run by the CLI on 6 objects at FF and 1 iteration."""
    import torch

    from supnerf_bench.models.train import train

    from .test_models_train import tiny

    torch.set_num_threads(1)
    cfg = tiny("supnerf")
    cfg.render.grid = 4
    train(cfg, nuscenes_table, tmp_path / "ckpt", steps=2, progress=False, log=lambda _m: None)
    run = tmp_path / "run"
    argv = ["run", "--method", "supnerf", "--data", str(nuscenes_table), "--checkpoint", str(tmp_path / "ckpt")]
    assert cli_main([*argv, "--iters", "1", "--record", "0,1", "--limit", "6", "--out", str(run), "--quiet"]) == 0
    return run


def _export_and_score(run: Path, nuscenes_root: Path, nuscenes_table: Path, tmp_path: Path, capsys) -> list[Path]:
    """The run exported at FF and 1it, each scored on all ground truth and on the table's annotations."""
    metrics = []
    for it in ("FF", "1"):
        results = tmp_path / f"supnerf-{it}.json"
        argv = ["export", "--run", str(run), "--format", "nuscenes-detection", "--iteration", it]
        assert cli_main([*argv, "--out", str(results)]) == 0
        assert "exported" in capsys.readouterr().out
        data = json.loads(results.read_text())
        assert sum(len(b) for b in data["results"].values()) == data["meta"]["supbench"]["annotations"] <= 6
        for restrict in ([], ["--restrict", str(nuscenes_table)]):
            out = tmp_path / f"m-{it}-{len(restrict)}.json"
            assert cli_main(_evaluate_argv(results, nuscenes_root, out, *restrict)) == 0
            assert f"metrics -> {out}" in capsys.readouterr().out
            metrics.append(out)
    return metrics


def test_cli_export_evaluate_and_report_end_to_end(nuscenes_root, nuscenes_table, truth_results, tmp_path, capsys):
    """A real (tiny) SUP-NeRF run on the synthetic world, exported at FF and 1it, scored, reported."""
    run = _tiny_supnerf_run(nuscenes_table, tmp_path)
    capsys.readouterr()
    metrics = _export_and_score(run, nuscenes_root, nuscenes_table, tmp_path, capsys)
    # --restrict RUN: the annotations that run evaluated; the ground truth scores AP 1 on exactly those.
    exported = json.loads((tmp_path / "supnerf-FF.json").read_text())["meta"]["supbench"]["annotations"]
    m = evaluate_detections(truth_results[0], nuscenes_root, VERSION, EVAL_SET, restrict=run, out=tmp_path / "t.json")
    assert m["restrict"]["kind"] == "run" and m["restrict"]["annotations"] == exported
    assert m["car"]["ground_truth_boxes"] == m["restrict"]["annotations_in_eval_set"] == exported
    assert m["car"]["ap"] == pytest.approx(1.0) and m["car"]["trans_err"] == pytest.approx(0.0, abs=1e-9)
    sim = tmp_path / "sim.json"
    fcos = nuscenes_root / "detections" / "fcos3d_simulated.json"
    assert cli_main(_evaluate_argv(fcos, nuscenes_root, sim, "--restrict", str(nuscenes_table))) == 0
    report = ["report", "--results", str(run), "--out", str(tmp_path / "report"), "--format", "md,csv"]
    assert cli_main([*report, "--detection-eval", *map(str, metrics), str(sim)]) == 0
    readme = (tmp_path / "report" / "README.md").read_text()
    assert "## As detections (nuScenes detection metrics)" in readme
    assert "### As detections: all ground truth of mini_val" in readme
    assert "### As detections: the annotations of" in readme
    for label in ("| SUP-NeRF FF |", "| SUP-NeRF 1it |", "| FCOS3D (simulated) |"):
        assert label in readme
    restricted = [p for p in (tmp_path / "report" / "tables").glob("detections_mini_val_restricted_*.csv")]
    assert len(restricted) == 1
    lines = restricted[0].read_text().splitlines()
    assert lines[1].startswith("FCOS3D (simulated),measured,") and len(lines) == 4


def test_cli_errors_use_one_style(tmp_path, capsys):
    assert cli_main(["export", "--run", str(tmp_path / "absent"), "--out", str(tmp_path / "r.json")]) == 2
    assert capsys.readouterr().err.startswith("supbench export: error: --run ")
    assert (
        cli_main(
            [
                "evaluate-detections",
                "--detections",
                str(tmp_path / "r.json"),
                "--dataroot",
                str(tmp_path),
                "--version",
                VERSION,
                "--eval-set",
                EVAL_SET,
            ]
        )
        == 2
    )
    assert capsys.readouterr().err.startswith("supbench evaluate-detections: error: results file ")
    bad = tmp_path / "metrics.json"
    bad.write_text("{}")
    assert cli_main(["report", "--out", str(tmp_path / "rep"), "--detection-eval", str(bad)]) == 2
    assert "not a metrics file of `supbench evaluate-detections`" in capsys.readouterr().err


def test_export_never_writes_into_the_run_or_its_table(tmp_path, capsys):
    run = _hand_made(tmp_path)
    before = (run / "run.json").read_bytes()
    code = cli_main(["export", "--run", str(run), "--iteration", "50", "--out", str(run / "run.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert err == (
        f"supbench export: error: {run / 'run.json'} [--out]: lies inside the command's input --run {run}: "
        "choose an output outside it\n"
    )
    assert (run / "run.json").read_bytes() == before
    table = tmp_path / "table"
    code = cli_main(["export", "--run", str(run), "--iteration", "50", "--out", str(table / "boxes.json")])
    err = capsys.readouterr().err
    assert code == 2 and err == (
        f"supbench export: error: {table / 'boxes.json'} [--out]: lies inside the command's "
        f"input the run's object table (run.json data) {table}: choose an output outside it\n"
    )
    assert not (table / "boxes.json").exists()


def test_evaluate_detections_never_replaces_its_results(nuscenes_root, truth_results, tmp_path, capsys):
    results = tmp_path / "results.json"
    results.write_bytes(truth_results[0].read_bytes())
    before = results.read_bytes()
    base = ["evaluate-detections", "--dataroot", str(nuscenes_root), "--version", VERSION, "--eval-set", EVAL_SET]
    assert cli_main([*base, "--detections", str(results), "--out", str(results)]) == 2
    assert capsys.readouterr().err == (
        f"supbench evaluate-detections: error: {results} [--out]: is the command's "
        f"input --detections {results}: writing it would replace what is being read; "
        "choose another output\n"
    )
    assert results.read_bytes() == before
    # Nor over the tables the devkit reads.
    table = nuscenes_root / VERSION / "sample.json"
    assert cli_main([*base, "--detections", str(results), "--out", str(table)]) == 2
    assert "lies inside the command's input --dataroot/--version" in capsys.readouterr().err
