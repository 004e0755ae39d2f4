"""``supbench report``: exact cells from hand-made results, LaTeX structure, comparability, the
paper's rows, bad input, reproducibility, an end-to-end run on the real runner, and the HTML page
in headless Chromium.

Golden files live in ``tests/data/report_golden/``; rewrite them after a deliberate format change
with ``SUPBENCH_UPDATE_GOLDEN=1 python -m pytest tests/test_report.py`` and review the diff.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from supnerf_bench.cli import main as cli_main
from supnerf_bench.evaluation.rows import CROSS_VIEW_SCHEMA, ResultRow
from supnerf_bench.evaluation.summary import summarise_results
from supnerf_bench.report import ReportConfig, ReportError, write_report
from supnerf_bench.report.collect import load_result_folder, row_label
from supnerf_bench.report.paper import load_paper_numbers
from supnerf_bench.run.folder import FORMAT_VERSION, RUN_SETTINGS, settings_fingerprint, write_result_part

from .browser import check_page_in_chromium

GOLDEN = Path(__file__).parent / "data" / "report_golden"
UPDATE_GOLDEN = os.environ.get("SUPBENCH_UPDATE_GOLDEN") == "1"
ITERS = (0, 20, 50)

# Hand-made per-object numbers: for each method, per iteration, the two objects' values.
#   psnr, (depth_error_sum, depth_points), rot_error_deg, trans_error_m, seconds
# Expected aggregates (what the golden files must show):
#   SUP-NeRF PSNR 11.0|17.0|19.0; DE point-weighted (2.0+1.0)/(4+1) = 0.60 (the per-object mean would
#   be 0.75), then 0.40, 0.30; RE 7.00|7.50|8.00; TE 0.60|0.70|0.80; PSNR-C 10.5|11.5|12.0;
#   DE-C 0.75|0.50|0.25; seconds 0.020|0.600|1.500.
#   AutoRF PSNR 4.0|9.0|12.0; DE 6.00|3.00|1.50; RE 85.00 x3; TE 5.50|3.50|0.50 (best at 50it);
#   PSNR-C 9.5|12.5|12.0 (best at 20it, tied at 50it); DE-C 2.00|1.50|1.00.
OBJECTS = {
    "supnerf": {
        0: [(10.0, (2.0, 4), 6.0, 0.5, 0.02), (12.0, (1.0, 1), 8.0, 0.7, 0.02)],
        20: [(16.0, (1.6, 4), 6.5, 0.6, 0.6), (18.0, (0.4, 1), 8.5, 0.8, 0.6)],
        50: [(18.0, (1.2, 4), 7.0, 0.7, 1.5), (20.0, (0.3, 1), 9.0, 0.9, 1.5)],
    },
    "autorf": {
        0: [(3.0, (20.0, 4), 80.0, 5.0, 0.01), (5.0, (10.0, 1), 90.0, 6.0, 0.01)],
        20: [(8.0, (10.0, 4), 80.0, 3.0, 0.5), (10.0, (5.0, 1), 90.0, 4.0, 0.5)],
        50: [(11.0, (5.0, 4), 80.0, 0.5, 1.2), (13.0, (2.5, 1), 90.0, 0.5, 1.2)],
    },
}
# Cross-view pairs o1->o2 and o2->o1: (psnr, depth_error_sum, depth_points).
CROSS = {
    "supnerf": {
        0: [(10.0, 1.0, 2), (11.0, 2.0, 2)],
        20: [(11.0, 1.0, 2), (12.0, 1.0, 2)],
        50: [(12.0, 0.5, 2), (12.0, 0.5, 2)],
    },
    "autorf": {
        0: [(9.0, 4.0, 2), (10.0, 4.0, 2)],
        20: [(12.0, 3.0, 2), (13.0, 3.0, 2)],
        50: [(12.0, 2.0, 2), (12.0, 2.0, 2)],
    },
}
MANIFEST = [{"file": "data/shard-00000.parquet", "unit": "scene-0001", "rows": 2, "sha256": "a" * 64}]


def make_results(
    folder: Path, method: str, manifest=None, dataset="nuscenes", split="val", objects=None, cross=None, **run
) -> Path:
    """A results folder as ``supbench run`` writes it, with the numbers of :data:`OBJECTS`."""
    objects = OBJECTS[method] if objects is None else objects
    cross = CROSS[method] if cross is None else cross
    ids = ["scene-0001/CAM_FRONT/o1", "scene-0001/CAM_BACK/o2"]
    rows = []
    for k, per in objects.items():
        for oid, (psnr, (de_sum, de_n), re_deg, te_m, secs) in zip(ids, per):
            rows.append(
                {
                    "method": method,
                    "dataset": dataset,
                    "split": split,
                    "object_id": oid,
                    "instance_id": "i1",
                    "iteration": k,
                    "psnr": psnr,
                    "depth_error": de_sum / de_n,
                    "depth_error_sum": de_sum,
                    "depth_points": de_n,
                    "rot_error_deg": re_deg,
                    "trans_error_m": te_m,
                    "R_o2c": np.eye(3).ravel().tolist(),
                    "T_o2c": [0.0, 0.0, 10.0],
                    "seconds": secs,
                    "init_matched": True,
                    "shape_code": [0.0],
                    "texture_code": [0.0],
                }
            )
    (folder / "results").mkdir(parents=True)
    # A folder of this format: its settings (the run's fingerprint) and one stamped, checksummed part.
    settings = {"format_version": FORMAT_VERSION, "protocol": run.get("protocol", "toolkit"), "method": method}
    (folder / RUN_SETTINGS).write_text(json.dumps(settings))
    full = [ResultRow.reported_as_toolkit(**r, protocol=settings["protocol"]) for r in rows]
    write_result_part(folder / "results" / "part-000000.parquet", full, settings_fingerprint(settings), 8)
    pairs = [
        {
            "method": method,
            "instance_id": "i1",
            "source_object_id": src,
            "target_object_id": dst,
            "iteration": k,
            "psnr": p,
            "depth_error_sum": s,
            "depth_points": n,
        }
        for k, per in cross.items()
        for (src, dst), (p, s, n) in zip([ids, ids[::-1]], per)
    ]
    pq.write_table(pa.Table.from_pylist(pairs, schema=CROSS_VIEW_SCHEMA), folder / "cross_view.parquet")
    info = {
        "method": method,
        "checkpoint": "models/absent.pt",
        "checkpoint_sha256": "0" * 64,
        "data": str(folder / "no-table"),
        "data_manifest": MANIFEST if manifest is None else manifest,
        "iters": 50,
        "record": list(ITERS),
        "init": "random",
        "detections": None,
        "pose_module": "refiner" if method == "supnerf" else "none",
        "refiner_iterations": 3 if method == "supnerf" else None,
        "unmatched_objects": 0,
        "freeze_pose": False,
        "seed": 0,
        "limit": None,
        "device": "cpu",
        "batch_size": 8,
        "toolkit_version": "0.0.test",
        "torch": "x",
        "python": "3.x",
        "summary": {},
        "seconds": 1.0,
    }
    info.update(run)
    (folder / "run.json").write_text(json.dumps(info))
    return folder


@pytest.fixture
def two_methods(tmp_path) -> list[Path]:
    return [
        make_results(tmp_path / "runs" / "supnerf", "supnerf"),
        make_results(tmp_path / "runs" / "autorf", "autorf"),
    ]


def _report(results, out, **kw) -> dict:
    return write_report(ReportConfig(results=list(results), out=out, **kw), log=lambda _m: None)


def _golden(name: str, text: str) -> None:
    path = GOLDEN / name
    if UPDATE_GOLDEN:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    assert path.exists(), f"{path} missing: run with SUPBENCH_UPDATE_GOLDEN=1 and review it"
    assert text == path.read_text(), f"{name} differs from {path} (SUPBENCH_UPDATE_GOLDEN=1 rewrites it)"


def test_tables_match_the_golden_files(two_methods, tmp_path):
    _report(two_methods, tmp_path / "rep")
    for name in (
        "main_nuscenes_val.md",
        "main_nuscenes_val.tex",
        "main_nuscenes_val.csv",
        "runtime.md",
        "runtime.csv",
    ):
        _golden(name, (tmp_path / "rep" / "tables" / name).read_text())


def test_cells_are_the_hand_computed_means_with_the_best_marked(two_methods, tmp_path):
    _report(two_methods, tmp_path / "rep", paper_reference=False)
    md = (tmp_path / "rep" / "tables" / "main_nuscenes_val.md").read_text()
    rows = {line.split(" | ")[0].lstrip("| "): line for line in md.splitlines() if line.startswith("| ")}
    sup, arf = rows["SUP-NeRF"].split(" | ")[1:], rows["AutoRF"].split(" | ")[1:]
    assert sup[:2] == [r"**11.0**\|**17.0**\|**19.0**", r"**0.60**\|**0.40**\|**0.30**"]  # DE point-weighted
    assert sup[3] == r"**0.60**\|**0.70**\|0.80" and arf[3] == r"5.50\|3.50\|**0.50**"
    assert arf[4] == r"9.5\|**12.5**\|**12.0**" and sup[4] == r"**10.5**\|11.5\|**12.0**"  # a tie: both marked
    assert arf[5].rstrip(" |") == r"2.00\|1.50\|1.00"
    csv_lines = (tmp_path / "rep" / "tables" / "main_nuscenes_val.csv").read_text().splitlines()
    assert csv_lines[0] == "method,source,PSNR,DE (m),RE (deg),TE (m),PSNR-C,DE-C (m),best"
    assert (
        csv_lines[2] == "AutoRF,measured,4.0|9.0|12.0,6.00|3.00|1.50,85.00|85.00|85.00,5.50|3.50|0.50,9.5|12.5|12.0,"
        "2.00|1.50|1.00,TE (m)@50it;PSNR-C@20it;PSNR-C@50it"
    )
    assert "AutoRF (paper)" not in md


def test_summary_matches_the_runner_aggregation(two_methods):
    f = load_result_folder(two_methods[0])
    s = summarise_results(f.results, f.cross_view)
    assert s[0]["depth_error"] == pytest.approx(0.6) and s[0]["psnr"] == pytest.approx(11.0)
    assert s[50]["depth_error_c"] == pytest.approx(0.25) and s[20]["pairs"] == 2


def _tex_rows(tex: str) -> list[str]:
    return [line for line in tex.splitlines() if line.rstrip().endswith(r"\\")]


def test_latex_is_a_well_formed_booktabs_table_body(two_methods, tmp_path):
    ablation = make_results(tmp_path / "runs" / "pf", "supnerf", freeze_pose=True)
    _report(two_methods + [ablation], tmp_path / "rep")
    texs = sorted((tmp_path / "rep" / "tables").glob("*.tex"))
    assert {p.stem for p in texs} >= {"main_nuscenes_val", "ablation_nuscenes_val", "runtime"}
    for p in texs:
        tex = p.read_text()
        body = [line for line in tex.splitlines() if not line.startswith("%")]
        assert body[0].startswith(r"\begin{tabular}{") and body[-1] == r"\end{tabular}", p
        spec = re.match(r"\\begin\{tabular\}\{([lcr]+)\}", body[0]).group(1)
        order = [body.index(r"\toprule"), body.index(r"\midrule"), body.index(r"\bottomrule")]
        assert order == sorted(order) and body[1] == r"\toprule" and body[-2] == r"\bottomrule", p
        rows = _tex_rows(tex)
        assert rows and all(r.count("&") - r.count(r"\&") == len(spec) - 1 for r in rows), p
        depth = 0
        for ch in re.sub(r"\\[{}]", "", tex):
            depth += {"{": 1, "}": -1}.get(ch, 0)
            assert depth >= 0, p
        assert depth == 0, p
        assert "$|$" in tex or p.stem == "runtime" or p.stem.startswith("spread_")


def test_folders_with_another_manifest_are_flagged_and_kept_apart(two_methods, tmp_path, capsys):
    other = [dict(MANIFEST[0], sha256="b" * 64)]
    odd = make_results(tmp_path / "runs" / "supnerf-other", "supnerf", manifest=other)
    code = cli_main(["report", "--results", *map(str, two_methods), str(odd), "--out", str(tmp_path / "rep")])
    assert code == 0
    out = capsys.readouterr().out
    assert f"warning: {odd} is not comparable" in out and "data manifest differs" in out
    tables = tmp_path / "rep" / "tables"
    main = (tables / "main_nuscenes_val.md").read_text()
    assert "supnerf-other" not in main and "| SUP-NeRF |" in main
    odd_md = (tables / "incomparable_nuscenes_val.md").read_text()
    assert str(odd) in odd_md and "**" not in odd_md  # nothing ranked there
    assert "not comparable" in (tmp_path / "rep" / "README.md").read_text()
    # Another set of recorded iterations is not comparable either, and says so.
    short = make_results(tmp_path / "runs" / "short", "autorf", objects={k: OBJECTS["autorf"][k] for k in (0, 20)})
    _report(two_methods + [short], tmp_path / "rep2")
    text = (tmp_path / "rep2" / "tables" / "incomparable_nuscenes_val.md").read_text()
    assert "recorded iterations 0,20" in text


def test_paper_rows_only_with_paper_reference_on(two_methods, tmp_path):
    _report(two_methods, tmp_path / "on", paper_reference=True)
    _report(two_methods, tmp_path / "off", paper_reference=False)
    on = (tmp_path / "on" / "tables" / "main_nuscenes_val.md").read_text()
    off = (tmp_path / "off" / "tables" / "main_nuscenes_val.md").read_text()
    assert r"| SUP-NeRF (paper) | 10.5\|16.4\|18.8 | 0.69\|0.61\|0.60 |" in on
    assert "(paper)" not in off and "(paper)" not in (tmp_path / "off" / "tables" / "runtime.md").read_text()
    # Paper rows are never marked best, even where they beat every measured row.
    assert not any("**" in line for line in on.splitlines() if "(paper)" in line)
    assert (
        "SUP-NeRF (paper) | 49.816 | 0.018 | 0.608 | 1.493 | NVIDIA A5000"
        in (tmp_path / "on" / "tables" / "runtime.md").read_text()
    )


def test_paper_numbers_match_spec_section_7():
    # SPEC 7, FF|50it (and SUP-NeRF's 20it on nuScenes): PSNR, DE, RE, TE[, PSNR-C, DE-C].
    spec = {
        ("nuscenes", "AutoRF"): [
            (3.6, 10.6),
            (11.21, 10.09),
            (87.52, 88.07),
            (6.04, 5.95),
            (10.0, 8.8),
            (1.31, 1.41),
        ],
        ("nuscenes", "AutoRF+FCOS3D"): [
            (7.5, 17.2),
            (1.34, 0.81),
            (9.77, 10.17),
            (0.85, 0.78),
            (9.8, 10.5),
            (1.29, 1.16),
        ],
        ("nuscenes", "SUP-NeRF"): [
            (10.5, 18.8),
            (0.69, 0.60),
            (7.01, 7.07),
            (0.68, 0.73),
            (10.6, 10.9),
            (1.22, 1.14),
        ],
        ("kitti", "AutoRF"): [(0.4, 7.6), (9.89, 8.83), (89.67, 90.42), (6.16, 6.07)],
        ("kitti", "AutoRF+FCOS3D"): [(2.4, 13.4), (2.42, 1.74), (11.95, 12.5), (2.2, 2.09)],
        ("kitti", "SUP-NeRF"): [(4.0, 14.1), (2.19, 1.54), (6.79, 6.89), (1.06, 1.01)],
        ("waymo", "AutoRF"): [(0.6, 9.8), (6.76, 6.53), (86.56, 87.67), (9.1, 9.14)],
        ("waymo", "AutoRF+FCOS3D"): [(6.2, 16.5), (2.43, 2.32), (6.65, 7.2), (3.22, 3.31)],
        ("waymo", "SUP-NeRF"): [(4.8, 17.0), (2.32, 1.56), (10.01, 10.6), (1.68, 1.54)],
    }
    keys = ("psnr", "depth_error", "rot_error_deg", "trans_error_m", "psnr_c", "depth_error_c")
    paper = load_paper_numbers()
    for (dataset, label), values in spec.items():
        (row,) = [r for r in paper.main_rows(dataset) if r.label == label]
        for key, (ff, it50) in zip(keys, values):
            assert (row.values[key][0], row.values[key][50]) == (ff, it50), (dataset, label, key)
    (sup,) = [r for r in paper.main_rows("nuscenes") if r.label == "SUP-NeRF"]
    assert [sup.values[k][20] for k in keys] == [16.4, 0.61, 7.01, 0.70, 10.9, 1.16]
    runtime = {r.label: r.values for r in paper.runtime_rows()}
    assert runtime["SUP-NeRF"]["ff50_s"][0] == 1.493 and runtime["AutoRF+FCOS3D"]["params_m"][0] == 91.116


def test_ablation_labels_and_table():
    assert row_label({"method": "supnerf", "freeze_pose": True, "refiner_iterations": 3}) == (
        "SUP-NeRF (PF)",
        ("freeze_pose",),
    )
    assert (
        row_label({"method": "supnerf", "pose_module": "pnp", "refiner_iterations": None})[0]
        == "SUP-NeRF (Corners+PnP)"
    )
    assert row_label({"method": "supnerf", "refiner_iterations": 1, "init": "gt"})[0] == "SUP-NeRF (GT init, K=1)"
    assert row_label({"method": "supnerf"}, {"encoder": {"shortcut": False}}) == (
        "SUP-NeRF w/o SC",
        ("shortcut",),
    )
    assert (
        row_label(
            {"method": "autorf-fcos", "init": "detections", "pose_module": "none"},
            {"encoder": {"shortcut": False, "pose_branch": False}},
        )[0]
        == "AutoRF+FCOS3D"
    )


def test_ablation_rows_go_to_their_own_table_with_the_papers(two_methods, tmp_path):
    pf = make_results(tmp_path / "runs" / "pf", "supnerf", freeze_pose=True)
    _report(two_methods + [pf], tmp_path / "rep")
    main = (tmp_path / "rep" / "tables" / "main_nuscenes_val.md").read_text()
    abl = (tmp_path / "rep" / "tables" / "ablation_nuscenes_val.md").read_text()
    assert "(PF)" not in main
    assert "| SUP-NeRF (PF) |" in abl and "| SUP-NeRF |" in abl and "| AutoRF |" not in abl
    assert r"| SUP-NeRF (PF, paper) | 10.5\|16.1\|18.3 |" in abl


def test_bad_input_names_the_file(two_methods, tmp_path, capsys):
    bad = make_results(tmp_path / "runs" / "bad", "supnerf")
    (bad / "run.json").write_text("{not json")
    assert cli_main(["report", "--results", str(two_methods[0]), str(bad), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("supbench report: error:") and str(bad / "run.json") in err and len(err.splitlines()) == 1
    assert not (tmp_path / "rep" / "index.html").exists()
    (bad / "run.json").unlink()
    with pytest.raises(ReportError, match=re.escape(str(bad / "run.json"))):
        _report([bad], tmp_path / "rep")
    broken = make_results(tmp_path / "runs" / "broken", "supnerf")
    (broken / "results" / "part-000000.parquet").write_bytes(b"PAR1 garbage")
    with pytest.raises(ReportError, match="part-000000.parquet"):
        _report([broken], tmp_path / "rep")
    bad_runtime = tmp_path / "runtime.csv"
    bad_runtime.write_text("method,device\nsupnerf,cpu\n")
    with pytest.raises(ReportError, match="runtime.csv: missing run-time columns"):
        _report(two_methods, tmp_path / "rep", runtime=bad_runtime)


def test_runtime_csv_contract(two_methods, tmp_path):
    csv_file = tmp_path / "runtime.csv"
    csv_file.write_text(
        "method,config,device,mode,batch,params_m,ff_s,ff20_s,ff50_s,peak_rss_mb,peak_gpu_mb\n"
        "supnerf,demo,cpu,sequential,1,6.123456,0.0123,0.456,1.0,812.4,\n"
        "supnerf,demo,cpu,batched,8,6.123456,0.0051,0.2,0.5,901.0,\n"
    )
    _report(two_methods, tmp_path / "rep", runtime=csv_file)
    md = (tmp_path / "rep" / "tables" / "runtime.md").read_text()
    # Equal parameter counts are both marked; an empty peak_gpu_mb (a CPU run) prints as "-".
    assert "| SUP-NeRF (demo, sequential) | **6.123** | 0.012 | 0.456 | 1.000 | cpu | 1 | **812** | - |" in md
    assert "| SUP-NeRF (demo, batched) | **6.123** | **0.005** | **0.200** | **0.500** | cpu | 8 | 901 | - |" in md


def test_report_is_reproducible_and_replaces_the_previous_one(two_methods, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _report(two_methods, a)
    (a / "plots" / "stale_old.png").write_bytes(b"x")  # not written by a report: left alone
    listing = json.loads((a / ".report-files.json").read_text())
    assert "index.html" in listing and "plots/metrics_nuscenes_val.svg" in listing
    _report(two_methods[:1], a)  # a report with fewer files: the old ones it no longer writes go
    _report(two_methods, a)
    _report(two_methods, b)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert not [p for p in a.iterdir() if p.name.startswith(".report-tmp-")]
    assert (a / "plots" / "stale_old.png").exists()
    for rel in files:
        if rel.name in ("stale_old.png", ".supbench.lock"):  # not written by a report; the writer's lock
            continue
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    assert b"<dc:date>" not in (a / "plots" / "metrics_nuscenes_val.svg").read_bytes()


def test_paper_only_report_without_results(tmp_path):
    _report([], tmp_path / "rep")
    names = {p.name for p in (tmp_path / "rep" / "tables").glob("*.md")}
    assert {"main_nuscenes_paper.md", "main_kitti_paper.md", "main_waymo_paper.md", "runtime.md"} <= names
    with pytest.raises(ReportError, match="nothing to report"):
        _report([], tmp_path / "rep2", paper_reference=False)


# --- end to end on the real runner ------------------------------------------------------------


@pytest.fixture(scope="module")
def real_report(nuscenes_table, tmp_path_factory):
    """Two tiny trained models run by the real runner on the synthetic nuScenes table, then reported."""
    import torch

    from supnerf_bench.models.train import train
    from supnerf_bench.run.driver import run_benchmark

    from .test_models_train import tiny

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("report_e2e")
    runs = []
    for method in ("supnerf", "autorf"):
        cfg = tiny(method)
        cfg.render.grid = 4
        train(cfg, nuscenes_table, root / f"ckpt-{method}", steps=2, progress=False, log=lambda _m: None)
        run_benchmark(
            method,
            nuscenes_table,
            root / f"ckpt-{method}",
            root / "runs" / method,
            iters=50,
            record=ITERS,
            limit=4,
            batch_size=4,
            progress=False,
            log=lambda _m: None,
        )
        runs.append(root / "runs" / method)
    out = root / "report"
    assert cli_main(["report", "--results", *map(str, runs), "--out", str(out)]) == 0
    return runs, out


def test_end_to_end_report_of_real_runs(real_report):
    runs, out = real_report
    for name in (
        "index.html",
        "README.md",
        "tables/main_nuscenes_all.md",
        "tables/main_nuscenes_all.tex",
        "tables/main_nuscenes_all.csv",
        "tables/runtime.md",
        "tables/metrics_long.csv",
        "plots/metrics_nuscenes_all.png",
        "plots/metrics_nuscenes_all.svg",
        "plots/data_nuscenes_all.png",
        "plots/qualitative_sup-nerf_nuscenes_all.png",
        "plots/qualitative_autorf_nuscenes_all.svg",
    ):
        assert (out / name).is_file(), name
    md = (out / "tables" / "main_nuscenes_all.md").read_text()
    run = json.loads((runs[0] / "run.json").read_text())
    psnr = [run["summary"][str(k)]["psnr"] for k in ITERS]
    assert "| SUP-NeRF | " + r"\|".join(f"{v:.1f}" for v in psnr) in md.replace("**", "")
    f = load_result_folder(runs[0])
    ours = f.summary()
    for k in ITERS:
        for key in ("psnr", "depth_error", "rot_error_deg", "trans_error_m", "psnr_c", "depth_error_c"):
            if key in run["summary"][str(k)]:
                assert ours[k][key] == pytest.approx(run["summary"][str(k)][key]), (k, key)
    runtime = (out / "tables" / "runtime.md").read_text()
    assert re.search(r"\| SUP-NeRF \| \**\d+\.\d{3}\** \|", runtime)  # parameters from the checkpoint
    readme = (out / "README.md").read_text()
    assert "![" in readme and "plots/metrics_nuscenes_all.png" in readme and str(runs[0]) in readme


def test_index_html_shows_its_images_in_headless_chromium(real_report, tmp_path):
    _, out = real_report
    check_page_in_chromium(out / "index.html", tmp_path / "shot.png")


def test_object_page_shows_its_images_in_headless_chromium(real_report, tmp_path):
    _, out = real_report
    check_page_in_chromium(out / "objects" / "sup-nerf_nuscenes_all.html", tmp_path / "shot.png", "1400,1600")


def test_cross_dataset_tables_have_no_cross_view_columns_and_the_papers_kitti_rows(two_methods, tmp_path):
    kitti = make_results(tmp_path / "runs" / "kitti", "supnerf", dataset="kitti", split="val", cross={})
    _report(two_methods + [kitti], tmp_path / "rep")
    md = (tmp_path / "rep" / "tables" / "main_kitti_val.md").read_text()
    assert md.startswith("### KITTI val: monocular reconstruction and pose estimation")
    assert "| Method | PSNR ↑ | DE (m) ↓ | RE (deg) ↓ | TE (m) ↓ |\n" in md and "PSNR-C" not in md
    assert "Models trained on nuScenes (cross-dataset test)." in md
    assert r"| SUP-NeRF (paper) | 4.0\|12.1\|14.1 | 2.19\|1.60\|1.54 | 6.79\|6.78\|6.89 | 1.06\|1.04\|1.01 |" in md
    readme = (tmp_path / "rep" / "README.md").read_text()
    assert "## KITTI val: cross-dataset (trained on nuScenes)" in readme
    runtime = (tmp_path / "rep" / "tables" / "runtime.md").read_text()
    assert "| SUP-NeRF [nuscenes val] |" in runtime and "| SUP-NeRF [kitti val] |" in runtime


@pytest.mark.parametrize("method", ["supnerf", "autorf"])
def test_parameter_count_from_the_state_dict_equals_the_built_models(method):
    """The run-time table counts parameters from the checkpoint's state dict, without building the
    model: the count must be the built model's test-time parameters, buffers left out."""
    from supnerf_bench.models.registry import CARD_DIR
    from supnerf_bench.models.train import load_checkpoint
    from supnerf_bench.report.runtime import checkpoint_parameter_count

    model, ckpt = load_checkpoint(CARD_DIR / f"{method}-demo.pt")
    built = sum(
        p.numel() for n, p in model.named_parameters() if not n.startswith(("shape_embedding.", "texture_embedding."))
    )
    assert any(k.endswith(".running_var") for k in ckpt["model"])  # there are buffers to leave out
    assert checkpoint_parameter_count(ckpt["model"]) == built


def test_every_object_page_lists_each_object_worst_first_with_its_images(real_report):
    runs, out = real_report
    page = out / "objects" / "sup-nerf_nuscenes_all.html"
    text = page.read_text()
    res = load_result_folder(runs[0]).results
    last = res[res.iteration == res.iteration.max()]
    last = last.sort_values(["rot_error_deg", "object_id"], ascending=[False, True])
    positions = [text.index(f"<code>{oid}</code>") for oid in last.object_id]
    assert positions == sorted(positions)  # worst first
    from supnerf_bench.curation.table import read_object_table

    data = json.loads((runs[0] / "run.json").read_text())["data"]
    areas = read_object_table(data, columns=["object_id", "mask_area"])
    area = dict(zip(areas.column("object_id").to_pylist(), areas.column("mask_area").to_pylist()))
    for oid in last.object_id:  # the mask area of each object, in the cell after its distance
        row = text[text.index(f"<code>{oid}</code>") :].split("</tr>", 1)[0]
        assert f"<td>{int(area[oid])}</td>" in row, row[:300]
    for oid in last.object_id:
        safe = oid.replace("/", "_")
        assert (out / "objects" / "sup-nerf_nuscenes_all" / f"{safe}_crop.png").is_file()
        for k in (0, max(ITERS)):
            render = runs[0] / "renders" / f"{safe}_it{k:03d}.png"
            copied = out / "objects" / "sup-nerf_nuscenes_all" / render.name
            assert copied.read_bytes() == render.read_bytes()
    assert "objects/sup-nerf_nuscenes_all.html" in (out / "README.md").read_text()
    assert 'href="objects/autorf_nuscenes_all.html"' in (out / "index.html").read_text()


def test_object_order_puts_failed_objects_first_then_largest_error():
    from supnerf_bench.report.objects import object_order

    res = pd.DataFrame(
        {
            "object_id": ["a", "a", "b", "b", "c", "c", "d"],
            "iteration": [0, 5, 0, 5, 0, 5, 0],
            "rot_error_deg": [1.0, 2.0, 90.0, 10.0, 3.0, float("nan"), 50.0],
        }
    )
    # c has no finite RE at the last iteration, d none at all: failures first (by id), then b 10, a 2.
    assert object_order(res) == ["c", "d", "b", "a"]


def test_what_was_evaluated_names_each_method_once_and_no_missing_version():
    """Two synthetic datasets (KITTI has no version), one checkpoint per method: one line per method."""
    from types import SimpleNamespace

    from supnerf_bench.report.pages import setup_lines

    def folder(dataset: str, label: str, version: str | None) -> SimpleNamespace:
        source = {"synthetic": True, "dataroot": f"w/{dataset}", "masks": f"w/{dataset}/masks.jsonl"}
        if version:
            source["version"] = version
        run = {"data": f"t/{dataset}", "data_source": source, "checkpoint": f"models/{label}.pt", "init": "random"}
        return SimpleNamespace(run=run, dataset=dataset, split="val", label=label)

    folders = [folder(ds, m, v) for ds, v in (("nuscenes", "v1.0-synth-mini"), ("kitti", None)) for m in "AB"]
    lines = setup_lines(SimpleNamespace(folders=folders, config=SimpleNamespace(paper_reference=False)))
    assert [ln.split(":")[0] for ln in lines] == ["nuScenes val", "KITTI val", "A", "B"], lines
    assert "(v1.0-synth-mini: rendered scenes in nuScenes's format)" in lines[0]
    assert "(rendered scenes in KITTI's format)" in lines[1] and "None" not in lines[1]


def test_spread_caption_checks_the_papers_headline_on_hand_made_numbers(two_methods, tmp_path):
    """SUP-NeRF FF RE 6, 8 and TE 0.5, 0.7 against AutoRF+FCOS3D FF RE 4, 9 and TE 1.0, 1.2 (same objects):
    SUP-NeRF is higher in RE (7.0 vs 6.5, mean = median with two objects) and lower in TE (0.60 vs 1.10)."""
    fcos_objects = {k: list(rows) for k, rows in OBJECTS["autorf"].items()}
    fcos_objects[0] = [(3.0, (20.0, 4), 4.0, 1.0, 0.01), (5.0, (10.0, 1), 9.0, 1.2, 0.01)]
    fcos = make_results(
        tmp_path / "runs" / "fcos", "autorf-fcos", objects=fcos_objects, cross=CROSS["autorf"], init="detections"
    )
    _report([two_methods[0], fcos], tmp_path / "rep")
    text = (tmp_path / "rep" / "README.md").read_text()
    assert (
        "Here, SUP-NeRF FF vs AutoRF+FCOS3D FF: RE mean 7.0 vs 6.5 deg, median 7.0 vs 6.5; TE mean 0.60 vs 1.10 m, "
        "median 0.60 vs 1.10; RE > 90 deg on 0 vs 0 of 2 objects. Below on all four: no (not below on RE mean, "
        "RE median)." in text
    ), text
    assert "(its means on this dataset: 7.01 vs 9.77 deg, 0.68 vs 0.85 m)" in text  # the paper's nuScenes rows
    _report(two_methods, tmp_path / "rep2")  # no AutoRF+FCOS3D row: no headline sentence
    assert "The paper's headline" not in (tmp_path / "rep2" / "README.md").read_text()
