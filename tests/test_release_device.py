"""The release protocol off the CPU: device hygiene of its loop, ``--device`` and ``--precision``.

No GPU is needed. The loop runs on the ``meta`` device (tensors with shapes and no data): any
stray CPU tensor meeting a meta one raises, and so does any read back to the host (``.item()``,
``.tolist()``, ``.numpy()``, ``.cpu()``, a python ``bool`` of a tensor). On top of that a
``TorchDispatchMode`` records every operator of the loop with a CPU tensor among its inputs or
outputs, so a CPU tensor that never meets a device tensor is caught too. What holds on ``meta``
holds on ``cuda``: the pipeline's device path is the same for every device but the CPU.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten

from supnerf_bench.cli import main as cli_main
from supnerf_bench.models.release import (
    ReleaseInputs,
    ReleaseProtocolConfig,
    load_release_checkpoint,
    pipeline,
    run_release_protocol,
)
from supnerf_bench.models.release.pipeline import near_far, stratified_depths, stratified_depths_batched
from supnerf_bench.protocols.release import release_metrics
from tests.release_support import release_checkpoint, release_dir


class HostTraffic(TorchDispatchMode):
    """Records the operators that touch a CPU tensor of more than 0 dimensions, and every host read
    (``_local_scalar_dense``: ``.item()``, ``float()``, ``bool()``) of a non-CPU tensor.

    0-dim CPU tensors are allowed: they are torch's own scalars (e.g. AdamW's step counters, which
    live on the CPU by design when ``capturable`` is off), never copied to or from the device.
    """

    def __init__(self) -> None:
        super().__init__()
        self.cpu_ops: list[str] = []
        self.host_reads: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = str(func)
        inputs = [t for t in tree_flatten((args, kwargs))[0] if isinstance(t, torch.Tensor)]
        if "_local_scalar_dense" in name and any(t.device.type != "cpu" for t in inputs):
            self.host_reads.append(name)  # recorded before the call: on meta the read itself raises
        out = func(*args, **kwargs)
        tensors = inputs + [t for t in tree_flatten(out)[0] if isinstance(t, torch.Tensor)]
        if any(t.device.type == "cpu" and t.dim() > 0 for t in tensors):
            self.cpu_ops.append(name)
        return out


def _inputs(ref, n: int) -> ReleaseInputs:
    """``n`` objects from the reference sample (host tensors, as the benchmark stage builds them)."""
    img = torch.from_numpy(ref["in_image"])
    mask = torch.from_numpy(ref["in_mask_occ"])
    box = ref["in_box2d"].astype(np.int64)
    boxes = np.stack([box + np.array([3 * b, -2 * b, 3 * b, -2 * b]) for b in range(n)])
    return ReleaseInputs(
        [img * (1 - 0.1 * b) for b in range(n)],
        [mask] * n,
        [ref["in_depth_map"]] * n,
        torch.from_numpy(ref["in_K"])[None].repeat(n, 1, 1),
        boxes,
        torch.from_numpy(ref["in_wlh"])[None].repeat(n, 1),
        torch.from_numpy(ref["in_obj_pose_gt"])[None].repeat(n, 1, 1),
        None,
    )


@pytest.mark.parametrize("arch", ["supnerf", "autorfmix"])
def test_the_loop_never_reads_back_nor_touches_a_cpu_tensor(arch, monkeypatch):
    """B = 2 objects, 6 loop iterations (SUP-NeRF: 3 on the refiner's poses, then AdamW steps), two
    of them recorded, on the meta device: no host read and no CPU operator inside the loop."""
    ref = np.load(release_dir() / f"reference_{arch}.npz")
    ck = load_release_checkpoint(release_checkpoint(arch), arch=arch, device="meta")
    assert all(p.device.type == "meta" for p in ck.model.parameters()) and ck.mean_shape.device.type == "meta"
    cfg = ReleaseProtocolConfig.paper(arch, num_iters=6, render_im_sz=4, render_chunk=1)
    traffic = HostTraffic()
    loop = pipeline._loop

    def watched_loop(*args, **kwargs):
        with traffic:
            return loop(*args, **kwargs)

    monkeypatch.setattr(pipeline, "_loop", watched_loop)
    ended: list[int] = []  # the progress hook: called once per loop iteration, adding no host read
    run = run_release_protocol(
        ck.model,
        ck.mean_shape,
        ck.mean_texture,
        _inputs(ref, 2),
        cfg,
        seeds=[3, 4],
        keep_renders={3, 5},
        on_iteration=ended.append,
    )
    assert traffic.host_reads == [] and traffic.cpu_ops == [], (traffic.host_reads, traffic.cpu_ops[:10])
    assert ended == list(range(6))
    # The loop did run: steps taken, renders kept, all of it left on the device.
    assert run.step_iters.tolist() == ([4, 5] if arch == "supnerf" else list(range(6)))
    assert sorted(run.renders) == [3, 5] and run.c2o.shape == (6, 2, 3, 4)
    r = run.renders[5]
    assert r.rgb.device.type == "meta" and r.rgb.shape == (2, 16, 3)
    assert all(d.device.type == "meta" for d in r.lidar_z_depth + r.lidar_ray_depth)
    assert [len(d) for d in r.lidar_ray_depth] == [len(z) for z in run.lidar_z]
    assert run.opt_shape.device.type == run.grad_trans.device.type == "meta"
    # The recorder is not blind: a CPU tensor or a host read inside it is caught.
    with traffic:
        torch.linspace(0.0, 1.0, 4)
        with pytest.raises(RuntimeError, match="item"):
            torch.zeros(2, device="meta").sum().item()
    assert "linspace" in traffic.cpu_ops[0] and "_local_scalar_dense" in traffic.host_reads[0]


def test_device_depths_equal_the_host_arithmetic():
    """The device path of the sample depths (no host read) against the release's host arithmetic,
    on the CPU: 2000 random poses and sizes, equal up to a few float32 ulps (torch's CPU ``linspace``
    builds its vector lanes from a per-chunk base, its CUDA kernel and the device path per element)."""
    g = torch.Generator().manual_seed(0)
    B, n = 2000, 64
    c2o = torch.cat([torch.eye(3).expand(B, 3, 3), (torch.rand(B, 3, 1, generator=g) - 0.5) * 80], dim=-1)
    diag = torch.rand(B, generator=g) * 6 + 1
    u = torch.rand(B, n, generator=g)
    host = torch.stack([stratified_depths(*near_far(c2o[b], float(diag[b])), u[b]) for b in range(B)])
    dev = stratified_depths_batched(c2o, diag, u)
    assert dev.dtype == torch.float32 and dev.shape == (B, n)
    assert (dev == host).float().mean() > 0.95
    assert ((dev - host).abs() <= 4 * torch.finfo(torch.float32).eps * host.abs()).all()
    # Not vacuous: another jitter moves the depths far beyond that.
    assert not torch.allclose(stratified_depths_batched(c2o, diag, u.flip(-1)), host, rtol=1e-4)


def test_bfloat16_decoder_on_the_cpu_is_close_to_float32_and_not_equal():
    """--precision bfloat16 autocasts the decoder only: the encoder and start pose are the same,
    the renders differ by bfloat16 rounding (a few 1e-3 in colour), and float32 stays exact."""
    arch = "autorfmix"
    ref = np.load(release_dir() / f"reference_{arch}.npz")
    ck = load_release_checkpoint(release_checkpoint(arch), arch=arch)
    cfg = ReleaseProtocolConfig.paper(arch, num_iters=2, render_im_sz=4)
    objs = dataclasses.replace(_inputs(ref, 1), pose_init=torch.from_numpy(ref["in_obj_pose_init"])[None])
    runs = {
        p: run_release_protocol(ck.model, ck.mean_shape, ck.mean_texture, objs, cfg, seeds=[1], precision=p)
        for p in ("float32", "bfloat16")
    }
    f32, bf16 = runs["float32"], runs["bfloat16"]
    assert torch.equal(f32.enc.shape, bf16.enc.shape) and torch.equal(f32.c2o[0], bf16.c2o[0])
    rgb32, rgb16 = f32.renders[0].rgb, bf16.renders[0].rgb
    assert rgb16.dtype == torch.float32 and not torch.equal(rgb32, rgb16)
    assert (rgb32 - rgb16).abs().max() < 0.05
    m32, m16 = release_metrics(f32), release_metrics(bf16)
    assert abs(m32.psnr[0, 0] - m16.psnr[0, 0]) < 1.0
    with pytest.raises(ValueError, match="tf32: TensorFloat-32 is a CUDA matmul mode"):
        run_release_protocol(ck.model, ck.mean_shape, ck.mean_texture, objs, cfg, precision="tf32")
    with pytest.raises(ValueError, match="precision 'half'"):
        run_release_protocol(ck.model, ck.mean_shape, ck.mean_texture, objs, cfg, precision="half")


def _run(nuscenes_table, ckpt, out, *extra):
    return cli_main(
        ["run", "--method", "autorf", "--data", str(nuscenes_table), "--checkpoint", str(ckpt), "--out", str(out)]
        + ["--quiet", "--limit", "1", "--iters", "0", *extra]
    )


def test_device_and_precision_refused_by_name(nuscenes_table, tmp_path, capsys):
    ckpt = release_checkpoint("autorfmix")
    out = tmp_path / "run"
    cases = [
        (["--device", "meta"], "--device 'meta': cpu, cuda or cuda:N"),
        (["--device", "gpu0"], "--device 'gpu0': cpu, cuda or cuda:N"),
        (["--precision", "tf32"], "--precision tf32: TensorFloat-32 is a CUDA matmul mode (got --device cpu)"),
    ]
    if not torch.cuda.is_available():
        cases.append((["--device", "cuda"], "--device cuda: no CUDA GPU is available on this machine"))
        cases.append((["--device", "cuda:1"], "--device cuda:1: no CUDA GPU is available on this machine"))
    for extra, expect in cases:
        code = _run(nuscenes_table, ckpt, out, *extra)
        err = capsys.readouterr().err.strip()
        assert code == 2, (extra, err)
        assert len(err.splitlines()) == 1 and expect in err, (extra, err)
        assert not out.exists()


def test_the_resolved_precision_is_in_the_fingerprint(nuscenes_table):
    """The settings carry the precision the run resolved (derived from the option's declaration): no
    precision and float32 are the same run; bfloat16 differs in that key only."""
    from supnerf_bench.fileio import read_checkpoint
    from supnerf_bench.protocols.release import ReleaseProtocol
    from supnerf_bench.run.config import RunConfig

    ckpt = release_checkpoint("autorfmix")
    protocol = ReleaseProtocol()
    settings = {}
    for precision in (None, "float32", "bfloat16"):
        cfg = RunConfig.from_flat(
            method="autorf", data=str(nuscenes_table), checkpoint=str(ckpt), iters=0, precision=precision
        )
        cfg.refuse_options_not_of(protocol.name)
        predictor = protocol.load(cfg, read_checkpoint(ckpt))
        settings[precision] = cfg.settings(
            protocol.name, {"checkpoint_sha256": "x", "data_manifest": []}, predictor.resolved()
        )
    assert settings["float32"] == settings[None] and settings[None]["precision"] == "float32"
    assert settings["bfloat16"] == {**settings[None], "precision": "bfloat16"}
    assert settings[None]["format_version"] == 2 and settings[None]["protocol"] == "release"
