"""One declaration per command (``supnerf_bench.command_options``): the CLI, the API's typed keywords,
``--config FILE`` and the docs' tables all come from it; one meaning per flag name."""

from __future__ import annotations

import argparse
import inspect
import json
from pathlib import Path

import pytest

from supnerf_bench import api
from supnerf_bench.cli import build_parser
from supnerf_bench.cli import main as cli_main
from supnerf_bench.command_options import COMMAND_OPTIONS, ReportOptions, SynthOptions
from supnerf_bench.options import OptionsError, resolve_options

from .test_api import _command as _parser  # the parser of `supbench <command> [dataset]`

ROOT = Path(__file__).resolve().parents[1]


def test_every_command_is_declared_once_and_has_config():
    assert set(COMMAND_OPTIONS) | {"run"} == set(api.COMMANDS)
    for command in api.COMMANDS:
        path = (command, "nuscenes") if command in ("curate", "masks") else (command,)
        flags = {o for a in _parser(*path)._actions for o in a.option_strings}
        assert "--config" in flags, command


def test_the_config_file_fills_what_the_command_line_does_not_give(tmp_path):
    cfg = tmp_path / "synth.yaml"
    cfg.write_text("out: from-file\nseed: 7\ndatasets: [kitti, waymo]\nquiet: true\n")
    args = _parser("synth").parse_args(["--config", str(cfg), "--seed", "3"])
    a = api._resolve("synth", api.given_options(args, "synth"))
    # The command line wins (seed), the file gives the rest, the declaration the defaults (scale).
    assert (a.out, a.seed, a.datasets, a.quiet, a.scale) == ("from-file", 3, ("kitti", "waymo"), True, "mini")


def test_a_required_option_may_come_from_the_config_file_only(tmp_path):
    with pytest.raises(OptionsError, match=r"missing the required option 'out' \(--out\)"):
        resolve_options(SynthOptions, {}, "synth()")
    cfg = tmp_path / "r.yaml"
    cfg.write_text("out: rep\nformat: md,html\npaper_reference: off\n")
    a = resolve_options(ReportOptions, {"config": str(cfg)}, "report()")
    assert (a.out, a.format, a.paper_reference) == ("rep", ("md", "html"), False)


@pytest.mark.parametrize(
    "text, message",
    [
        ("outt: x\n", "--config {path}: unknown option 'outt'"),
        ("- out\n", "--config {path}: a mapping of option names to values"),
        ("out: [\n", "--config {path}: not valid YAML"),
    ],
)
def test_a_bad_config_file_is_one_error_naming_it(tmp_path, capsys, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert cli_main(["synth", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("supbench synth: error: " + message.format(path=path)) and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_the_cli_reports_a_missing_required_option_in_one_line(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli_main(["report"]) == 2
    assert capsys.readouterr().err == "supbench report: error: report(): missing the required option 'out' (--out)\n"


def test_typed_values_and_their_errors():
    a = resolve_options(ReportOptions, {"out": Path("o"), "results": Path("r"), "paper_reference": False}, "report()")
    assert a.results == ("r",) and a.out == Path("o") and a.paper_reference is False
    with pytest.raises(OptionsError, match=r"report\(\): paper_reference='maybe': must be True or False"):
        resolve_options(ReportOptions, {"out": "o", "paper_reference": "maybe"}, "report()")
    with pytest.raises(OptionsError, match=r"synth\(\): seed=1.5: must be an integer"):
        resolve_options(SynthOptions, {"out": "o", "seed": 1.5}, "synth()")
    with pytest.raises(ValueError, match="--datasets 'lyft': each one of nuscenes, kitti, waymo"):
        resolve_options(SynthOptions, {"out": "o", "datasets": ["nuscenes", "lyft"]}, "synth()")


def test_the_functions_have_the_declared_signatures():
    sig = inspect.signature(api.curate)
    assert list(sig.parameters)[0] == "dataset"
    assert sig.parameters["limit"].default is None and sig.parameters["limit"].annotation == "int | None"
    assert sig.parameters["engine"].default == "local" and "config" in sig.parameters
    assert inspect.signature(api.report).parameters["format"].default == ("md", "tex", "csv", "html")
    assert inspect.signature(api.train).parameters["card"].annotation == "str | None"
    assert list(inspect.signature(api.inspect_table).parameters)[0] == "table"


@pytest.mark.parametrize(
    "argv, field, value, warning",
    [
        (
            ["masks", "kitti", "--out", "m.parquet", "--workers", "3"],
            "decode_threads",
            3,
            "--workers is now --decode-threads",
        ),
        (["masks", "kitti", "--out", "m.parquet", "--limit", "4"], "max_images", 4, "--limit is now --max-images"),
        (["export", "--run", "r", "--out", "o", "--limit", "2"], "max_objects", 2, "--limit is now --max-objects"),
        (
            ["evaluate-detections", "--results", "d.json", "--dataroot", "D", "--eval-set", "val"],
            "detections",
            "d.json",
            "--results is now --detections",
        ),
    ],
)
def test_a_renamed_flag_still_works_with_a_warning(capsys, argv, field, value, warning):
    """A flag name meant two things across commands: the odd one out was renamed, its old name kept."""
    args = build_parser().parse_args(argv)
    assert getattr(args, field) == value
    assert warning in capsys.readouterr().err


def test_one_meaning_per_flag_name():
    """The flags that once meant different things now mean one thing wherever they appear."""
    helps: dict[str, set[str]] = {}
    for command, cls in COMMAND_OPTIONS.items():
        for name, o in api.options(command, "nuscenes" if command in ("curate", "masks") else None).items():
            helps.setdefault(o.flag, set()).add(command)
    assert helps["--workers"] == {"synth", "curate"}  # processes (run's is in RunConfig: processes too)
    assert helps["--limit"] == {"curate"}  # N random objects with --seed, as run's
    assert helps["--results"] == {"report"}  # result folders (export's --run takes --results as alias)
    assert "--detections" in {o.flag for o in api.options("evaluate-detections").values()}
    assert api.options("run")["limit"].help == "evaluate N objects drawn with --seed"


def test_train_refuses_a_model_card_as_its_config(tmp_path, capsys):
    card = tmp_path / "card.yaml"
    card.write_text((ROOT / "models" / "finetune" / "supnerf-box-long.yaml").read_text())
    assert cli_main(["train", "--method", "supnerf", "--out", str(tmp_path / "t"), "--config", str(card)]) == 2
    err = capsys.readouterr().err
    assert "a model card (presets demo); pass it as --card" in err and not (tmp_path / "t").exists()


def test_inspect_and_evaluate_detections_return_results(nuscenes_table, tmp_path):
    r = api.inspect_table(nuscenes_table, log=lambda m: None)
    assert r.command == "inspect" and r.record == {"table": str(nuscenes_table), "drawing": None}
    drawn = api.inspect_table(nuscenes_table, png=tmp_path / "o.png", log=lambda m: None)
    assert drawn.path == tmp_path / "o.png" and drawn.path.is_file()
    from supnerf_bench.export.detection_eval import DetectionEvalError

    with pytest.raises(DetectionEvalError, match="not found"):
        api.evaluate_detections(detections=tmp_path / "none.json", dataroot=tmp_path, eval_set="val")


def test_the_docs_option_tables_are_the_declarations():
    stale = api.update_docs_tables(ROOT / "docs", check=True)
    assert not stale, (
        f"stale option tables of {stale}: run .venv/bin/python -c "
        "\"from supnerf_bench.api import update_docs_tables; update_docs_tables('docs')\""
    )
    text = (ROOT / "docs" / "curation.md").read_text()
    assert "| `--limit` | int | | keep N random objects (with --seed) |" in text or "`--limit`" in text
    assert json.dumps(api.options_table("report")).count("--config") == 1


def test_a_new_report_option_is_written_once_and_reaches_the_report():
    """ReportOptions (the declaration) and ReportConfig (what the report stage reads) have the same fields,
    so api.report passes them on by name: a new option is declared once and read where it is used."""
    import dataclasses

    from supnerf_bench.report.model import ReportConfig

    declared = {f.name for f in dataclasses.fields(ReportOptions)}
    assert declared == {f.name for f in dataclasses.fields(ReportConfig)} - {"plots"}
    seen = {}

    def fake_write(config, log):
        seen["config"] = config
        return {}

    import supnerf_bench.report as report

    original = report.write_report
    report.write_report = fake_write
    try:
        api.report(out="o", results="r", format="md", paper_reference=False, log=lambda m: None)
    finally:
        report.write_report = original
    c = seen["config"]
    assert (c.results, c.out, c.format, c.paper_reference, c.exports) == (["r"], "o", ("md",), False, [])


def test_the_command_line_builds_the_options_of_its_command_only():
    import subprocess
    import sys

    from supnerf_bench.cli import _command_of

    assert _command_of(["--debug", "curate", "nuscenes", "--split", "val"]) == "curate"
    assert _command_of(["--help"]) is None and _command_of(["nosuch"]) is None
    sub = next(a for a in build_parser(only="curate")._actions if isinstance(a, argparse._SubParsersAction))
    run_options = {o for a in sub.choices["run"]._actions for o in a.option_strings}
    assert run_options == {"-h", "--help"}  # run's option tree not generated
    curate_nuscenes = next(a for a in sub.choices["curate"]._actions if isinstance(a, argparse._SubParsersAction))
    assert "--masks" in {o for a in curate_nuscenes.choices["nuscenes"]._actions for o in a.option_strings}
    # So `supbench curate` never imports run's configuration modules (a fifth of its start-up).
    code = (
        "import sys\nfrom supnerf_bench.cli import main\ntry:\n    main(['curate', 'nuscenes', '--help'])\n"
        "except SystemExit:\n    pass\nprint('supnerf_bench.run.config' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "False"
