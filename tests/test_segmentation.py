"""`supbench masks` and `supbench train-masks`.

Known masks-table rows, weights errors, resumption, the demo detector.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from supnerf_bench.masks import decode_rle, read_masks_table, rle_run_lengths
from supnerf_bench.segmentation.architectures import (
    COCO_CATEGORIES,
    COCO_VEHICLE_CLASSES,
    DemoDetectorConfig,
    build_demo_detector,
)
from supnerf_bench.segmentation.evaluate import mask_ap
from supnerf_bench.segmentation.images import list_images
from supnerf_bench.segmentation.predict import MasksConfig, MasksRunError, predict_masks, prediction_records
from supnerf_bench.segmentation.weights import Prediction, WeightsError, load_detector, write_demo_detector
from tests.conftest import kill_after_first_file

REPO = Path(__file__).resolve().parents[1]
DEMO_WEIGHTS = REPO / "models" / "maskrcnn-demo.pt"
H, W = 450, 800


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "supnerf_bench.cli", *args], capture_output=True, text=True, cwd=REPO)


def _rect(y0: int, y1: int, x0: int, x1: int, h: int = H, w: int = W) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


class HandMadeDetector:
    """A stand-in for Mask R-CNN: every image gets the same three instances."""

    def __call__(self, images: list[np.ndarray]) -> list[Prediction]:
        out = []
        for im in images:
            h, w = im.shape[:2]
            masks = np.stack([_rect(10, 20, 30, 50, h, w), _rect(100, 140, 200, 260, h, w), _rect(0, 5, 0, 5, h, w)])
            out.append(
                Prediction(
                    boxes=np.array([[29.5, 9.25, 50.0, 20.0], [199, 99, 261, 141], [0, 0, 5, 5]]),
                    labels=["car", "person", "car"],
                    scores=np.array([0.91234567, 0.8, 0.3]),
                    masks=masks,
                )
            )
        return out


@pytest.fixture(scope="module")
def random_demo_weights(tmp_path_factory) -> Path:
    """A demo detector with seeded random weights: it detects nothing real, but deterministically."""
    torch.manual_seed(0)
    cfg = DemoDetectorConfig()
    path = tmp_path_factory.mktemp("weights") / "detector.pt"
    return write_demo_detector(path, build_demo_detector(cfg), cfg, {"note": "random weights, for tests"})


# ----------------------------------------------------------------------------------------------- rows


def test_hand_made_detection_gives_the_expected_row():
    cfg = MasksConfig()  # score >= 0.5, COCO's vehicle classes
    rows = prediction_records(
        "samples/CAM_FRONT/x.jpg", H, W, HandMadeDetector()([np.zeros((H, W, 3), np.uint8)])[0], cfg
    )
    # The person is not a vehicle class, the second car is below 0.5: one row is left.
    assert len(rows) == 1
    r = rows[0]
    assert (r.image, r.label, r.score, r.height, r.width) == ("samples/CAM_FRONT/x.jpg", "car", 0.9123, H, W)
    assert r.box == (29.5, 9.25, 50.0, 20.0)
    # Column-major runs, by hand: 30 empty columns and 10 rows, then per column 10 set, 440 clear.
    runs = [30 * H + 10] + [10, H - 10] * 19 + [10, H * W - (30 * H + 10) - 19 * H - 10]
    assert rle_run_lengths(r.rle) == runs
    assert np.array_equal(decode_rle(r.rle, H, W), _rect(10, 20, 30, 50))


def test_score_and_class_filters():
    pred = HandMadeDetector()([np.zeros((H, W, 3), np.uint8)])[0]
    every = prediction_records("a.png", H, W, pred, MasksConfig(score_threshold=0.0, classes=None))
    assert [(r.label, r.score) for r in every] == [("car", 0.9123), ("person", 0.8), ("car", 0.3)]
    people = prediction_records("a.png", H, W, pred, MasksConfig(score_threshold=0.5, classes=("person",)))
    assert [(r.label, r.score) for r in people] == [("person", 0.8)]
    assert prediction_records("a.png", H, W, pred, MasksConfig(score_threshold=0.95, classes=None)) == []
    empty = Prediction(pred.boxes[:1], ["car"], np.array([0.9]), np.zeros((1, H, W), bool))
    assert prediction_records("a.png", H, W, empty, MasksConfig()) == []  # an empty mask is no instance
    with pytest.raises(ValueError, match="score-threshold"):
        MasksConfig(score_threshold=1.5)


def test_coco_ids_map_to_names():
    from torchvision.models.detection import MaskRCNN_ResNet50_FPN_Weights

    assert len(COCO_CATEGORIES) == 91
    assert (COCO_CATEGORIES[1], COCO_CATEGORIES[3], COCO_CATEGORIES[6], COCO_CATEGORIES[8]) == (
        "person",
        "car",
        "bus",
        "truck",
    )
    assert COCO_CATEGORIES[12] == "N/A" and COCO_CATEGORIES[90] == "toothbrush"
    assert list(COCO_CATEGORIES) == MaskRCNN_ResNet50_FPN_Weights.COCO_V1.meta["categories"]
    assert set(COCO_VEHICLE_CLASSES) <= set(COCO_CATEGORIES)


def test_detector_labels_are_written_as_names(random_demo_weights):
    from supnerf_bench.segmentation.weights import TorchvisionDetector

    loaded = load_detector(random_demo_weights)
    assert loaded.classes == ("__background__", "car", "truck", "person")

    class Fixed(torch.nn.Module):
        def forward(self, x):
            return [
                {
                    "boxes": torch.tensor([[1.0, 2.0, 3.0, 4.0]]),
                    "labels": torch.tensor([2]),
                    "scores": torch.tensor([0.7]),
                    "masks": torch.ones(1, 1, 6, 8) * 0.6,
                }
            ]

    loaded.model = Fixed()
    pred = TorchvisionDetector(loaded)([np.zeros((6, 8, 3), np.uint8)])[0]
    assert pred.labels == ["truck"] and pred.masks.shape == (1, 6, 8) and pred.masks.all()


# ----------------------------------------------------------------------------------------------- weights


def test_weights_of_another_architecture_are_refused(random_demo_weights, tmp_path):
    with pytest.raises(WeightsError, match="not --arch maskrcnn_resnet50_fpn.*maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth"):
        load_detector(random_demo_weights, arch="maskrcnn_resnet50_fpn")
    bare = tmp_path / "bare.pth"
    torch.save(load_detector(random_demo_weights).model.state_dict(), bare)
    with pytest.raises(
        WeightsError,
        match=r"does not hold the weights of --arch maskrcnn_resnet50_fpn_v2: tensors "
        r"missing \d+ .*maskrcnn_resnet50_fpn_v2_coco-73cbd019.pth",
    ):
        load_detector(bare, arch="maskrcnn_resnet50_fpn_v2")
    with pytest.raises(WeightsError, match="fit no known architecture"):
        load_detector(bare)


def test_truncated_missing_and_pickled_weights_are_refused(random_demo_weights, tmp_path):
    cut = tmp_path / "cut.pt"
    data = random_demo_weights.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(WeightsError, match=f"{cut}.*truncated"):
        load_detector(cut)
    with pytest.raises(WeightsError, match="not found.*maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth.*never downloaded"):
        load_detector(tmp_path / "absent.pth", arch="maskrcnn_resnet50_fpn")
    evil = tmp_path / "evil.pt"
    torch.save({"state_dict": {}, "hook": Path("/")}, evil)
    with pytest.raises(WeightsError, match="refused"):
        load_detector(evil)


def test_a_torchvision_file_loads_by_its_parameter_names(tmp_path):
    from supnerf_bench.segmentation.architectures import build_network

    torch.manual_seed(0)
    path = tmp_path / "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth"
    torch.save(build_network("maskrcnn_resnet50_fpn").state_dict(), path)
    loaded = load_detector(path)
    assert loaded.arch == "maskrcnn_resnet50_fpn" and loaded.classes[3] == "car"
    assert loaded.published is False  # random weights: not the published file whose name it borrows


# ----------------------------------------------------------------------------------------------- runs


def test_predict_writes_manifest_and_refuses_other_inputs(nuscenes_root, tmp_path):
    images = list_images("nuscenes", nuscenes_root, "all")
    assert len(images.keys) == 2 * 3 * 6 and images.keys == tuple(sorted(images.keys))
    out = tmp_path / "masks.jsonl"
    cfg = MasksConfig(limit=5, shard_size=2)
    m = predict_masks(
        images, HandMadeDetector(), out, {"weights_sha256": "x"}, cfg, progress=False, log=lambda _m: None
    )
    rows = read_masks_table(out)
    assert m["images"] == 5 and m["shards"] == 3 and m["masks"] == 5 == len(rows)
    assert m["masks_per_class"] == {"car": 5} and m["inputs"]["score_threshold"] == 0.5
    assert not out.with_name("masks.jsonl.parts").exists()
    # The five images are spread over the sorted list, not its first five.
    assert [r.image for r in rows] == [images.keys[(i * 36) // 5] for i in range(5)]
    with pytest.raises(MasksRunError, match="other inputs.*score_threshold differ.*--overwrite"):
        predict_masks(
            images,
            HandMadeDetector(),
            out,
            {"weights_sha256": "x"},
            MasksConfig(limit=5, shard_size=2, score_threshold=0.6),
            progress=False,
            log=lambda _m: None,
        )
    again = predict_masks(
        images, HandMadeDetector(), out, {"weights_sha256": "x"}, cfg, progress=False, log=lambda _m: None
    )
    assert again == m


def test_masks_cli_resumes_after_sigkill(nuscenes_root, random_demo_weights, tmp_path):
    args = [
        "nuscenes",
        "--dataroot",
        str(nuscenes_root),
        "--split",
        "all",
        "--weights",
        str(random_demo_weights),
        "--max-images",
        "6",
        "--shard-size",
        "2",
        "--score-threshold",
        "0.05",
        "--classes",
        "all",
        "--quiet",
    ]
    # Every run in a process of its own: the same torch thread count, so the same floating-point order
    # (this test process's thread settings are whatever earlier tests left).
    whole = tmp_path / "whole.parquet"
    r = _cli("masks", *args, "--out", str(whole))
    assert r.returncode == 0, r.stderr
    killed = tmp_path / "killed.parquet"
    parts = tmp_path / "killed.parquet.parts"
    cmd = [sys.executable, "-m", "supnerf_bench.cli", "masks", *args, "--out", str(killed)]
    done = kill_after_first_file(cmd, parts, "shard-*.jsonl")
    assert done and not killed.exists()
    r = _cli("masks", *args, "--out", str(killed))
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "killed.parquet.manifest.json").read_text())
    assert m["shards"] == 3 and m["shards_resumed"] >= 1
    assert read_masks_table(killed) == read_masks_table(whole)
    assert m["inputs"]["arch"] == "maskrcnn_demo" and len(m["inputs"]["weights_sha256"]) == 64
    assert {"torch", "torchvision", "toolkit"} <= set(m["inputs"])


def test_masks_cli_errors_are_one_line(nuscenes_root, random_demo_weights, tmp_path, capsys):
    from supnerf_bench.cli import main

    base = ["masks", "nuscenes", "--dataroot", str(nuscenes_root), "--out", str(tmp_path / "m.jsonl")]
    cases = [
        (
            ["--weights", str(tmp_path / "none.pth"), "--arch", "maskrcnn_resnet50_fpn"],
            "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth",
        ),
        (
            ["--weights", str(random_demo_weights), "--classes", "car,giraffe"],
            "giraffe not among the maskrcnn_demo classes",
        ),
        (["--weights", str(random_demo_weights), "--cameras", "CAM_TOP"], "no camera CAM_TOP"),
        (["--weights", str(random_demo_weights), "--out", str(tmp_path / "m.txt")], "must end in .jsonl or .parquet"),
        (["--weights", str(random_demo_weights), "--batch-size", "0"], "--batch-size 0: must be >= 1"),
    ]
    for extra, message in cases:
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err


# ----------------------------------------------------------------------------------------------- truth, AP


def test_world_writes_exact_instance_masks(nuscenes_root, tiny_scale):
    from supnerf_bench.synth.nuscenes_writer import GT_MASKS_FILE, render_view

    truth = read_masks_table(nuscenes_root / GT_MASKS_FILE)
    assert truth and all(r.score == 1.0 for r in truth)
    from supnerf_bench.curation.nuscenes import open_nuscenes

    nusc = open_nuscenes(str(nuscenes_root), tiny_scale.nuscenes_version)
    scene = next(s for s in nusc.scene if s["name"] == tiny_scale.nuscenes_scenes[0].name)
    sample = nusc.get("sample", scene["first_sample_token"])
    first = nusc.get("sample_data", sample["data"]["CAM_FRONT"])["filename"]
    # The first scene's first keyframe, re-rendered by the generator: each true mask is one actor's pixels.
    render = render_view(0, tiny_scale, 0, 0, "CAM_FRONT")
    masks = [decode_rle(r.rle, r.height, r.width) for r in truth if r.image == first]
    assert masks
    for m in masks:
        (actor_id,) = np.unique(render.instance[m])
        assert np.array_equal(m, render.instance == actor_id)


def test_mask_ap_known_answers(nuscenes_root):
    from supnerf_bench.synth.nuscenes_writer import GT_MASKS_FILE

    truth = read_masks_table(nuscenes_root / GT_MASKS_FILE)
    keys = {r.image for r in truth}
    perfect = mask_ap(truth, truth, keys)
    assert perfect["AP"] == pytest.approx(1.0) and perfect["AP50"] == pytest.approx(1.0)
    assert perfect["truth_instances"] == sum(r.label == "car" for r in truth)
    assert mask_ap(truth, [], keys)["AP"] == 0.0
    # Half the cars found (perfectly, at the top of the ranking): AP50 is the recall reached, one half.
    cars = [r for r in truth if r.label == "car"]
    half = cars[: len(cars) // 2]
    assert mask_ap(truth, half, keys)["AP50"] == pytest.approx(len(half) / len(cars), abs=0.02)


# ----------------------------------------------------------------------------------------------- training


def test_train_masks_cli_trains_resumes_and_refuses_other_settings(nuscenes_root, tmp_path, capsys):
    from supnerf_bench.cli import main

    out = tmp_path / "train"
    base = [
        "train-masks",
        "--dataroot",
        str(nuscenes_root),
        "--split",
        "all",
        "--out",
        str(out),
        "--quiet",
        "--batch-size",
        "1",
    ]
    assert main([*base, "--steps", "2"]) == 0
    loaded = load_detector(out / "detector.pt")
    assert loaded.arch == "maskrcnn_demo" and loaded.training["images"] == 36
    assert [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()] == [2]
    capsys.readouterr()
    assert main([*base, "--steps", "2"]) == 0
    assert "resuming" in capsys.readouterr().out
    assert main([*base, "--steps", "3"]) == 2
    assert "other settings (config differ)" in capsys.readouterr().err


@pytest.mark.skipif(not DEMO_WEIGHTS.exists(), reason="models/maskrcnn-demo.pt not trained yet")
def test_demo_detector_finds_the_cars_of_a_fixed_image(nuscenes_root):
    from supnerf_bench.segmentation.images import ImageReader
    from supnerf_bench.segmentation.weights import TorchvisionDetector
    from supnerf_bench.synth.nuscenes_writer import GT_MASKS_FILE

    truth = read_masks_table(nuscenes_root / GT_MASKS_FILE)
    images = list_images("nuscenes", nuscenes_root, "val", cameras=("CAM_BACK",))
    key = images.keys[0]  # scene-0103's first CAM_BACK image: a val scene the detector never saw
    cars = (decode_rle(r.rle, r.height, r.width) for r in truth if r.image == key and r.label == "car")
    big_cars = [m for m in cars if m.sum() >= 2500]  # the curation's mask-pixel rule
    assert len(big_cars) == 4, "the fixed image has four cars of at least 2500 pixels"
    pred = TorchvisionDetector(load_detector(DEMO_WEIGHTS))([ImageReader(images).read(key)])[0]
    found = [m for m, label, s in zip(pred.masks, pred.labels, pred.scores) if label == "car" and s >= 0.5]
    # The bound: every one of them found with mask IoU >= 0.6 (measured 0.65 to 0.90 when the card was
    # written). A weak detector (mask AP 0.14 on the val split) still finds the large cars it is used for.
    for gt in big_cars:
        best = max((np.logical_and(gt, m).sum() / np.logical_or(gt, m).sum() for m in found), default=0.0)
        assert best >= 0.6, f"a car of {gt.sum()} pixels is found with mask IoU {best:.2f} only"
