"""Object lists in the authors' index format: written by curate, read by ``run --objects``."""

from __future__ import annotations

import json

import pytest
import torch

from supnerf_bench.curation.object_index import (
    ObjectIndexError,
    index_pair,
    read_object_index,
    select_rows,
)
from supnerf_bench.curation.table import read_object_table
from supnerf_bench.models.train import train
from supnerf_bench.run.driver import run_benchmark

from .test_models_train import tiny


def test_pairs_per_dataset():
    assert index_pair({"dataset": "nuscenes", "ann_token": "abc", "camera": "CAM_FRONT", "object_id": "x"}) == (
        "abc",
        "CAM_FRONT",
    )
    # KITTI: the frame and the object's line in label_2, as kitti.val.Car.json lists them.
    assert index_pair({"dataset": "kitti", "object_id": "000025_2"}) == ("000025", "2")
    assert index_pair({"dataset": "waymo", "object_id": "seg/123/2/oid_x"}) == ("seg/123/2", "oid_x")


def test_select_keeps_the_listed_twin_and_counts_the_missing():
    rows = [
        {"dataset": "nuscenes", "ann_token": "a", "camera": c, "object_id": f"a_{c}"} for c in ("CAM_FRONT", "CAM_BACK")
    ]
    keep, missing = select_rows(rows, [("a", "CAM_BACK"), ("zz", "CAM_FRONT")])
    assert keep == [1] and missing == [("zz", "CAM_FRONT")]


@pytest.mark.parametrize(
    "text,expect",
    [
        ("{", "not valid JSON"),
        ('{"samples": []}', "no 'all_valid_samples' list"),
        ('{"all_valid_samples": [["a"]]}', r"\[all_valid_samples\[0\]\]: expected a pair"),
    ],
)
def test_bad_index_files(tmp_path, text, expect):
    p = tmp_path / "index.json"
    p.write_text(text)
    with pytest.raises(ObjectIndexError, match=expect):
        read_object_index(p)


def test_curate_writes_the_index_and_run_restricts_to_it(nuscenes_table, tmp_path):
    index = json.loads((nuscenes_table / "objects_index.json").read_text())["all_valid_samples"]
    rows = read_object_table(nuscenes_table, ["ann_token", "camera"]).to_pylist()
    assert sorted(map(tuple, index)) == sorted((r["ann_token"], r["camera"]) for r in rows)
    torch.set_num_threads(1)
    cfg = tiny("supnerf")
    cfg.render.grid = 4
    train(cfg, nuscenes_table, tmp_path / "ckpt", steps=2, progress=False, log=lambda _m: None)
    mine = tmp_path / "mine.json"
    mine.write_text(json.dumps({"all_valid_samples": index[:2] + [["not-a-token", "CAM_FRONT"]]}))
    run = run_benchmark(
        "supnerf",
        nuscenes_table,
        tmp_path / "ckpt",
        tmp_path / "run",
        iters=0,
        record=(0,),
        objects=mine,
        progress=False,
        log=lambda _m: None,
    )
    assert run["summary"][0]["objects"] == 2
    assert run["objects_index"]["found"] == 2 and run["objects_index"]["missing"] == 1
    assert run["objects_index"]["missing_examples"] == [["not-a-token", "CAM_FRONT"]]
