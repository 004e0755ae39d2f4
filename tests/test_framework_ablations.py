"""The paper's framework ablations as trainable methods: CodeNeRF (D), PNet (E + P), and the +PNet starts.

Known answers: a CodeNeRF's codes are exactly its embeddings (their mean at test time); a PNet has no
decoder and its training loss is the pose loss alone; ``--init pose-network`` starts each object at the
pose network's own FF pose from that object's random start; the pose network's content is part of the
run's fingerprint.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import torch

from supnerf_bench.cli import main as cli_main
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.models.methods import get_method
from supnerf_bench.models.model import ObjectReconstructor
from supnerf_bench.models.train import _step_generators, init_weights, load_checkpoint, train, training_losses

from .test_models_train import tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _trained(name: str, table: Path, out: Path, steps: int = 2) -> Path:
    cfg = tiny(name)
    cfg.render.grid = 4
    train(cfg, table, out, steps=steps, progress=False, log=lambda _m: None)
    return out / "checkpoint.pt"


@pytest.fixture(scope="module")
def checkpoints(nuscenes_table, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("ablations")
    return {name: _trained(name, nuscenes_table, root / name) for name in ("pnet", "codenerf", "autorf")}


def _rows(out: Path) -> list[dict]:
    rows = [r for p in sorted((out / "results").glob("part-*.parquet")) for r in pq.read_table(p).to_pylist()]
    return sorted(rows, key=lambda r: (r["object_id"], r["iteration"]))


def test_the_networks_have_exactly_their_parts():
    pnet = ObjectReconstructor(get_method("pnet"), num_instances=5)
    assert pnet.decoder is None and pnet.shape_embedding is None and pnet.refiner is not None
    keys = set(pnet.state_dict())
    assert not any(k.startswith(("encoder.layer4.shape", "encoder.shape_fc", "decoder.")) for k in keys)
    assert any(k.startswith("encoder.layer4.pose") for k in keys)
    codenerf = ObjectReconstructor(get_method("codenerf"), num_instances=5)
    assert codenerf.encoder is None and codenerf.refiner is None
    assert {k.split(".")[0] for k in codenerf.state_dict()} == {"decoder", "shape_embedding", "texture_embedding"}
    # SUP-NeRF keeps all three parts: its layout is unchanged by the new switches.
    sup = ObjectReconstructor(get_method("supnerf"), num_instances=5)
    assert sup.encoder.shape_fc is not None and sup.decoder is not None and sup.refiner is not None


def test_a_configuration_with_unused_or_missing_parts_is_refused():
    cfg = get_method("pnet")
    cfg.encoder.code_branches = True  # shape and texture branches nobody would read
    with pytest.raises(ValueError, match="code_branches"):
        ObjectReconstructor(cfg)
    cfg = get_method("pnet")
    cfg.pose_module = "none"
    with pytest.raises(ValueError, match="needs a pose module"):
        ObjectReconstructor(cfg)
    cfg = get_method("supnerf")
    cfg.codes = "latent"
    with pytest.raises(ValueError, match="codes 'latent'"):
        ObjectReconstructor(cfg)


def test_codenerf_codes_are_its_embeddings_and_their_mean_at_test_time():
    torch.manual_seed(0)
    model = ObjectReconstructor(get_method("codenerf"), num_instances=4)
    instance = torch.tensor([2, 0, 2])
    shape, texture = model.codes({}, instance)
    assert torch.equal(shape, model.shape_embedding.weight[instance])
    assert torch.equal(texture, model.texture_embedding.weight[instance])
    shape, texture = model.codes({}, batch_size=3)
    assert shape.shape == (3, 128)
    for b in range(3):
        assert torch.allclose(shape[b], model.shape_embedding.weight.mean(0), atol=0, rtol=0)
        assert torch.allclose(texture[b], model.texture_embedding.weight.mean(0), atol=0, rtol=0)


def test_pnet_trains_on_the_pose_loss_alone(nuscenes_table):
    cfg = tiny("pnet")
    table = ObjectTable(nuscenes_table, input_size=cfg.encoder.input_size)
    torch.manual_seed(0)
    model = ObjectReconstructor(cfg, num_instances=len(table.instance_index))
    rng, gen = _step_generators(0, 0)
    losses = {k: v.detach() for k, v in training_losses(model, table, table.batch([0, 1]), rng, gen).items()}
    assert "rgb" not in losses and "occupancy" not in losses
    pose = losses["corners_direct"] + sum(losses[f"corners_it{k}"] for k in (1, 2, 3))
    assert float(losses["total"]) == pytest.approx(cfg.loss.w_pose * float(pose), rel=1e-6)


def test_codenerf_trains_its_decoder_and_the_batch_instances_embeddings_only(nuscenes_table):
    cfg = tiny("codenerf")
    table = ObjectTable(nuscenes_table, input_size=cfg.encoder.input_size)
    torch.manual_seed(0)
    model = ObjectReconstructor(cfg, num_instances=len(table.instance_index))
    rng, gen = _step_generators(0, 0)
    batch = table.batch([0, 1])
    losses = training_losses(model, table, batch, rng, gen)
    assert set(losses) == {"rgb", "occupancy", "total"}
    assert float(losses["total"].detach()) == pytest.approx(
        float((losses["rgb"] + cfg.loss.w_occ * losses["occupancy"]).detach())
    )
    losses["total"].backward()
    rows = model.shape_embedding.weight.grad.abs().sum(-1) > 0
    assert set(torch.nonzero(rows)[:, 0].tolist()) == set(batch.instance.tolist())


def test_a_checkpoint_written_before_the_switches_still_fine_tunes_and_resumes(nuscenes_table, checkpoints, tmp_path):
    """Checkpoints of earlier versions lack ``codes``, ``nerf`` and ``encoder.code_branches``: their defaults
    are what those versions built, so fine-tuning from them is allowed."""
    ckpt = torch.load(checkpoints["autorf"], weights_only=True)
    for key in ("codes", "nerf"):
        ckpt["config_sections"].pop(key)
    ckpt["config_sections"]["encoder"].pop("code_branches")
    old = tmp_path / "old.pt"
    torch.save(ckpt, old)
    cfg = tiny("autorf")
    cfg.render.grid = 4
    model = ObjectReconstructor(cfg, num_instances=ckpt["num_instances"])
    init_weights(model, cfg, old)
    loaded, _ = load_checkpoint(old)
    for k, v in loaded.state_dict().items():
        assert torch.equal(model.state_dict()[k], v), k
    run = tmp_path / "resumed"
    run.mkdir()
    torch.save(ckpt, run / "checkpoint.pt")
    summary = train(cfg, nuscenes_table, run, steps=3, progress=False, log=lambda _m: None)
    assert summary["resumed_from"] == 2 and summary["steps"] == 3


def _run(method: str, checkpoint: Path, table: Path, out: Path, *extra: str) -> int:
    return cli_main(
        [
            "run",
            "--method",
            method,
            "--data",
            str(table),
            "--checkpoint",
            str(checkpoint),
            "--limit",
            "3",
            "--iters",
            "1",
            "--record",
            "0,1",
            "--batch-size",
            "2",
            "--quiet",
            *extra,
            "--out",
            str(out),
        ]
    )


def test_the_pose_network_start_is_its_own_ff_pose(nuscenes_table, checkpoints, tmp_path):
    """AutoRF has no pose module, so its FF pose is its start: the pose network's refiner output from the
    object's random start, computed here by hand."""
    from supnerf_bench.protocols.test_time import random_initial_poses

    out = tmp_path / "autorf-pnet"
    assert (
        _run("autorf-pnet", checkpoints["autorf"], nuscenes_table, out, "--pose-network", str(checkpoints["pnet"])) == 0
    )
    rows = [r for r in _rows(out) if r["iteration"] == 0]
    assert len(rows) == 3
    pnet, _ = load_checkpoint(checkpoints["pnet"])
    pnet.eval()
    table = ObjectTable(nuscenes_table, input_size=pnet.cfg.encoder.input_size)
    index = {r["object_id"]: i for i, r in enumerate(table.rows)}
    for r in rows:
        batch = table.batch([index[r["object_id"]]])
        R0, T0 = random_initial_poses(batch, [r["object_id"]], seed=0)
        with torch.no_grad():
            R_ff, T_ff, _ = pnet.refine(pnet.encoder(batch.image), R0, T0, batch.K, batch.roi, batch.wlh)[-1]
        R = torch.tensor(r["R_o2c"], dtype=torch.float32).reshape(3, 3)
        assert torch.allclose(R, R_ff[0], atol=1e-5), r["object_id"]
        assert torch.allclose(torch.tensor(r["T_o2c"], dtype=torch.float32), T_ff[0], atol=1e-4), r["object_id"]
    settings = json.loads((out / "run_settings.json").read_text())
    assert settings["init"] == "pose-network"
    assert settings["pose_network_sha256"] is not None


def test_codenerf_pnet_runs_and_a_resume_with_another_pose_network_is_refused(
    nuscenes_table, checkpoints, tmp_path, capsys
):
    out = tmp_path / "codenerf-pnet"
    pnet = checkpoints["pnet"]
    assert _run("codenerf-pnet", checkpoints["codenerf"], nuscenes_table, out, "--pose-network", str(pnet)) == 0
    rows = _rows(out)
    assert {r["iteration"] for r in rows} == {0, 1} and len(rows) == 6
    other = _trained("pnet", nuscenes_table, tmp_path / "other-pnet", steps=3)
    capsys.readouterr()
    assert _run("codenerf-pnet", checkpoints["codenerf"], nuscenes_table, out, "--pose-network", str(other)) == 2
    assert "pose_network" in capsys.readouterr().err


def test_a_pose_network_alone_or_misplaced_is_refused_by_name(nuscenes_table, checkpoints, tmp_path, capsys):
    assert _run("pnet", checkpoints["pnet"], nuscenes_table, tmp_path / "a") == 2
    err = capsys.readouterr().err
    assert "renders nothing" in err and "--pose-network" in err
    assert _run("autorf", checkpoints["autorf"], nuscenes_table, tmp_path / "b", "--pose-network", "x.pt") == 2
    assert "only with --init pose-network" in capsys.readouterr().err
    # A pose network must have a pose module: AutoRF's checkpoint has none.
    assert (
        _run(
            "autorf-pnet",
            checkpoints["autorf"],
            nuscenes_table,
            tmp_path / "c",
            "--pose-network",
            str(checkpoints["autorf"]),
        )
        == 2
    )
    assert "no pose module" in capsys.readouterr().err
    # The +PNet methods are the toolkit's networks: the release protocol does not list them.
    from supnerf_bench.protocols.registry import get_method as get_spec

    assert [p.name for p in get_spec("codenerf-pnet").protocols] == ["toolkit"]
    assert get_spec("autorf-pnet").default_checkpoint.name == "autorf-demo.pt"
    assert get_spec("codenerf-pnet").default_checkpoint.name == "codenerf-demo.pt"


def test_fine_tuning_on_another_table_starts_every_instance_at_the_mean_code_unless_codes_are_embeddings(
    checkpoints, tmp_path
):
    """AutoRF and SUP-NeRF (``codes: encoder``) fine-tune on a table of another size: each new instance's
    embedding is the checkpoint's mean one, so the test-time codes are the checkpoint's own; CodeNeRF's
    embeddings are its codes, and another table is refused."""
    loaded, ckpt = load_checkpoint(checkpoints["autorf"])
    cfg = tiny("autorf")
    cfg.render.grid = 4
    n = int(ckpt["num_instances"]) + 3
    model = ObjectReconstructor(cfg, num_instances=n)
    init_weights(model, cfg, checkpoints["autorf"])
    for name in ("shape_embedding", "texture_embedding"):
        old = getattr(loaded, name).weight.detach()
        new = getattr(model, name).weight.detach()
        assert new.shape[0] == n and torch.allclose(new, old.mean(0, keepdim=True).expand(n, -1), atol=1e-7)
    for k, v in loaded.state_dict().items():
        if "embedding" not in k:
            assert torch.equal(model.state_dict()[k], v), k
    enc = {"shape_code": torch.zeros(2, cfg.decoder.code_dim), "texture_code": torch.zeros(2, cfg.decoder.code_dim)}
    got, want = model.codes(enc), loaded.codes(enc)
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(got, want))

    _, cn = load_checkpoint(checkpoints["codenerf"])
    cfg = tiny("codenerf")
    cfg.render.grid = 4
    model = ObjectReconstructor(cfg, num_instances=int(cn["num_instances"]) + 1)
    with pytest.raises(ValueError, match=r"trained on \d+ instances, this table has \d+.*codes: embedding"):
        init_weights(model, cfg, checkpoints["codenerf"])
