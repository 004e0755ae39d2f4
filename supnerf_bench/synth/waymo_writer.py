"""Write the synthetic world as a Waymo Open Dataset v2 (Parquet) tree.

Layout: ``<root>/<split>/<component>/<segment_context_name>.parquet`` for the
components camera_image, camera_calibration, camera_box, camera_to_lidar_box_association,
lidar, lidar_calibration, lidar_box, projected_lidar_box, stats and vehicle_pose
(schemas in :mod:`supnerf_bench.formats.waymo_v2`), plus two files the real dataset
does not have:

* ``<root>/masks.jsonl``: detector-like instance masks (SPEC 4.2) per camera image,
  image key ``"<segment>/<timestamp>/<camera_name int>"``;
* ``<root>/synth_truth.jsonl``: per labelled actor and camera image with a visible
  pixel, its exact pose in the OpenCV camera frame and its pixel counts.

Each segment is one scene of :func:`supnerf_bench.synth.world.generate_scene`.
Frames carry 10 Hz timestamps but are taken ``FRAME_INTERVAL_S`` apart (every
tenth frame of the log), so consecutive frames see the world move. Every image
and sweep draws its randomness from ``(seed, segment, frame, sensor)``, so the
output is byte-identical across runs and worker counts.

Lidar boxes are written for labelled actors (car, truck, pedestrian) with at least
one return of the TOP lidar, as Waymo labels only objects the lidar sees;
``synth_truth`` lists every visible labelled actor, boxed or not. A box is the actor's
annotation box (its tight box plus :data:`~supnerf_bench.synth.world.ANNOTATION_MARGIN`
per side), so no return lies on a face. ``num_lidar_points_in_box`` follows Google's
``compute_num_points_in_box_3d``: the return-1 points of the written range image, decoded
as a reader decodes them, strictly inside the box (ground returns under the actor count,
as they do in the real data).

As the official format documents: ``projected_lidar_box`` is the projected box's extent
clamped to the image (boxes partly outside are clamped), and
``camera_to_lidar_box_association`` exists for pedestrians only.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from supnerf_bench.formats.waymo_v2 import (
    BoxType,
    CameraName,
    DifficultyLevel,
    LaserName,
    RollingShutterDirection,
    component_path,
    count_points_in_box,
    encode_range_image,
    range_image_angles,
    range_image_columns,
    range_image_to_points,
    table_from_rows,
    transform_to_list,
    waymo_camera_extrinsic,
    write_component,
)
from supnerf_bench.geometry import (
    box_corners,
    camera_rotation_from_yaw,
    invert_transform,
    make_transform,
    project_points,
    rotation_about_z,
    transform_points,
)
from supnerf_bench.masks import MaskRecord, encode_rle, write_masks_table
from supnerf_bench.parallel import map_in_order
from supnerf_bench.synth.detections_sim import camera_frame_detections, write_detections
from supnerf_bench.synth.detector_sim import simulate_instance_masks
from supnerf_bench.synth.render import CameraRender, cast_lidar, render_camera
from supnerf_bench.synth.scales import SynthScale
from supnerf_bench.synth.world import LABELLED_KINDS, Scene, generate_scene

SEGMENT_INDEX_BASE = 7000
FRAME_INTERVAL_S = 1.0  # seconds between written frames (ten 10 Hz ticks)
LOG_RATE_HZ = 10
SEGMENT_LENGTH_S = 20
LIDAR_BEAMS = 64
LIDAR_WIDTH = 2650
LIDAR_INCLINATION_DEG = (-17.6, 2.4)
LIDAR_MAX_RANGE = 75.0
JPEG_QUALITY = 90
CAMERA_BOX_MIN_PIXELS = 20
LOCATIONS = ("location_sf", "location_phx", "location_other")
KIND_TO_BOX_TYPE = {
    "car": BoxType.TYPE_VEHICLE,
    "truck": BoxType.TYPE_VEHICLE,
    "pedestrian": BoxType.TYPE_PEDESTRIAN,
}
LIDAR_SENSOR = -1  # job sensor id of the TOP lidar (camera jobs use the camera name)


@dataclass(frozen=True)
class CameraMount:
    """Nominal mount of one camera on the vehicle.

    ``yaw_deg`` is the heading of the optical axis (0 = forward, positive to the
    left); ``render_height`` is the rendered height before the bottom rows are cut
    to ``height`` (the renderer needs multiples of 10; the principal point stays).
    """

    name: CameraName
    yaw_deg: float
    xyz: tuple[float, float, float]
    width: int
    height: int
    render_height: int


CAMERA_MOUNTS: tuple[CameraMount, ...] = (
    CameraMount(CameraName.FRONT, 0.0, (1.54, -0.02, 2.12), 1920, 1280, 1280),
    CameraMount(CameraName.FRONT_LEFT, 45.0, (1.50, 0.09, 2.12), 1920, 1280, 1280),
    CameraMount(CameraName.FRONT_RIGHT, -45.0, (1.50, -0.10, 2.12), 1920, 1280, 1280),
    CameraMount(CameraName.SIDE_LEFT, 90.0, (1.43, 0.11, 2.11), 1920, 886, 890),
    CameraMount(CameraName.SIDE_RIGHT, -90.0, (1.43, -0.12, 2.11), 1920, 886, 890),
)
_MOUNT_BY_NAME = {m.name: m for m in CAMERA_MOUNTS}


@dataclass(frozen=True)
class CameraCalib:
    """One camera of a segment: ``K [3, 3]`` and ``vehicle_from_camera [4, 4]`` (OpenCV frame)."""

    name: CameraName
    K: np.ndarray
    vehicle_from_camera: np.ndarray
    width: int
    height: int
    render_height: int


@dataclass(frozen=True)
class SegmentPlan:
    """Everything about one segment that follows from ``(seed, index)`` alone.

    Attributes:
        seed: world seed.
        index: segment index ``s`` (the scene is ``generate_scene(seed, 7000 + s)``).
        name: segment context name, shaped like Waymo's.
        night: a night segment (``time_of_day`` "Night").
        location: ``stats`` location, e.g. ``location_sf``.
        duration_s: scene duration handed to ``generate_scene``.
        timestamps: ``[F]`` frame timestamps, microseconds.
        times: ``[F]`` scene time of each frame, seconds.
        cameras: calibration per camera written.
        vehicle_from_lidar: ``[4, 4]`` TOP lidar extrinsic.
        inclinations: ``[64]`` beam inclinations, radians, ascending.
    """

    seed: int
    index: int
    name: str
    night: bool
    location: str
    duration_s: float
    timestamps: tuple[int, ...]
    times: tuple[float, ...]
    cameras: tuple[CameraCalib, ...]
    vehicle_from_lidar: np.ndarray
    inclinations: np.ndarray

    def camera(self, name: int) -> CameraCalib:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f"segment {self.name} has no camera {name}")


def _is_night(scale: SynthScale, index: int) -> bool:
    # The scale names its night segments (each scale has one), so the daytime rule is exercised.
    return index in scale.waymo_night_segments


def _camera_calibs(seed: int, index: int, cameras: Sequence[int]) -> tuple[CameraCalib, ...]:
    out = []
    for mount in CAMERA_MOUNTS:
        if int(mount.name) not in cameras:
            continue
        # Each segment is a different car, so calibrations vary a little, as in the real data.
        rng = np.random.default_rng([seed, index, 31, int(mount.name)])
        f = 2055.0 + rng.normal(0.0, 6.0)
        K = np.array(
            [
                [f, 0.0, mount.width / 2 + rng.normal(0.0, 4.0)],
                [0.0, f * (1 + rng.normal(0.0, 3e-4)), mount.render_height / 2 + rng.normal(0, 3)],
                [0.0, 0.0, 1.0],
            ]
        )
        yaw = np.radians(mount.yaw_deg + rng.normal(0.0, 0.3))
        pitch = np.radians(0.6 + rng.normal(0.0, 0.2))
        xyz = np.asarray(mount.xyz) + rng.normal(0.0, 0.01, size=3)
        pose = make_transform(camera_rotation_from_yaw(float(yaw), float(pitch)), xyz)
        out.append(CameraCalib(mount.name, K, pose, mount.width, mount.height, mount.render_height))
    return tuple(out)


def plan_segments(seed: int, scale: SynthScale, cameras: Sequence[int] | None = None) -> list[SegmentPlan]:
    """The segments of ``scale``, deterministic from ``seed``.

    Args:
        cameras: camera names to write (all five if None); tests write fewer.
    """
    cams = [int(c) for c in (cameras if cameras is not None else [m.name for m in CAMERA_MOUNTS])]
    frames = scale.waymo_frames_per_segment
    plans = []
    for s in range(scale.waymo_segments):
        rng = np.random.default_rng([seed, s, 4242])
        run_id = int(rng.integers(10**18, 9 * 10**18))
        start_s = int(rng.integers(0, 9000))
        start_ms = int(rng.integers(0, 100)) * 10
        name = f"{run_id}_{start_s}_{start_ms:03d}_{start_s + SEGMENT_LENGTH_S}_{start_ms:03d}"
        # Log start between 2018 and 2020, on the 10 Hz grid.
        base_us = int(rng.integers(1_515_000_000, 1_580_000_000)) * 1_000_000
        base_us += int(rng.integers(0, LOG_RATE_HZ)) * (1_000_000 // LOG_RATE_HZ)
        times = tuple(k * FRAME_INTERVAL_S for k in range(frames))
        stamps = tuple(base_us + int(round(t * 1e6)) for t in times)
        location = LOCATIONS[int(rng.integers(len(LOCATIONS)))]
        lidar_yaw = np.radians(148.0 + rng.normal(0.0, 0.5))
        vehicle_from_lidar = make_transform(
            rotation_about_z(float(lidar_yaw)), [1.43, 0.0 + rng.normal(0, 0.005), 2.184]
        )
        lo, hi = np.radians(LIDAR_INCLINATION_DEG)
        incl = np.sort(np.linspace(lo, hi, LIDAR_BEAMS) + rng.normal(0.0, np.radians(0.01), LIDAR_BEAMS))
        plans.append(
            SegmentPlan(
                seed=seed,
                index=s,
                name=name,
                night=_is_night(scale, s),
                location=location,
                duration_s=frames * FRAME_INTERVAL_S + 1.0,
                timestamps=stamps,
                times=times,
                cameras=_camera_calibs(seed, s, cams),
                vehicle_from_lidar=vehicle_from_lidar,
                inclinations=incl,
            )
        )
    return plans


@functools.lru_cache(maxsize=4)
def _scene(seed: int, index: int, duration_s: float, night: bool) -> Scene:
    return generate_scene(seed, SEGMENT_INDEX_BASE + index, duration_s, night=night)


def segment_scene(plan: SegmentPlan) -> Scene:
    """The scene of a segment (cached per process)."""
    return _scene(plan.seed, plan.index, plan.duration_s, plan.night)


def laser_object_id(seed: int, segment: str, actor_id: int) -> str:
    """Stable 22-character id of an actor in a segment, shaped like Waymo's object ids."""
    digest = hashlib.sha256(f"{seed}/{segment}/laser/{actor_id}".encode()).digest()
    return base64.urlsafe_b64encode(digest[:16]).decode("ascii").rstrip("=")


def camera_object_id(seed: int, segment: str, actor_id: int) -> str:
    """Stable UUID-shaped camera label id of an actor in a segment."""
    h = hashlib.sha256(f"{seed}/{segment}/camera/{actor_id}".encode()).hexdigest()
    return f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}"


def image_key(segment: str, timestamp: int, camera: int) -> str:
    """Masks-table image key of a Waymo camera image."""
    return f"{segment}/{timestamp}/{int(camera)}"


def _yaw(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


@dataclass(frozen=True)
class _VehicleBox:
    actor_id: int
    kind: str
    centre: np.ndarray  # [3] vehicle frame
    heading: float
    wlh: np.ndarray
    speed: np.ndarray  # [3] world velocity in vehicle axes

    def corners(self) -> np.ndarray:
        return box_corners(self.wlh, rotation_about_z(self.heading), self.centre)


def _labelled_boxes(scene: Scene, t: float) -> list[_VehicleBox]:
    """Vehicle-frame boxes of the labelled actors at time ``t``."""
    vehicle_from_world = invert_transform(scene.world_from_ego(t))
    out = []
    for a in scene.actors:
        if a.kind not in LABELLED_KINDS:
            continue
        pose = vehicle_from_world @ a.world_from_object(t)
        out.append(
            _VehicleBox(
                actor_id=a.actor_id,
                kind=a.kind,
                centre=pose[:3, 3].copy(),
                heading=_yaw(pose[:3, :3]),
                wlh=a.label_wlh,
                speed=vehicle_from_world[:3, :3] @ a.velocity(),
            )
        )
    return out


def _ego_velocity(scene: Scene, t: float) -> tuple[np.ndarray, float]:
    """World-frame linear velocity ``[3]`` and yaw rate of the vehicle at ``t`` (central difference)."""
    dt = 0.01
    a, b = scene.world_from_ego(t - dt), scene.world_from_ego(t + dt)
    lin = (b[:3, 3] - a[:3, 3]) / (2 * dt)
    dyaw = np.mod(_yaw(b[:3, :3]) - _yaw(a[:3, :3]) + np.pi, 2 * np.pi) - np.pi
    return lin, float(dyaw / (2 * dt))


def render_view(plan: SegmentPlan, frame: int, camera: int) -> CameraRender:
    """Render one camera image of a segment, cropped to the camera's size.

    The same call the writer makes: tests use it to get the exact instance map and
    depth behind a written image. ``alone_counts`` refer to the uncropped render.
    """
    cal = plan.camera(camera)
    scene = segment_scene(plan)
    t = plan.times[frame]
    world_from_cam = scene.world_from_ego(t) @ cal.vehicle_from_camera
    noise = np.random.default_rng([plan.seed, plan.index, frame, int(camera), 0])
    r = render_camera(scene, t, cal.K, cal.width, cal.render_height, world_from_cam, noise)
    h = cal.height
    return CameraRender(r.rgb[:h], r.depth[:h], r.instance[:h], r.alone_counts)


def lidar_sweep_range_image(plan: SegmentPlan, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """The TOP lidar's return-1 range image ``[64, 2650, 4]`` and the actor id per pixel.

    Returns:
        ``range_image`` float32 (range -1 where no return) and ``actor [64, 2650]``
        int32 (meaningful where range > 0).
    """
    scene = segment_scene(plan)
    t = plan.times[frame]
    world_from_lidar = scene.world_from_ego(t) @ plan.vehicle_from_lidar
    elev, azim = range_image_angles(plan.inclinations, LIDAR_WIDTH, plan.vehicle_from_lidar)
    sweep = cast_lidar(scene, t, world_from_lidar, elev, azim, max_range=LIDAR_MAX_RANGE)
    valid = sweep.range_image > 0
    actor = np.full(valid.shape, -2, dtype=np.int32)
    actor[valid] = sweep.actor  # the sweep lists returns in row-major beam order
    # Waymo intensities are small non-negative floats, roughly 0..1 for diffuse surfaces.
    ri = encode_range_image(
        sweep.range_image,
        intensity=sweep.intensity_image / 255.0,
        elongation=np.where(valid, 0.05, 0.0),
    )
    return ri, actor


# --------------------------------------------------------------------------- jobs


@dataclass(frozen=True)
class _Job:
    plan: SegmentPlan
    frame: int
    sensor: int  # LIDAR_SENSOR or a camera name


def _lidar_job(plan: SegmentPlan, frame: int) -> dict:
    ts = plan.timestamps[frame]
    ri, actor = lidar_sweep_range_image(plan, frame)
    valid = ri[..., 0] > 0
    ids, counts = np.unique(actor[valid], return_counts=True)
    on_actor = dict(zip(ids.tolist(), counts.tolist()))
    # The points a reader gets from the written (float32) range image: the count must agree
    # with what Google's tools compute from the files, not with the ray caster's float64 hits.
    points = range_image_to_points(ri, plan.vehicle_from_lidar, plan.inclinations)
    scene = segment_scene(plan)
    p = "[LiDARBoxComponent]."
    boxes = []
    for b in _labelled_boxes(scene, plan.times[frame]):
        if on_actor.get(b.actor_id, 0) == 0:
            continue  # the lidar does not see the actor: Waymo labels no box
        n = count_points_in_box(points, b.centre, (float(b.wlh[1]), float(b.wlh[0]), float(b.wlh[2])), b.heading)
        level = DifficultyLevel.LEVEL_2 if n <= 5 else DifficultyLevel.LEVEL_1
        boxes.append(
            {
                "key.segment_context_name": plan.name,
                "key.frame_timestamp_micros": ts,
                "key.laser_object_id": laser_object_id(plan.seed, plan.name, b.actor_id),
                p + "box.center.x": float(b.centre[0]),
                p + "box.center.y": float(b.centre[1]),
                p + "box.center.z": float(b.centre[2]),
                p + "box.size.x": float(b.wlh[1]),
                p + "box.size.y": float(b.wlh[0]),
                p + "box.size.z": float(b.wlh[2]),
                p + "box.heading": b.heading,
                p + "type": int(KIND_TO_BOX_TYPE[b.kind]),
                p + "num_lidar_points_in_box": n,
                p + "num_top_lidar_points_in_box": n,
                p + "speed.x": float(b.speed[0]),
                p + "speed.y": float(b.speed[1]),
                p + "speed.z": float(b.speed[2]),
                p + "acceleration.x": 0.0,
                p + "acceleration.y": 0.0,
                p + "acceleration.z": 0.0,
                p + "difficulty_level.detection": int(level),
                p + "difficulty_level.tracking": int(level),
            }
        )
    boxes.sort(key=lambda r: r["key.laser_object_id"])
    r1 = range_image_columns(ri, ri.shape)
    r2 = range_image_columns(None, ri.shape)
    q = "[LiDARComponent]."
    lidar_row = {
        "key.segment_context_name": plan.name,
        "key.frame_timestamp_micros": ts,
        "key.laser_name": int(LaserName.TOP),
        q + "range_image_return1.values": r1["values"],
        q + "range_image_return1.shape": r1["shape"],
        q + "range_image_return2.values": r2["values"],
        q + "range_image_return2.shape": r2["shape"],
    }
    return {"lidar": lidar_row, "lidar_box": boxes}


def _instance_extents(instance: np.ndarray) -> tuple[dict[int, int], dict[int, tuple]]:
    """Pixel count and extent ``(x0, y0, x1, y1)`` (exclusive ends) of each actor id >= 0.

    One pass over the image: a mask per actor would cost a full-image compare each.
    """
    ys, xs = np.nonzero(instance >= 0)
    ids = instance[ys, xs]
    order = np.argsort(ids, kind="stable")
    ids, ys, xs = ids[order], ys[order], xs[order]
    uniq, start, counts = np.unique(ids, return_index=True, return_counts=True)
    if uniq.size == 0:
        return {}, {}
    x0, x1 = np.minimum.reduceat(xs, start), np.maximum.reduceat(xs, start) + 1
    y0, y1 = np.minimum.reduceat(ys, start), np.maximum.reduceat(ys, start) + 1
    visible = {int(i): int(c) for i, c in zip(uniq, counts)}
    extents = {int(i): (int(a), int(b), int(c), int(d)) for i, a, b, c, d in zip(uniq, x0, y0, x1, y1)}
    return visible, extents


def _camera_job(plan: SegmentPlan, frame: int, camera: int) -> dict:
    """Render one camera image of a frame; returns its rows of every camera component, masks and truth."""
    cal = plan.camera(camera)
    scene = segment_scene(plan)
    t = plan.times[frame]
    ts = plan.timestamps[frame]
    world_from_vehicle = scene.world_from_ego(t)
    cam_from_world = invert_transform(world_from_vehicle @ cal.vehicle_from_camera)
    cam_from_vehicle = invert_transform(cal.vehicle_from_camera)
    view = render_view(plan, frame, camera)
    ok, jpeg = cv2.imencode(".jpg", view.rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError(f"JPEG encoding failed for {plan.name} frame {frame} camera {camera}")
    image_row = _camera_image_row(plan, scene, t, ts, camera, jpeg.tobytes())
    key = image_key(plan.name, ts, camera)
    kinds = {a.actor_id: a.kind for a in scene.actors}

    rng = np.random.default_rng([plan.seed, plan.index, frame, int(camera), 1])
    masks = [
        MaskRecord(key, label, score, cal.height, cal.width, encode_rle(m), box)
        for label, score, m, box in simulate_instance_masks(view.instance, kinds, rng, plan.night)
    ]
    truth, camera_boxes, assoc_candidates = _camera_object_rows(plan, scene, t, ts, camera, cam_from_world, view)
    return {
        "camera_image": image_row,
        "camera_box": camera_boxes,
        "association": assoc_candidates,
        "projected": _projected_box_rows(plan, scene, t, ts, camera, cam_from_vehicle),
        "masks": masks,
        "truth": truth,
        "camera_box_types": {r["key.camera_object_id"]: r["[CameraBoxComponent].type"] for r in camera_boxes},
    }


def _camera_image_row(plan: SegmentPlan, scene: Scene, t: float, ts: int, camera: int, jpeg: bytes) -> dict:
    """The ``camera_image`` row of one image (``jpeg``: its encoded bytes) at time ``t`` s, timestamp ``ts`` us."""
    world_from_vehicle = scene.world_from_ego(t)
    lin, yaw_rate = _ego_velocity(scene, t)
    c = "[CameraImageComponent]."
    return {
        "key.segment_context_name": plan.name,
        "key.frame_timestamp_micros": ts,
        "key.camera_name": int(camera),
        c + "image": jpeg,
        c + "pose.transform": transform_to_list(world_from_vehicle),
        c + "velocity.linear_velocity.x": float(lin[0]),
        c + "velocity.linear_velocity.y": float(lin[1]),
        c + "velocity.linear_velocity.z": float(lin[2]),
        c + "velocity.angular_velocity.x": 0.0,
        c + "velocity.angular_velocity.y": 0.0,
        c + "velocity.angular_velocity.z": yaw_rate,
        c + "pose_timestamp": ts / 1e6,
        # Renders are instantaneous: a global shutter, triggered at the frame time.
        c + "rolling_shutter_params.shutter": 0.002,
        c + "rolling_shutter_params.camera_trigger_time": ts / 1e6,
        c + "rolling_shutter_params.camera_readout_done_time": ts / 1e6,
    }


def _camera_object_rows(
    plan: SegmentPlan,
    scene: Scene,
    t: float,
    ts: int,
    camera: int,
    cam_from_world: np.ndarray,
    view: CameraRender,
) -> tuple[list[dict], list[dict], list[dict]]:
    """Truth rows (actors with a visible pixel), ``camera_box`` rows (at least
    :data:`CAMERA_BOX_MIN_PIXELS`) and pedestrians' association candidates of one image's labelled actors."""
    cal = plan.camera(camera)
    key = image_key(plan.name, ts, camera)
    visible, extents = _instance_extents(view.instance)
    truth, camera_boxes, assoc_candidates = [], [], []
    b2 = "[CameraBoxComponent]."
    for a in scene.actors:
        if a.kind not in LABELLED_KINDS:
            continue
        lid = laser_object_id(plan.seed, plan.name, a.actor_id)
        n_vis = int(visible.get(a.actor_id, 0))
        if n_vis > 0:
            pose = cam_from_world @ a.world_from_object(t)
            truth.append(
                {
                    "image": key,
                    "laser_object_id": lid,
                    "actor_id": int(a.actor_id),
                    "kind": a.kind,
                    "K": [float(x) for x in cal.K.ravel()],
                    "R_o2c": [float(x) for x in pose[:3, :3].ravel()],
                    "T_o2c": [float(x) for x in pose[:3, 3]],
                    "wlh": [float(x) for x in a.label_wlh],
                    "visible_pixels": n_vis,
                    "unoccluded_pixels": int(max(view.alone_counts.get(a.actor_id, 0), n_vis)),
                }
            )
        if n_vis >= CAMERA_BOX_MIN_PIXELS:
            x0, y0, x1, y1 = extents[a.actor_id]
            level = DifficultyLevel.LEVEL_2 if n_vis < 400 else DifficultyLevel.LEVEL_1
            cid = camera_object_id(plan.seed, plan.name, a.actor_id)
            camera_boxes.append(
                {
                    "key.segment_context_name": plan.name,
                    "key.frame_timestamp_micros": ts,
                    "key.camera_name": int(camera),
                    "key.camera_object_id": cid,
                    b2 + "box.center.x": float(x0 + x1) / 2,
                    b2 + "box.center.y": float(y0 + y1) / 2,
                    b2 + "box.size.x": float(x1 - x0),
                    b2 + "box.size.y": float(y1 - y0),
                    b2 + "type": int(KIND_TO_BOX_TYPE[a.kind]),
                    b2 + "difficulty_level.detection": int(level),
                    b2 + "difficulty_level.tracking": int(level),
                }
            )
            if a.kind == "pedestrian":  # the real data associates pedestrians only
                assoc_candidates.append(
                    {
                        "key.segment_context_name": plan.name,
                        "key.frame_timestamp_micros": ts,
                        "key.camera_name": int(camera),
                        "key.camera_object_id": cid,
                        "key.laser_object_id": lid,
                    }
                )
    return truth, camera_boxes, assoc_candidates


def _projected_box_rows(
    plan: SegmentPlan, scene: Scene, t: float, ts: int, camera: int, cam_from_vehicle: np.ndarray
) -> list[dict]:
    """``projected_lidar_box`` rows of one image: every labelled box in front of the camera and
    overlapping the image, its projection's extent clamped to the image."""
    cal = plan.camera(camera)
    pb = "[ProjectedLiDARBoxComponent]."
    projected = []
    for b in _labelled_boxes(scene, t):
        pts = transform_points(cam_from_vehicle, b.corners())
        if (pts[:, 2] <= 0.1).any():
            continue
        uv, _ = project_points(pts, cal.K)
        x0, y0 = uv.min(axis=0)
        x1, y1 = uv.max(axis=0)
        if x1 <= 0 or y1 <= 0 or x0 >= cal.width or y0 >= cal.height:
            continue
        # The official projected boxes are clamped to the image.
        x0, y0 = max(float(x0), 0.0), max(float(y0), 0.0)
        x1, y1 = min(float(x1), float(cal.width)), min(float(y1), float(cal.height))
        projected.append(
            {
                "key.segment_context_name": plan.name,
                "key.frame_timestamp_micros": ts,
                "key.camera_name": int(camera),
                "key.laser_object_id": laser_object_id(plan.seed, plan.name, b.actor_id),
                pb + "box.center.x": float(x0 + x1) / 2,
                pb + "box.center.y": float(y0 + y1) / 2,
                pb + "box.size.x": float(x1 - x0),
                pb + "box.size.y": float(y1 - y0),
                pb + "type": int(KIND_TO_BOX_TYPE[b.kind]),
            }
        )
    return projected


def _run_job(job: _Job) -> dict:
    if job.sensor == LIDAR_SENSOR:
        return _lidar_job(job.plan, job.frame)
    return _camera_job(job.plan, job.frame, job.sensor)


# --------------------------------------------------------------------------- tables


def _calibration_rows(plan: SegmentPlan) -> tuple[list[dict], list[dict]]:
    c = "[CameraCalibrationComponent]."
    cams = []
    for cal in plan.cameras:
        cams.append(
            {
                "key.segment_context_name": plan.name,
                "key.camera_name": int(cal.name),
                c + "intrinsic.f_u": float(cal.K[0, 0]),
                c + "intrinsic.f_v": float(cal.K[1, 1]),
                c + "intrinsic.c_u": float(cal.K[0, 2]),
                c + "intrinsic.c_v": float(cal.K[1, 2]),
                c + "intrinsic.k1": 0.0,
                c + "intrinsic.k2": 0.0,
                c + "intrinsic.p1": 0.0,
                c + "intrinsic.p2": 0.0,
                c + "intrinsic.k3": 0.0,
                c + "extrinsic.transform": transform_to_list(waymo_camera_extrinsic(cal.vehicle_from_camera)),
                c + "width": cal.width,
                c + "height": cal.height,
                c + "rolling_shutter_direction": int(RollingShutterDirection.GLOBAL_SHUTTER),
            }
        )
    lc = "[LiDARCalibrationComponent]."
    lidar = [
        {
            "key.segment_context_name": plan.name,
            "key.laser_name": int(LaserName.TOP),
            lc + "extrinsic.transform": transform_to_list(plan.vehicle_from_lidar),
            lc + "beam_inclination.min": float(plan.inclinations[0]),
            lc + "beam_inclination.max": float(plan.inclinations[-1]),
            lc + "beam_inclination.values": [float(x) for x in plan.inclinations],
        }
    ]
    return cams, lidar


def _type_counts(types: list[int]) -> tuple[list[int], list[int]]:
    vals, counts = np.unique(np.asarray(types, dtype=np.int64), return_counts=True)
    return [int(v) for v in vals], [int(c) for c in counts]


def _segment_tables(plan: SegmentPlan, results: dict[tuple[int, int], dict]) -> dict[str, list]:
    """Rows of every component of one segment from its job results."""
    rows: dict[str, list] = {
        k: []
        for k in (
            "camera_image",
            "camera_box",
            "camera_to_lidar_box_association",
            "projected_lidar_box",
            "lidar",
            "lidar_box",
            "stats",
            "vehicle_pose",
        )
    }
    rows["camera_calibration"], rows["lidar_calibration"] = _calibration_rows(plan)
    scene = segment_scene(plan)
    for k, ts in enumerate(plan.timestamps):
        lidar = results[(k, LIDAR_SENSOR)]
        rows["lidar"].append(lidar["lidar"])
        rows["lidar_box"].extend(lidar["lidar_box"])
        boxed = {r["key.laser_object_id"] for r in lidar["lidar_box"]}
        camera_types: dict[str, int] = {}
        for cal in plan.cameras:
            cam = results[(k, int(cal.name))]
            rows["camera_image"].append(cam["camera_image"])
            rows["camera_box"].extend(cam["camera_box"])
            rows["camera_to_lidar_box_association"].extend(
                r for r in cam["association"] if r["key.laser_object_id"] in boxed
            )
            rows["projected_lidar_box"].extend(r for r in cam["projected"] if r["key.laser_object_id"] in boxed)
            camera_types.update(cam["camera_box_types"])
        lt, lc = _type_counts([r["[LiDARBoxComponent].type"] for r in lidar["lidar_box"]])
        ct, cc = _type_counts([camera_types[i] for i in sorted(camera_types)])
        s = "[StatsComponent]."
        rows["stats"].append(
            {
                "key.segment_context_name": plan.name,
                "key.frame_timestamp_micros": ts,
                s + "time_of_day": "Night" if plan.night else "Day",
                s + "location": plan.location,
                s + "weather": "sunny",
                s + "lidar_object_counts.types": lt,
                s + "lidar_object_counts.counts": lc,
                s + "camera_object_counts.types": ct,
                s + "camera_object_counts.counts": cc,
            }
        )
        rows["vehicle_pose"].append(
            {
                "key.segment_context_name": plan.name,
                "key.frame_timestamp_micros": ts,
                "[VehiclePoseComponent].world_from_vehicle.transform": transform_to_list(
                    scene.world_from_ego(plan.times[k])
                ),
            }
        )
    return rows


def write_waymo(
    root: Path,
    seed: int,
    scale: SynthScale,
    workers: int = 1,
    *,
    cameras: Sequence[int] | None = None,
    progress: bool = True,
) -> dict:
    """Write the Waymo v2 tree of ``scale`` under ``root``.

    Args:
        root: dataroot; files go to ``root/<scale.waymo_split>/<component>/<segment>.parquet``
            plus ``root/masks.jsonl`` and ``root/synth_truth.jsonl``.
        seed: world seed.
        scale: sizes (segments, frames per segment, split).
        workers: processes rendering images; the output does not depend on it.
        cameras: camera names to write (default all five); a subset keeps tests fast.

    Existing files of the same segments are replaced; other files under ``root`` are
    left alone (write into a fresh folder for a clean tree).

    Returns:
        ``{"dataset": "waymo", "split", "segments": S, "segment_names": [...],
        "frames": F, "images": I, "masks": M, "bytes": B}`` (bytes of the files written).
    """
    root = Path(root)
    plans = plan_segments(seed, scale, cameras)
    jobs = [
        _Job(plan, k, sensor)
        for plan in plans
        for k in range(len(plan.timestamps))
        for sensor in [LIDAR_SENSOR] + [int(c.name) for c in plan.cameras]
    ]
    results: dict[tuple[int, int, int], dict] = {}
    for job, res in zip(jobs, map_in_order(_run_job, jobs, workers, desc="waymo", progress=progress)):
        results[(job.plan.index, job.frame, job.sensor)] = res

    written: list[Path] = []
    masks: list[MaskRecord] = []
    truth: list[dict] = []
    n_images = 0
    for plan in plans:
        mine = {(k, sensor): r for (s, k, sensor), r in results.items() if s == plan.index}
        for component, rows in _segment_tables(plan, mine).items():
            path = component_path(root, scale.waymo_split, component, plan.name)
            written.append(write_component(table_from_rows(component, rows), path))
        for k in range(len(plan.timestamps)):
            for cal in plan.cameras:
                r = mine[(k, int(cal.name))]
                masks.extend(r["masks"])
                truth.extend(r["truth"])
                n_images += 1
    written.append(write_masks_table(masks, root / "masks.jsonl"))
    truth_path = root / "synth_truth.jsonl"
    tmp = truth_path.with_name(truth_path.name + ".tmp")
    with open(tmp, "w") as fh:
        for row in truth:
            fh.write(json.dumps(row, sort_keys=True) + "\n")
    os.replace(tmp, truth_path)
    written.append(truth_path)
    written.append(
        write_detections(
            root / "detections" / "fcos3d_simulated.json", camera_frame_detections(truth, seed), frame="camera"
        )
    )
    return {
        "dataset": "waymo",
        "split": scale.waymo_split,
        "segments": len(plans),
        "segment_names": [p.name for p in plans],
        "masks": len(masks),
        "frames": sum(len(p.timestamps) for p in plans),
        "images": n_images,
        "bytes": int(sum(p.stat().st_size for p in written)),
    }
