"""Write a synthetic nuScenes dataroot that the official devkit loads unchanged.

Layout: ``<root>/<version>/*.json`` (the 13 tables), ``samples/CAM_*/*.jpg``,
``samples/LIDAR_TOP/*.pcd.bin``, ``maps/*.png``; beside them the toolkit's own
``masks.jsonl`` (canonical masks table of simulated detector masks),
``instance_masks_gt.jsonl`` (the exact instance masks, same format, score 1), ``detections/`` (simulated FCOS3D-like
detections in the nuScenes detection-results format) and ``synth_truth.jsonl``
(the generator's ground truth per object view, for tests and audits).

All sensors of a keyframe share its timestamp, so annotation boxes and pixels
agree exactly (real nuScenes cameras fire a few milliseconds apart).
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from supnerf_bench.datasets.nuscenes import TABLES as NUSCENES_TABLES
from supnerf_bench.fileio import atomic_write_text
from supnerf_bench.geometry import (
    box_corners,
    camera_rotation_from_yaw,
    invert_transform,
    make_transform,
    matrix_to_quaternion,
    project_points,
    projected_box_extent,
    rotation_about_z,
    transform_points,
)
from supnerf_bench.masks import MaskRecord, encode_rle, write_masks_table
from supnerf_bench.parallel import map_in_order
from supnerf_bench.synth.detections_sim import detection_record, perturb_box, write_detections
from supnerf_bench.synth.detector_sim import exact_instance_masks, simulate_instance_masks
from supnerf_bench.synth.render import cast_lidar, render_camera
from supnerf_bench.synth.scales import NuScenesSceneSpec, SynthScale
from supnerf_bench.synth.world import LABELLED_KINDS, Actor, Scene, generate_scene

IMAGE_W, IMAGE_H = 800, 450  # half of nuScenes' 1600x900, same field of view
KEYFRAME_DT = 0.5  # seconds: nuScenes keyframes are at 2 Hz
ANNOTATION_RANGE = 60.0
# The exact instance masks, beside the simulated ones: the demo detector's training data and mask AP's truth.
GT_MASKS_FILE = "instance_masks_gt.jsonl"


@dataclass(frozen=True)
class CameraSpec:
    channel: str
    translation: tuple[float, float, float]  # ego frame, metres
    yaw_deg: float
    fx: float
    cx: float
    cy: float
    pitch_deg: float = 0.0  # tilted down by this much (Waymo's cameras look 0.6 degrees down)

    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fx, self.cy], [0.0, 0.0, 1.0]])

    def ego_from_cam(self) -> np.ndarray:
        rotation = camera_rotation_from_yaw(np.radians(self.yaw_deg), np.radians(self.pitch_deg))
        return make_transform(rotation, self.translation)


# Placements and intrinsics close to nuScenes' (focal lengths halved with the image);
# CAM_BACK has the wider lens, as in the real rig.
CAMERAS = (
    CameraSpec("CAM_FRONT", (1.70, 0.00, 1.51), 0.0, 633.21, 408.13, 245.75),
    CameraSpec("CAM_FRONT_RIGHT", (1.55, -0.49, 1.50), -55.0, 630.00, 406.00, 248.00),
    CameraSpec("CAM_BACK_RIGHT", (1.04, -0.48, 1.56), -110.0, 632.00, 411.00, 250.00),
    CameraSpec("CAM_BACK", (0.03, 0.00, 1.58), 180.0, 404.60, 413.00, 235.00),
    CameraSpec("CAM_BACK_LEFT", (1.04, 0.48, 1.56), 110.0, 630.50, 403.00, 246.00),
    CameraSpec("CAM_FRONT_LEFT", (1.52, 0.49, 1.51), 55.0, 631.00, 409.00, 251.00),
)
# The other datasets' cameras on the nuScenes rig, for a train world whose models must carry over to
# KITTI and Waymo (the paper's cross-dataset tables): focal length in pixels and height above the
# ground as KITTI's camera 2 (721.5 px, 1.65 m) and Waymo's front camera (2055 px at 1920 wide, here
# halved as nuScenes' images are: 1028 px; 2.12 m, 0.6 degrees down), each scene's a little off
# them (+-8 % focal, +-5 cm height), as each real car's calibration is.
RIG_INTRINSICS = {"kitti": (721.5, 1.65, 0.0), "waymo": (1028.0, 2.12, 0.6)}
RIGS = ("nuscenes", *RIG_INTRINSICS)


def rig_cameras(rig: str, seed: int, scene_index: int) -> tuple[CameraSpec, ...]:
    """The six cameras of one scene: nuScenes' own (:data:`CAMERAS`, ``rig="nuscenes"``) or, for
    ``kitti`` and ``waymo``, the same mounts with that dataset's focal length, height and pitch."""
    if rig == "nuscenes":
        return CAMERAS
    if rig not in RIG_INTRINSICS:
        raise ValueError(f"unknown camera rig {rig!r}: choose from {RIGS}")
    fx, height, pitch = RIG_INTRINSICS[rig]
    rng = np.random.default_rng([seed, scene_index, 0x5249_47])
    fx *= float(rng.uniform(0.92, 1.08))
    height += float(rng.uniform(-0.05, 0.05))
    return tuple(
        CameraSpec(c.channel, (c.translation[0], c.translation[1], height), c.yaw_deg, fx, c.cx, c.cy, pitch)
        for c in CAMERAS
    )


LIDAR_CHANNEL = "LIDAR_TOP"
LIDAR_TRANSLATION = (0.94, 0.0, 1.84)
# nuScenes' LIDAR_TOP frame has x to the right and y forward: a -90 degree yaw.
LIDAR_YAW = -np.pi / 2
LIDAR_ELEVATIONS = np.radians(np.linspace(10.67, -30.67, 32))
LIDAR_AZIMUTHS = np.linspace(-np.pi, np.pi, 1084, endpoint=False)

CATEGORIES = {
    "car": ("vehicle.car", "Vehicle designed primarily for personal use."),
    "truck": ("vehicle.truck", "Vehicles primarily designed to haul cargo."),
    "pedestrian": ("human.pedestrian.adult", "Adult subcategory."),
}
ATTRIBUTES = ("vehicle.moving", "vehicle.parked", "pedestrian.standing", "pedestrian.moving")
VISIBILITY = (
    ("1", "v0-40", "visibility of whole object is between 0 and 40%"),
    ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
    ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
    ("4", "v80-100", "visibility of whole object is between 80 and 100%"),
)
LOCATIONS = ("singapore-onenorth", "boston-seaport", "singapore-queenstown", "singapore-hollandvillage")


def make_token(*parts: object) -> str:
    """Deterministic 32-hex token, like nuScenes' tokens."""
    return hashlib.md5("/".join(str(p) for p in parts).encode()).hexdigest()


def visibility_token(visible: int, unoccluded: int) -> str:
    """nuScenes visibility bin ('1'..'4') of the visible share of an object over all cameras."""
    frac = visible / unoccluded if unoccluded > 0 else 0.0
    return "1" if frac < 0.4 else "2" if frac < 0.6 else "3" if frac < 0.8 else "4"


@functools.lru_cache(maxsize=4)
def _scene(seed: int, index: int, duration: float, night: bool) -> Scene:
    return generate_scene(seed, index, duration, night=night)


@dataclass(frozen=True)
class _SampleJob:
    root: str
    seed: int
    scene_index: int
    duration: float
    night: bool
    sample_index: int
    timestamp_us: int
    logfile: str
    rig: str = "nuscenes"


def render_view(seed: int, scale: SynthScale, scene_index: int, sample_index: int, channel: str):
    """Re-render one camera view of a written dataroot (the generator's own ground truth).

    Returns the :class:`~supnerf_bench.synth.render.CameraRender` whose JPEG the writer saved.
    """
    spec = scale.nuscenes_scenes[scene_index]
    scene = _scene(seed, scene_index, scale.nuscenes_samples_per_scene * KEYFRAME_DT, spec.night)
    t = sample_index * KEYFRAME_DT
    cameras = rig_cameras(spec.rig, seed, scene_index)
    ci = [c.channel for c in cameras].index(channel)
    cam = cameras[ci]
    rng = np.random.default_rng([seed, scene_index, sample_index, ci, 17])
    return render_camera(scene, t, cam.K(), IMAGE_W, IMAGE_H, scene.world_from_ego(t) @ cam.ego_from_cam(), rng)


def _file_name(logfile: str, channel: str, ts: int, ext: str) -> str:
    return f"samples/{channel}/{logfile}__{channel}__{ts}.{ext}"


def _render_sample(job: _SampleJob) -> dict:
    """Render one keyframe: six JPEGs and a lidar sweep on disk, the rest returned."""
    scene = _scene(job.seed, job.scene_index, job.duration, job.night)
    t = job.sample_index * KEYFRAME_DT
    world_from_ego = scene.world_from_ego(t)
    kinds = {a.actor_id: a.kind for a in scene.actors}
    root = Path(job.root)
    cams = {}
    masks: list[dict] = []
    gt_masks: list[dict] = []
    for ci, cam in enumerate(rig_cameras(job.rig, job.seed, job.scene_index)):
        rng = np.random.default_rng([job.seed, job.scene_index, job.sample_index, ci, 17])
        world_from_cam = world_from_ego @ cam.ego_from_cam()
        r = render_camera(scene, t, cam.K(), IMAGE_W, IMAGE_H, world_from_cam, noise_rng=rng)
        rel = _file_name(job.logfile, cam.channel, job.timestamp_us, "jpg")
        ok, buf = cv2.imencode(".jpg", r.rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        (root / rel).write_bytes(buf.tobytes())
        ids, counts = np.unique(r.instance[r.instance >= 0], return_counts=True)
        visible = {int(i): int(c) for i, c in zip(ids, counts) if kinds[int(i)] in LABELLED_KINDS}
        alone = {k: v for k, v in r.alone_counts.items() if v > 0 and kinds[k] in LABELLED_KINDS}
        for label, score, m, box in simulate_instance_masks(r.instance, kinds, rng, night=scene.night):
            masks.append({"image": rel, "label": label, "score": score, "rle": encode_rle(m), "box": box})
        for label, score, m, box in exact_instance_masks(r.instance, kinds):
            gt_masks.append({"image": rel, "label": label, "score": score, "rle": encode_rle(m), "box": box})
        cams[cam.channel] = {"file": rel, "visible": visible, "alone": alone}
    world_from_lidar = world_from_ego @ make_transform(rotation_about_z(LIDAR_YAW), LIDAR_TRANSLATION)
    sweep = cast_lidar(scene, t, world_from_lidar, LIDAR_ELEVATIONS, LIDAR_AZIMUTHS)
    pts = np.concatenate(
        [sweep.points, sweep.intensity[:, None], sweep.ring[:, None].astype(np.float64)], axis=1
    ).astype(np.float32)
    rel = _file_name(job.logfile, LIDAR_CHANNEL, job.timestamp_us, "pcd.bin")
    (root / rel).write_bytes(pts.tobytes())
    ids, counts = np.unique(sweep.actor[sweep.actor >= 0], return_counts=True)
    return {
        "cams": cams,
        "lidar_file": rel,
        "lidar_counts": {int(i): int(c) for i, c in zip(ids, counts)},
        "masks": masks,
        "gt_masks": gt_masks,
    }


def _logfile(scene_index: int, night: bool, rng: np.random.Generator) -> tuple[str, str]:
    """A log name in the real pattern; the fifth field is the hour (night: >= 18)."""
    vehicle = "n015" if scene_index % 2 == 0 else "n008"
    month, day = int(rng.integers(7, 10)), int(rng.integers(1, 29))
    hour = int(rng.integers(19, 22)) if night else int(rng.integers(8, 17))
    minute, sec = int(rng.integers(0, 60)), int(rng.integers(0, 60))
    date = f"2018-{month:02d}-{day:02d}"
    tz = "+0800" if vehicle == "n015" else "-0400"
    return f"{vehicle}-{date}-{hour:02d}-{minute:02d}-{sec:02d}{tz}", date


_CHANNELS = tuple(c.channel for c in CAMERAS) + (LIDAR_CHANNEL,)


@dataclass(frozen=True)
class _SceneMeta:
    """One scene to write: its index in the scale, its spec, log name, capture date, location and
    first keyframe's timestamp (microseconds)."""

    index: int
    spec: NuScenesSceneSpec
    logfile: str
    date: str
    location: str
    t0: int


@dataclass
class _Gathered:
    """What :func:`write_nuscenes` gathers over the scenes besides the tables: the simulated and the
    exact masks, the truth rows, the simulated detections per sample token and the log tokens per
    map location."""

    masks: list[MaskRecord] = field(default_factory=list)
    gt_masks: list[MaskRecord] = field(default_factory=list)
    truth: list[dict] = field(default_factory=list)
    detections: dict[str, list[dict]] = field(default_factory=dict)
    maps_by_location: dict[str, list[str]] = field(default_factory=dict)


@dataclass(frozen=True)
class _SceneRows:
    """One scene while its rows are written: the world seed, the scene's name and layout, and the
    tokens its rows refer to (scene, one per keyframe, one calibrated sensor per channel)."""

    seed: int
    name: str
    scene: Scene
    cameras: tuple[CameraSpec, ...]
    scene_token: str
    sample_tokens: list[str]
    cs_tokens: dict[str, str]


def write_nuscenes(
    root: Path,
    seed: int,
    scale: SynthScale,
    workers: int = 1,
    progress: bool = True,
    scenes: Collection[str] | None = None,
) -> dict:
    """Write the nuScenes-synth dataroot of ``scale`` into ``root``.

    ``scenes``: write only the scenes of these names (e.g. one split's). Every scene follows
    from ``(seed, its index in the scale)`` alone, so a written scene is byte for byte the one
    a whole world holds.

    Returns a summary with the version, counts and the files written.
    """
    root = Path(root)
    version = scale.nuscenes_version
    for d in [version, "maps", "detections", *(f"samples/{c.channel}" for c in CAMERAS), f"samples/{LIDAR_CHANNEL}"]:
        (root / d).mkdir(parents=True, exist_ok=True)
    n_samples = scale.nuscenes_samples_per_scene
    duration = n_samples * KEYFRAME_DT
    tables = _fixed_tables()
    scene_meta, jobs = _plan_scenes(root, seed, scale, duration, scenes)

    rendered = map_in_order(_render_sample, jobs, workers=workers, desc="nuScenes-synth", progress=progress)
    results = {(job.scene_index, job.sample_index): res for job, res in zip(jobs, rendered)}

    gathered = _Gathered()
    for meta in scene_meta:
        _scene_rows(tables, gathered, seed, meta, n_samples, duration, results)

    for location, log_tokens in gathered.maps_by_location.items():
        filename = f"maps/{make_token(seed, 'map', location)}.png"
        _write_map_png(root / filename, seed, location)
        tables["map"].append(
            {
                "token": make_token(seed, "map", location),
                "log_tokens": log_tokens,
                "category": "semantic_prior",
                "filename": filename,
            }
        )
    for name, rows in tables.items():
        atomic_write_text(root / version / f"{name}.json", json.dumps(rows, indent=0, sort_keys=True))
    write_masks_table(gathered.masks, root / "masks.jsonl")
    write_masks_table(gathered.gt_masks, root / GT_MASKS_FILE)
    with open(root / "synth_truth.jsonl", "w") as fh:
        fh.writelines(json.dumps(row, sort_keys=True) + "\n" for row in gathered.truth)
    det_path = write_detections(root / "detections" / "fcos3d_simulated.json", gathered.detections, frame="global")
    return {
        "dataset": "nuscenes",
        "version": version,
        "scenes": len(scene_meta),
        "samples": len(jobs),
        "images": len(jobs) * len(CAMERAS),
        "annotations": len(tables["sample_annotation"]),
        "instances": len(tables["instance"]),
        "masks": len(gathered.masks),
        "gt_masks": len(gathered.gt_masks),
        "detections_file": str(det_path),
    }


def _fixed_tables() -> dict[str, list[dict]]:
    """The 13 tables, holding the rows that are the same in every world (categories, attributes,
    visibility levels, sensors)."""
    tables: dict[str, list[dict]] = {k: [] for k in NUSCENES_TABLES}
    for kind, (name, desc) in CATEGORIES.items():
        tables["category"].append({"token": make_token("category", name), "name": name, "description": desc})
    for name in ATTRIBUTES:
        tables["attribute"].append({"token": make_token("attribute", name), "name": name, "description": name})
    for tok, level, desc in VISIBILITY:
        tables["visibility"].append({"token": tok, "level": level, "description": desc})
    for ch in _CHANNELS:
        tables["sensor"].append(
            {"token": make_token("sensor", ch), "channel": ch, "modality": "lidar" if ch == LIDAR_CHANNEL else "camera"}
        )
    return tables


def _plan_scenes(
    root: Path, seed: int, scale: SynthScale, duration: float, scenes: Collection[str] | None
) -> tuple[list[_SceneMeta], list[_SampleJob]]:
    """The scenes to write (all of ``scale``'s, or those named in ``scenes``) and their keyframes' jobs."""
    jobs: list[_SampleJob] = []
    scene_meta = []
    rng_meta = np.random.default_rng([seed, 31337])
    for si, spec in enumerate(scale.nuscenes_scenes):
        # Drawn for every scene of the scale, written or not, so that each scene's log and time stay its own.
        logfile, date = _logfile(si, spec.night, rng_meta)
        location = LOCATIONS[si % len(LOCATIONS)]
        t0 = 1_530_000_000_000_000 + si * 86_400_000_000 + int(rng_meta.integers(0, 10**9))
        if scenes is not None and spec.name not in scenes:
            continue
        scene_meta.append(_SceneMeta(si, spec, logfile, date, location, t0))
        for k in range(scale.nuscenes_samples_per_scene):
            job = _SampleJob(str(root), seed, si, duration, spec.night, k, t0 + k * 500_000, logfile, spec.rig)
            jobs.append(job)
    return scene_meta, jobs


def _scene_rows(
    tables: dict[str, list[dict]],
    gathered: _Gathered,
    seed: int,
    meta: _SceneMeta,
    n_samples: int,
    duration: float,
    results: dict[tuple[int, int], dict],
) -> None:
    """Append the rows of one scene to ``tables`` (log to instances) and its masks, truth rows and
    detections to ``gathered``; ``results``: :func:`_render_sample`'s, by (scene index, keyframe)."""
    spec = meta.spec
    scene = _scene(seed, meta.index, duration, spec.night)
    log_token = make_token(seed, "log", meta.logfile)
    tables["log"].append(
        {
            "token": log_token,
            "logfile": meta.logfile,
            "vehicle": meta.logfile[:4],
            "date_captured": meta.date,
            "location": meta.location,
        }
    )
    gathered.maps_by_location.setdefault(meta.location, []).append(log_token)
    cameras = rig_cameras(spec.rig, seed, meta.index)
    rows = _SceneRows(
        seed=seed,
        name=spec.name,
        scene=scene,
        cameras=cameras,
        scene_token=make_token(seed, "scene", spec.name),
        sample_tokens=[make_token(seed, "sample", spec.name, k) for k in range(n_samples)],
        cs_tokens=_calibration_rows(tables, seed, spec.name, cameras),
    )
    desc = "Night, parked cars, dark street" if spec.night else "Day, parked cars, street, peds"
    tables["scene"].append(
        {
            "token": rows.scene_token,
            "log_token": log_token,
            "nbr_samples": n_samples,
            "first_sample_token": rows.sample_tokens[0],
            "last_sample_token": rows.sample_tokens[-1],
            "name": spec.name,
            "description": desc,
        }
    )
    ann_chain: dict[int, list[str]] = {}
    sd_prev = {ch: "" for ch in _CHANNELS}
    for k in range(n_samples):
        res = results[meta.index, k]
        t = k * KEYFRAME_DT
        world_from_ego = scene.world_from_ego(t)
        _sample_rows(tables, rows, k, meta.t0 + k * 500_000, world_from_ego, res, sd_prev)
        gathered.masks += _mask_records(res["masks"])
        gathered.gt_masks += _mask_records(res["gt_masks"])
        sample_dets = _annotate_sample(tables, gathered.truth, rows, k, world_from_ego, res, ann_chain)
        gathered.detections[rows.sample_tokens[k]] = sample_dets
    _instance_rows(tables, rows, ann_chain)


def _calibration_rows(
    tables: dict[str, list[dict]], seed: int, scene_name: str, cameras: tuple[CameraSpec, ...]
) -> dict[str, str]:
    """Append the ``calibrated_sensor`` rows of one scene's channels; returns their tokens by channel."""
    cs_tokens = {}
    for cam in cameras:
        tok = make_token(seed, "cs", scene_name, cam.channel)
        cs_tokens[cam.channel] = tok
        tables["calibrated_sensor"].append(
            {
                "token": tok,
                "sensor_token": make_token("sensor", cam.channel),
                "translation": list(cam.translation),
                "rotation": matrix_to_quaternion(cam.ego_from_cam()[:3, :3]).tolist(),
                "camera_intrinsic": cam.K().tolist(),
            }
        )
    cs_tokens[LIDAR_CHANNEL] = make_token(seed, "cs", scene_name, LIDAR_CHANNEL)
    tables["calibrated_sensor"].append(
        {
            "token": cs_tokens[LIDAR_CHANNEL],
            "sensor_token": make_token("sensor", LIDAR_CHANNEL),
            "translation": list(LIDAR_TRANSLATION),
            "rotation": matrix_to_quaternion(rotation_about_z(LIDAR_YAW)).tolist(),
            "camera_intrinsic": [],
        }
    )
    return cs_tokens


def _sample_rows(
    tables: dict[str, list[dict]],
    rows: _SceneRows,
    k: int,
    ts: int,
    world_from_ego: np.ndarray,
    res: dict,
    sd_prev: dict[str, str],
) -> None:
    """Append keyframe ``k``'s ``sample`` row and its ``ego_pose`` and ``sample_data`` rows (one per
    channel, at ``ts`` microseconds, ego pose ``world_from_ego [4, 4]``); ``sd_prev`` holds each
    channel's previous sample_data token and is moved on."""
    seed, name, sample_tokens = rows.seed, rows.name, rows.sample_tokens
    n_samples = len(sample_tokens)
    tables["sample"].append(
        {
            "token": sample_tokens[k],
            "timestamp": ts,
            "scene_token": rows.scene_token,
            "prev": sample_tokens[k - 1] if k else "",
            "next": sample_tokens[k + 1] if k + 1 < n_samples else "",
        }
    )
    files = {cam.channel: res["cams"][cam.channel]["file"] for cam in CAMERAS}
    files[LIDAR_CHANNEL] = res["lidar_file"]
    for ch in _CHANNELS:
        sd_token = make_token(seed, "sd", name, k, ch)
        # Real nuScenes gives every sample_data its own ego_pose, with the same token.
        tables["ego_pose"].append(
            {
                "token": sd_token,
                "timestamp": ts,
                "rotation": matrix_to_quaternion(world_from_ego[:3, :3]).tolist(),
                "translation": world_from_ego[:3, 3].tolist(),
            }
        )
        is_cam = ch != LIDAR_CHANNEL
        tables["sample_data"].append(
            {
                "token": sd_token,
                "sample_token": sample_tokens[k],
                "ego_pose_token": sd_token,
                "calibrated_sensor_token": rows.cs_tokens[ch],
                "timestamp": ts,
                "fileformat": "jpg" if is_cam else "pcd",
                "is_key_frame": True,
                "height": IMAGE_H if is_cam else 0,
                "width": IMAGE_W if is_cam else 0,
                "filename": files[ch],
                "prev": sd_prev[ch],
                "next": make_token(seed, "sd", name, k + 1, ch) if k + 1 < n_samples else "",
            }
        )
        sd_prev[ch] = sd_token


def _mask_records(masks: list[dict]) -> list[MaskRecord]:
    """:class:`MaskRecord` s of the mask dicts :func:`_render_sample` returns (full-size images)."""
    return [
        MaskRecord(
            image=m["image"],
            label=m["label"],
            score=m["score"],
            height=IMAGE_H,
            width=IMAGE_W,
            rle=m["rle"],
            box=m["box"],
        )
        for m in masks
    ]


def _pixel_totals(res: dict) -> tuple[dict[int, int], dict[int, int]]:
    """Visible and unoccluded pixels of each actor over all cameras of one rendered keyframe."""
    vis_total: dict[int, int] = {}
    alone_total: dict[int, int] = {}
    for cam in CAMERAS:
        c = res["cams"][cam.channel]
        for a_id, v in c["visible"].items():
            vis_total[a_id] = vis_total.get(a_id, 0) + v
        for a_id, v in c["alone"].items():
            alone_total[a_id] = alone_total.get(a_id, 0) + v
    return vis_total, alone_total


def _annotate_sample(
    tables: dict[str, list[dict]],
    truth: list[dict],
    rows: _SceneRows,
    k: int,
    world_from_ego: np.ndarray,
    res: dict,
    ann_chain: dict[int, list[str]],
) -> list[dict]:
    """Append keyframe ``k``'s ``sample_annotation`` rows (labelled actors in range that the lidar or a
    camera sees) and their truth rows, and chain each annotation to its actor's in ``ann_chain``.

    Returns the keyframe's simulated detections.
    """
    seed, t = rows.seed, k * KEYFRAME_DT
    ego_from_world = invert_transform(world_from_ego)
    vis_total, alone_total = _pixel_totals(res)
    sample_dets = []
    for actor in rows.scene.actors:
        if actor.kind not in LABELLED_KINDS:
            continue
        world_from_obj = actor.world_from_object(t)
        centre_ego = transform_points(ego_from_world, world_from_obj[:3, 3][None])[0]
        n_lidar = res["lidar_counts"].get(actor.actor_id, 0)
        seen = alone_total.get(actor.actor_id, 0) > 0
        if np.linalg.norm(centre_ego[:2]) > ANNOTATION_RANGE or (n_lidar == 0 and not seen):
            continue
        ann_token = make_token(seed, "ann", rows.name, k, actor.actor_id)
        inst_token = make_token(seed, "instance", rows.name, actor.actor_id)
        chain = ann_chain.setdefault(actor.actor_id, [])
        chain.append(ann_token)
        moving = actor.speed > 0.1
        attr = {
            "car": "vehicle.moving" if moving else "vehicle.parked",
            "truck": "vehicle.moving" if moving else "vehicle.parked",
            "pedestrian": "pedestrian.moving" if moving else "pedestrian.standing",
        }[actor.kind]
        tables["sample_annotation"].append(
            {
                "token": ann_token,
                "sample_token": rows.sample_tokens[k],
                "instance_token": inst_token,
                "visibility_token": visibility_token(
                    vis_total.get(actor.actor_id, 0), alone_total.get(actor.actor_id, 0)
                ),
                "attribute_tokens": [make_token("attribute", attr)],
                "translation": world_from_obj[:3, 3].tolist(),
                "size": actor.label_wlh.tolist(),
                "rotation": matrix_to_quaternion(world_from_obj[:3, :3]).tolist(),
                "prev": "",
                "next": "",
                "num_lidar_pts": n_lidar,
                "num_radar_pts": 0,
            }
        )
        truth += _truth_rows(actor, res, rows.cameras, world_from_ego, world_from_obj, ann_token, inst_token)
        det = _simulate_detection(seed, rows.name, k, actor, world_from_obj, world_from_ego, seen)
        if det is not None:
            det["sample_token"] = rows.sample_tokens[k]
            sample_dets.append(det)
    return sample_dets


def _truth_rows(
    actor: Actor,
    res: dict,
    cameras: tuple[CameraSpec, ...],
    world_from_ego: np.ndarray,
    world_from_obj: np.ndarray,
    ann_token: str,
    inst_token: str,
) -> list[dict]:
    """The truth rows of one annotated actor (pose ``world_from_obj [4, 4]``): one per camera that sees it."""
    out = []
    for cam in cameras:
        c = res["cams"][cam.channel]
        if actor.actor_id not in c["visible"]:
            continue
        cam_from_obj = invert_transform(world_from_ego @ cam.ego_from_cam()) @ world_from_obj
        corners_uv, _ = project_points(box_corners(actor.label_wlh, cam_from_obj[:3, :3], cam_from_obj[:3, 3]), cam.K())
        out.append(
            {
                "image": c["file"],
                "ann_token": ann_token,
                "instance_token": inst_token,
                "actor_id": actor.actor_id,
                "kind": actor.kind,
                "K": cam.K().ravel().tolist(),
                "R_o2c": cam_from_obj[:3, :3].ravel().tolist(),
                "T_o2c": cam_from_obj[:3, 3].tolist(),
                "wlh": actor.label_wlh.tolist(),
                "visible_pixels": c["visible"][actor.actor_id],
                "unoccluded_pixels": c["alone"].get(actor.actor_id, 0),
                "box2d_corners": projected_box_extent(corners_uv).tolist(),
            }
        )
    return out


def _instance_rows(tables: dict[str, list[dict]], rows: _SceneRows, ann_chain: dict[int, list[str]]) -> None:
    """Append one scene's ``instance`` rows and link each instance's annotations (prev / next)."""
    actor_by_id = {a.actor_id: a for a in rows.scene.actors}
    cat_token = {kind: make_token("category", name) for kind, (name, _) in CATEGORIES.items()}
    for a_id, chain in ann_chain.items():
        actor = actor_by_id[a_id]
        inst_token = make_token(rows.seed, "instance", rows.name, a_id)
        tables["instance"].append(
            {
                "token": inst_token,
                "category_token": cat_token[actor.kind],
                "nbr_annotations": len(chain),
                "first_annotation_token": chain[0],
                "last_annotation_token": chain[-1],
            }
        )
    index = {r["token"]: r for r in tables["sample_annotation"]}
    for chain in ann_chain.values():
        for a, b in zip(chain[:-1], chain[1:]):
            index[a]["next"] = b
            index[b]["prev"] = a


def _simulate_detection(
    seed: int, scene_name: str, k: int, actor, world_from_obj: np.ndarray, world_from_ego: np.ndarray, seen: bool
) -> dict | None:
    """A noisy copy of a ground-truth box (:mod:`supnerf_bench.synth.detections_sim`), global frame."""
    if not seen:
        return None
    rng = np.random.default_rng([seed, int(make_token(scene_name)[:8], 16), k, actor.actor_id, 99])
    noisy = perturb_box(
        world_from_obj[:3, 3],
        world_from_obj[:3, :3],
        actor.label_wlh,
        world_from_ego[:3, 3],
        np.array([0.0, 0.0, 1.0]),
        rng,
    )
    if noisy is None:
        return None
    return detection_record(*noisy, actor.kind, "", velocity=tuple(actor.velocity()[:2].tolist()))


def _write_map_png(path: Path, seed: int, location: str) -> None:
    """A small semantic-prior map image (the devkit opens it as a mask)."""
    rng = np.random.default_rng([seed, int(make_token(location)[:8], 16)])
    img = (rng.random((200, 200)) > 0.5).astype(np.uint8) * 255
    cv2.imwrite(str(path), img)
