"""Masks of an authors' ``pred_instance`` folder: JSON read up front, each PNG when its image is curated."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from supnerf_bench.curation.masks_index import MasksIndex, read_pred_instance
from supnerf_bench.curation.views import CurationError


def _folder(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray]:
    """``pred_instance/CAM_FRONT/img_a.{json,_0.png,_1.png}``: a 6x8 car mask and a 6x8 person mask."""
    cam = tmp_path / "pred_instance" / "CAM_FRONT"
    cam.mkdir(parents=True)
    car = np.zeros((6, 8), np.uint8)
    car[1:4, 2:7] = 255
    person = np.zeros((6, 8), np.uint8)
    person[4:6, 0:2] = 255
    cv2.imwrite(str(cam / "img_a_0.png"), car)
    cv2.imwrite(str(cam / "img_a_1.png"), person)
    preds = {"scores": [0.9, 0.6], "labels": ["car 90%", "person 60%"], "boxes": [[2, 1, 7, 4], [0, 4, 2, 6]]}
    (cam / "img_a.json").write_text(json.dumps(preds))
    return tmp_path / "pred_instance", car > 127, person > 127


def test_the_masks_of_an_image_are_its_pngs(tmp_path):
    folder, car, person = _folder(tmp_path)
    index = MasksIndex.load(folder)
    assert index.images() == {"samples/CAM_FRONT/img_a.jpg"}
    got = index.get("samples/CAM_FRONT/img_a.jpg", (6, 8))
    assert got.labels == ["car", "person"] and got.scores.tolist() == [0.9, 0.6]
    assert np.array_equal(got.masks[0], car) and np.array_equal(got.masks[1], person)
    assert got.boxes.tolist() == [[2, 1, 7, 4], [0, 4, 2, 6]]
    # The same masks as the eager reader's records (PNG -> RLE), which `supbench masks` tables hold.
    eager = MasksIndex(read_pred_instance(folder), str(folder)).get("samples/CAM_FRONT/img_a.jpg", (6, 8))
    assert all(np.array_equal(a, b) for a, b in zip(eager.masks, got.masks))


def test_a_missing_png_is_an_error_when_its_image_is_curated(tmp_path):
    folder, _, _ = _folder(tmp_path)
    (folder / "CAM_FRONT" / "img_a_1.png").unlink()
    index = MasksIndex.load(folder)  # the JSON is fine: nothing is read yet
    with pytest.raises(CurationError, match=r"img_a_1\.png \[img_a#1\]: instance PNG missing or unreadable"):
        index.get("samples/CAM_FRONT/img_a.jpg", (6, 8))


def test_a_png_of_another_size_than_the_image_is_an_error(tmp_path):
    folder, _, _ = _folder(tmp_path)
    with pytest.raises(CurationError, match=r"img_a_0\.png \[img_a#0\]: mask size 6x8 differs from the image's 6x9"):
        MasksIndex.load(folder).get("samples/CAM_FRONT/img_a.jpg", (6, 9))


def test_a_bad_json_still_fails_at_load(tmp_path):
    folder, _, _ = _folder(tmp_path)
    (folder / "CAM_FRONT" / "img_a.json").write_text(json.dumps({"scores": [0.9], "labels": []}))
    with pytest.raises(CurationError, match="differ in length"):
        MasksIndex.load(folder)
