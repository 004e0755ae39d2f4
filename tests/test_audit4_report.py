"""Findings of the fourth audit on ``supbench report``: what it reads from a result folder (the reading
rule of ``fileio``: no link out of the folder, regular files only, bounded reads), damaged renders, pages
of folders with one basename, method names that are no file name, the detections captions, the page
column's width, and the Python API's natural types.

Hand-made result folders (``tests/test_report.make_results``) with renders; the object table the pages
and grids need is a small frame put in place of the run's table (``report.build._load_objects``).
"""

from __future__ import annotations

import contextlib
import html
import json
import os
import pickle
import re
import signal
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pandas as pd
import pytest

from supnerf_bench import api
from supnerf_bench.cli import main as cli_main
from supnerf_bench.fileio import InputFileError, checked_inside, iter_files_inside, read_bytes_inside
from supnerf_bench.report import ReportConfig, ReportError, write_report
from supnerf_bench.report.renders import RENDER_MAX_BYTES

from .test_report import CROSS, OBJECTS, make_results

IDS = ["scene-0001/CAM_FRONT/o1", "scene-0001/CAM_BACK/o2"]


def png(value: int, h: int = 8, w: int = 16) -> bytes:
    """A render-like PNG (RGB | depth side by side) of one colour."""
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2] = (value, 255 - value, 90)
    img[:, w // 2 :] = (30, value, 200)
    return cv2.imencode(".png", img)[1].tobytes()


def render(folder: Path, oid: str, k: int) -> Path:
    return folder / "renders" / f"{oid.replace('/', '_')}_it{k:03d}.png"


def with_renders(folder: Path, iterations: tuple[int, ...] = (0, 50)) -> Path:
    """Renders at FF and the last iteration of both objects, as the runner keeps them."""
    (folder / "renders").mkdir(exist_ok=True)
    for n, oid in enumerate(IDS):
        for k in iterations:
            render(folder, oid, k).write_bytes(png(40 + 60 * n + k))
    return folder


@pytest.fixture
def object_table(monkeypatch) -> pd.DataFrame:
    """The run's object table, in place of the hand-made folders' absent one: the pages and grids need it."""
    crop = cv2.imencode(".png", np.full((16, 16, 3), 120, np.uint8))[1].tobytes()
    K = [100.0, 0.0, 8.0, 0.0, 100.0, 8.0, 0.0, 0.0, 1.0]
    table = pd.DataFrame(
        {
            "object_id": IDS,
            "distance": [10.0, 12.0],
            "mask_area": [200, 300],
            "visibility": [4, 3],
            "occlusion": [None, None],
            "rgb_png": [crop, crop],
            "crop_box": [[0.0, 0.0, 16.0, 16.0]] * 2,
            "K": [K, K],
            "R_o2c": [np.eye(3).ravel().tolist()] * 2,
            "T_o2c": [[0.0, 0.0, 10.0]] * 2,
            "wlh": [[1.8, 4.5, 1.6]] * 2,
        }
    )
    monkeypatch.setattr("supnerf_bench.report.build._load_objects", lambda data, cache: table)
    return table


@contextlib.contextmanager
def deadline(seconds: int) -> Iterator[None]:
    """Fail instead of hanging (a reader that opens a FIFO waits for a writer forever)."""

    def hung(*_: object) -> None:
        raise TimeoutError(f"still running after {seconds} s: the reader hangs")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def report_cli(capsys, *results: Path, out: Path) -> tuple[int, str, str]:
    with deadline(120):
        rc = cli_main(["report", "--results", *map(str, results), "--out", str(out)])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def output_holds(out: Path, data: bytes) -> list[Path]:
    """The files under ``out`` (hidden ones too) that contain ``data``."""
    return [p for p in out.rglob("*") if p.is_file() and data in p.read_bytes()]


def page_of(out: Path, slug: str = "sup-nerf") -> str:
    return (out / "objects" / f"{slug}_nuscenes_val.html").read_text()


# --- 12. the reading rule (fileio) ----------------------------------------------------------------------------


def test_the_reading_rule_refuses_links_out_fifos_folders_and_oversize_files(tmp_path):
    root, outside = tmp_path / "root", tmp_path / "outside"
    (root / "sub").mkdir(parents=True)
    outside.mkdir()
    (outside / "secret.txt").write_bytes(b"secret")
    (root / "a.txt").write_bytes(b"ok")
    (root / "in-link.txt").symlink_to("a.txt")  # a link that stays inside: followed
    (root / "out-link.txt").symlink_to(outside / "secret.txt")
    (root / "linked-dir").symlink_to(outside)
    os.mkfifo(root / "fifo.png")
    with open(root / "big.bin", "wb") as fh:
        fh.truncate(5000)  # sparse: the size is what counts
    assert read_bytes_inside(root, "a.txt") == b"ok" and read_bytes_inside(root, "in-link.txt") == b"ok"
    cases = {
        "out-link.txt": f"{root / 'out-link.txt'}: a symbolic link out of the folder (to {outside / 'secret.txt'}, "
        f"outside {root}): refused",
        "linked-dir/secret.txt": f"{root / 'linked-dir/secret.txt'}: a symbolic link out of the folder (through the "
        f"symbolic link {root / 'linked-dir'}, to {outside / 'secret.txt'}, outside {root}): refused",
        "fifo.png": f"{root / 'fifo.png'}: not a regular file (a FIFO): refused",
        "sub": f"{root / 'sub'}: not a regular file (a folder): refused",
        "big.bin": f"{root / 'big.bin'}: over the size limit (5000 bytes, more than 1000): refused",
        "../outside/secret.txt": f"{root / '../outside/secret.txt'}: a path out of the folder "
        f"('../outside/secret.txt' leaves {root}): refused",
    }
    with deadline(20):
        for rel, message in cases.items():
            with pytest.raises(InputFileError) as info:
                read_bytes_inside(root, rel, max_bytes=1000)
            assert str(info.value) == message
            with pytest.raises(InputFileError):
                checked_inside(root, rel, max_bytes=1000)
    with pytest.raises(FileNotFoundError, match=re.escape(str(root / "missing"))):
        read_bytes_inside(root, "missing")
    refused: list[InputFileError] = []
    listed = iter_files_inside(root, ".", "*", max_bytes=1000, on_refused=refused.append)
    assert listed == [root / "a.txt", root / "in-link.txt"]
    assert sorted(Path(e.path).name for e in refused) == ["big.bin", "fifo.png", "linked-dir", "out-link.txt", "sub"]
    with pytest.raises(InputFileError, match="through|a symbolic link out of the folder"):
        iter_files_inside(root, "linked-dir")
    back = pickle.loads(pickle.dumps(refused[0]))  # worker errors are pickled
    assert type(back) is InputFileError and str(back) == str(refused[0]) and vars(back) == vars(refused[0])


def test_a_render_linked_out_of_the_folder_is_refused_and_nothing_of_it_is_in_the_report(
    tmp_path, capsys, object_table
):
    run = with_renders(make_results(tmp_path / "runs" / "supnerf", "supnerf"))
    secret = png(7, h=9, w=18)  # a file outside the folder, e.g. a link a tarball kept
    (tmp_path / "secret.png").write_bytes(secret)
    linked = render(run, IDS[0], 0)
    linked.unlink()
    linked.symlink_to(tmp_path / "secret.png")
    rc, out, err = report_cli(capsys, run, out=tmp_path / "rep")
    assert rc == 0, err
    warning = next(line for line in out.splitlines() if line.startswith("warning:"))
    assert str(linked) in warning and "a symbolic link out of the folder" in warning
    assert output_holds(tmp_path / "rep", secret) == []
    assert not (tmp_path / "rep" / "objects" / "sup-nerf_nuscenes_val" / linked.name).exists()
    assert "render not shown: a symbolic link out of the folder" in page_of(tmp_path / "rep")
    # The other renders are shown as before.
    assert (tmp_path / "rep" / "objects" / "sup-nerf_nuscenes_val" / render(run, IDS[1], 0).name).is_file()


def test_a_renders_folder_linked_out_of_the_folder_is_refused_as_a_whole(tmp_path, capsys, object_table):
    run = with_renders(make_results(tmp_path / "runs" / "supnerf", "supnerf"))
    os.rename(run / "renders", tmp_path / "elsewhere")
    (run / "renders").symlink_to(tmp_path / "elsewhere")
    rc, out, err = report_cli(capsys, run, out=tmp_path / "rep")
    assert rc == 0, err
    warning = next(line for line in out.splitlines() if line.startswith("warning:"))
    assert "4 render(s) not shown" in warning and f"through the symbolic link {run / 'renders'}" in warning
    for oid in IDS:
        assert str(render(run, oid, 0)) in warning
        for k in (0, 50):
            assert output_holds(tmp_path / "rep", render(run, oid, k).read_bytes()) == []
    assert not list((tmp_path / "rep" / "objects" / "sup-nerf_nuscenes_val").glob("*_it*.png"))


def test_run_json_parts_and_results_linked_out_of_the_folder_end_the_report_naming_the_file(tmp_path, capsys):
    outside = make_results(tmp_path / "other", "supnerf")
    run = make_results(tmp_path / "runs" / "a", "supnerf")
    (run / "run.json").unlink()
    (run / "run.json").symlink_to(outside / "run.json")
    rc, _, err = report_cli(capsys, run, out=tmp_path / "rep")
    assert rc == 2 and err.strip() == (
        f"supbench report: error: {run / 'run.json'}: a symbolic link out of the folder (to "
        f"{outside / 'run.json'}, outside {run}): refused"
    )
    run = make_results(tmp_path / "runs" / "b", "supnerf")
    (run / "results" / "part-000000.parquet").unlink()
    (run / "results" / "part-000000.parquet").symlink_to(outside / "results" / "part-000000.parquet")
    rc, _, err = report_cli(capsys, run, out=tmp_path / "rep")
    assert rc == 2 and f"{run / 'results' / 'part-000000.parquet'}: a symbolic link out of the folder" in err
    run = make_results(tmp_path / "runs" / "c", "supnerf")
    os.rename(run / "results", tmp_path / "results-elsewhere")
    (run / "results").symlink_to(tmp_path / "results-elsewhere")
    rc, _, err = report_cli(capsys, run, out=tmp_path / "rep")
    assert rc == 2 and f"{run / 'results'}: a symbolic link out of the folder" in err
    run = make_results(tmp_path / "runs" / "d", "supnerf")
    (run / "cross_view.parquet").unlink()
    (run / "cross_view.parquet").symlink_to(outside / "cross_view.parquet")
    rc, _, err = report_cli(capsys, run, out=tmp_path / "rep")
    assert rc == 2 and f"{run / 'cross_view.parquet'}: a symbolic link out of the folder" in err
    assert not (tmp_path / "rep" / "index.html").exists()


def test_a_fifo_is_refused_without_hanging(tmp_path, capsys, object_table):
    run = with_renders(make_results(tmp_path / "runs" / "supnerf", "supnerf"))
    fifo = render(run, IDS[0], 50)
    fifo.unlink()
    os.mkfifo(fifo)  # the grid used to open it and wait for a writer
    rc, out, err = report_cli(capsys, run, out=tmp_path / "rep")
    assert rc == 0, err
    assert f"{fifo}: not a regular file (a FIFO): refused" in out
    assert "render not shown: not a regular file (a FIFO)" in page_of(tmp_path / "rep")
    bad = make_results(tmp_path / "runs" / "fifo-run", "supnerf")
    (bad / "run.json").unlink()
    os.mkfifo(bad / "run.json")
    rc, _, err = report_cli(capsys, bad, out=tmp_path / "rep2")
    assert (
        rc == 2 and err.strip() == f"supbench report: error: {bad / 'run.json'}: not a regular file (a FIFO): refused"
    )


def test_an_oversize_render_is_refused_unread(tmp_path, capsys, object_table):
    run = with_renders(make_results(tmp_path / "runs" / "supnerf", "supnerf"))
    big = render(run, IDS[1], 0)
    with open(big, "r+b") as fh:
        fh.truncate(RENDER_MAX_BYTES + 1)  # sparse: no disk used
    rc, out, err = report_cli(capsys, run, out=tmp_path / "rep")
    assert rc == 0, err
    assert f"{big}: over the size limit ({RENDER_MAX_BYTES + 1} bytes, more than {RENDER_MAX_BYTES}): refused" in out
    assert not (tmp_path / "rep" / "objects" / "sup-nerf_nuscenes_val" / big.name).exists()
    assert "render not shown: over the size limit" in page_of(tmp_path / "rep")


# --- 19. damaged renders, pages of one basename, method names ---------------------------------------------------


def test_damaged_renders_are_named_in_one_warning_and_shown_as_placeholders(tmp_path, capsys, object_table):
    run = with_renders(make_results(tmp_path / "runs" / "supnerf", "supnerf"))
    empty, cut = render(run, IDS[0], 0), render(run, IDS[1], 50)
    empty.write_bytes(b"")  # was a traceback, exit 1
    whole = cut.read_bytes()
    cut.write_bytes(whole[: len(whole) - 20])  # was "image file is truncated", naming no file
    rc, out, err = report_cli(capsys, run, out=tmp_path / "rep")
    assert rc == 0 and err == "", err
    warnings = [line for line in out.splitlines() if line.startswith("warning:")]
    assert warnings == [
        f"warning: {run}: 2 render(s) not shown (a placeholder in their place on the per-object page and in the "
        f"qualitative grid): {cut}: truncated PNG ({len(whole) - 20} bytes, no IEND chunk): the file is cut short; "
        f"{empty}: empty file (0 bytes)"
    ]  # in file-name order
    page = page_of(tmp_path / "rep")
    assert "render not shown: empty file (0 bytes)" in page and "render not shown: truncated PNG" in page
    assert (tmp_path / "rep" / "plots" / "qualitative_sup-nerf_nuscenes_val.png").is_file()
    readme = (tmp_path / "rep" / "README.md").read_text()
    assert (
        "2 render(s) not shown, damaged or refused" in readme and "renders/scene-0001_CAM_FRONT_o1_it000.png" in readme
    )


def test_folders_of_one_basename_get_their_own_pages(tmp_path, capsys, object_table):
    """runs/2/supnerf and runs/4/supnerf are not comparable with the reference (other iterations): both used to
    get objects/sup-nerf-supnerf_nuscenes_val.html, the second overwriting the first."""
    ref = [with_renders(make_results(tmp_path / "runs" / "1" / m, m)) for m in ("supnerf", "autorf")]
    other = []
    for n, its in (("2", (0, 20)), ("4", (0, 50))):
        objects = {k: OBJECTS["supnerf"][k] for k in its}
        folder = make_results(tmp_path / "runs" / n / "supnerf", "supnerf", objects=objects)
        other.append(with_renders(folder, its))
    rc, out, err = report_cli(capsys, *ref, *other, out=tmp_path / "rep")
    assert rc == 0, err
    pages = sorted(p.name for p in (tmp_path / "rep" / "objects").glob("*.html"))
    assert len(pages) == 4, pages
    index = (tmp_path / "rep" / "index.html").read_text()
    links = re.findall(r'<a href="(objects/[^"]+\.html)">([^<]+)</a>', index)
    assert len({href for href, _ in links}) == 4 and len({label for _, label in links}) == 4, links
    for folder in other:  # each page is of its own folder
        href = next(h for h, label in links if html.unescape(label).endswith(f"[{folder}]"))
        assert f"<code>{folder}</code>" in (tmp_path / "rep" / href).read_text()
    grids = sorted((tmp_path / "rep" / "plots").glob("qualitative_*.png"))
    assert len(grids) == 4, grids


def test_a_method_name_that_is_no_file_name_and_holds_tex_is_made_safe(tmp_path, capsys, object_table):
    name = "my/method $x^$ 5%_a"
    run = with_renders(make_results(tmp_path / "runs" / "odd", "supnerf"))
    info = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps({**info, "method": name}))  # the name the report labels the row with
    rc, out, err = report_cli(capsys, run, out=tmp_path / "rep")
    assert rc == 0, err  # was: matplotlib's mathtext failed on "$x^$"; "/" named a folder that does not exist
    rep = tmp_path / "rep"
    written = [p.relative_to(rep) for p in rep.rglob("*") if p.is_file()]
    assert (rep / "tables" / "objects_0_my-method--x---5-_a.csv").is_file(), written
    assert not (rep / "tables" / "objects_0_my").exists() and all(p.parts[0] != "my" for p in written)
    assert len(list((rep / "objects").glob("*.html"))) == 1 and (rep / "plots" / "metrics_nuscenes_val.svg").is_file()
    tex = (rep / "tables" / "main_nuscenes_val.tex").read_text()
    assert r"my/method \$x\textasciicircum{}\$ 5\%\_a" in tex
    # matplotlib draws the name literally (the SVG keeps the text as drawn glyphs: the escaped "$" is one glyph).
    from supnerf_bench.report.plots import literal

    assert literal(name) == r"my/method \$x^\$ 5%_a"


# --- 9. the detections captions -------------------------------------------------------------------------------


def _folder(detections: str | None, synthetic: bool, label: str = "AutoRF+FCOS3D") -> SimpleNamespace:
    source = {"synthetic": synthetic, "dataroot": "data/demo/nuscenes", "masks": "m.jsonl"}
    run = {
        "data": "t/nuscenes",
        "data_source": source,
        "checkpoint": "models/autorf-demo.pt",
        "init": "detections",
        "detections": detections,
    }
    return SimpleNamespace(run=run, dataset="nuscenes", split="val", label=label)


def test_what_was_evaluated_calls_detections_simulated_fcos3d_only_for_the_worlds_own_file():
    from supnerf_bench.report.pages import setup_lines

    def line(folder: SimpleNamespace) -> str:
        report = SimpleNamespace(folders=[folder], config=SimpleNamespace(paper_reference=False))
        return next(x for x in setup_lines(report) if x.startswith(folder.label))

    world = "data/demo/nuscenes/detections/fcos3d_simulated.json"
    sim = "(the world's simulated FCOS3D detections: true boxes with noise)"
    assert line(_folder(world, True)).endswith(f"from `{world}` {sim}.")
    assert line(_folder("data/demo/nuscenes/pred_det3d", True)).endswith(sim + ".")
    # Another file on the synthetic world (a copy, a real detector's output), or the world's name on real data.
    for given, synthetic in (("dets/bevformer_val.json", True), (world, False), ("other/fcos3d_simulated.json", True)):
        text = line(_folder(given, synthetic))
        assert text.endswith(f"initial pose detections from `{given}`.") and "FCOS3D" not in text.split(": ", 1)[1]


def _metrics_file(path: Path, results: str, simulated: bool) -> Path:
    meta = {"simulated": True, "description": "SIMULATED ..."} if simulated else {"use_camera": True}
    path.write_text(
        json.dumps(
            {
                "kind": "supbench.detection_eval",
                "results": results,
                "results_meta": meta,
                "version": "v1.0-synth-mini",
                "eval_set": "val",
                "scope": "all",
                "car": {"ap": 0.5, "trans_err": 0.4, "predicted_boxes": 10, "ground_truth_boxes": 12},
                "mean_ap": 0.3,
                "nd_score": 0.4,
            }
        )
    )
    return path


def test_the_detections_caption_comes_from_the_detector_rows_files(tmp_path):
    from supnerf_bench.report.detections import detection_tables

    real = _metrics_file(tmp_path / "real.json", "dets/fcos3d_val_results.json", simulated=False)
    (table,) = detection_tables([real])
    assert [r.label for r in table.rows] == ["fcos3d_val_results"]
    assert "true velocity" not in table.caption and "Rows labelled simulated" not in table.caption
    assert "fcos3d_val_results: the velocities of the detections file as given." in table.caption
    sim = _metrics_file(tmp_path / "sim.json", "world/detections/fcos3d_simulated.json", simulated=True)
    (table,) = detection_tables([sim])
    assert [r.label for r in table.rows] == ["FCOS3D (simulated)"]
    assert "; the simulated detector carries the true velocity. ASE, AVE, AAE" in table.caption
    assert "Rows labelled simulated: the input detector, simulated (ground truth plus noise" in table.caption
    assert "as given" not in table.caption


# --- 10. the page column ----------------------------------------------------------------------------------------


def _css_rules(css: str) -> list[tuple[list[str], dict[str, str]]]:
    rules = []
    for selectors, body in re.findall(r"([^{}]+)\{([^}]*)\}", css):
        decls = dict((k.strip(), v.strip()) for k, v in (d.split(":", 1) for d in body.split(";") if ":" in d))
        rules.append(([s.strip() for s in selectors.split(",")], decls))
    return rules


def _cell_style(rules: list, tag: str, first: bool) -> dict[str, str]:
    """The declarations of a ``th``/``td`` from rules on ``th``, ``td`` and their ``:first-child`` (the later,
    and the more specific, win: enough for the page's own style sheet)."""
    style: dict[str, str] = {}
    for specific in (False, True):
        for selectors, decls in rules:
            wanted = {f"{tag}:first-child"} if specific else {tag}
            if (specific and not first) or not wanted & set(selectors):
                continue
            style.update(decls)
    return style


def min_table_width(table_html: str, css: str) -> float:
    """The narrowest the browser can lay ``table_html`` out under ``css`` (pixels): per column the widest
    unbreakable run of any cell (a whole cell where it may not wrap, its longest word where it wraps between
    words, one character where it wraps anywhere) plus the cells' padding, measured in DejaVu Sans at 16 px,
    bold in headers and <b>, a wider face than the usual system-ui fonts, so the estimate errs on the wide side."""
    import matplotlib
    from PIL import ImageFont

    fonts = Path(matplotlib.__file__).parent / "mpl-data" / "fonts" / "ttf"
    regular = ImageFont.truetype(str(fonts / "DejaVuSans.ttf"), 16)
    bold = ImageFont.truetype(str(fonts / "DejaVuSans-Bold.ttf"), 16)
    rules = _css_rules(css)
    pad = re.search(r"padding:\s*\d+px\s+(\d+)px", _cell_style(rules, "td", False).get("padding", "0 0")) or None
    padding = 2 * int(pad.group(1)) if pad else 0
    columns: dict[int, float] = {}
    for row in re.findall(r"<tr>(.*?)</tr>", table_html, re.S):
        for i, (tag, cell) in enumerate(re.findall(r"<(th|td)[^>]*>(.*?)</\1>", row, re.S)):
            style = _cell_style(rules, tag, i == 0)
            text = html.unescape(re.sub(r"<[^>]+>", "", cell)).strip()
            font = bold if tag == "th" or "<b>" in cell else regular
            if style.get("overflow-wrap") == "anywhere":
                width = max((font.getlength(ch) for ch in text), default=0.0)
            elif style.get("white-space") == "nowrap":
                width = font.getlength(text)
            else:
                width = max((font.getlength(word) for word in text.split()), default=0.0)
            columns[i] = max(columns.get(i, 0.0), width + padding + 1)  # + the border
    return sum(columns.values())


def page_column(css: str, window: int) -> float:
    """The width of the body at a window ``window`` px wide (less its vertical scrollbar, 15 px)."""
    body = next(d for s, d in _css_rules(css) if "body" in s)
    cap = float(re.match(r"(\d+)px", body["max-width"]).group(1))
    return min(cap, window - 15)


def test_every_table_of_a_section_fits_the_page_column_at_1400_and_1920_px(tmp_path):
    """The spread table's ten headers, each on one line, were wider than the column: its last columns ran out of
    the page behind a scrollbar. No Chromium here (tests/browser.py skips): the layout's narrowest width is
    computed from the page's own HTML and style sheet."""
    fcos = {k: list(rows) for k, rows in OBJECTS["autorf"].items()}
    fcos[0] = [(3.0, (20.0, 4), 104.69, 1.0, 0.01), (5.0, (10.0, 1), 153.89, 1.2, 0.01)]
    runs = [
        make_results(tmp_path / "runs" / "supnerf", "supnerf"),
        make_results(tmp_path / "runs" / "autorf", "autorf"),
        make_results(tmp_path / "runs" / "fcos", "autorf-fcos", objects=fcos, cross=CROSS["autorf"], init="detections"),
    ]
    write_report(ReportConfig(results=runs, out=tmp_path / "rep"), log=lambda _m: None)
    page = (tmp_path / "rep" / "index.html").read_text()
    css = re.search(r"<style>(.*?)</style>", page, re.S).group(1)
    sections = dict(re.findall(r'<section id="([^"]+)">(.*?)</section>', page, re.S))
    assert {"main_nuscenes_val", "spread_nuscenes_val", "runtime"} <= set(sections)
    for window in (1400, 1920):
        column = page_column(css, window)
        for name, body in sections.items():
            width = min_table_width(body, css)
            assert width <= column, f"{name}: at least {width:.0f} px wide, the page column {column:.0f} px ({window})"


# --- 21. the Python API with natural types ---------------------------------------------------------------------


def test_the_api_takes_lists_for_list_options_and_numeric_strings(tmp_path, monkeypatch):
    seen = {}

    def fake_export(run, out, options, **kw):
        seen["options"] = options
        return {"objects": []}

    import importlib

    # The module api.export calls (supnerf_bench.export.mesh; "supnerf_bench.export" is also api.export's name).
    monkeypatch.setattr(importlib.import_module("supnerf_bench.export.mesh"), "export_meshes", fake_export)
    api.export(run=str(tmp_path / "r"), out=str(tmp_path / "m"), format="mesh", objects=[IDS[0]], resolution="16")
    assert seen["options"].objects == (IDS[0],) and seen["options"].resolution == 16
    api.export(run="r", out="m", format="mesh", objects=(IDS[0], IDS[1]), level="2.5", turntable=8)
    assert seen["options"].objects == tuple(IDS) and seen["options"].level == 2.5
    run = make_results(tmp_path / "runs" / "supnerf", "supnerf")
    done = api.report(results=[run], out=tmp_path / "rep", format=["md"], log=lambda _m: None)
    assert (done.path / "README.md").is_file() and not (done.path / "index.html").exists()
    assert sorted(p.suffix for p in (done.path / "tables").iterdir()) == [".md"] * 3
    # What cannot be such a value is one error naming the argument, not an AttributeError from inside.
    with pytest.raises(ValueError, match=re.escape("--resolution 'sixteen': must be an integer")):
        api.export(run="r", out="m", format="mesh", resolution="sixteen")
    with pytest.raises(TypeError, match=re.escape("export(): resolution=[16]: takes one value, not a list")):
        api.export(run="r", out="m", format="mesh", resolution=[16])
    with pytest.raises(TypeError, match=re.escape("export(): objects={'a'}: must be text or a path, not a set")):
        api.export(run="r", out="m", format="mesh", objects={"a"})
    with pytest.raises(TypeError, match=re.escape("report(): format=['md', None]: the items must be names")):
        api.report(out=tmp_path / "rep2", format=["md", None])
    with pytest.raises(ReportError, match=re.escape("unknown format(s) ['pdf']")):
        api.report(out=tmp_path / "rep2", format=["md", "pdf"], log=lambda _m: None)
