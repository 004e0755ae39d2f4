"""The toolkit protocol: checkpoints of ``supbench train`` run as the paper's text describes (SPEC 5).

FF (encoder codes and, with a refiner, its iterations from the start pose), then test-time
optimisation of codes and pose (:mod:`~supnerf_bench.protocols.test_time`), with the controlled
variants of the claims experiments (:mod:`~supnerf_bench.protocols.variants`). Its predictor renders
the ROI grid (the PSNR pixels, kept for the report's pages) and the depth at the lidar points at each
recorded iteration; the evaluator scores them.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from supnerf_bench.evaluation.estimates import BatchEstimates, CrossViewEstimate, IterationEstimate
from supnerf_bench.evaluation.starts import StartPose
from supnerf_bench.fileio import CheckpointFile
from supnerf_bench.hardware import precision_warning, resolve_precision
from supnerf_bench.protocols.base import (
    Predictor,
    Progress,
    Protocol,
    load_run_table,
    resolve_init,
    resolve_iterations,
)


def apply_test_time_options(model: Any, cfg: Any) -> None:
    """The toolkit options of ``cfg`` set on a loaded model: sampling, precision, and the test-time
    ablations (PnP on the trained corner head instead of the refiner, other refiner iterations)."""
    c, t, v = cfg.common, cfg.toolkit, cfg.variants
    mcfg = model.cfg
    if t.sampling is not None:
        mcfg.render.sampling = t.sampling
    if t.min_weight is not None:
        mcfg.render.min_weight = float(t.min_weight)
    # auto: bfloat16 only where the hardware multiplies it natively (supnerf_bench.hardware).
    mcfg.render.precision = resolve_precision(t.precision, c.device, default=mcfg.render.precision)
    model.set_decoder_precision(mcfg.render.precision)
    if t.pose_module == "pnp":
        if model.encoder.corner_head is None:
            raise ValueError(f"{c.checkpoint}: --pose-module pnp needs a model with a corner head")
        model.refiner, model.direct_pose, mcfg.pose_module = None, None, "pnp"
    elif t.pose_module not in (None, mcfg.pose_module):
        raise ValueError(f"--pose-module {t.pose_module!r} at test time: only 'pnp' can replace a trained module")
    if t.refiner_iterations is not None:
        if model.refiner is None:
            raise ValueError("--refiner-iterations needs a model with a refiner")
        model.refiner.config.iterations = t.refiner_iterations
    if model.refiner is not None:
        model.refiner.rotation_update = v.refiner_rotation_update


# The starts the toolkit protocol runs: the common ones and a separately trained pose network's.
TOOLKIT_STARTS = ("random", "gt", "detections", "pose-network")


class PoseNetwork:
    """A pose network (a toolkit checkpoint with a pose module: PNet, or a SUP-NeRF model) that gives
    each object its start: its FF pose from the object's random start (``--init pose-network``)."""

    def __init__(self, model: Any, path: Path, sha256: str) -> None:
        self.model, self.path, self.sha256 = model, path, sha256

    @classmethod
    def load(cls, cfg: Any) -> PoseNetwork:
        """The pose network of ``cfg`` (``--pose-network``, or the demo one), read as ``--checkpoint`` is."""
        from supnerf_bench.fileio import read_checkpoint
        from supnerf_bench.models.registry import CARD_DIR, DEMO_POSE_NETWORK
        from supnerf_bench.models.train import load_checkpoint

        c = cfg.common
        path = Path(c.pose_network) if c.pose_network else CARD_DIR / DEMO_POSE_NETWORK
        if not path.is_file():
            raise FileNotFoundError(
                f"--pose-network {path}: no such file (train one with supbench train --method pnet)"
            )
        loaded = read_checkpoint(path, trust=c.trust_checkpoint)
        model, _ = load_checkpoint(path, c.device, trust=c.trust_checkpoint, loaded=loaded)
        if model.refiner is None and model.direct_pose is None:
            raise ValueError(
                f"--pose-network {path}: a {model.cfg.name!r} model has no pose module (refiner or direct) to start"
            )
        return cls(model.eval(), path, loaded.sha256)

    @torch.no_grad()
    def start(self, table: Any, batch: Any, R0: torch.Tensor, T0: torch.Tensor, encoder_bn: str) -> tuple:
        """``R [B, 3, 3]``, ``T [B, 3]``: the network's FF pose of ``batch``'s objects from ``(R0, T0)``."""
        from supnerf_bench.protocols.test_time import encode

        size = self.model.cfg.encoder.input_size
        image = batch.image
        if size != table.input_size:  # its own input size: the same crop, resized as the table resizes it
            image = torch.from_numpy(np.stack([table.encoder_input(int(i), size) for i in batch.index]))
            image = image.to(batch.K.device)
        enc = encode(self.model, image, encoder_bn)
        R, T, _ = self.model.refine(enc, R0, T0, batch.K, batch.roi, batch.wlh)[-1]
        return R, T


class ToolkitPredictor(Predictor):
    """A toolkit model on an object table (see the module docstring)."""

    # Every object of a demo-sized run, so that the report's per-object page and its quantile grid see
    # the failures too; capped so that a run over a whole val list does not write 10,000 images.
    rendered_objects = 200
    conventions: ClassVar[dict[str, str]] = {
        "iteration": "AdamW steps of test-time optimisation after FF (0: FF)",
        "metrics": "toolkit (SPEC 6): PSNR of the per-channel mean squared error over the target pixels; DE of "
        "rendered z-depth (or ray distance with --depth-metric ray) against lidar z-depth",
        "reported": "metric_convention toolkit: reported_iteration, reported_psnr and reported_depth_error_sum "
        "are iteration, psnr and depth_error_sum",
    }

    def __init__(self, cfg: Any, checkpoint: CheckpointFile) -> None:
        from supnerf_bench.models.train import load_checkpoint
        from supnerf_bench.protocols.variants import scale_intrinsics

        c, t, v = cfg.common, cfg.toolkit, cfg.variants
        if t.precision == "tf32":  # before the model is built
            raise ValueError(
                "--precision tf32: a mode of the release protocol on CUDA; the toolkit protocol runs float32 or "
                "bfloat16"
            )
        from supnerf_bench.models.registry import START_OF, network_of

        model, ckpt = load_checkpoint(c.checkpoint, c.device, trust=c.trust_checkpoint, loaded=checkpoint)
        # autorf, autorf-fcos and autorf-pnet are one network: they differ only in the initial pose.
        if network_of(ckpt["method"]) != network_of(c.method):
            raise ValueError(f"{c.checkpoint} holds a {ckpt['method']!r} model, not {c.method!r}")
        if not model.cfg.nerf:
            raise ValueError(
                f"{c.checkpoint}: a pose network alone ({ckpt['method']}, nerf: false) renders nothing; it gives "
                "another method its start: --method autorf-pnet or codenerf-pnet with --pose-network "
                f"{c.checkpoint}"
            )
        model.cfg.init = START_OF.get(c.method, model.cfg.init)
        model.eval()
        apply_test_time_options(model, cfg)
        self.warning = precision_warning(model.cfg.render.precision, c.device)
        self.iters, self.record = resolve_iterations(cfg, model.cfg.test_time.iters, model.cfg.test_time.record)
        self.init, self.detections = resolve_init(cfg, model.cfg.init, TOOLKIT_STARTS)
        v.check(self.init, t.freeze_pose, model.refiner is not None)
        self.table = load_run_table(cfg, model.cfg.encoder.input_size)
        self.pose_network = PoseNetwork.load(cfg) if self.init == "pose-network" else None
        if v.intrinsics_scale is not None:
            scale_intrinsics(self.table, v.intrinsics_scale)
        self.cfg, self.model, self.checkpoint = cfg, model, ckpt
        self.method, self.seed, self.device = c.method, c.seed, c.device

    def describe(self, objects: int, done: int, cfg: Any) -> str:
        c, r = cfg.common, self.model.cfg.render
        return (
            f"run {c.method} on {objects} objects of {c.data} ({done} already done), FF + {self.iters} iterations, "
            f"init {self.init}, device {c.device}, sampling {r.sampling} (min_weight {r.min_weight}, "
            f"{r.precision}), engine {c.engine}"
        )

    def resolved(self) -> dict:
        mcfg = self.model.cfg
        net = self.pose_network
        return {
            **super().resolved(),
            **({"pose_network_sha256": net.sha256} if net is not None else {}),
            "pose_module": mcfg.pose_module,
            "refiner_iterations": self.model.refiner.config.iterations if self.model.refiner else None,
            "sampling": mcfg.render.sampling,
            "min_weight": mcfg.render.min_weight,
            "precision": mcfg.render.precision,
        }

    def model_card(self) -> dict:
        from supnerf_bench.models.registry import checkpoint_parameter_count

        ckpt = self.checkpoint or {}
        state = ckpt.get("model")
        return {
            "method": ckpt.get("method"),
            "config_sections": ckpt.get("config_sections"),
            "parameters": checkpoint_parameter_count(state) if isinstance(state, dict) else None,
        }

    def render_grid(self) -> int:
        return self.model.cfg.render.grid

    def start_poses(self, batch: Any, ids: list[str], starts: list[StartPose]) -> tuple[torch.Tensor, torch.Tensor]:
        """``R0 [B, 3, 3]``, ``T0 [B, 3]``: each object's start (its random one where ``starts`` gives none),
        perturbed as the variants say (only with ``--init gt``)."""
        from supnerf_bench.protocols.test_time import random_initial_poses
        from supnerf_bench.protocols.variants import perturbed_initial_poses

        R0, T0 = random_initial_poses(batch, ids, self.seed)
        if self.pose_network is not None:
            R0, T0 = self.pose_network.start(self.table, batch, R0, T0, self.cfg.variants.encoder_bn)
        for b, start in enumerate(starts):
            if start.R is not None:
                R0[b] = torch.as_tensor(start.R, dtype=R0.dtype)
                T0[b] = torch.as_tensor(start.T, dtype=T0.dtype)
        v = self.cfg.variants
        if v.perturbs_init:  # only with --init gt (TestTimeVariants.check)
            R0, T0 = perturbed_initial_poses(R0, T0, ids, self.seed, v)
        return R0, T0

    def predict(self, indices: list[int], starts: list[StartPose], progress: Progress | None = None) -> BatchEstimates:
        from supnerf_bench.protocols.test_time import feed_forward, grid_targets, optimise
        from supnerf_bench.protocols.variants import native_roi_scale

        model, table, v = self.model, self.table, self.cfg.variants
        batch = table.batch(indices).to(self.device)
        t0 = time.perf_counter()
        R0, T0 = self.start_poses(batch, [table.rows[i]["object_id"] for i in indices], starts)
        code_scale = native_roi_scale(table, indices, batch.roi) if v.box_code == "pixels" else None
        ff = feed_forward(model, batch, R0, T0, encoder_bn=v.encoder_bn, code_scale=code_scale)
        targets = grid_targets(model, table, batch)
        lidar = LidarPoints.of(table, batch, targets[0])
        recorded: list[IterationEstimate] = []

        def on_record(k: int, state: Any) -> None:
            recorded.append(self.estimate(k, state, batch, targets, lidar, time.perf_counter() - t0))
            if progress is not None and self.iters:
                progress(k / self.iters)

        optimise(
            model,
            table,
            batch,
            ff,
            self.iters,
            self.record,
            on_record,
            optimise_pose=not self.cfg.toolkit.freeze_pose,
            pose_frame=v.pose_frame,
            pose_translation=v.pose_translation,
        )
        return BatchEstimates(sorted(recorded, key=lambda e: e.iteration), list(starts))

    @torch.no_grad()
    def estimate(self, k: int, state: Any, batch: Any, targets: tuple, lidar: LidarPoints, secs: float):
        """The :class:`IterationEstimate` of ``state`` (iteration ``k``): the ROI grid render (the PSNR
        pixels, kept as the saved render) and the depth at the lidar points."""
        uv, rgb, _, fg = targets
        model = self.model
        out = model.render_rays(state.shape, state.texture, state.R, state.T, batch.K, uv, batch.wlh)
        depth = model.render_rays(state.shape, state.texture, state.R, state.T, batch.K, lidar.uv, batch.wlh)["depth"]
        if self.cfg.variants.depth_metric == "ray":
            from supnerf_bench.models.rendering import camera_rays

            # The renderer's depth is z-depth (rays with z = 1): ray distance = z * |K^-1 [u, v, 1]|.
            depth = depth * torch.linalg.norm(camera_rays(lidar.uv, batch.K), dim=-1)
        return IterationEstimate(
            iteration=k,
            seconds=secs,
            R_o2c=state.R,
            T_o2c=state.T,
            shape_code=state.shape,
            texture_code=state.texture,
            rgb=out["rgb"],
            rgb_target=rgb,
            foreground=fg,
            lidar_depth=[depth[b, :n] for b, n in enumerate(lidar.counts)],
            lidar_z=lidar.z,
            grid_rgb=out["rgb"].cpu().numpy(),
            grid_depth=out["depth"].cpu().numpy(),
        )

    def cross_view(self, results: Any) -> Iterator[tuple[CrossViewEstimate, list[dict]]]:
        """Each view's codes rendered into every other view of its instance at that view's true pose."""
        from supnerf_bench.protocols.test_time import ObjectState, grid_targets

        table, model = self.table, self.model
        index_of = {r["object_id"]: i for i, r in enumerate(table.rows)}
        for (inst, k), g in results.groupby(["instance_id", "iteration"]):
            if len(g) < 2:
                continue
            ids = list(g.object_id)
            batch = table.batch([index_of[o] for o in ids]).to(self.device)
            tgt = grid_targets(model, table, batch)
            lidar = LidarPoints.of(table, batch, tgt[0])
            codes = [
                torch.tensor(np.stack(g[col].to_numpy()), dtype=batch.K.dtype, device=batch.K.device)
                for col in ("shape_code", "texture_code")
            ]
            rows = [table.rows[index_of[o]] for o in ids]
            for s, src in enumerate(ids):
                shape, texture = (c[s : s + 1].expand_as(c) for c in codes)
                state = ObjectState(shape, texture, batch.R_o2c, batch.T_o2c)
                est = self.estimate(int(k), state, batch, tgt, lidar, 0.0)
                keep = [t for t in range(len(ids)) if t != s]
                yield (
                    CrossViewEstimate(str(inst), int(k), src, [ids[t] for t in keep], _subset(est, keep)),
                    [rows[t] for t in keep],
                )


def _subset(est: IterationEstimate, keep: list[int]) -> IterationEstimate:
    """The objects ``keep`` of an estimate (the cross-view targets)."""
    idx = torch.as_tensor(keep, device=est.R_o2c.device)
    return IterationEstimate(
        iteration=est.iteration,
        seconds=0.0,
        R_o2c=est.R_o2c[idx],
        T_o2c=est.T_o2c[idx],
        shape_code=est.shape_code[idx],
        texture_code=est.texture_code[idx],
        rgb=est.rgb[idx],
        rgb_target=est.rgb_target[idx],
        foreground=est.foreground[idx],
        lidar_depth=[est.lidar_depth[t] for t in keep],
        lidar_z=[est.lidar_z[t] for t in keep],
    )


class LidarPoints:
    """The lidar points of a batch's objects: ``uv [B, P, 2]`` pixels (padded), ``z`` per object
    ``[P_b]`` z-depths (metres), ``counts`` per object."""

    def __init__(self, uv: torch.Tensor, z: list[np.ndarray], counts: list[int]) -> None:
        self.uv, self.z, self.counts = uv, z, counts

    @classmethod
    def of(cls, table: Any, batch: Any, grid_uv: torch.Tensor) -> LidarPoints:
        """The points of ``batch``'s rows; an object without any renders at a pixel of its ROI grid
        ``grid_uv [B, G*G, 2]`` (padding whose depth is never read)."""
        pts = [np.asarray(table.rows[int(i)]["lidar_uvz"], dtype=np.float32).reshape(-1, 3) for i in batch.index]
        p = max(1, max(len(x) for x in pts))
        uv = np.zeros((len(pts), p, 2), dtype=np.float32)
        for b, x in enumerate(pts):
            uv[b, : len(x)] = x[:, :2]
            if len(x) == 0:
                uv[b] = grid_uv[b, 0].cpu().numpy()
        return cls(torch.from_numpy(uv).to(batch.K), [x[:, 2].astype(np.float64) for x in pts], [len(x) for x in pts])


class ToolkitProtocol(Protocol):
    """The paper's text with the toolkit's corrected metrics, for checkpoints of ``supbench train``."""

    name = "toolkit"

    def recognises(self, checkpoint: CheckpointFile) -> bool:
        from supnerf_bench.models.release import is_release_checkpoint

        return not is_release_checkpoint(checkpoint.content)

    def load(self, cfg: Any, checkpoint: CheckpointFile) -> ToolkitPredictor:
        return ToolkitPredictor(cfg, checkpoint)

    def load_model(self, path: Path, trust: bool = False, loaded: CheckpointFile | None = None) -> Any:
        from supnerf_bench.models.train import load_checkpoint

        model, _ = load_checkpoint(path, "cpu", trust=trust, loaded=loaded)
        return model.eval()

    def field(self, model: Any, shape_code: np.ndarray, texture_code: np.ndarray, wlh: np.ndarray, sampling: str):
        from supnerf_bench.protocols.toolkit_fields import toolkit_field

        return toolkit_field(model, shape_code, texture_code, wlh, sampling)

    def render_views(self, model: Any, codes: tuple[np.ndarray, np.ndarray], wlh: np.ndarray, cameras: tuple, **kw):
        from supnerf_bench.protocols.toolkit_fields import render_toolkit_views

        R, T, K, size = cameras
        return render_toolkit_views(model, *codes, wlh, R, T, K, size, kw.get("sampling", "sphere"))
