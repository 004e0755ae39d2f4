"""The rows a run writes: one object at one recorded iteration (``RESULTS_SCHEMA``), and the
cross-view pairs (``CROSS_VIEW_SCHEMA``). Built only by :mod:`supnerf_bench.evaluation.evaluator`;
read by the run folder, the report and the exports. Needs pyarrow only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import pyarrow as pa

# The two definitions a row's reported_* columns can be in: the toolkit's (SPEC 6) or the paper's, as the
# authors' released code computes them (channel-summed PSNR, ray-distance DE, the release's loop index).
TOOLKIT_CONVENTION = "toolkit"
PAPER_CONVENTION = "paper"

RESULTS_SCHEMA = pa.schema(
    [
        ("method", pa.string()),
        ("dataset", pa.string()),
        ("split", pa.string()),
        ("object_id", pa.string()),
        ("instance_id", pa.string()),
        ("iteration", pa.int32()),
        ("psnr", pa.float64()),
        ("depth_error", pa.float64()),
        ("depth_error_sum", pa.float64()),
        ("depth_points", pa.int64()),
        ("rot_error_deg", pa.float64()),
        ("trans_error_m", pa.float64()),
        ("R_o2c", pa.list_(pa.float64(), 9)),
        ("T_o2c", pa.list_(pa.float64(), 3)),
        ("seconds", pa.float64()),
        ("init_matched", pa.bool_()),
        ("shape_code", pa.list_(pa.float32())),
        ("texture_code", pa.list_(pa.float32())),
        ("protocol", pa.string()),
        ("release_iteration", pa.int32()),
        ("psnr_release", pa.float64()),
        ("depth_error_release", pa.float64()),
        ("metric_convention", pa.string()),
        ("reported_iteration", pa.int32()),
        ("reported_psnr", pa.float64()),
        ("reported_depth_error_sum", pa.float64()),
    ]
)


@dataclass(frozen=True)
class ResultRow:
    """One object at one recorded iteration: a row of ``results/part-*.parquet`` (``RESULTS_SCHEMA``).

    Both protocols write this row. ``iteration`` counts AdamW steps of test-time optimisation
    after FF (0: FF) in both; ``psnr`` and ``depth_error*`` use the toolkit's definitions (SPEC 6)
    in both, so two protocols' rows compare column for column.

    The ``reported_*`` columns are what a results table shows for the row, in the definitions its
    ``metric_convention`` names: :data:`TOOLKIT_CONVENTION` (the columns above, again) or
    :data:`PAPER_CONVENTION` (the
    paper's: PSNR of the channel-summed squared error, non-positive or infinite values counted 0 as
    the release's ``collect_eval_results`` does; DE of ray distance against lidar z-depth; the
    iteration by the release's loop index, FF staying 0). The protocol fills them, so a reader of
    a run folder converts nothing.
    """

    method: str
    dataset: str
    split: str
    object_id: str
    instance_id: str
    iteration: int
    psnr: float
    depth_error: float  # metres per lidar point (NaN without points)
    depth_error_sum: float  # metres, summed over the object's lidar points
    depth_points: int
    rot_error_deg: float
    trans_error_m: float
    R_o2c: list[float]  # [9], row-major
    T_o2c: list[float]  # [3], metres
    seconds: float
    init_matched: bool
    shape_code: list[float]
    texture_code: list[float]
    protocol: str  # the protocol that predicted the row (a built-in one or a plugin method's)
    metric_convention: str  # TOOLKIT_CONVENTION | PAPER_CONVENTION: the definitions of the reported_* columns
    reported_iteration: int
    reported_psnr: float
    reported_depth_error_sum: float
    # The release protocol's own loop index and its per-object metrics as its code computes them.
    release_iteration: int | None = None
    psnr_release: float | None = None
    depth_error_release: float | None = None

    @classmethod
    def reported_as_toolkit(cls, **values) -> ResultRow:
        """A row whose reported columns are its toolkit columns (the toolkit protocol)."""
        return cls(**values, metric_convention=TOOLKIT_CONVENTION, **toolkit_reported(values))

    @classmethod
    def reported_as_release(cls, **values) -> ResultRow:
        """A row whose reported columns are the paper's, from its ``release_*`` values (the release protocol)."""
        return cls(**values, metric_convention=PAPER_CONVENTION, **release_reported(values))

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def toolkit_reported(row: dict) -> dict:
    """The ``reported_*`` columns of a toolkit-protocol row: its own columns (see :class:`ResultRow`)."""
    return {
        "reported_iteration": row["iteration"],
        "reported_psnr": row["psnr"],
        "reported_depth_error_sum": row["depth_error_sum"],
    }


def release_reported(row: dict) -> dict:
    """The ``reported_*`` columns of a release-protocol row (see :class:`ResultRow`)."""
    psnr, de, n = row["psnr_release"], row["depth_error_release"], row["depth_points"]
    finite = psnr is not None and math.isfinite(psnr) and psnr > 0
    return {
        "reported_iteration": 0 if row["iteration"] == 0 else int(row["release_iteration"]),
        "reported_psnr": float(psnr) if finite else 0.0,
        "reported_depth_error_sum": float(de) * n if n and de is not None and not math.isnan(de) else 0.0,
    }


CROSS_VIEW_SCHEMA = pa.schema(
    [
        ("method", pa.string()),
        ("instance_id", pa.string()),
        ("source_object_id", pa.string()),
        ("target_object_id", pa.string()),
        ("iteration", pa.int32()),
        ("psnr", pa.float64()),
        ("depth_error_sum", pa.float64()),
        ("depth_points", pa.int64()),
    ]
)
