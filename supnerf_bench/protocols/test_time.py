"""Feed-forward inference and batched test-time optimisation (SPEC 5, test time).

A batch holds ``B`` objects, each with its own codes and pose. The loss is the *sum*
of the per-object losses and Adam's update is elementwise, so every object follows
exactly the trajectory it would follow alone: results do not depend on the batch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from supnerf_bench.evaluation.seeds import object_seed
from supnerf_bench.models.data import ObjectBatch, ObjectTable
from supnerf_bench.models.model import ObjectReconstructor
from supnerf_bench.models.pose_ops import (
    axis_angle_to_matrix,
    backproject,
    c2o_to_o2c,
    o2c_to_c2o,
    project_points_torch,
    roi_scale,
    sample_initial_pose,
)
from supnerf_bench.models.rendering import roi_pixel_grid


@dataclass
class ObjectState:
    """Per-object variables at one iteration: codes ``[B, C]`` and pose ``R [B,3,3]``, ``T [B,3]``."""

    shape: torch.Tensor
    texture: torch.Tensor
    R: torch.Tensor
    T: torch.Tensor


def random_initial_poses(batch: ObjectBatch, object_ids: list[str], seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The SPEC 5 random initial pose (test-time: no pitch or roll), drawn per object."""
    Rs, Ts = [], []
    for b, oid in enumerate(object_ids):
        g = torch.Generator().manual_seed(object_seed(seed, oid, "seed-sequence"))
        R, T = sample_initial_pose(batch.roi[b : b + 1].cpu(), batch.K[b : b + 1].cpu(), g, train=False)
        Rs.append(R)
        Ts.append(T)
    return torch.cat(Rs).to(batch.K), torch.cat(Ts).to(batch.K)


def encode(model: ObjectReconstructor, image: torch.Tensor, encoder_bn: str = "running") -> dict:
    """The encoder's outputs for ``image [B, 4, S, S]``.

    ``encoder_bn="per-image"``: BatchNorm normalises with the statistics of each image alone, as the
    authors' release does at test time (it never calls ``.eval()``): each object is encoded as a
    batch of one with the BatchNorm layers in training mode, and their running statistics, which
    that updates, are restored afterwards so the model is left as it was. A method without an
    encoder (CodeNeRF) gets ``{}``.
    """
    if model.encoder is None:
        return {}
    if encoder_bn == "running":
        return model.encoder(image)
    if encoder_bn != "per-image":
        raise ValueError(f"encoder_bn {encoder_bn!r}: running or per-image")
    bns = [m for m in model.encoder.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    saved = [{k: v.clone() for k, v in m.state_dict().items()} for m in bns]
    modes = [m.training for m in bns]
    try:
        for m in bns:
            m.train()
        outs = [model.encoder(image[b : b + 1]) for b in range(image.shape[0])]
    finally:
        for m, state, mode in zip(bns, saved, modes):
            m.load_state_dict(state)
            m.train(mode)
    return {k: None if outs[0][k] is None else torch.cat([o[k] for o in outs]) for k in outs[0]}


@torch.no_grad()
def feed_forward(
    model: ObjectReconstructor,
    batch: ObjectBatch,
    R0: torch.Tensor,
    T0: torch.Tensor,
    encoder_bn: str = "running",
    code_scale: torch.Tensor | None = None,
) -> ObjectState:
    """FF: encoder codes (with the mean training code) and, with a refiner, its iterations from ``(R0, T0)``.

    ``encoder_bn``: see :func:`encode`; ``code_scale [B]``: the refiner's box-code unit (default the ROI size).
    """
    enc = encode(model, batch.image, encoder_bn)
    b = batch.image.shape[0]
    # A pose network alone (nerf: false) has no codes: [B, 0].
    shape, texture = model.codes(enc, batch_size=b) if model.cfg.nerf else (batch.image.new_zeros(b, 0),) * 2
    R, T = R0, T0
    steps = model.refine(enc, R0, T0, batch.K, batch.roi, batch.wlh, code_scale=code_scale)
    if steps:
        R, T, _ = steps[-1]
    return ObjectState(shape=shape, texture=texture, R=R, T=T)


def grid_targets(model: ObjectReconstructor, table: ObjectTable, batch: ObjectBatch):
    """The ROI grid ``uv [B, G*G, 2]`` and its observed colour, occupancy label and foreground."""
    cfg = model.cfg.render
    uv = roi_pixel_grid(batch.roi.cpu(), cfg.grid, cfg.margin)
    rgb, occ, fg = table.pixel_targets(batch.index.tolist(), uv, cfg.background)
    dev = batch.K.device
    return uv.to(dev), rgb.to(dev), occ.to(dev), fg.to(dev)


def per_object_loss(
    out: dict, rgb: torch.Tensor, occ: torch.Tensor, fg: torch.Tensor, w_occ: float, n: torch.Tensor | None = None
) -> torch.Tensor:
    """``[B]`` RGB (foreground and background, not unknown) + ``w_occ`` occupancy loss.

    ``n [B]``: the number of known rays the means divide by (default: those given); the losses of
    chunks of an object's rays, each divided by the object's total, add up to its loss.
    """
    known = (occ != 2).float()
    n = known.sum(-1).clamp(min=1.0) if n is None else n
    l_rgb = (((out["rgb"] - rgb) ** 2).sum(-1) * known).sum(-1) / n
    l_occ = (((out["occupancy"] - fg.float()) ** 2) * known).sum(-1) / n
    return l_rgb + w_occ * l_occ


class PoseParameters:
    """The pose variables of test-time optimisation, all zero-initialised or copied from the FF pose.

    * ``o2c`` (default, the paper's choice): ``R = exp(omega) @ R_ff`` (a rotation in the camera
      frame), ``T`` in metres;
    * ``c2o`` (the paper's appendix, setup (i)): the camera pose in the object frame,
      ``R_c2o = exp(omega) @ R_c2o_ff`` and ``T_c2o`` in metres, turned back into O2C to render;
    * ``translation="relative"`` (O2C only, setup (v)): ``(du, dv, log rho)``; the centre's image
      position moves by ``(du, dv)`` ROI sizes and its depth is ``Z_ff * exp(log rho)``,
      ``T = K^-1 [u Z, v Z, Z]``: the same step size at every distance.

    With every variable at its initial value, :meth:`pose` returns the FF pose (up to rounding).
    """

    def __init__(
        self,
        R_ff: torch.Tensor,
        T_ff: torch.Tensor,
        K: torch.Tensor,
        roi: torch.Tensor,
        frame: str = "o2c",
        translation: str = "absolute",
        requires_grad: bool = True,
    ) -> None:
        if frame not in ("o2c", "c2o") or translation not in ("absolute", "relative"):
            raise ValueError(f"pose frame {frame!r} / translation {translation!r}: o2c|c2o, absolute|relative")
        if frame == "c2o" and translation == "relative":
            raise ValueError("relative translation is an O2C parametrisation")
        self.frame, self.translation, self.K = frame, translation, K
        R_ff, T_ff = R_ff.detach(), T_ff.detach()
        self.omega = torch.zeros_like(T_ff, requires_grad=requires_grad)
        if frame == "c2o":
            self.R_base, T_start = o2c_to_c2o(R_ff, T_ff)
        else:
            self.R_base, T_start = R_ff, T_ff
        if translation == "relative":
            self.uv_ff = project_points_torch(T_ff[:, None, :], K)[:, 0]
            self.Z_ff = T_ff[:, 2]
            self.scale = roi_scale(roi)
            self.trans = torch.zeros_like(T_ff, requires_grad=requires_grad)
        else:
            self.trans = T_start.clone().requires_grad_(requires_grad)

    @property
    def params(self) -> list[torch.Tensor]:
        return [self.omega, self.trans]

    def pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The current O2C pose ``R [B, 3, 3]``, ``T [B, 3]`` (differentiable in the variables)."""
        R = axis_angle_to_matrix(self.omega) @ self.R_base
        if self.frame == "c2o":
            return c2o_to_o2c(R, self.trans)
        if self.translation == "relative":
            u = self.uv_ff[:, 0] + self.trans[:, 0] * self.scale
            v = self.uv_ff[:, 1] + self.trans[:, 1] * self.scale
            return R, backproject(u, v, self.Z_ff * torch.exp(self.trans[:, 2]), self.K)
        return R, self.trans


def optimise(
    model: ObjectReconstructor,
    table: ObjectTable,
    batch: ObjectBatch,
    start: ObjectState,
    iters: int,
    record: tuple[int, ...],
    on_record: Callable[[int, ObjectState], None],
    optimise_pose: bool = True,
    max_points: int | None = None,
    pose_frame: str = "o2c",
    pose_translation: str = "absolute",
) -> ObjectState:
    """Optimise codes and the O2C pose for ``iters`` iterations, calling ``on_record(k, state)``
    at every ``k`` in ``record`` (``k = 0`` is the feed-forward state).

    The rotation is ``exp(omega) @ R_ff`` with ``omega [B, 3]`` starting at zero: an update in
    the object-to-camera frame, which the paper's appendix finds to work where C2O fails.

    All ``B`` objects are one tensor each (codes ``[B, C]``, pose ``[B, 3]``) and one render per
    iteration; the summed loss and Adam's elementwise update make each object's trajectory the
    one it follows alone (up to floating-point summation order). ``max_points`` (default
    ``test_time.max_points``; 0: no limit) bounds the samples of one render: the rays are then
    rendered in chunks whose gradients add up to the full one before Adam's step, so memory no
    longer grows with ``B`` and the result is the same. ``pose_frame`` and ``pose_translation``
    choose the pose variables (:class:`PoseParameters`; the claims experiments vary them).
    """
    cfg = model.cfg
    for p in model.parameters():
        p.requires_grad_(False)
    uv, rgb, occ, fg = grid_targets(model, table, batch)
    known = occ != 2
    n_known = known.float().sum(-1).clamp(min=1.0)
    budget = cfg.test_time.max_points if max_points is None else max_points
    n_rays = uv.shape[1]
    step = n_rays if not budget else max(1, min(n_rays, budget // max(1, uv.shape[0] * cfg.render.samples)))
    shape = start.shape.detach().clone().requires_grad_(True)
    texture = start.texture.detach().clone().requires_grad_(True)
    pose = PoseParameters(start.R, start.T, batch.K, batch.roi, pose_frame, pose_translation, optimise_pose)
    groups = [{"params": [shape, texture], "lr": cfg.test_time.lr_code}]
    if optimise_pose:
        groups.append({"params": pose.params, "lr": cfg.test_time.lr_pose})
    opt = torch.optim.Adam(groups)

    def state() -> ObjectState:
        # Copies: Adam updates the leaves in place, and a recorded state must not move with them.
        with torch.no_grad():
            R, T = pose.pose()
        return ObjectState(shape.detach().clone(), texture.detach().clone(), R.detach().clone(), T.detach().clone())

    if 0 in record:
        on_record(0, state())
    for k in range(1, iters + 1):
        opt.zero_grad(set_to_none=True)
        for r0 in range(0, n_rays, step):
            rays = slice(r0, r0 + step)
            R, T = pose.pose()
            # Rays of unknown label carry no loss: the packed samplings leave them out (sphere ignores the mask).
            out = model.render_rays(shape, texture, R, T, batch.K, uv[:, rays], batch.wlh, ray_mask=known[:, rays])
            loss = per_object_loss(out, rgb[:, rays], occ[:, rays], fg[:, rays], cfg.loss.w_occ, n_known).sum()
            loss.backward()
        opt.step()
        if k in record:
            on_record(k, state())
    for p in model.parameters():
        p.requires_grad_(True)
    return state()
