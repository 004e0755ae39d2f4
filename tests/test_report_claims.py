"""The Claims page (supnerf_bench/claims/): verdict rules on hand-made numbers, the page end to end."""

from __future__ import annotations

import json

import pytest
import torch

from supnerf_bench.claims.verdicts import (
    NOT_REPRODUCED,
    NOT_RUN,
    PARTLY,
    REPRODUCED,
    verdict_basin,
    verdict_departures,
    verdict_depth,
    verdict_ff_vs_autorf,
    verdict_frames,
    verdict_freeze,
    verdict_headline,
    verdict_invariance,
    verdict_shortcut,
)
from supnerf_bench.cli import main as cli_main
from supnerf_bench.models.train import train
from supnerf_bench.run.config import TestTimeVariants
from supnerf_bench.run.driver import run_benchmark

from .browser import check_page_in_chromium
from .test_models_train import tiny


def test_basin_verdict_on_hand_made_numbers():
    assert verdict_basin(0.4, 0.02, 7.5).verdict == REPRODUCED
    assert verdict_basin(0.4, 0.30, 7.5).verdict == PARTLY  # wide basin, floor holds
    assert verdict_basin(0.05, 0.0, 2.0).verdict == NOT_REPRODUCED
    v = verdict_basin(0.4, 0.02, 1.0)
    assert v.verdict == PARTLY and "below the claimed floor" in v.reason and "1.0 deg" in v.decisive
    assert verdict_basin(0.4, float("nan"), 7.0).verdict == NOT_RUN


def test_depth_frames_and_invariance_verdicts():
    assert verdict_depth(0.1, 0.5).verdict == REPRODUCED
    assert verdict_depth(0.6, 0.5).verdict == NOT_REPRODUCED
    assert verdict_depth(0.1, 0.05).verdict == PARTLY
    assert verdict_frames(6, 7).verdict == REPRODUCED
    assert verdict_frames(4, 7).verdict == PARTLY
    assert verdict_frames(1, 7).verdict == NOT_REPRODUCED
    assert verdict_frames(0, 0).verdict == NOT_RUN
    assert verdict_invariance(0.5, 0.03, 8.0, 0.9).verdict == REPRODUCED
    assert verdict_invariance(0.5, 0.03, 1.0, 0.05).verdict == PARTLY
    assert verdict_invariance(5.0, 0.3, 5.0, 0.4).verdict == NOT_REPRODUCED


def test_shortcut_freeze_autorf_and_departure_verdicts():
    assert verdict_shortcut((10.12, 7.01), (9.22, 7.07)).verdict == REPRODUCED  # the paper's own numbers
    assert verdict_shortcut((10.0, 9.5), (9.0, 9.5)).verdict == PARTLY
    assert verdict_shortcut((7.0, 8.0), (7.0, 8.0)).verdict == NOT_REPRODUCED
    # The paper's tab:exp:ablation:freeze:pose: 50it changes RE by -1% (nuScenes) and TE by -7%.
    paper = {
        "nuscenes": ((7.01 - 7.07) / 7.01, (0.68 - 0.73) / 0.68),
        "kitti": ((6.79 - 6.89) / 6.79, 0.047),
        "waymo": ((10.01 - 10.6) / 10.01, 0.083),
    }
    assert verdict_freeze(paper).verdict == REPRODUCED
    assert verdict_freeze({**paper, "kitti": (0.3, 0.0)}).verdict == PARTLY
    assert verdict_freeze({"nuscenes": (0.5, 0.5)}).verdict == NOT_REPRODUCED
    ok = (7.0, 88.0, 0.7, 6.0)
    assert verdict_ff_vs_autorf({"nuscenes": ok, "kitti": ok, "waymo": ok}).verdict == REPRODUCED
    assert verdict_ff_vs_autorf({"nuscenes": ok, "kitti": (90.0, 88.0, 0.7, 6.0), "waymo": ok}).verdict == PARTLY
    assert verdict_departures({"a": (1.0, 0.5), "b": (4.77, 0.01)}).verdict == REPRODUCED
    assert verdict_departures({"a": (0.1, 0.5), "b": (4.77, 0.01)}).verdict == PARTLY
    assert verdict_departures({"a": (0.1, 0.5)}).verdict == NOT_REPRODUCED


def test_headline_verdict_on_the_paper_numbers_and_its_reverse():
    paper_sup = {"re_mean": 7.01, "re_median": 4.0, "te_mean": 0.68, "te_median": 0.5}
    paper_fcos = {"re_mean": 9.77, "re_median": 5.0, "te_mean": 0.85, "te_median": 0.6}
    v = verdict_headline(paper_sup, paper_fcos)
    assert v.verdict == REPRODUCED and "RE mean 7.0 vs 9.8 deg" in v.decisive
    assert verdict_headline(paper_fcos, paper_sup).verdict == NOT_REPRODUCED
    # The demo's shape today: better medians, a mean lost to front/back flips.
    v = verdict_headline({**paper_sup, "re_mean": 30.0}, paper_fcos)
    assert v.verdict == PARTLY and v.reason == "not below on RE mean"
    assert verdict_headline({**paper_sup, "te_mean": float("nan")}, paper_fcos).verdict == NOT_RUN


@pytest.fixture(scope="module")
def claims_folder(nuscenes_table, nuscenes_root, tmp_path_factory):
    """A claims folder as benchmarks/claims.py writes it: a claim-1 sweep, a claim-7 pair and the
    claim-8 pair (SUP-NeRF FF, AutoRF from the simulated FCOS3D detections), tiny."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("claims")
    ckpt = root / "ckpt"
    cfg = tiny("supnerf")
    cfg.render.grid = 4
    train(cfg, nuscenes_table, ckpt, steps=1, progress=False, log=lambda _m: None)
    runs = {}
    kw = {"iters": 2, "record": (0, 2), "limit": 3, "progress": False, "log": lambda _m: None, "refiner_iterations": 0}
    for deg in (0, 10, 20, 45, 90):
        name = f"o2c-rot-vertical-{deg}"
        run_benchmark(
            "supnerf",
            nuscenes_table,
            ckpt,
            root / "runs" / "c1" / name,
            init="gt",
            variants=TestTimeVariants(init_rotation_deg=float(deg)),
            **kw,
        )
        runs[f"c1/{name}"] = {
            "claim": "1",
            "name": name,
            "seconds": 1.0,
            "condition": {"frame": "o2c", "perturbation": "rotation", "axis": "vertical", "deg": deg},
        }
    for name, v in (("baseline-ff", TestTimeVariants()), ("ray-depth-ff", TestTimeVariants(depth_metric="ray"))):
        run_benchmark(
            "supnerf",
            nuscenes_table,
            ckpt,
            root / "runs" / "c7" / name,
            iters=0,
            record=(0,),
            limit=3,
            progress=False,
            log=lambda _m: None,
            variants=v,
        )
        runs[f"c7/{name}"] = {"claim": "7", "name": name, "seconds": 2.0, "condition": {"departure": name}}
    acfg = tiny("autorf")
    acfg.render.grid = 4
    train(acfg, nuscenes_table, root / "ackpt", steps=1, progress=False, log=lambda _m: None)
    for name, method, c, extra in (
        ("nuscenes-supnerf-ff", "supnerf", ckpt, {}),
        (
            "nuscenes-autorf-fcos-ff",
            "autorf-fcos",
            root / "ackpt",
            {"detections": nuscenes_root / "detections" / "fcos3d_simulated.json"},
        ),
    ):
        run_benchmark(
            method,
            nuscenes_table,
            c,
            root / "runs" / "c8" / name,
            iters=0,
            record=(0,),
            limit=3,
            progress=False,
            log=lambda _m: None,
            **extra,
        )
        runs[f"c8/{name}"] = {"claim": "8", "name": name, "seconds": 1.0, "condition": {"method": method}}
    (root / "claims_manifest.json").write_text(
        json.dumps({"runs": runs, "trainings": {}, "objects": {"sweep": 3, "tto": 3, "ff": 3}})
    )
    return root


def test_cli_report_claims_writes_the_page_with_verdicts_and_not_run_claims(claims_folder, tmp_path, capsys):
    out = tmp_path / "claims"
    assert cli_main(["report", "--claims", str(claims_folder), "--out", str(out)]) == 0
    text = (out / "README.md").read_text()
    assert "## Claim 1: NeRF pose refinement has a narrow basin" in text
    assert "initial rotation error to be below 25 degrees" in text  # the paper's words
    assert "Rule: basin:" in text and "Verdict:" in text
    for claim in ("2", "3", "4", "5", "6"):
        assert f"| {claim} |" in text
    assert text.count("| not run |") == 5  # claims without runs are not given a verdict
    assert "## Claim 8: SUP-NeRF's FF pose beats AutoRF started from FCOS3D detections" in text
    assert "outperforms two baselines" in text  # the paper's words for the headline
    head = (out / "tables" / "claim8_headline.csv").read_text().splitlines()
    assert head[0].startswith("method,objects,RE median (deg),RE q1,RE q3,RE mean,flips") and len(head) == 3
    assert head[1].startswith("SUP-NeRF FF,3,") and head[2].startswith("AutoRF+FCOS3D FF,3,")
    assert "10 log10 3 = 4.771 dB" in text
    assert (out / "index.html").exists() and (out / "plots" / "claim1_basin.png").exists()
    assert (out / "tables" / "claim1_rotation.csv").read_text().startswith("frame,axis,initial RE (deg)")
    assert "claims page:" in capsys.readouterr().out
    # Every figure decodes; the page's colour is its plots' thin lines, hence the low share.
    check_page_in_chromium(out / "index.html", tmp_path / "shot.png", "1200,4000", min_colour=1e-4)


def test_cli_report_claims_bad_input_exits_2(tmp_path, capsys):
    assert cli_main(["report", "--claims", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "claims_manifest.json: not found" in capsys.readouterr().err
    (tmp_path / "x").mkdir()
    assert (
        cli_main(["report", "--claims", str(tmp_path), "--results", str(tmp_path / "x"), "--out", str(tmp_path / "o")])
        == 2
    )
