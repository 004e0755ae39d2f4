"""The Python API (``supnerf_bench.api``): the commands as functions, from the CLI's own option definitions."""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from supnerf_bench import api
from supnerf_bench.cli import build_parser
from supnerf_bench.cli import main as cli_main
from supnerf_bench.run.config import RunConfig

ROOT = Path(__file__).resolve().parents[1]


def _command(*path: str) -> argparse.ArgumentParser:
    parser = build_parser()
    for name in path:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return parser


def _rows(frame) -> list[dict]:
    rows = frame.drop(columns=["seconds"]).to_dict("records")  # wall time: the one value that differs
    return sorted(rows, key=lambda r: (r["object_id"], r["iteration"]))


def _same(a: list[dict], b: list[dict]) -> bool:
    # Codes are arrays: compared as lists; NaN metrics (no lidar point) equal themselves.
    def norm(v):
        if hasattr(v, "tolist"):
            return v.tolist()
        return "nan" if isinstance(v, float) and v != v else v

    return [{k: norm(v) for k, v in r.items()} for r in a] == [{k: norm(v) for k, v in r.items()} for r in b]


@pytest.mark.parametrize(
    "path, command, dataset",
    [
        (("synth",), "synth", None),
        (("curate", "nuscenes"), "curate", "nuscenes"),
        (("curate", "kitti"), "curate", "kitti"),
        (("masks", "waymo"), "masks", "waymo"),
        (("report",), "report", None),
        (("export",), "export", None),
    ],
)
def test_the_options_are_those_of_the_command_line(path, command, dataset):
    """Names and choices of the parser are the declared options'; with nothing typed but the required
    options, the command line resolves to the declared defaults (the parser's own are SUPPRESS, so that a
    --config file can fill them)."""
    parser = _command(*path)
    actions = {a.dest: a for a in parser._actions if a.dest != "help" and a.help != argparse.SUPPRESS}
    declared = api.options(command, dataset)
    assert set(actions) == set(declared)
    for name, o in declared.items():
        if not o.type.startswith("tuple") and o.type != "bool":
            assert (tuple(actions[name].choices) if actions[name].choices else None) == o.choices, name
    required = [o for o in declared.values() if o.required]
    argv = [x for o in required for x in (o.flag, "x")]
    given = api.given_options(parser.parse_args(argv), command, dataset)
    resolved = api._resolve(command, given, dataset)
    assert {n: getattr(resolved, n) for n in declared if n != "config"} == {
        n: ("x" if o.required else o.default) for n, o in declared.items() if n != "config"
    }
    assert ("version" in declared) == (dataset == "nuscenes")  # nuScenes' version folder only


def test_run_options_are_the_config_tree_fields_and_defaults():
    opts = api.options("run")
    tree = RunConfig().to_dict()
    fields = {name: value for section in tree.values() for name, value in section.items()}
    assert set(opts) - set(fields) == {"out", "quiet", "config"}
    assert {n: (list(o.default) if isinstance(o.default, tuple) else o.default) for n, o in opts.items()} == {
        **fields,
        "out": None,
        "quiet": False,
        "config": None,
    }
    assert opts["out"].required and opts["batch_size"].default == 8 and opts["engine"].choices == ("local", "ray")


@pytest.mark.parametrize(
    "call, wrong, valid",
    [
        (lambda: api.curate("nuscenes", limt=3), "limt", "limit"),
        (lambda: api.synth(out="x", scael="mini"), "scael", "scale"),
        (lambda: api.run(out="x", method="supnerf", iter=2), "iter", "iters"),
        (lambda: api.export(run="r", out="o", fromat="mesh"), "fromat", "format"),
        (lambda: api.report(out="o", result=["r"]), "result", "results"),
    ],
)
def test_an_unknown_option_is_a_type_error_naming_the_valid_ones(call, wrong, valid, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(TypeError, match=rf"unknown option '{wrong}'; the valid ones: .*\b{valid}\b"):
        call()
    assert not any(tmp_path.iterdir())  # refused before anything is written


def test_a_missing_required_option_and_a_bad_choice_are_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(TypeError, match=r"missing the required option 'run' \(--run\)"):
        api.export(out="o")
    with pytest.raises(ValueError, match="--engine 'spark': one of local, ray"):
        api.curate("kitti", engine="spark")
    with pytest.raises(ValueError, match="dataset 'lyft': one of nuscenes, kitti, waymo"):
        api.curate("lyft")
    assert not any(tmp_path.iterdir())


def test_a_bad_value_raises_the_class_the_cli_prints(nuscenes_table, tmp_path, capsys):
    """The same message from the function (an exception) and the command (exit 2, one line)."""
    with pytest.raises(ValueError) as info:
        api.run(method="supnerf", data=str(nuscenes_table), batch_size=0, out=str(tmp_path / "r"))
    assert (
        cli_main(
            ["run", "--method", "supnerf", "--data", str(nuscenes_table), "--batch-size", "0"]
            + [
                "--out",
                str(tmp_path / "r"),
            ]
        )
        == 2
    )
    assert capsys.readouterr().err == f"supbench run: error: {info.value}\n"


def test_load_table_reads_the_manifest_listed_shards(nuscenes_table):
    from supnerf_bench.curation.schema import OBJECT_SCHEMA

    frame = api.load_table(nuscenes_table)
    manifest = json.loads((nuscenes_table / "manifest.json").read_text())
    assert list(frame.columns) == OBJECT_SCHEMA.names
    assert len(frame) == manifest["counts"]["rows"] == sum(s["rows"] for s in manifest["shards"]) > 0
    assert frame["object_id"].is_unique
    assert list(api.load_table(nuscenes_table, ["object_id", "distance"]).columns) == ["object_id", "distance"]
    (nuscenes_table / "stray.parquet").write_bytes(b"not a shard")  # never read: not in the manifest
    try:
        assert len(api.load_table(nuscenes_table)) == len(frame)
    finally:
        (nuscenes_table / "stray.parquet").unlink()


def test_api_run_equals_the_cli_run_and_load_results_reads_it(nuscenes_table, tiny_ckpt, tmp_path, capsys):
    from supnerf_bench.evaluation.rows import RESULTS_SCHEMA

    common = {"method": "supnerf", "data": str(nuscenes_table), "checkpoint": str(tiny_ckpt), "limit": 3, "seed": 4}
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in common.items()]
    assert (
        cli_main(
            ["run", *flags, "--iters", "2", "--record", "0,2", "--batch-size", "2", "--quiet"]
            + [
                "--out",
                str(tmp_path / "cli"),
            ]
        )
        == 0
    )
    capsys.readouterr()
    result = api.run(**common, iters=2, record=(0, 2), batch_size=2, out=tmp_path / "api", quiet=True, log=print)
    assert result.path == tmp_path / "api"
    stored_summary = json.loads((tmp_path / "api" / "run.json").read_text())["summary"]
    assert json.loads(json.dumps(result.summary)) == stored_summary
    assert sorted(result.summary) == [0, 2] and result.summary[2]["objects"] == 3
    frame = result.table
    assert list(frame.columns) == RESULTS_SCHEMA.names and len(frame) == 6  # 3 objects x 2 iterations
    assert _same(_rows(frame), _rows(api.load_results(tmp_path / "cli")))
    # A RunConfig (here: the one the CLI folder stored) gives the same run; options given beside it override it.
    stored = RunConfig.from_dict(json.loads((tmp_path / "cli" / "run.json").read_text())["config"])
    again = api.run(stored, out=tmp_path / "cfg", quiet=True, log=lambda _m: None)
    assert _same(_rows(again.table), _rows(frame))
    fewer = api.run(stored, limit=1, out=tmp_path / "one", quiet=True, log=lambda _m: None)
    assert len(fewer.table) == 2 and fewer.table["object_id"].nunique() == 1  # one object, FF and iteration 2
    tree = json.loads((tmp_path / "one" / "run.json").read_text())["config"]
    assert RunConfig.from_dict(tree) == dataclasses.replace(stored, common=dataclasses.replace(stored.common, limit=1))


def test_importing_the_package_stays_light():
    code = (
        "import sys, supnerf_bench\n"
        "print(sorted(m for m in ('torch', 'pandas', 'supnerf_bench.api') if m in sys.modules))\n"
        "from supnerf_bench import api\n"
        "print(supnerf_bench.curate is api.curate, supnerf_bench.load_results is api.load_results)\n"
        "print(sorted(m for m in ('torch',) if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[:3] == ["[]", "True True", "[]"], out.stdout + out.stderr


def _doc_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), flags=re.S)


def test_the_notebook_example_of_docs_api_runs(tmp_path, monkeypatch, tiny_scale, capsys):
    """docs/api.md's example, block after block in one namespace as in a notebook, on a one-scene world
    (the mini world's first scene, two keyframes: the example's own steps, sized for CI)."""
    from supnerf_bench.synth import generate

    small = dataclasses.replace(
        tiny_scale, nuscenes_scenes=tiny_scale.nuscenes_scenes[:1], nuscenes_samples_per_scene=1
    )
    monkeypatch.setattr(generate, "get_scale", lambda name: dataclasses.replace(small, name=name))
    monkeypatch.chdir(tmp_path)
    blocks = _doc_blocks()
    assert len(blocks) >= 4
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, "docs/api.md", "exec"), namespace)
    capsys.readouterr()
    # What the example built, checked on disk.
    run, results = namespace["run"], namespace["results"]
    assert (tmp_path / "runs" / "supnerf" / "run.json").is_file() and run.path == Path("runs/supnerf")
    assert len(results) == 2 * 2 and set(results["iteration"]) == {0, 1}
    assert (tmp_path / "report" / "README.md").is_file()
