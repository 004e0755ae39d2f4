"""One network for every method: encoder, optional pose refiner, NeRF decoder."""

from __future__ import annotations

import torch
from torch import nn

from supnerf_bench.models.decoder import CodeNeRFDecoder, normalise_points
from supnerf_bench.models.encoder import ImageEncoder
from supnerf_bench.models.methods import MethodConfig
from supnerf_bench.models.pose_heads import DirectPoseHead, pnp_from_corners
from supnerf_bench.models.pose_ops import project_box_corners
from supnerf_bench.models.refiner import PoseRefiner
from supnerf_bench.models.rendering import (
    camera_rays,
    rays_to_object,
    sphere_near_far,
    stratified_samples,
    volume_render,
)


class ObjectReconstructor(nn.Module):
    """Encoder + (refiner) + decoder of a method.

    ``num_instances`` sizes the per-instance training codes: the decoder is trained on
    the mean of an instance's embedding and the encoder's code (SPEC 5); at test time the
    mean embedding stands in for the instance's.
    """

    def __init__(self, cfg: MethodConfig, num_instances: int = 1) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = ImageEncoder(cfg.encoder)
        self.decoder = CodeNeRFDecoder(cfg.decoder)
        if cfg.pose_module not in ("refiner", "direct", "pnp", "none"):
            raise ValueError(f"unknown pose module {cfg.pose_module!r}: refiner, direct, pnp or none")
        self.refiner = PoseRefiner(cfg.refiner) if cfg.pose_module == "refiner" else None
        self.direct_pose = (DirectPoseHead(cfg.encoder.code_dim, cfg.refiner.hidden)
                            if cfg.pose_module == "direct" else None)
        c = cfg.decoder.code_dim
        self.shape_embedding = nn.Embedding(max(num_instances, 1), c)
        self.texture_embedding = nn.Embedding(max(num_instances, 1), c)
        nn.init.normal_(self.shape_embedding.weight, std=0.01)
        nn.init.normal_(self.texture_embedding.weight, std=0.01)

    def codes(self, enc: dict, instance: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``shape [B, C]`` and ``texture [B, C]`` codes: with instances (training) or the mean embedding."""
        if instance is not None:
            s_emb, t_emb = self.shape_embedding(instance), self.texture_embedding(instance)
        else:
            s_emb = self.shape_embedding.weight.mean(0, keepdim=True)
            t_emb = self.texture_embedding.weight.mean(0, keepdim=True)
        return 0.5 * (enc["shape_code"] + s_emb), 0.5 * (enc["texture_code"] + t_emb)

    def refine(self, enc: dict, R0: torch.Tensor, T0: torch.Tensor, K: torch.Tensor, roi: torch.Tensor,
               wlh: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Pose estimates ``[(R, T, corners_uv), ...]`` of the pose module; empty for AutoRF.

        ``refiner``: one entry per iteration from ``(R0, T0)``; ``direct``: one regression;
        ``pnp``: PnP on the encoder's corner head (not differentiable, used at test time).
        """
        if self.refiner is not None:
            return self.refiner(enc["pose_code"], R0, T0, K, roi, wlh)
        if self.direct_pose is not None:
            return self.direct_pose(enc["pose_code"], K, roi, wlh)
        if self.cfg.pose_module == "pnp" and not self.training:
            R, T = pnp_from_corners(enc["corners"], roi, K, wlh)
            return [(R, T, project_box_corners(wlh, R, T, K))]
        return []

    def render_rays(
        self,
        shape: torch.Tensor,
        texture: torch.Tensor,
        R_o2c: torch.Tensor,
        T_o2c: torch.Tensor,
        K: torch.Tensor,
        uv: torch.Tensor,
        wlh: torch.Tensor,
        generator: torch.Generator | None = None,
        perturb: bool = False,
    ) -> dict:
        """Render pixels ``uv [B, N, 2]`` of objects at pose ``(R_o2c [B,3,3], T_o2c [B,3])``.

        Samples lie between the near and far points of the sphere of the box diagonal
        (the paper's protocol); rays that miss it render background.
        """
        cfg = self.cfg.render
        d_cam = camera_rays(uv, K)  # [B, N, 3], z = 1
        o_obj, d_obj = rays_to_object(d_cam, R_o2c, T_o2c)
        radius = 0.5 * torch.linalg.norm(wlh, dim=-1)
        near, far, hit = sphere_near_far(o_obj, d_obj, radius)
        t = stratified_samples(near, far, cfg.samples, generator, perturb)  # [B, N, S]
        o = o_obj.expand_as(d_obj) if o_obj.shape[1] == 1 else o_obj
        pts = o[:, :, None, :] + t[..., None] * d_obj[:, :, None, :]  # [B, N, S, 3]
        b, n, s, _ = pts.shape
        x = normalise_points(pts.reshape(b, n * s, 3), wlh)
        view = torch.nn.functional.normalize(d_obj, dim=-1)[:, :, None, :].expand(b, n, s, 3).reshape(b, n * s, 3)
        sigma, rgb = self.decoder(x, view, shape, texture)
        sigma = sigma.reshape(b, n, s) * hit[..., None]
        out = volume_render(sigma, rgb.reshape(b, n, s, 3), t, torch.linalg.norm(d_cam, dim=-1),
                            torch.full((3,), cfg.background, dtype=sigma.dtype, device=sigma.device))
        return out
