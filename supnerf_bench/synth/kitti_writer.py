"""Write a synthetic KITTI object tree that KITTI readers load unchanged.

Layout under ``root``::

    training/image_2/000000.png      1242x375 colour images of camera 2
    training/label_2/000000.txt      Car / Truck / Pedestrian labels
    training/calib/000000.txt        P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo
    training/velodyne/000000.bin     HDL-64-like sweep, float32 x, y, z, reflectance
    ImageSets/train.txt, ImageSets/val.txt
    masks.jsonl                      detector-like instance masks (SPEC 4.2)
    synth_truth.jsonl                the generator's exact pose of every labelled object

The rig follows KITTI's: a velodyne 1.73 m above the ground, camera 0 at 1.65 m and 27 cm
ahead of it, camera 2 about 6 cm to the left of camera 0, real KITTI intrinsics. The
rectified frame is exactly level (its y axis is gravity), which is what lets a KITTI label
describe an object by a yaw about y alone; camera 0 itself is tilted from it by ``R0_rect``
(about half a degree), so ``Tr_velo_to_cam`` and ``R0_rect`` are both non-trivial, as in
KITTI. Image 2 is rendered from camera 2's true pose derived from these matrices, so
``P2 @ R0_rect @ Tr_velo_to_cam`` maps velodyne points onto the right pixels.

``synth_truth.jsonl`` poses are in **camera 2's pinhole frame**: rect axes, origin at camera
2's optical centre, i.e. ``x_cam2 = x_rect + K^-1 P2[:, 3]`` with ``K = P2[:, :3]``, so that
``project_points(x_cam2, K)`` equals ``P2 @ [x_rect, 1]``. That is the frame a curated KITTI
object of image 2 uses.

Each frame is a snapshot of a procedural scene (scene index ``5000 + k``, a few frames per
scene at different times, daytime only). Train and val frames come from different scenes,
as in the usual KITTI split, so the val set shares no car with the train set.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from supnerf_bench.formats.kitti import (
    KittiCalib,
    KittiLabel,
    alpha_from_rotation_y,
    camera_offset,
    pose_to_label_fields,
    write_calib,
    write_labels,
    write_velodyne,
)
from supnerf_bench.geometry import (
    box_corners,
    invert_transform,
    make_transform,
    project_points,
    projected_box_extent,
    rotation_about_x,
    rotation_about_y,
    rotation_about_z,
)
from supnerf_bench.masks import MaskRecord, encode_rle, write_masks_table
from supnerf_bench.parallel import map_in_order
from supnerf_bench.synth.detections_sim import camera_frame_detections, write_detections
from supnerf_bench.synth.detector_sim import simulate_instance_masks
from supnerf_bench.synth.render import cast_lidar, render_camera
from supnerf_bench.synth.scales import SynthScale
from supnerf_bench.synth.world import LABELLED_KINDS, Scene, generate_scene

IMAGE_W, IMAGE_H = 1242, 375
# The renderer works in 10-pixel tiles: render a little larger and keep the top-left
# 1242x375, which leaves the principal point where it is.
RENDER_W, RENDER_H = 1250, 380
FOCAL, CX, CY = 721.5377, 609.5593, 172.854
# Right-hand columns of KITTI's P0..P3: the cameras' offsets from camera 0 (times K).
P_OFFSETS = {
    0: (0.0, 0.0, 0.0),
    1: (-387.5744, 0.0, 0.0),
    2: (44.85728, 0.2163791, 0.002745884),
    3: (-339.5242, 2.199936, 0.002729905),
}
VELO_HEIGHT = 1.73
CAM0_HEIGHT = 1.65
# Camera 0's centre in the velodyne frame: 27 cm ahead, a few mm right, 8 cm down.
CAM0_IN_VELO = np.array([0.2718, -0.0041, CAM0_HEIGHT - VELO_HEIGHT])
# Camera 0's tilt from the level rect frame: about half a degree, like KITTI's R0_rect.
R0_RECT = rotation_about_x(np.radians(0.25)) @ rotation_about_y(np.radians(-0.42)) @ rotation_about_z(np.radians(-0.56))
# Velodyne axes (x fwd, y left, z up) to OpenCV axes (x right, y down, z fwd).
CV_FROM_VELO = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
TR_IMU_TO_VELO = np.hstack(
    [
        rotation_about_z(np.radians(0.045)) @ rotation_about_x(np.radians(0.85)),
        np.array([[-0.8086759], [0.3195559], [-0.7997231]]),
    ]
)

FRAMES_PER_SCENE = 3
FRAME_DT = 3.0  # seconds between the snapshots of one scene
SCENE_INDEX_BASE = 5000
MAX_DEPTH = 80.0  # metres: KITTI labels objects up to about 80 m ahead
KITTI_TYPES = {"car": "Car", "truck": "Truck", "pedestrian": "Pedestrian"}

# HDL-64E: 64 beams from +2 to -24.8 degrees, 0.2-degree azimuth steps.
LIDAR_ELEVATIONS = np.radians(np.linspace(2.0, -24.8, 64))
LIDAR_AZIMUTHS = np.radians(np.arange(1800) * 0.2 - 180.0)
LIDAR_MAX_RANGE = 80.0


def kitti_calib() -> KittiCalib:
    """The rig's calibration (the same for every frame, as within one KITTI drive)."""
    K = np.array([[FOCAL, 0.0, CX], [0.0, FOCAL, CY], [0.0, 0.0, 1.0]])
    P = {i: np.hstack([K, np.array(off, dtype=np.float64)[:, None]]) for i, off in P_OFFSETS.items()}
    # Choose camera 0's rotation so that R0_rect @ R_velo_to_cam0 is exactly the axis swap:
    # the rect frame is then level and aligned with the vehicle.
    R_cam0_from_velo = R0_RECT.T @ CV_FROM_VELO
    t = -R_cam0_from_velo @ CAM0_IN_VELO
    return KittiCalib(
        P0=P[0],
        P1=P[1],
        P2=P[2],
        P3=P[3],
        R0_rect=R0_RECT.copy(),
        Tr_velo_to_cam=np.hstack([R_cam0_from_velo, t[:, None]]),
        Tr_imu_to_velo=TR_IMU_TO_VELO.copy(),
    )


def ego_from_velo() -> np.ndarray:
    """``[4, 4]`` velodyne pose on the vehicle (ego frame at ground level, x forward)."""
    return make_transform(np.eye(3), [0.0, 0.0, VELO_HEIGHT])


@dataclass(frozen=True)
class _FrameJob:
    root: str
    seed: int
    frame: int
    scene_index: int
    time_s: float
    duration_s: float


@functools.lru_cache(maxsize=2)
def _scene(seed: int, index: int, duration_s: float) -> Scene:
    return generate_scene(seed, index, duration_s, night=False)


def _write_scene_frames(jobs: tuple[_FrameJob, ...]) -> list[dict]:
    """The frames of one scene, in one worker, so that the scene is generated once."""
    return [_write_frame(job) for job in jobs]


def frame_name(frame: int) -> str:
    """KITTI's 6-digit frame id."""
    return f"{frame:06d}"


def _truncation(extent: np.ndarray) -> float:
    """Share of the ``[4]`` box extent ``x0, y0, x1, y1`` outside the image, 2 decimals.

    Any real overhang counts as at least 0.01, so that ``truncated == 0`` in a label means
    the box is wholly inside the image.
    """
    x0, y0, x1, y1 = extent
    area = max(x1 - x0, 1e-9) * max(y1 - y0, 1e-9)
    ix = max(0.0, min(x1, IMAGE_W) - max(x0, 0.0))
    iy = max(0.0, min(y1, IMAGE_H) - max(y0, 0.0))
    frac = float(np.clip(1.0 - ix * iy / area, 0.0, 1.0))
    if frac > 1e-6:
        return max(0.01, round(frac, 2))
    return 0.0


def occlusion_level(visible: int, unoccluded: int) -> int:
    """KITTI occlusion: 0 fully visible (> 80 % of the unoccluded pixels), 1 partly (> 40 %),
    2 largely; 3 (unknown) is never given since invisible objects are not labelled."""
    frac = visible / unoccluded if unoccluded > 0 else 0.0
    return 0 if frac > 0.8 else 1 if frac > 0.4 else 2


def _mask_extent(mask: np.ndarray) -> tuple[float, float, float, float]:
    """``(x1, y1, x2, y2)`` continuous pixel extent of a non-empty ``[H, W]`` mask."""
    cols = np.flatnonzero(mask.any(axis=0))
    rows = np.flatnonzero(mask.any(axis=1))
    return float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1)


def _r(v: float) -> float:
    return round(float(v), 6)


def _write_frame(job: _FrameJob) -> dict:
    """Render one frame, write its image, label, calib and velodyne files, return the rest."""
    scene = _scene(job.seed, job.scene_index, job.duration_s)
    root = Path(job.root)
    name = frame_name(job.frame)
    calib = kitti_calib()
    K = calib.K(2)
    world_from_velo = scene.world_from_ego(job.time_s) @ ego_from_velo()
    rect_from_world = calib.rect_from_velo() @ invert_transform(world_from_velo)
    cam2_from_world = calib.cam_from_rect(2) @ rect_from_world
    world_from_cam2 = invert_transform(cam2_from_world)

    noise_seq, mask_seq = np.random.SeedSequence([job.seed, 0x4B495454, job.frame]).spawn(2)
    render = render_camera(
        scene,
        job.time_s,
        K,
        RENDER_W,
        RENDER_H,
        world_from_cam2,
        np.random.default_rng(noise_seq),
    )
    rgb = np.ascontiguousarray(render.rgb[:IMAGE_H, :IMAGE_W])
    instance = np.ascontiguousarray(render.instance[:IMAGE_H, :IMAGE_W])

    image_rel = f"training/image_2/{name}.png"
    cv2.imwrite(str(root / image_rel), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))

    labels, truth = _frame_labels(scene, job.time_s, calib, rect_from_world, render.alone_counts, instance, image_rel)
    write_labels(root / "training" / "label_2" / f"{name}.txt", labels)
    write_calib(root / "training" / "calib" / f"{name}.txt", calib)

    sweep = cast_lidar(
        scene,
        job.time_s,
        world_from_velo,
        LIDAR_ELEVATIONS,
        LIDAR_AZIMUTHS,
        max_range=LIDAR_MAX_RANGE,
    )
    points = np.hstack([sweep.points, (sweep.intensity / 255.0)[:, None]]).astype(np.float32)
    write_velodyne(root / "training" / "velodyne" / f"{name}.bin", points)

    kinds = {a.actor_id: a.kind for a in scene.actors}
    masks = [
        MaskRecord(
            image=image_rel,
            label=label,
            score=score,
            height=IMAGE_H,
            width=IMAGE_W,
            rle=encode_rle(mask),
            box=box,
        )
        for label, score, mask, box in simulate_instance_masks(
            instance, kinds, np.random.default_rng(mask_seq), night=False
        )
    ]
    return {
        "frame": job.frame,
        "labels": [lab.type for lab in labels],
        "truth": truth,
        "masks": masks,
        "lidar_points": len(points),
    }


def _frame_labels(
    scene: Scene,
    time_s: float,
    calib: KittiCalib,
    rect_from_world: np.ndarray,
    alone_counts: dict[int, int],
    instance: np.ndarray,
    image_rel: str,
) -> tuple[list[KittiLabel], list[dict]]:
    """The KITTI labels of the labelled actors seen in image 2 (``instance [H, W]`` actor ids) at
    ``time_s``, and their ``synth_truth`` rows (camera 2's pinhole frame)."""
    K = calib.K(2)
    t2 = camera_offset(calib.P2)
    ids, counts = np.unique(instance[instance >= 0], return_counts=True)
    visible_counts = dict(zip(ids.tolist(), counts.tolist()))
    labels: list[KittiLabel] = []
    truth: list[dict] = []
    for actor in scene.actors:
        visible = visible_counts.get(actor.actor_id, 0)
        if actor.kind not in LABELLED_KINDS or visible == 0:
            continue
        rect_from_obj = rect_from_world @ actor.world_from_object(time_s)
        R, T = rect_from_obj[:3, :3], rect_from_obj[:3, 3]
        if not 0.0 < T[2] <= MAX_DEPTH:
            continue
        corners = box_corners(actor.label_wlh, R, T + t2)
        # A corner at or behind the camera plane projects to infinity; pinning it just in
        # front keeps the extent finite and the object duly (heavily) truncated.
        corners[:, 2] = np.maximum(corners[:, 2], 0.1)
        uv, _ = project_points(corners, K)
        truncated = _truncation(projected_box_extent(uv))
        unoccluded = int(alone_counts.get(actor.actor_id, visible))
        bbox = _mask_extent(instance == actor.actor_id)
        dims, loc, rotation_y, _ = pose_to_label_fields(R, T, actor.label_wlh)
        # Alpha from the rounded fields, so that a reader recomputing it agrees with the file.
        alpha = alpha_from_rotation_y(round(rotation_y, 2), round(loc[0], 2), round(loc[2], 2))
        labels.append(
            KittiLabel(
                type=KITTI_TYPES[actor.kind],
                truncated=truncated,
                occluded=occlusion_level(visible, unoccluded),
                alpha=alpha,
                bbox=bbox,
                dimensions=dims,
                location=loc,
                rotation_y=rotation_y,
            )
        )
        truth.append(
            {
                "image": image_rel,
                "label_index": len(labels) - 1,
                "actor_id": int(actor.actor_id),
                "kind": actor.kind,
                "K": [_r(v) for v in K.ravel()],
                "R_o2c": [_r(v) for v in R.ravel()],
                "T_o2c": [_r(v) for v in T + t2],
                "wlh": [_r(v) for v in actor.label_wlh],
                "visible_pixels": int(visible),
                "unoccluded_pixels": unoccluded,
            }
        )
    return labels, truth


def split_frames(n_frames: int, seed: int, val_fraction: float) -> tuple[list[int], list[int]]:
    """Train and val frame indices: whole scenes go to val until it holds about
    ``val_fraction`` of the frames, in an order drawn from ``seed``."""
    scenes = [list(range(s, min(s + FRAMES_PER_SCENE, n_frames))) for s in range(0, n_frames, FRAMES_PER_SCENE)]
    order = np.random.default_rng([seed, 0x4B495454, 1]).permutation(len(scenes))
    target = val_fraction * n_frames
    val: list[int] = []
    for i in order.tolist():
        # Take a scene if it brings the val count closer to the target.
        if abs(len(val) + len(scenes[i]) - target) < abs(len(val) - target):
            val += scenes[i]
    val_set = set(val)
    return [k for k in range(n_frames) if k not in val_set], sorted(val)


def write_kitti(root: Path, seed: int, scale: SynthScale, workers: int = 1, progress: bool = True) -> dict:
    """Write the synthetic KITTI object tree of ``scale`` under ``root``.

    Output is byte-identical for the same ``seed`` and scale whatever ``workers`` is.

    Returns:
        A summary: frames, images, train/val sizes, label counts per type, masks, lidar
        points, bytes written and seconds taken.
    """
    start = time.perf_counter()
    root = Path(root)
    for sub in ("image_2", "label_2", "calib", "velodyne"):
        (root / "training" / sub).mkdir(parents=True, exist_ok=True)
    (root / "ImageSets").mkdir(parents=True, exist_ok=True)
    n = int(scale.kitti_frames)
    frame_jobs = _frame_jobs(root, seed, n)
    scene_jobs = [tuple(frame_jobs[k : k + FRAMES_PER_SCENE]) for k in range(0, n, FRAMES_PER_SCENE)]
    results = map_in_order(
        _write_scene_frames,
        scene_jobs,
        workers=workers,
        desc="kitti scenes",
        progress=progress,
    )
    masks, truth, label_counts, lidar_points = _gather_frames(
        frame for scene_frames in results for frame in scene_frames
    )

    train, val = split_frames(n, seed, scale.kitti_val_fraction)
    for split, frames in (("train", train), ("val", val)):
        (root / "ImageSets" / f"{split}.txt").write_text("".join(frame_name(k) + "\n" for k in frames))
    write_masks_table(masks, root / "masks.jsonl")
    tmp = root / "synth_truth.jsonl.tmp"
    with open(tmp, "w") as fh:
        fh.writelines(json.dumps(row, sort_keys=True) + "\n" for row in truth)
    os.replace(tmp, root / "synth_truth.jsonl")
    det = write_detections(
        root / "detections" / "fcos3d_simulated.json", camera_frame_detections(truth, seed), frame="camera"
    )
    return {
        "dataset": "kitti",
        "root": str(root),
        "frames": n,
        "images": n,
        "scenes": math.ceil(n / FRAMES_PER_SCENE),
        "train": len(train),
        "val": len(val),
        "labels": dict(sorted(label_counts.items())),
        "truth_rows": len(truth),
        "masks": len(masks),
        "lidar_points": lidar_points,
        "bytes": sum(p.stat().st_size for p in _written_files(root, det, n)),
        "seconds": round(time.perf_counter() - start, 2),
    }


def _frame_jobs(root: Path, seed: int, n: int) -> list[_FrameJob]:
    """The jobs of frames ``0 .. n - 1``: ``FRAMES_PER_SCENE`` consecutive frames per scene, ``FRAME_DT`` apart."""
    duration = FRAME_DT * (FRAMES_PER_SCENE - 1) + 2.0
    return [
        _FrameJob(
            root=str(root),
            seed=seed,
            frame=k,
            scene_index=SCENE_INDEX_BASE + k // FRAMES_PER_SCENE,
            time_s=FRAME_DT * (k % FRAMES_PER_SCENE),
            duration_s=duration,
        )
        for k in range(n)
    ]


def _gather_frames(frames: Iterable[dict]) -> tuple[list[MaskRecord], list[dict], dict[str, int], int]:
    """The masks, truth rows, label counts per type and lidar points of the frames' results, in frame order."""
    masks: list[MaskRecord] = []
    truth: list[dict] = []
    label_counts: dict[str, int] = {}
    lidar_points = 0
    for res in frames:
        masks += res["masks"]
        truth += res["truth"]
        lidar_points += res["lidar_points"]
        for t in res["labels"]:
            label_counts[t] = label_counts.get(t, 0) + 1
    return masks, truth, label_counts, lidar_points


def _written_files(root: Path, det: Path, n: int) -> list[Path]:
    """The files :func:`write_kitti` wrote for ``n`` frames (``det``: the detections file)."""
    written = [root / "masks.jsonl", root / "synth_truth.jsonl", det]
    written += [root / "ImageSets" / f"{s}.txt" for s in ("train", "val")]
    for k in range(n):
        name = frame_name(k)
        written += [
            root / "training" / "image_2" / f"{name}.png",
            root / "training" / "label_2" / f"{name}.txt",
            root / "training" / "calib" / f"{name}.txt",
            root / "training" / "velodyne" / f"{name}.bin",
        ]
    return written
