"""The report's run-time table: parameters and seconds per object, from the CSV of
``benchmarks/runtime.py`` (``--runtime``, :func:`read_runtime_csv`) or else from the result folders' own
timings and checkpoints, with the paper's rows beside them.

A part of the build: :mod:`.model` (the types) comes before it, :mod:`.build` calls :func:`_runtime`
for :attr:`Report.runtime <supnerf_bench.report.model.Report.runtime>`, then :mod:`.publishing` writes it.
"""

from __future__ import annotations

import csv
from collections import Counter
from pathlib import Path

from supnerf_bench.models.registry import checkpoint_parameter_count  # noqa: F401 (counted where the runner counts)
from supnerf_bench.report.collect import METHOD_LABELS, ReportError, ResultFolder, checkpoint_file
from supnerf_bench.report.model import RUNTIME_COLUMNS, ReportConfig
from supnerf_bench.report.paper import PaperNumbers
from supnerf_bench.report.tables import RuntimeEntry, Table, runtime_table


def _parameter_count(run: dict, cache: dict) -> float | None:
    """Millions of parameters used at test time: from ``run.json``'s model card (runs since the card), else
    from the run's toolkit checkpoint; None without one."""
    card = run.get("model")
    if isinstance(card, dict) and "parameters" in card:
        return None if card["parameters"] is None else card["parameters"] / 1e6
    ckpt = checkpoint_file(run)
    if ckpt is None:
        return None
    if ckpt not in cache:
        from supnerf_bench.fileio import CheckpointError, safe_torch_load

        try:
            data = safe_torch_load(ckpt)
            # Only the toolkit's checkpoints carry the whole model under "model" with its config.
            ok = isinstance(data, dict) and "config_sections" in data and isinstance(data.get("model"), dict)
            cache[ckpt] = checkpoint_parameter_count(data["model"]) / 1e6 if ok else None
        except (CheckpointError, OSError, AttributeError, TypeError, ValueError):  # the cell stays blank
            cache[ckpt] = None
    return cache[ckpt]


def _float(v: str) -> float | None:
    return float(v) if v not in (None, "") else None


def read_runtime_csv(path: Path) -> list[RuntimeEntry]:
    """Rows of the run-time CSV written by ``benchmarks/runtime.py`` (columns :data:`RUNTIME_COLUMNS`)."""
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in RUNTIME_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ReportError(f"{path}: missing run-time columns {missing} (expected {','.join(RUNTIME_COLUMNS)})")
            entries = []
            for n, r in enumerate(reader, start=2):
                mode = r["mode"] or "-"
                try:
                    entries.append(
                        RuntimeEntry(
                            label=f"{METHOD_LABELS.get(r['method'], r['method'])} ({r['config']}, {mode})",
                            params_m=_float(r["params_m"]),
                            ff_s=_float(r["ff_s"]),
                            ff20_s=_float(r["ff20_s"]),
                            ff50_s=_float(r["ff50_s"]),
                            device=r["device"],
                            batch=r["batch"] or "-",
                            peak_rss_mb=_float(r["peak_rss_mb"]),
                            peak_gpu_mb=_float(r["peak_gpu_mb"]),
                        )
                    )
                except ValueError as exc:
                    raise ReportError(f"{path}: line {n}: {exc}") from exc
            return entries
    except OSError as exc:
        raise ReportError(f"{path}: cannot read the run-time CSV ({exc})") from exc


def _runtime(config: ReportConfig, folders: list[ResultFolder], paper: PaperNumbers | None) -> Table:
    notes = []
    if config.runtime is not None:
        entries = read_runtime_csv(Path(config.runtime))
        notes.append(f"Measured rows: {config.runtime} (benchmarks/runtime.py).")
        memory = True
    else:
        cache: dict = {}
        several = len({(f.dataset, f.split) for f in folders}) > 1
        base = {id(f): f.label + (f" [{f.dataset} {f.split}]" if several else "") for f in folders}
        counts = Counter(base.values())
        entries = []
        for f in folders:
            s = f.summary()
            label = base[id(f)] if counts[base[id(f)]] == 1 else f"{base[id(f)]} [{f.path}]"
            entries.append(
                RuntimeEntry(
                    label,
                    _parameter_count(f.run, cache),
                    s.get(0, {}).get("seconds"),
                    s.get(20, {}).get("seconds"),
                    s.get(50, {}).get("seconds"),
                    str(f.run.get("device", "-")),
                    str(f.run.get("batch_size", "-")),
                )
            )
        if folders:
            notes.append(
                "Measured rows: the results' own timings, seconds per object up to that iteration (a "
                "batch's wall time over its objects); parameters from the checkpoint, without the "
                "per-instance training codes (blank: checkpoint not found here). Pass --runtime FILE "
                "(benchmarks/runtime.py) for timings taken under controlled conditions."
            )
        memory = False
    if paper:
        for r in paper.runtime_rows():
            v = {k: r.values.get(k, {}).get(0) for k in ("params_m", "ff_s", "ff20_s", "ff50_s")}
            entries.append(
                RuntimeEntry(
                    r.display_label,
                    v["params_m"],
                    v["ff_s"],
                    v["ff20_s"],
                    v["ff50_s"],
                    paper.device,
                    "-",
                    source="paper",
                )
            )
        notes.append("Paper rows: tab:run:time:ext, one NVIDIA A5000, seconds per object.")
    caption = (
        "Parameters (millions) and seconds per object for the feed-forward pass (FF) and FF plus 20 and "
        "50 test-time iterations. Bold: the best measured value (times only ranked when every measured "
        "row ran on the same device)."
    )
    return runtime_table(entries, caption=caption, notes=notes, with_memory=memory)
