"""How much of the synthetic world each scale writes."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class NuScenesSceneSpec:
    """One synthetic nuScenes scene. ``name`` is a real nuScenes scene name, so the
    devkit's ``create_splits_scenes`` puts it in the same split as the real one."""

    name: str
    night: bool = False
    rig: str = "nuscenes"  # its cameras: nuScenes' own, or KITTI's or Waymo's on the same mounts


@dataclass(frozen=True)
class SynthScale:
    """Sizes of one scale of the synthetic world.

    Attributes:
        name: ``mini``, ``train`` or ``varied``.
        nuscenes_version: version folder, e.g. ``v1.0-synth-mini``.
        nuscenes_scenes: scenes to write, in order.
        nuscenes_samples_per_scene: keyframes per scene (2 Hz).
        kitti_frames: frames of the KITTI object tree.
        kitti_val_fraction: share of frames listed in ``ImageSets/val.txt``.
        waymo_segments: Waymo segments (``validation`` folder for ``mini``, ``training`` for ``train``).
        waymo_frames_per_segment: frames per segment.
        waymo_night_segments: indices of the segments at night (``time_of_day`` "Night"), so
            that the Waymo daytime rule has something to remove at every scale.
    """

    name: str
    nuscenes_version: str
    nuscenes_scenes: tuple[NuScenesSceneSpec, ...]
    nuscenes_samples_per_scene: int
    kitti_frames: int
    kitti_val_fraction: float
    waymo_segments: int
    waymo_frames_per_segment: int
    waymo_split: str
    waymo_night_segments: tuple[int, ...] = ()


# Real scene names chosen for their split: 0103 and 0916 are val and mini_val,
# 0003 and 0012 val only, 0061 and 1077 train and mini_train (1077 is a night
# scene in the real dataset too).
_MINI_SCENES = (
    NuScenesSceneSpec("scene-0103"),
    NuScenesSceneSpec("scene-0916"),
    NuScenesSceneSpec("scene-0003"),
    NuScenesSceneSpec("scene-0012"),
    NuScenesSceneSpec("scene-0061"),
    NuScenesSceneSpec("scene-1077", night=True),
)


def _train_scenes(n: int, rigs: tuple[str, ...] = ("nuscenes",)) -> tuple[NuScenesSceneSpec, ...]:
    from supnerf_bench.datasets.nuscenes import import_devkit

    import_devkit()  # without its explorer's sklearn and pyplot (seconds)
    from nuscenes.utils.splits import create_splits_scenes

    names = sorted(create_splits_scenes(verbose=False)["train"])[:n]
    # About one scene in eight at night, as in nuScenes.
    return tuple(NuScenesSceneSpec(name, night=(i % 8 == 7), rig=rigs[i % len(rigs)]) for i, name in enumerate(names))


def get_scale(name: str) -> SynthScale:
    """The scale called ``name`` (one of :data:`SCALES`); anything else raises ``ValueError``."""
    if name == "mini":
        return SynthScale(
            name="mini",
            nuscenes_version="v1.0-synth-mini",
            nuscenes_scenes=_MINI_SCENES,
            nuscenes_samples_per_scene=8,
            kitti_frames=100,
            kitti_val_fraction=0.5,
            # Two day segments and a third at night: the day segments are the same as when
            # the mini scale had only those two.
            waymo_segments=3,
            waymo_frames_per_segment=3,
            waymo_split="validation",
            waymo_night_segments=(2,),
        )
    if name == "train":
        return SynthScale(
            name="train",
            nuscenes_version="v1.0-synth-train",
            nuscenes_scenes=_train_scenes(32),
            nuscenes_samples_per_scene=16,
            kitti_frames=400,
            kitti_val_fraction=0.5,
            waymo_segments=4,
            waymo_frames_per_segment=6,
            waymo_split="training",
            waymo_night_segments=(3,),
        )
    if name == "varied":
        # The demo models' train world (benchmarks/train_demo_models.sh): more scenes than ``train``,
        # fewer keyframes each (neighbouring keyframes show the same cars), and a third of the scenes
        # each on nuScenes', KITTI's and Waymo's cameras, so that a model trained on its nuScenes
        # keeps its poses on KITTI and Waymo (the paper's cross-dataset setting).
        return dataclasses.replace(
            get_scale("train"),
            name="varied",
            nuscenes_version="v1.0-synth-varied",
            nuscenes_scenes=_train_scenes(96, rigs=("nuscenes", "kitti", "waymo")),
            nuscenes_samples_per_scene=4,
        )
    raise ValueError(f"unknown scale {name!r}: choose from {', '.join(SCALES)}")


SCALES = ("mini", "train", "varied")
