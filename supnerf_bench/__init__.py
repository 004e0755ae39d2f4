"""supnerf-bench: a benchmark toolkit for SUP-NeRF-style monocular 3D object pose and shape.

Stages, each importing only those before it (``tests/test_import_layers.py``):

- shared helpers: :mod:`.fileio`, :mod:`.geometry`, :mod:`.masks` (the masks table),
  :mod:`.formats` (KITTI, Waymo v2 records), :mod:`.parallel` (process pools) and
  :mod:`.ray_engine` (the same over Ray);
- :mod:`.datasets`: each dataset's layout (splits, units, images, identity);
- :mod:`.synth`: the embedded synthetic world;
- :mod:`.segmentation`: instance masks of a split (``supbench masks``);
- :mod:`.curation`: the object table (``supbench curate``);
- :mod:`.models`: the methods; :mod:`.bench`: runs and metrics (``supbench run``);
- :mod:`.report`: tables and figures (``supbench report``); :mod:`.cli`: the ``supbench`` command.
"""

__version__ = "0.1.0"

# The Python API (:mod:`.api`) at the package root, loaded on first use: ``import supnerf_bench`` stays
# light (no torch, no parser), and the root stays the base stage that every module imports. The lookup
# goes through importlib so that the root does not depend on the stage above it at import time
# (tests/test_api.py checks that importing the package loads no api).
_API_NAMES = (
    "synth",
    "curate",
    "masks",
    "run",
    "report",
    "export",
    "train",
    "train_masks",
    "inspect_table",
    "evaluate_detections",
    "load_table",
    "load_results",
    "options",
    "Result",
)


def __getattr__(name: str) -> object:
    if name == "api" or name in _API_NAMES:
        import importlib

        api = importlib.import_module(f"{__name__}.api")
        return api if name == "api" else getattr(api, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), "api", *_API_NAMES])
