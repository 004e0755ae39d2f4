"""The box-prior "checkpoint": a tiny ``torch.save`` file of plain values that the toolkit reads safely.

``supbench run`` reads every checkpoint with ``torch.load(weights_only=True)``
(:func:`supnerf_bench.fileio.read_checkpoint`): a file of dicts, strings, numbers and tensors loads
without running code from it, so the method's file is such a dict::

    {
        "method": "box-prior",          # the marker BoxPriorProtocol.recognises() looks for
        "format_version": 1,
        "parameters": {"depth_scale": 1.0},   # the height-to-depth prior (fitted: fit_depth_scale)
        "solver": {"steps": 30, "tol_px": 1e-6},
        "render": {"grid": 16},               # side of the square ROI grid of target pixels
        "defaults": {"iters": 50, "record": [0, 20, 50], "init": "random"},
        "fitted_on": None,                    # or what fit_depth_scale measured it on
    }
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

METHOD = "box-prior"
FORMAT_VERSION = 1

DEFAULTS: dict[str, Any] = {
    "parameters": {"depth_scale": 1.0},
    "solver": {"steps": 30, "tol_px": 1e-6},
    "render": {"grid": 16},
    # The built-in methods' schedule, so that the report's FF | 20it | 50it cells line up; the method has
    # no test-time optimisation, so every recorded iteration repeats FF.
    "defaults": {"iters": 50, "record": [0, 20, 50], "init": "random"},
}


def checkpoint_content(
    depth_scale: float = 1.0, grid: int = 16, steps: int = 30, fitted_on: dict | None = None
) -> dict[str, Any]:
    """The dict a box-prior checkpoint holds (see the module docstring)."""
    return {
        "method": METHOD,
        "format_version": FORMAT_VERSION,
        "parameters": {"depth_scale": float(depth_scale)},
        "solver": {"steps": int(steps), "tol_px": float(DEFAULTS["solver"]["tol_px"])},
        "render": {"grid": int(grid)},
        "defaults": {k: (list(v) if isinstance(v, list) else v) for k, v in DEFAULTS["defaults"].items()},
        "fitted_on": fitted_on,
    }


def write_checkpoint(path: str | Path, **kw: Any) -> Path:
    """Write a box-prior checkpoint to ``path`` (``kw``: those of :func:`checkpoint_content`), checked first."""
    import torch

    content = checkpoint_content(**kw)
    check_content(content, str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(content, path)
    return path


def is_box_prior(content: object) -> bool:
    """Whether a loaded checkpoint is one of this method's: a dict with its marker and a known format."""
    return isinstance(content, dict) and content.get("method") == METHOD and "format_version" in content


def check_content(content: dict, name: str) -> dict[str, Any]:
    """The checked settings of a box-prior checkpoint: ``depth_scale``, ``grid``, ``steps``, ``tol_px``,
    ``defaults``; a ``ValueError`` naming the file and the field otherwise."""
    if content.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{name}: box-prior checkpoint format {content.get('format_version')!r}; this plugin reads {FORMAT_VERSION}"
        )

    def get(section: str, key: str) -> Any:
        value = (content.get(section) or {}).get(key, DEFAULTS[section][key])
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name}: {section}.{key} = {value!r}: a finite number")
        return value

    depth_scale, grid, steps = get("parameters", "depth_scale"), get("render", "grid"), get("solver", "steps")
    if not 0.2 <= depth_scale <= 5.0:
        raise ValueError(f"{name}: parameters.depth_scale = {depth_scale}: must lie in 0.2..5")
    if int(grid) != grid or not 2 <= grid <= 256:
        raise ValueError(f"{name}: render.grid = {grid}: an integer in 2..256")
    if int(steps) != steps or not 1 <= steps <= 1000:
        raise ValueError(f"{name}: solver.steps = {steps}: an integer in 1..1000")
    defaults = {**DEFAULTS["defaults"], **(content.get("defaults") or {})}
    return {
        "depth_scale": float(depth_scale),
        "grid": int(grid),
        "steps": int(steps),
        "tol_px": float(get("solver", "tol_px")),
        "defaults": {
            "iters": int(defaults["iters"]),
            "record": tuple(int(k) for k in defaults["record"]),
            "init": str(defaults["init"]),
        },
    }


def fit_depth_scale(table: str | Path) -> tuple[float, dict[str, Any]]:
    """The height-to-depth prior fitted on an object table (use a training split, not the one you evaluate).

    Each object is placed from its ``box2d_mask`` with its true rotation and no prior; the prior is the
    median over objects of true distance / placed distance (both along the same ray up to the box's
    centring error), so that it corrects the masks' systematic shortfall against the boxes (a mask
    never covers a car's full box height). Returns the prior and what it was fitted on.
    """
    from supnerf_bench.models.data import ObjectTable

    from supbench_box_prior.geometry import place_box

    rows = ObjectTable(table).rows
    if not rows:
        raise ValueError(f"{table}: the object table has no rows to fit the depth prior on")
    ratios = []
    for r in rows:
        K, R = np.reshape(r["K"], (3, 3)), np.reshape(r["R_o2c"], (3, 3))
        placed = place_box(r["box2d_mask"], r["wlh"], K, R)
        ratios.append(float(np.linalg.norm(r["T_o2c"]) / np.linalg.norm(placed.T)))
    scale = float(np.median(ratios))
    return scale, {"table": str(table), "objects": len(ratios), "median_ratio": scale}
