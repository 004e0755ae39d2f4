"""The report's figures (matplotlib), each as PNG and SVG, byte-for-byte reproducible.

Figures are built with matplotlib's object API (``Figure``, drawn by the Agg canvas), not pyplot:
no display, no global figure state, whatever backend the caller has chosen. Reproducible: a fixed
SVG hash salt, no creation date in the SVG and no software tag in the PNG metadata, and nothing
drawn from the clock or an unseeded random source.

Text from the inputs (method labels from a run.json, object ids, titles) is drawn literally: a
``$`` is escaped (:func:`literal`) so that it never opens mathtext, and TeX is off whatever the
caller's matplotlibrc says, so ``_``, ``^`` and ``%`` print as themselves.
"""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import matplotlib
import matplotlib.cm
import matplotlib.image
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from supnerf_bench.geometry import box_corners, project_points
from supnerf_bench.publish import STYLE, save_figure
from supnerf_bench.report.collect import DATASET_LABELS, ResultFolder
from supnerf_bench.report.paper import PaperRow
from supnerf_bench.report.renders import PLACEHOLDER, read_render, render_present
from supnerf_bench.report.tables import Metric, iteration_name

# Edges between the corners of geometry.box_corners (front face 0-3, rear face 4-7).
BOX_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))
VISIBILITY_LEVELS = {1: "0-40%", 2: "40-60%", 3: "60-80%", 4: "80-100%"}  # nuScenes visibility tokens
OCCLUSION_LEVELS = {0: "fully visible", 1: "partly occluded", 2: "largely occluded", 3: "unknown"}  # KITTI
MAX_GRID_OBJECTS = 6


def literal(text: object) -> str:
    """``text`` as matplotlib draws it literally: each ``$`` escaped, so a label such as ``a$b$`` never
    opens mathtext (which would set it in italics, or fail on a ``^`` without a base)."""
    return str(text).replace("$", r"\$")


def metric_curves(
    stem: Path,
    title: str,
    measured: list[tuple[str, str, dict[int, dict[str, float]]]],
    paper_rows: list[PaperRow],
    metrics: tuple[Metric, ...],
) -> list[Path]:
    """Each metric against iteration, one line per measured row; published values as dashed markers.

    ``measured``: ``(label, method, summary)``; a paper row shares the colour of the first measured
    row of its method.
    """
    with matplotlib.rc_context(STYLE):
        ncols = 3 if len(metrics) > 4 else 2
        nrows = int(np.ceil(len(metrics) / ncols))
        fig = Figure(figsize=(3.2 * ncols, 2.4 * nrows + 0.6))
        axes = fig.subplots(nrows, ncols, squeeze=False)
        colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
        colour_of_method: dict[str, str] = {}
        for i, (_, method, _) in enumerate(measured):
            colour_of_method.setdefault(method, colours[i % len(colours)])
        for ax, m in zip(axes.flat, metrics):
            for i, (label, _, summary) in enumerate(measured):
                its = sorted(k for k in summary if np.isfinite(summary[k].get(m.key, np.nan)))
                ax.plot(
                    its,
                    [summary[k][m.key] for k in its],
                    marker="o",
                    ms=3,
                    lw=1.2,
                    color=colours[i % len(colours)],
                    label=literal(label),
                )
            for j, r in enumerate(paper_rows):
                vals = r.values.get(m.key, {})
                if vals:
                    its = sorted(vals)
                    ax.plot(
                        its,
                        [vals[k] for k in its],
                        ls="--",
                        marker="x",
                        ms=4,
                        lw=0.8,
                        color=colour_of_method.get(r.method or "", colours[(len(measured) + j) % len(colours)]),
                        label=literal(r.display_label),
                    )
            ax.set_title(f"{m.title} ({'higher' if m.higher_is_better else 'lower'} is better)")
            ax.set_xlabel("test-time iteration (0 = FF)")
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[len(metrics) :]:
            ax.axis("off")
        handles, labels = axes.flat[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=min(4, max(1, len(labels))), frameon=False)
        fig.suptitle(literal(title))
        fig.tight_layout(rect=(0, 0.06 + 0.03 * ((len(labels) - 1) // 4), 1, 1))
        return save_figure(fig, stem)


def data_histograms(stem: Path, title: str, objects: pd.DataFrame) -> list[Path]:
    """Object distance and, where the dataset has it, visibility (nuScenes) or occlusion (KITTI)."""
    panels = ["distance"]
    for col in ("visibility", "occlusion"):
        if col in objects and objects[col].notna().any():
            panels.append(col)
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(3.4 * len(panels), 2.6))
        axes = fig.subplots(1, len(panels), squeeze=False)
        for ax, col in zip(axes.flat, panels):
            if col == "distance":
                d = objects.distance.dropna().to_numpy(dtype=float)
                top = max(40.0, float(np.ceil(d.max() / 5.0) * 5.0)) if len(d) else 40.0
                ax.hist(d, bins=np.arange(0.0, top + 2.5, 2.5), color="#4477aa", edgecolor="white")
                ax.set_xlabel("distance of the box centre (m)")
            else:
                levels = VISIBILITY_LEVELS if col == "visibility" else OCCLUSION_LEVELS
                counts = objects[col].dropna().astype(int).value_counts()
                ax.bar(range(len(levels)), [int(counts.get(k, 0)) for k in levels], color="#66aa55")
                ax.set_xticks(range(len(levels)), list(levels.values()), rotation=20, ha="right")
                ax.set_xlabel("visibility (nuScenes, all cameras)" if col == "visibility" else "occlusion (KITTI)")
            ax.set_ylabel("objects")
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # counts
        fig.suptitle(literal(f"{title}: {len(objects)} evaluated objects"))
        fig.tight_layout()
        return save_figure(fig, stem)


def _decode(png: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return img[:, :, ::-1]


def _draw_box(ax: Axes, row: dict, R: np.ndarray, T: np.ndarray, scale: float, colour: str) -> None:
    """The projected box of pose ``(R, T)`` on the crop (pixels relative to ``crop_box``)."""
    K = np.asarray(row["K"], dtype=np.float64).reshape(3, 3)
    uv, z = project_points(box_corners(row["wlh"], R, T), K)
    if (z <= 0).any():
        return  # a box behind the camera has no drawing
    uv = (uv - np.asarray(row["crop_box"][:2], dtype=np.float64)) * scale
    for a, b in BOX_EDGES:
        ax.plot(uv[[a, b], 0], uv[[a, b], 1], color=colour, lw=1.0)


def grid_objects(rot_errors: pd.Series, n: int = MAX_GRID_OBJECTS) -> list[str]:
    """The objects a qualitative grid shows: ``n`` at evenly spaced quantiles of the FF rotation error
    (best, ..., median, ..., worst), so the grid shows the spread, never a chosen few.

    ``rot_errors``: FF RE in degrees indexed by object id (the objects that have both renders).
    Returns the ids ordered from the smallest error to the largest; ties keep the id order.
    """
    ordered = rot_errors.sort_index().sort_values(kind="stable")
    if len(ordered) <= n:
        return list(ordered.index)
    positions = np.unique(np.round(np.linspace(0, len(ordered) - 1, n)).astype(int))
    return [ordered.index[p] for p in positions]


def _metrics_line(pred: pd.Series) -> str:
    def fmt(v: float, spec: str) -> str:
        return format(float(v), spec) if v is not None and np.isfinite(float(v)) else "-"

    return (
        f"RE {fmt(pred.rot_error_deg, '.1f')} deg, TE {fmt(pred.trans_error_m, '.2f')} m, PSNR {fmt(pred.psnr, '.1f')}"
    )


def _placeholder(ax: Axes, why: str) -> None:
    """The panel of a render that is not shown: grey, with the reason (the report's warning names the file)."""
    ax.set_facecolor("#e8e8e8")
    ax.text(0.5, 0.5, literal(f"{PLACEHOLDER}:\n{why}"), ha="center", va="center", fontsize=5, transform=ax.transAxes)


def qualitative_grid(stem: Path, folder: ResultFolder, objects: pd.DataFrame) -> list[Path] | None:
    """Per shown object: the input crop with the true (green) and predicted (red) box and the
    rendered RGB | depth, at FF and at the last recorded iteration, with RE / TE / PSNR under each
    and the whole object id. The objects are those at evenly spaced quantiles of FF RE
    (:func:`grid_objects`). None when no object has both renders."""
    last = max(folder.iterations)
    res = folder.results.set_index(["object_id", "iteration"])
    rows = objects.set_index("object_id")
    renders: list[str] = []  # the objects with both renders
    for oid in sorted(folder.results.object_id.unique()):
        # Chosen by the files' presence; read (under the reading rule) only once chosen, and a damaged
        # or refused one is drawn as a placeholder, so a bad file never changes which objects are shown.
        if oid in rows.index and all(render_present(folder, oid, k) for k in (0, last)) and (oid, 0) in res.index:
            renders.append(oid)
    if not renders:
        return None
    ff_errors = pd.Series({oid: float(res.loc[(oid, 0)].rot_error_deg) for oid in renders}).fillna(np.inf)
    chosen = grid_objects(ff_errors)
    with matplotlib.rc_context(STYLE):
        height = 1.9 * len(chosen) + 0.9  # inches
        fig = Figure(figsize=(9.6, height))
        axes = fig.subplots(len(chosen), 4, squeeze=False, gridspec_kw={"width_ratios": [1, 2, 1, 2]})
        for i, oid in enumerate(chosen):
            row = rows.loc[oid].to_dict()
            crop = _decode(row["rgb_png"])
            scale = crop.shape[1] / float(row["crop_box"][2] - row["crop_box"][0])
            R_true = np.asarray(row["R_o2c"], dtype=np.float64).reshape(3, 3)
            for j, k in enumerate((0, last)):
                pred = res.loc[(oid, k)]
                ax = axes[i, 2 * j]
                ax.imshow(crop)
                _draw_box(ax, row, R_true, np.asarray(row["T_o2c"]), scale, "#22cc44")
                _draw_box(
                    ax,
                    row,
                    np.asarray(pred.R_o2c, dtype=np.float64).reshape(3, 3),
                    np.asarray(pred.T_o2c, dtype=np.float64),
                    scale,
                    "#ee3322",
                )
                ax.set_xlim(0, crop.shape[1])
                ax.set_ylim(crop.shape[0], 0)
                data, why = read_render(folder, oid, k)
                if data is not None:
                    axes[i, 2 * j + 1].imshow(matplotlib.image.imread(io.BytesIO(data), format="png"))
                else:
                    _placeholder(axes[i, 2 * j + 1], why or "")
                axes[i, 2 * j + 1].set_xlabel(f"{iteration_name(k)}: {_metrics_line(pred)}", fontsize=6)
                if i == 0:
                    name = iteration_name(k)
                    ax.set_title(f"input, boxes at {name}")
                    axes[i, 2 * j + 1].set_title(f"render at {name}: RGB | depth")
            wrapped = "\n".join(oid[p : p + 20] for p in range(0, len(oid), 20))  # the whole id, never cut
            marked = oid in folder.unmatched  # its detection was missing: the FF box is a random start's
            if marked:
                wrapped += "\nNO DETECTION:\nrandom start"
            axes[i, 0].set_ylabel(literal(wrapped), fontsize=5, color="#aa4400" if marked else "black")
        for ax in axes.flat:
            ax.set_xticks([])
            ax.set_yticks([])
        fig.tight_layout(rect=(0, 0, 0.95, 1 - 0.6 / height))  # the two-line title keeps its own band
        bar = fig.colorbar(
            matplotlib.cm.ScalarMappable(cmap="viridis"), ax=list(axes[:, 3]), fraction=0.03, pad=0.02, ticks=[0, 1]
        )
        bar.ax.set_yticklabels(["near", "far"])
        bar.set_label("depth (each render's 2nd to 98th percentile)", fontsize=6)
        dataset = DATASET_LABELS.get(folder.dataset, folder.dataset)
        fig.suptitle(
            literal(
                f"{folder.label}, {dataset} {folder.split} (green: true box, red: predicted)\n"
                f"{len(chosen)} of {len(renders)} rendered objects, at evenly spaced quantiles of FF RE "
                "(best to worst, top to bottom)"
            ),
            fontsize=8,
        )
        return save_figure(fig, stem)
