"""The run configuration: one typed tree, the command line generated from it, ``--config`` files of it."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml

from supnerf_bench.cli import build_parser
from supnerf_bench.cli import main as cli_main
from supnerf_bench.run.config import SECTIONS, RunConfig, TestTimeVariants


def _rows(out: Path) -> list[dict]:
    rows = [r for p in sorted((out / "results").glob("part-*.parquet")) for r in pq.read_table(p).to_pylist()]
    for r in rows:
        r.pop("seconds")  # wall time: the one value that differs between two runs
    return sorted(rows, key=lambda r: (r["object_id"], r["iteration"]))


def test_every_option_is_a_field_and_every_field_an_option():
    parser = build_parser()
    run = next(a for a in parser._subparsers._group_actions[0].choices.items() if a[0] == "run")[1]
    flags = {o for a in run._actions for o in a.option_strings if o.startswith("--")}
    tree = RunConfig().to_dict()
    fields = {"--" + name.replace("_", "-") for section in tree.values() for name in section}
    assert flags - fields == {"--out", "--quiet", "--config", "--help"}
    assert fields <= flags


def test_the_command_line_holds_only_what_was_typed():
    args = build_parser().parse_args(
        [
            "run",
            "--method",
            "supnerf",
            "--out",
            "x",
            "--limit",
            "3",
            "--freeze-pose",
            "--record",
            "0,2",
            "--pose-frame",
            "c2o",
        ]
    )
    from supnerf_bench.run.config import given_options

    given = given_options(args)
    assert given == {"method": "supnerf", "limit": 3, "freeze_pose": True, "record": "0,2", "pose_frame": "c2o"}
    cfg = RunConfig.from_sources(given)
    assert cfg.common.limit == 3 and cfg.common.record == (0, 2) and cfg.toolkit.freeze_pose
    assert cfg.variants == TestTimeVariants(pose_frame="c2o")
    assert cfg.common.batch_size == 8 and cfg.common.seed == 0  # the defaults, untouched


def test_a_config_file_and_the_command_line_override_it(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "common": {"method": "autorf", "limit": 5, "batch_size": 2, "record": [0, 1]},
                "toolkit": {"sampling": "box"},
            }
        )
    )
    cfg = RunConfig.from_sources({"limit": 7}, path)
    assert (cfg.common.method, cfg.common.limit, cfg.common.batch_size, cfg.common.record) == ("autorf", 7, 2, (0, 1))
    assert cfg.toolkit.sampling == "box"
    assert RunConfig.from_dict(cfg.to_dict()) == cfg  # the tree round-trips through its dict (run.json's config)


@pytest.mark.parametrize(
    "tree, message",
    [
        ({"commn": {}}, "unknown section 'commn'"),
        ({"common": {"batchsize": 2}}, "[common]: unknown option 'batchsize'"),
        ({"common": {"limit": "many"}}, "--limit 'many': not a valid int"),
        ({"common": {"record": "0,x"}}, "--record '0,x': comma-separated iteration numbers"),
        ({"toolkit": {"freeze_pose": "yes"}}, "--freeze-pose 'yes': not a valid bool"),
        ([1, 2], "a run configuration is a mapping of sections"),
    ],
)
def test_a_bad_config_file_names_the_file_and_the_option(tmp_path, tree, message):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(tree))
    with pytest.raises(ValueError) as info:
        RunConfig.from_yaml(path)
    assert str(path) in str(info.value) or message.startswith("--")
    assert message in str(info.value)


@pytest.mark.parametrize(
    "section, option, value, message",
    [
        ("toolkit", "sampling", "fast", "--sampling 'fast': one of sphere, packed, box"),
        ("common", "engine", "spark", "--engine 'spark': one of local, ray"),
        ("variants", "pose_frame", "w2c", "--pose-frame 'w2c': one of o2c, c2o"),
        ("common", "batch_size", 0, "--batch-size 0: must be at least 1"),
    ],
)
def test_choices_and_ranges_are_checked_once_from_the_tree(section, option, value, message):
    tree = RunConfig().to_dict()
    tree["common"]["method"] = "supnerf"
    tree[section][option] = value
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        RunConfig.from_dict(tree).check()


def test_run_with_config_equals_the_same_options_on_the_command_line(nuscenes_table, tiny_ckpt, tmp_path, capsys):
    options = [
        "--method",
        "supnerf",
        "--data",
        str(nuscenes_table),
        "--checkpoint",
        str(tiny_ckpt),
        "--iters",
        "2",
        "--record",
        "0,2",
        "--limit",
        "3",
        "--batch-size",
        "2",
        "--seed",
        "4",
        "--quiet",
    ]
    assert cli_main(["run", *options, "--out", str(tmp_path / "cli")]) == 0
    config = tmp_path / "run.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "common": {
                    "method": "supnerf",
                    "data": str(nuscenes_table),
                    "checkpoint": str(tiny_ckpt),
                    "iters": 2,
                    "record": [0, 2],
                    "limit": 3,
                    "batch_size": 2,
                    "seed": 4,
                }
            }
        )
    )
    assert cli_main(["run", "--config", str(config), "--quiet", "--out", str(tmp_path / "file")]) == 0
    capsys.readouterr()
    a, b = _rows(tmp_path / "cli"), _rows(tmp_path / "file")
    assert len(a) == 6 and a == b
    settings = [json.loads((tmp_path / d / "run_settings.json").read_text()) for d in ("cli", "file")]
    assert settings[0] == settings[1]
    # The folder stores the resolved tree: the same run again from it.
    stored = json.loads((tmp_path / "file" / "run.json").read_text())["config"]
    assert RunConfig.from_dict(stored) == RunConfig.from_yaml(config)


def test_the_settings_are_derived_from_the_declarations(nuscenes_table, tiny_ckpt, tmp_path):
    """run_settings.json holds the format, the protocol, every result-changing option the protocol accepts,
    each input by its content, and what the checkpoint resolved the options to: nothing listed by hand."""
    from supnerf_bench.fileio import safe_torch_load, sha256_file
    from supnerf_bench.run.driver import run_benchmark

    out = tmp_path / "run"
    kw = dict(iters=2, record=(0, 2), limit=2, seed=3, progress=False, log=lambda _m: None)
    run_benchmark("supnerf", nuscenes_table, tiny_ckpt, out, **kw)
    settings = json.loads((out / "run_settings.json").read_text())
    sections = safe_torch_load(tiny_ckpt)["config_sections"]
    manifest = json.loads((Path(nuscenes_table) / "manifest.json").read_text())
    assert settings["format_version"] == 2 and settings["protocol"] == "toolkit"
    assert settings["checkpoint_sha256"] == sha256_file(tiny_ckpt)
    assert settings["data_manifest"] == manifest["shards"]
    assert (settings["detections_sha256"], settings["objects_index"]) == (None, None)
    assert (settings["iters"], settings["record"], settings["init"], settings["seed"], settings["limit"]) == (
        2,
        [0, 2],
        "random",
        3,
        2,
    )
    assert settings["sampling"] == sections["render"]["sampling"]  # resolved from the checkpoint
    assert settings["refiner_iterations"] == sections["refiner"]["iterations"]
    assert settings["device"] == "cpu" and settings["variants"]["depth_metric"] == "z"
    for never in ("batch_size", "engine", "workers", "trust_checkpoint", "checkpoint", "data"):
        assert never not in settings, never
    assert "standardize_quaternion" not in settings  # the release protocol's option


def _other_value(section: str, f) -> object:
    """A valid value of option ``f`` other than its default (choices, numbers, flags, paths)."""
    choices = f.metadata.get("choices")
    if choices:
        return next(c for c in choices if c != f.default)
    annotation = str(SECTIONS[section].__annotations__[f.name])
    if annotation.startswith("bool"):
        return not f.default
    if annotation.startswith("tuple"):
        return (0, 1)
    if "float" in annotation:
        return 0.5 if f.default is None else float(f.default) + 0.5
    if "int" in annotation:
        return 1 if f.default is None else int(f.default) + 1
    return "cuda:1" if f.name == "device" else "other"


def test_a_forgotten_fingerprint_is_impossible():
    """Every option says whether it changes results (``option(results=...)`` is required), and every one
    that does, changed alone, changes the settings of each protocol that accepts it."""
    from supnerf_bench.run.config import INPUT, accepting_protocols, declared_options, option

    with pytest.raises(TypeError):
        option(None, "an option that forgot to say")  # type: ignore[call-arg]
    base = RunConfig.from_flat(method="supnerf")
    inputs = {
        "checkpoint_sha256": "c",
        "data_manifest": ["d"],
        "detections_sha256": "e",
        "objects_index": {"f": 1},
        "pose_network_sha256": "g",
    }
    checked = 0
    for section, f in declared_options():
        kind = f.metadata["results"]
        assert kind is not None, f.name
        for protocol in accepting_protocols(section, f) or ("toolkit", "release"):
            changed = dataclasses.replace(
                base, **{section: dataclasses.replace(getattr(base, section), **{f.name: _other_value(section, f)})}
            )
            a, b = base.settings(protocol, inputs, {}), changed.settings(protocol, inputs, {})
            if kind is False:
                assert a == b, f"{f.name} is declared results=False but changes the settings"
            elif kind == INPUT:
                assert b[f.metadata["input_key"]] == inputs[f.metadata["input_key"]] and a != b, f.name
            else:
                assert a != b, f"{f.name} changes results but not the settings of {protocol}"
            checked += 1
    assert checked > 30
