"""The curation stage (``supbench curate``): a dataset split and its masks -> the object table (SPEC 4.3).

- :mod:`.api`: :func:`curate`, the entry point: the dataset source, the masks, the builder, the runner.
- :mod:`.nuscenes`, :mod:`.kitti`, :mod:`.waymo`: the builders: one work unit -> object views ->
  rows (the dataset's layout itself is read through :mod:`supnerf_bench.datasets`).
- :mod:`.views`: the dataset-independent steps of one object view (target mask, rules, crops, row).
- :mod:`.rules`, :mod:`.recipe`: the selection rules and the recipe files that set them.
- :mod:`.masks_index`: the masks of a dataset by image (canonical table or ``pred_instance/``).
- :mod:`.runner`: units -> shards -> table and manifest (resumable, local processes or Ray).
- :mod:`.schema`, :mod:`.table`: the table's Arrow schema, and reading a table folder back, verified.
- :mod:`.object_index`: the authors' index format beside the table; :mod:`.inspect`: ``supbench inspect``.
"""
