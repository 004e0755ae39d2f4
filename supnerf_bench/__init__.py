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
