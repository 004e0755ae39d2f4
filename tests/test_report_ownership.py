"""``supbench report`` owns only the files it wrote: stale files removed only inside ``--out`` and
unchanged, a user's file never replaced, ``--out`` never among the inputs, each folder reported once."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from supnerf_bench.cli import main as cli_main
from supnerf_bench.fileio import output_lock
from supnerf_bench.report import ReportConfig, write_report

from .test_report import make_results


def _report(results, out, **kw) -> dict:
    return write_report(
        ReportConfig(results=list(results), out=out, format=("md", "csv"), plots=False, paper_reference=False, **kw),
        log=lambda _m: None,
    )


def _cli(capsys, *argv: str) -> tuple[int, str]:
    code = cli_main(["report", *argv])
    return code, capsys.readouterr().err


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def runs(tmp_path) -> list[Path]:
    return [
        make_results(tmp_path / "runs" / "supnerf", "supnerf"),
        make_results(tmp_path / "runs" / "autorf", "autorf"),
    ]


def test_the_listing_records_each_file_with_its_checksum(runs, tmp_path):
    out = tmp_path / "rep"
    done = _report(runs, out)
    listing = json.loads((out / ".report-files.json").read_text())
    assert sorted(listing) == done["files"] and "README.md" in listing
    for name, digest in listing.items():
        assert digest == _sha(out / name), name


def test_listed_paths_outside_out_are_never_deleted(runs, tmp_path):
    out = tmp_path / "rep"
    _report(runs, out)
    victim = tmp_path / "precious.txt"
    victim.write_text("mine")
    nested = tmp_path / "elsewhere" / "keep.md"
    nested.parent.mkdir()
    nested.write_text("mine too")
    # The listing is data anyone may edit: absolute and climbing names, even with the right checksum.
    listing = json.loads((out / ".report-files.json").read_text())
    listing[str(victim)] = _sha(victim)
    listing["../precious.txt"] = _sha(victim)
    listing["../elsewhere/keep.md"] = _sha(nested)
    (out / ".report-files.json").write_text(json.dumps(listing))
    _report(runs, out)
    assert victim.read_text() == "mine" and nested.read_text() == "mine too"
    # The new listing holds only what this report wrote.
    assert not [k for k in json.loads((out / ".report-files.json").read_text()) if k.startswith(("/", ".."))]


def test_a_stale_file_is_removed_only_when_unchanged(runs, tmp_path):
    out = tmp_path / "rep"
    _report(runs, out)
    tables = sorted(p.name for p in (out / "tables").glob("*.md"))
    assert "main_nuscenes_val.md" in tables
    # Both runs on another split: the nuscenes val table is no longer written.
    kitti = [make_results(tmp_path / "k" / m, m, dataset="kitti") for m in ("supnerf", "autorf")]
    (out / "tables" / "runtime.csv").write_text("edited by hand\n")  # still written: would be replaced
    with pytest.raises(ValueError, match=r"runtime.csv \[--out\]: changed since the last report wrote it"):
        _report(kitti, out)
    assert (out / "tables" / "runtime.csv").read_text() == "edited by hand\n"
    (out / "tables" / "runtime.csv").unlink()
    (out / "tables" / "main_nuscenes_val.csv").write_text("edited by hand\n")  # stale and edited: kept
    _report(kitti, out)
    assert not (out / "tables" / "main_nuscenes_val.md").exists()  # stale, unchanged: removed
    assert (out / "tables" / "main_nuscenes_val.csv").read_text() == "edited by hand\n"
    assert (out / "tables" / "main_kitti_val.md").exists()


def test_a_listing_without_checksums_removes_nothing(runs, tmp_path):
    out = tmp_path / "rep"
    _report(runs, out)
    names = sorted(json.loads((out / ".report-files.json").read_text()))
    (out / ".report-files.json").write_text(json.dumps(names))  # an older toolkit's listing: names only
    kitti = [make_results(tmp_path / "k" / m, m, dataset="kitti") for m in ("supnerf", "autorf")]
    _report(kitti, out)  # the names it lists may be replaced (they were the report's), none removed
    assert (out / "tables" / "main_nuscenes_val.md").exists() and (out / "tables" / "main_kitti_val.md").exists()


def test_a_file_the_report_did_not_write_is_not_replaced(runs, tmp_path, capsys):
    out = tmp_path / "docs"
    out.mkdir()
    (out / "README.md").write_text("the user's own page\n")
    code, err = _cli(capsys, "--results", *map(str, runs), "--out", str(out), "--format", "md")
    assert code == 2
    assert _one_line(err) == (
        f"supbench report: error: {out / 'README.md'} [--out]: is not listed in "
        ".report-files.json as a file an earlier report wrote here, and the report would "
        "replace it: move it away, or choose another --out"
    )
    assert (out / "README.md").read_text() == "the user's own page\n"
    assert not (out / "tables").exists()


def test_the_same_folder_twice_is_reported_once(runs, tmp_path, capsys):
    out = tmp_path / "rep"
    link = tmp_path / "link-to-supnerf"
    link.symlink_to(runs[0])
    code = cli_main(
        [
            "report",
            "--results",
            str(runs[0]),
            str(runs[1]),
            str(runs[0]),
            str(link),
            "--out",
            str(out),
            "--format",
            "md",
            "--paper-reference",
            "off",
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert f"note: --results {runs[0]} is the folder {runs[0]} given before: reported once" in text
    assert f"note: --results {link} is the folder {runs[0]} given before: reported once" in text
    table = (out / "tables" / "main_nuscenes_val.md").read_text()
    assert table.count("| SUP-NeRF ") == 1 and table.count("| AutoRF ") == 1
    assert "report of 2 result folder(s)" in text


@pytest.mark.parametrize("where", ["equal", "inside"])
def test_out_equal_to_or_inside_a_results_folder_is_refused(runs, tmp_path, capsys, where):
    out = runs[0] if where == "equal" else runs[0] / "report"
    before = sorted(p.relative_to(runs[0]) for p in runs[0].rglob("*"))
    code, err = _cli(capsys, "--results", *map(str, runs), "--out", str(out))
    assert code == 2
    line = _one_line(err)
    if where == "equal":
        assert line == (
            f"supbench report: error: {out} [--out]: is the command's input --results {runs[0]}: writing "
            "it would replace what is being read; choose another output"
        )
    else:
        assert line == (
            f"supbench report: error: {out} [--out]: lies inside the command's input --results "
            f"{runs[0]}: choose an output outside it"
        )
    assert sorted(p.relative_to(runs[0]) for p in runs[0].rglob("*")) == before


def test_a_second_report_into_the_same_folder_is_refused_by_name(runs, tmp_path, capsys):
    out = tmp_path / "rep"
    out.mkdir()
    with output_lock(out, "report"):
        code, err = _cli(capsys, "--results", *map(str, runs), "--out", str(out), "--format", "md")
    assert code == 2
    line = _one_line(err)
    assert line.startswith(f"supbench report: error: {out} [--out]: being written by another supbench process (pid ")
    assert "supbench report" in line.split("(", 1)[1]
    assert not (out / "README.md").exists()


def test_the_one_ownership_rule(tmp_path):
    """fileio.owns_file, which the report and the mesh export both apply: a regular file listed with its
    unchanged SHA-256 (or listed without one, an older listing), or pending; never a link or a changed file."""
    from supnerf_bench.fileio import owns_file, sha256_file

    (tmp_path / "a.md").write_text("mine")
    (tmp_path / "b.md").write_text("theirs")
    (tmp_path / "link.md").symlink_to(tmp_path / "a.md")
    digest = sha256_file(tmp_path / "a.md")
    assert owns_file(tmp_path, "a.md", {"a.md": digest})
    assert owns_file(tmp_path, "a.md", {"a.md": None})  # an older listing, without checksums
    assert not owns_file(tmp_path, "a.md", {"a.md": "0" * 64})  # changed since it was written
    assert not owns_file(tmp_path, "b.md", {"a.md": digest})  # not listed
    assert owns_file(tmp_path, "b.md", {}, pending={"b.md"})  # an interrupted run was writing it
    assert not owns_file(tmp_path, "link.md", {"link.md": digest}, pending={"link.md"})
    assert not owns_file(tmp_path, "missing.md", {"missing.md": None})


def test_the_one_table_writer():
    """publish.markdown_table / html_table, the grid every page writes (report tables, per-object tables, the
    report's grids and the Claims page): known answers."""
    from supnerf_bench.publish import html_table, markdown_table

    assert markdown_table(["a", "b"], [["1", "2"]], [":--", ":-:"]) == ["| a | b |", "|:--|:-:|", "| 1 | 2 |"]
    assert markdown_table(["x"], []) == ["| x |", "|---|"]
    assert html_table(["<b>h</b>"], [["1"], ["2"]]) == (
        "<table><thead><tr><th><b>h</b></th></tr></thead><tbody><tr><td>1</td></tr><tr><td>2</td></tr></tbody></table>"
    )
    assert html_table(["h"], [["1"]], row_sep="\n").count("\n<tr>") == 1
