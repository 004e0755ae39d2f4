"""Every registered method trains for two steps, checkpoints, and resumes exactly."""

from __future__ import annotations

import pytest
import torch

from supnerf_bench.cli import main as cli_main
from supnerf_bench.evaluation.metrics import rotation_error_deg
from supnerf_bench.fileio import CheckpointError
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.models.methods import METHODS, TrainConfig, get_method
from supnerf_bench.models.model import ObjectReconstructor
from supnerf_bench.models.pose_ops import sample_initial_pose
from supnerf_bench.models.train import (
    _step_generators,
    learning_rate,
    load_checkpoint,
    pose_losses,
    train,
    training_losses,
)


def tiny(name: str):
    cfg = get_method(name, preset="demo")
    cfg.encoder.depth, cfg.encoder.width_multiplier, cfg.encoder.input_size = 18, 0.125, 32
    cfg.encoder.code_dim = cfg.decoder.code_dim = cfg.refiner.code_dim = 16
    cfg.decoder.width, cfg.refiner.hidden = 16, 16
    cfg.render.samples, cfg.render.train_rays = 8, 16
    cfg.train.batch_size, cfg.train.checkpoint_every, cfg.train.log_every = 2, 2, 1
    return cfg


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def test_cards_load_for_both_presets():
    for name in METHODS:
        for preset in ("demo", "paper"):
            cfg = get_method(name, preset=preset)
            assert cfg.name == name and cfg.render.samples > 0
    assert get_method("supnerf", "paper").render.grid == 32
    assert get_method("autorf").pose_module == "none" and get_method("autorf-fcos").init == "detections"


@pytest.mark.parametrize("name", sorted(METHODS))
def test_each_method_trains_two_steps_and_round_trips(name, nuscenes_table, tmp_path):
    cfg = tiny(name)
    summary = train(cfg, nuscenes_table, tmp_path / name, steps=2, progress=False, log=lambda _m: None)
    assert summary["steps"] == 2 and torch.isfinite(torch.tensor(summary["losses"]["total"]))
    if name == "supnerf":
        assert "corners_it3" in summary["losses"]
    model, ckpt = load_checkpoint(tmp_path / name)
    assert ckpt["step"] == 2 and model.cfg.name == name
    fresh = {k: v.clone() for k, v in model.state_dict().items()}
    model2, _ = load_checkpoint(tmp_path / name / "checkpoint.pt")
    for k, v in model2.state_dict().items():
        assert torch.equal(v, fresh[k]), k


def test_cosine_learning_rate_decays_to_a_tenth():
    cfg = TrainConfig(lr=1.0, steps=100, lr_schedule="cosine")
    assert learning_rate(cfg, 0) == pytest.approx(1.0)
    assert learning_rate(cfg, 50) == pytest.approx(0.55)
    assert learning_rate(cfg, 100) == pytest.approx(0.1)
    assert learning_rate(TrainConfig(lr=0.3), 77) == 0.3
    with pytest.raises(ValueError, match="lr_schedule"):
        learning_rate(TrainConfig(lr_schedule="step"), 0)


def test_resumed_training_equals_uninterrupted(nuscenes_table, tmp_path):
    cfg = tiny("supnerf")
    train(cfg, nuscenes_table, tmp_path / "straight", steps=4, progress=False, log=lambda _m: None)
    train(cfg, nuscenes_table, tmp_path / "resumed", steps=2, progress=False, log=lambda _m: None)
    train(cfg, nuscenes_table, tmp_path / "resumed", steps=4, progress=False, log=lambda _m: None)
    a, _ = load_checkpoint(tmp_path / "straight")
    b, _ = load_checkpoint(tmp_path / "resumed")
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k


def test_cli_train_end_to_end(nuscenes_table, tmp_path, capsys):
    cfg_path = tmp_path / "card.yaml"
    import yaml

    cfg = tiny("autorf")
    sections = cfg.to_dict()
    sections.pop("name")
    sections["test_time"]["record"] = list(sections["test_time"]["record"])
    sections["train"]["roi_scale"] = list(sections["train"]["roi_scale"])
    cfg_path.write_text(yaml.safe_dump({"demo": sections}))
    code = cli_main(
        [
            "train",
            "--method",
            "autorf",
            "--data",
            str(nuscenes_table),
            "--out",
            str(tmp_path / "t"),
            "--card",
            str(cfg_path),
            "--steps",
            "2",
            "--quiet",
        ]
    )
    assert code == 0
    assert "trained autorf" in capsys.readouterr().out
    assert (tmp_path / "t" / "checkpoint.pt").exists() and (tmp_path / "t" / "metrics.jsonl").exists()
    with pytest.raises(SystemExit) as err:
        cli_main(["train", "--method", "nerf-w", "--out", str(tmp_path / "x")])
    assert err.value.code == 2


def test_exported_checkpoint_is_slim_and_loads(nuscenes_table, tmp_path):
    from supnerf_bench.models.train import export_checkpoint

    cfg = tiny("supnerf")
    train(cfg, nuscenes_table, tmp_path / "t", steps=2, progress=False, log=lambda _m: None)
    full, _ = load_checkpoint(tmp_path / "t")
    path = export_checkpoint(tmp_path / "t", tmp_path / "slim.pt")
    slim, ckpt = load_checkpoint(path)
    assert "optimizer" not in ckpt and path.stat().st_size < (tmp_path / "t" / "checkpoint.pt").stat().st_size
    for (k, a), b in zip(full.state_dict().items(), slim.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-2, rtol=1e-3), k  # float16 storage


@pytest.mark.parametrize("module", ["direct", "pnp"])
def test_ablation_pose_modules_train_and_estimate(module, nuscenes_table, tmp_path):
    from supnerf_bench.protocols.test_time import feed_forward, random_initial_poses

    cfg = tiny("supnerf")
    cfg.pose_module = module
    summary = train(cfg, nuscenes_table, tmp_path / module, steps=2, progress=False, log=lambda _m: None)
    assert "corners_direct" in summary["losses"]
    model, _ = load_checkpoint(tmp_path / module)
    model.eval()
    table = ObjectTable(nuscenes_table, input_size=cfg.encoder.input_size)
    batch = table.batch([0, 1])
    ids = [table.rows[i]["object_id"] for i in (0, 1)]
    R0, T0 = random_initial_poses(batch, ids, 0)
    state = feed_forward(model, batch, R0, T0)
    assert not torch.allclose(state.T, T0)  # the module replaced the random pose
    eye = torch.eye(3).expand(2, 3, 3)
    assert torch.allclose(state.R.transpose(1, 2) @ state.R, eye, atol=1e-4)


def test_test_time_gradients_reach_codes_and_the_o2c_pose(nuscenes_table, tmp_path):
    from supnerf_bench.models.data import ObjectTable
    from supnerf_bench.models.pose_ops import axis_angle_to_matrix
    from supnerf_bench.protocols.test_time import feed_forward, grid_targets, per_object_loss, random_initial_poses

    cfg = tiny("supnerf")
    cfg.render.grid = 6
    train(cfg, nuscenes_table, tmp_path / "m", steps=1, progress=False, log=lambda _m: None)
    model, _ = load_checkpoint(tmp_path / "m")
    table = ObjectTable(nuscenes_table, input_size=cfg.encoder.input_size)
    batch = table.batch([0, 1])
    R0, T0 = random_initial_poses(batch, [table.rows[i]["object_id"] for i in (0, 1)], 0)
    ff = feed_forward(model, batch, batch.R_o2c, batch.T_o2c)
    shape = ff.shape.clone().requires_grad_(True)
    texture = ff.texture.clone().requires_grad_(True)
    omega = torch.zeros(2, 3, requires_grad=True)
    T = batch.T_o2c.clone().requires_grad_(True)
    uv, rgb, occ, fg = grid_targets(model, table, batch)
    out = model.render_rays(shape, texture, axis_angle_to_matrix(omega) @ batch.R_o2c, T, batch.K, uv, batch.wlh)
    per_object_loss(out, rgb, occ, fg, 0.1).sum().backward()
    for name, t in (("shape", shape), ("texture", texture), ("omega", omega), ("T", T)):
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0, name


def test_fine_tuning_starts_from_the_given_weights(nuscenes_table, tmp_path):
    cfg = tiny("autorf")
    train(cfg, nuscenes_table, tmp_path / "base", steps=2, progress=False, log=lambda _m: None)
    base, _ = load_checkpoint(tmp_path / "base")
    tuned_cfg = tiny("autorf")
    tuned_cfg.render.support, tuned_cfg.train.lr = "box", 0.0  # lr 0: the weights must stay the base's
    train(
        tuned_cfg,
        nuscenes_table,
        tmp_path / "tuned",
        steps=1,
        progress=False,
        log=lambda _m: None,
        init_from=tmp_path / "base",
    )
    tuned, ckpt = load_checkpoint(tmp_path / "tuned")
    assert ckpt["step"] == 1 and ckpt["init_from"] == str(tmp_path / "base")
    assert ckpt["config_sections"]["render"]["support"] == "box"
    # Parameters only: batch-norm running statistics move in a training step whatever the lr.
    for (k, a), b in zip(base.named_parameters(), tuned.parameters()):
        assert torch.equal(a, b), k
    other = tiny("autorf")
    other.decoder.width = 32
    with pytest.raises(ValueError, match=r"checkpoint.pt: its decoder"):
        train(
            other,
            nuscenes_table,
            tmp_path / "other",
            steps=1,
            progress=False,
            log=lambda _m: None,
            init_from=tmp_path / "base",
        )
    with pytest.raises(CheckpointError, match=r"missing\.pt not found"):
        train(
            tuned_cfg,
            nuscenes_table,
            tmp_path / "x",
            steps=1,
            progress=False,
            log=lambda _m: None,
            init_from=tmp_path / "missing.pt",
        )


def test_rotation_term_adds_each_refiner_iterations_geodesic_error(nuscenes_table):
    """``loss.w_rotation``: every refiner iteration's loss gains w_rotation x its mean rotation angle in
    radians (the angle checked against the geodesic error of the iteration's own pose); 0 leaves it out."""
    from supnerf_bench.models.data import ObjectTable

    cfg = tiny("supnerf")
    cfg.loss.pose_loss = "disentangled"
    table = ObjectTable(nuscenes_table, input_size=cfg.encoder.input_size)
    torch.manual_seed(0)
    model = ObjectReconstructor(cfg, num_instances=len(table.instance_index))
    batch = table.batch([0, 1])

    def losses_with(weight: float) -> dict[str, float]:
        cfg.loss.w_rotation = weight
        rng, gen = _step_generators(0, 0)
        return {k: float(v.detach()) for k, v in training_losses(model, table, batch, rng, gen).items()}

    plain, weighted = losses_with(0.0), losses_with(10.0)
    assert not any(k.startswith("rotation") for k in plain)
    rotations = [weighted[f"rotation_it{k}"] for k in (1, 2, 3)]
    for key in ("rgb", "occupancy", "corners_direct", "corners_it1", "corners_it2", "corners_it3"):
        assert weighted[key] == pytest.approx(plain[key], rel=1e-6)
    added = cfg.loss.w_pose * 10.0 * sum(rotations)
    assert weighted["total"] == pytest.approx(plain["total"] + added, rel=1e-5)

    # The angle is the rotation error of the refiner's poses from the step's random start.
    enc = model.encoder(batch.image)
    recorded: dict[str, torch.Tensor] = {}
    pose_losses(model, batch, enc, torch.Generator().manual_seed(5), recorded)
    gen = torch.Generator().manual_seed(5)
    R0, T0 = sample_initial_pose(batch.roi, batch.K, gen, train=True)
    for k, (R, _T, _c) in enumerate(model.refine(enc, R0, T0, batch.K, batch.roi, batch.wlh)):
        err = torch.deg2rad(rotation_error_deg(R.detach(), batch.R_o2c)).mean()
        assert float(recorded[f"rotation_it{k + 1}"].detach()) == pytest.approx(float(err), abs=1e-4)


def test_a_negative_rotation_weight_is_refused(nuscenes_table, tmp_path):
    cfg = tiny("supnerf")
    cfg.loss.w_rotation = -1.0
    with pytest.raises(ValueError, match="loss.w_rotation"):
        train(cfg, nuscenes_table, tmp_path / "run", steps=1, progress=False, log=lambda _m: None)
