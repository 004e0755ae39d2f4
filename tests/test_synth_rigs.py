"""The camera rigs of the ``varied`` scale: KITTI's and Waymo's cameras on the nuScenes mounts, written
into the tables the devkit reads and rendered with the same calibration."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.geometry_utils import BoxVisibility, view_points

from supnerf_bench.synth import nuscenes_writer as nw
from supnerf_bench.synth.scales import NuScenesSceneSpec, get_scale
from supnerf_bench.synth.world import ANNOTATION_MARGIN

from .conftest import SEED


def test_nuscenes_rig_is_the_nuscenes_cameras_unchanged():
    assert nw.rig_cameras("nuscenes", SEED, 3) is nw.CAMERAS
    # The default pitch is 0: the nuScenes rig's extrinsics are what they were before rigs existed.
    front = nw.CAMERAS[0]
    assert np.allclose(front.ego_from_cam()[:3, 2], [1.0, 0.0, 0.0])


@pytest.mark.parametrize("rig", ["kitti", "waymo"])
def test_other_rigs_have_that_datasets_focal_height_and_pitch(rig):
    fx, height, pitch = nw.RIG_INTRINSICS[rig]
    cams = nw.rig_cameras(rig, SEED, 5)
    assert [c.channel for c in cams] == [c.channel for c in nw.CAMERAS]
    assert len({c.fx for c in cams}) == 1 and 0.92 * fx <= cams[0].fx <= 1.08 * fx
    assert all(abs(c.translation[2] - height) <= 0.05 for c in cams)
    # The optical axis looks down by the pitch: its z component is -sin(pitch).
    axis = cams[0].ego_from_cam()[:3, 2]
    assert axis[2] == pytest.approx(-np.sin(np.radians(pitch)), abs=1e-12)
    # Each scene its own calibration, the same one on every call.
    assert nw.rig_cameras(rig, SEED, 5) == cams and nw.rig_cameras(rig, SEED, 6) != cams


def test_unknown_rig_raises():
    with pytest.raises(ValueError, match="unknown camera rig 'fisheye'"):
        nw.rig_cameras("fisheye", SEED, 0)


def test_varied_scale_cycles_the_three_rigs_over_its_scenes():
    scale = get_scale("varied")
    rigs = [s.rig for s in scale.nuscenes_scenes]
    assert len(rigs) == 96 and rigs[:6] == ["nuscenes", "kitti", "waymo"] * 2
    # The train scale keeps nuScenes' own cameras in every scene.
    assert {s.rig for s in get_scale("train").nuscenes_scenes} == {"nuscenes"}


@pytest.fixture(scope="module")
def rig_world(tmp_path_factory):
    """Two day scenes of two keyframes, on KITTI's and on Waymo's cameras."""
    mini = get_scale("mini")
    scenes = (NuScenesSceneSpec("scene-0103", rig="kitti"), NuScenesSceneSpec("scene-0916", rig="waymo"))
    scale = dataclasses.replace(mini, nuscenes_scenes=scenes, nuscenes_samples_per_scene=2)
    root = tmp_path_factory.mktemp("rigs")
    nw.write_nuscenes(root, SEED, scale, workers=1, progress=False)
    import json

    truth = [json.loads(line) for line in (root / "synth_truth.jsonl").read_text().splitlines()]
    return NuScenes(scale.nuscenes_version, str(root), verbose=False), scale, truth


def test_tables_carry_each_scenes_rig_and_boxes_fit_its_pixels(rig_world):
    nusc, scale, truth = rig_world
    by_view = {(r["image"], r["ann_token"]): r for r in truth}
    checked = {"kitti": 0, "waymo": 0}
    for index, spec in enumerate(scale.nuscenes_scenes):
        cams = {c.channel: c for c in nw.rig_cameras(spec.rig, SEED, index)}
        scene = next(s for s in nusc.scene if s["name"] == spec.name)
        sample = nusc.get("sample", scene["first_sample_token"])
        for channel, cam in cams.items():
            sd_token = sample["data"][channel]
            cs = nusc.get("calibrated_sensor", nusc.get("sample_data", sd_token)["calibrated_sensor_token"])
            assert np.allclose(cs["camera_intrinsic"], cam.K()) and cs["translation"][2] == cam.translation[2]
            _, boxes, K = nusc.get_sample_data(sd_token, box_vis_level=BoxVisibility.ALL)
            rel = nusc.get("sample_data", sd_token)["filename"]
            render = nw.render_view(SEED, scale, index, 0, channel)
            for box in boxes:
                row = by_view.get((rel, box.token))
                if row is None or row["kind"] != "car" or row["visible_pixels"] != row["unoccluded_pixels"]:
                    continue
                if row["visible_pixels"] < 400:
                    continue
                assert np.allclose(row["K"], cam.K().ravel())
                tight = box.copy()
                tight.wlh = box.wlh - 2 * ANNOTATION_MARGIN
                uv = view_points(tight.corners(), K, normalize=True)[:2].T
                ys, xs = np.nonzero(render.instance == row["actor_id"])
                # The rendered car spans its projected box (pitched cameras: columns within a few pixels).
                assert abs(xs.min() - uv[:, 0].min()) <= 4 and abs(xs.max() + 1 - uv[:, 0].max()) <= 4, (rel, box.token)
                checked[spec.rig] += 1
    assert checked["kitti"] >= 2 and checked["waymo"] >= 2, checked
