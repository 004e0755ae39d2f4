"""The embedded synthetic world (``supbench synth``): street scenes written in the three datasets' formats.

- :mod:`.generate`: :func:`generate_world`, the entry point; :mod:`.scales`: how much each scale writes.
- :mod:`.cache`: the world in the user's cache, generated on first use (:func:`ensure_synthetic_world`).
- :mod:`.world`, :mod:`.shapes`: the procedural scenes and their actors.
- :mod:`.raycast`, :mod:`.render`: the ray caster; images, depth, instance maps and lidar sweeps.
- :mod:`.nuscenes_writer`, :mod:`.kitti_writer`, :mod:`.waymo_writer`: the on-disk trees.
- :mod:`.detector_sim`, :mod:`.detections_sim`: simulated instance masks and 3D detections.
"""
