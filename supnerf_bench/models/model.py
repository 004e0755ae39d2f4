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
from supnerf_bench.models.registry import SAMPLING_MODES
from supnerf_bench.models.rendering import (
    box_near_far,
    box_support_window,
    camera_rays,
    compositing_weights,
    rays_to_object,
    samples_in_interval,
    sphere_near_far,
    stratified_samples,
    volume_render,
)

# Segments along each ray for early ray termination in the packed samplings (min_weight > 0).
TERMINATION_SEGMENTS = 4
# bfloat16 matmuls on the CPU (oneDNN) build a kernel per new row count; packed point sets are
# padded to a multiple of this so that the row counts repeat and the kernels are reused.
PACKED_ROW_MULTIPLE = 512


def _padded(x: torch.Tensor, index: torch.Tensor, multiple: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``x [P, D]`` and ``index [P]`` with zero rows appended up to a multiple of ``multiple`` rows."""
    pad = (-x.shape[0]) % multiple
    if pad == 0:
        return x, index
    return torch.cat([x, x.new_zeros(pad, x.shape[1])]), torch.cat([index, index.new_zeros(pad)])


class ObjectReconstructor(nn.Module):
    """Encoder + (refiner) + decoder of a method.

    ``num_instances`` sizes the per-instance training codes: the decoder is trained on
    the mean of an instance's embedding and the encoder's code (SPEC 5); at test time the
    mean embedding stands in for the instance's. With ``codes: embedding`` (CodeNeRF) the
    embedding alone is the code, and without a pose module there is no encoder at all
    (``encoder`` is None); with ``nerf: false`` (a pose network alone) there is no decoder and
    no embedding (``decoder`` is None).
    """

    def __init__(self, cfg: MethodConfig, num_instances: int = 1) -> None:
        super().__init__()
        self.cfg = cfg
        if cfg.pose_module not in ("refiner", "direct", "pnp", "none"):
            raise ValueError(f"unknown pose module {cfg.pose_module!r}: refiner, direct, pnp or none")
        if cfg.codes not in ("encoder", "embedding"):
            raise ValueError(f"codes {cfg.codes!r}: encoder or embedding")
        if not cfg.nerf and cfg.pose_module == "none":
            raise ValueError("nerf: false (a pose network alone) needs a pose module")
        uses_codes = cfg.nerf and cfg.codes == "encoder"
        if cfg.encoder.code_branches != uses_codes and (uses_codes or cfg.pose_module != "none"):
            raise ValueError(
                f"encoder.code_branches: {str(cfg.encoder.code_branches).lower()} with nerf: "
                f"{str(cfg.nerf).lower()} and codes: {cfg.codes}: the encoder's code branches are built exactly "
                "when the decoder takes its codes from the encoder"
            )
        needs_encoder = uses_codes or cfg.pose_module != "none"
        self.encoder = ImageEncoder(cfg.encoder) if needs_encoder else None
        self.decoder = CodeNeRFDecoder(cfg.decoder) if cfg.nerf else None
        self.refiner = PoseRefiner(cfg.refiner) if cfg.pose_module == "refiner" else None
        self.direct_pose = (
            DirectPoseHead(cfg.encoder.code_dim, cfg.refiner.hidden) if cfg.pose_module == "direct" else None
        )
        self.shape_embedding = self.texture_embedding = None
        if cfg.nerf:
            c = cfg.decoder.code_dim
            self.shape_embedding = nn.Embedding(max(num_instances, 1), c)
            self.texture_embedding = nn.Embedding(max(num_instances, 1), c)
            nn.init.normal_(self.shape_embedding.weight, std=0.01)
            nn.init.normal_(self.texture_embedding.weight, std=0.01)
        self._decoder_float32: dict[str, torch.Tensor] | None = None

    def set_decoder_precision(self, precision: str) -> None:
        """Hold the decoder's weights in ``float32`` or ``bfloat16`` (test time, where they are frozen).

        bfloat16 weights skip autocast's per-call casts (on a CPU with AMX the decoder runs about
        1.6x faster). The float32 weights are kept aside, so switching back restores them exactly.
        Training keeps float32 weights and uses autocast for ``render.precision: bfloat16``.
        """
        if precision not in ("float32", "bfloat16"):
            raise ValueError(f"precision {precision!r}: float32 or bfloat16")
        if self.decoder is None:  # a pose network: nothing to render
            return
        if self._decoder_float32 is None:
            if self.decoder.dtype == torch.float32 and precision == "float32":
                return
            self._decoder_float32 = {k: v.detach().clone() for k, v in self.decoder.state_dict().items()}
        self.decoder.float()
        self.decoder.load_state_dict(self._decoder_float32)
        if precision == "bfloat16":
            self.decoder.to(torch.bfloat16)

    def codes(
        self, enc: dict, instance: torch.Tensor | None = None, batch_size: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``shape [B, C]`` and ``texture [B, C]`` codes: with instances ``[B]`` (training) or the mean embedding.

        ``codes: encoder``: the mean of the encoder's code and the embedding; ``codes: embedding``
        (CodeNeRF): the embedding alone, the mean one repeated ``batch_size`` times at test time.
        """
        if self.shape_embedding is None or self.texture_embedding is None:
            raise ValueError(f"{self.cfg.name} is a pose network (nerf: false): it has no codes")
        if instance is not None:
            s_emb, t_emb = self.shape_embedding(instance), self.texture_embedding(instance)
        else:
            s_emb = self.shape_embedding.weight.mean(0, keepdim=True)
            t_emb = self.texture_embedding.weight.mean(0, keepdim=True)
        if self.cfg.codes == "embedding":
            if instance is None:
                if batch_size is None:
                    raise ValueError("codes: embedding at test time needs the batch size")
                s_emb, t_emb = s_emb.repeat(batch_size, 1), t_emb.repeat(batch_size, 1)
            return s_emb, t_emb
        return 0.5 * (enc["shape_code"] + s_emb), 0.5 * (enc["texture_code"] + t_emb)

    def refine(
        self,
        enc: dict,
        R0: torch.Tensor,
        T0: torch.Tensor,
        K: torch.Tensor,
        roi: torch.Tensor,
        wlh: torch.Tensor,
        code_scale: torch.Tensor | None = None,
    ) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Pose estimates ``[(R, T, corners_uv), ...]`` of the pose module; empty for AutoRF.

        ``refiner``: one entry per iteration from ``(R0, T0)``; ``direct``: one regression;
        ``pnp``: PnP on the encoder's corner head (not differentiable, used at test time).
        ``code_scale [B]``: the refiner's box-code unit (test-time ablation; default the ROI size).
        """
        if self.refiner is not None:
            return self.refiner(enc["pose_code"], R0, T0, K, roi, wlh, code_scale=code_scale)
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
        sampling: str | None = None,
        ray_mask: torch.Tensor | None = None,
    ) -> dict:
        """Render pixels ``uv [B, N, 2]`` of objects at pose ``(R_o2c [B,3,3], T_o2c [B,3])``.

        Samples lie between the near and far points of the sphere of the box diagonal
        (the paper's protocol); rays that miss it render background. ``render.sampling``
        (or ``sampling``, for this call) says which samples go through the decoder:

        * ``sphere``: all of them, on every ray (the paper's protocol);
        * ``packed``: only those that can contribute, packed over all objects into one decoder
          call and scattered back: rays that hit the sphere (and, with ``ray_mask [B, N]``, the
          rays it keeps); the colour branch runs only where the sample's compositing weight
          exceeds ``render.min_weight``. Same values as ``sphere`` up to ``min_weight`` per sample;
        * ``box``: ``packed``, restricted to samples inside the object's box (slab test,
          :func:`box_near_far`); the others get zero density. Exact for a field empty outside
          the box, an approximation otherwise.

        With ``render.support: box`` the field is empty beyond the box scaled by
        ``1 + support_margin`` by construction (density times :func:`box_support_window`); then
        ``packed`` and ``box`` both skip the samples there, and every sampling renders the same.

        Rays left out render what a ray of zero density renders: background colour, occupancy 0
        and the depth of the last sample. ``ray_mask`` is ignored by ``sphere``.
        """
        if self.decoder is None:
            raise ValueError(f"{self.cfg.name} is a pose network (nerf: false): it renders nothing")
        cfg = self.cfg.render
        sampling = sampling or cfg.sampling
        if sampling not in SAMPLING_MODES:
            raise ValueError(f"render.sampling {sampling!r}: one of {', '.join(SAMPLING_MODES)}")
        d_cam = camera_rays(uv, K)  # [B, N, 3], z = 1
        o_obj, d_obj = rays_to_object(d_cam, R_o2c, T_o2c)
        radius = 0.5 * torch.linalg.norm(wlh, dim=-1)
        near, far, hit = sphere_near_far(o_obj, d_obj, radius)
        t = stratified_samples(near, far, cfg.samples, generator, perturb)  # [B, N, S]
        o = o_obj.expand_as(d_obj) if o_obj.shape[1] == 1 else o_obj
        pts = o[:, :, None, :] + t[..., None] * d_obj[:, :, None, :]  # [B, N, S, 3]
        ray_norm = torch.linalg.norm(d_cam, dim=-1)
        b, n, s, _ = pts.shape
        if cfg.support not in ("sphere", "box"):
            raise ValueError(f"render.support {cfg.support!r}: sphere or box")
        boxed = cfg.support == "box"
        # Autocast for float32 weights (training); weights already in bfloat16 need none.
        autocast = cfg.precision == "bfloat16" and self.decoder.dtype == torch.float32
        with torch.autocast(pts.device.type, dtype=torch.bfloat16, enabled=autocast):
            if sampling == "sphere":
                sigma, rgb = self._decode_dense(
                    pts, d_obj, hit, wlh, shape, texture, cfg.support_margin if boxed else None
                )
            else:
                with torch.no_grad():
                    keep = hit if ray_mask is None else hit & ray_mask.to(torch.bool)
                    active = keep[..., None].expand(b, n, s)
                    if boxed:
                        active = active & (box_support_window(pts.detach(), wlh, cfg.support_margin) > 0)
                    elif sampling == "box":
                        active = active & samples_in_interval(
                            t.detach(), *box_near_far(o.detach(), d_obj.detach(), wlh)
                        )
                sigma, rgb = self._decode_packed(
                    pts, t, ray_norm, d_obj, active, wlh, shape, texture, cfg.support_margin if boxed else None
                )
        return volume_render(
            sigma, rgb, t, ray_norm, torch.full((3,), cfg.background, dtype=sigma.dtype, device=sigma.device)
        )

    def _decode_dense(
        self,
        pts: torch.Tensor,
        d_obj: torch.Tensor,
        hit: torch.Tensor,
        wlh: torch.Tensor,
        shape: torch.Tensor,
        texture: torch.Tensor,
        support_margin: float | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``sigma [B, N, S]`` and ``rgb [B, N, S, 3]`` with the decoder run on every sample ``pts [B, N, S, 3]``
        (the paper's protocol); rays that miss the sphere (``hit [B, N]`` False) get zero density, and with
        ``support_margin`` (``render.support: box``) the density is multiplied by the support window."""
        b, n, s, _ = pts.shape
        x = normalise_points(pts.reshape(b, n * s, 3), wlh)
        view = torch.nn.functional.normalize(d_obj, dim=-1)[:, :, None, :].expand(b, n, s, 3)
        sigma, rgb = self.decoder(x, view.reshape(b, n * s, 3), shape, texture)
        sigma = sigma.reshape(b, n, s) * hit[..., None]
        if support_margin is not None:
            # The window depends on the pose through the points: its ramp carries pose gradient.
            sigma = sigma * box_support_window(pts, wlh, support_margin)
        return sigma, rgb.reshape(b, n, s, 3)

    def _decode_packed(
        self,
        pts: torch.Tensor,
        t: torch.Tensor,
        ray_norm: torch.Tensor,
        d_obj: torch.Tensor,
        active: torch.Tensor,
        wlh: torch.Tensor,
        shape: torch.Tensor,
        texture: torch.Tensor,
        support_margin: float | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``sigma [B, N, S]`` and ``rgb [B, N, S, 3]`` with the decoder run on the ``active`` samples only.

        All objects' active samples form one packed tensor ``[P, 3]`` (no loop over objects); each
        point carries the index of its object, whose codes the decoder gathers. Inactive samples
        get zero density. With ``render.min_weight > 0`` the samples whose compositing weight is at
        most ``min_weight`` are left out too: the density trunk runs over the ray in
        ``TERMINATION_SEGMENTS`` segments and stops on rays whose transmittance has fallen below
        ``min_weight`` (early ray termination), and the colour branch runs only on samples above it.
        With ``support_margin`` (``render.support: box``) the density is multiplied by the support
        window, evaluated on the packed points only.
        """
        b, n, s, _ = pts.shape
        diag = torch.linalg.norm(wlh.to(pts.dtype), dim=-1)
        pad_rows = PACKED_ROW_MULTIPLE if self.decoder.dtype == torch.bfloat16 else 1
        min_weight = self.cfg.render.min_weight
        segments = TERMINATION_SEGMENTS if min_weight > 0 else 1
        bounds = [round(k * s / segments) for k in range(segments + 1)]
        sigma = pts.new_zeros(b, n, s)
        trans = torch.ones(b, n, dtype=pts.dtype, device=pts.device)  # transmittance before the segment
        packed = []
        for s0, s1 in zip(bounds[:-1], bounds[1:]):
            with torch.no_grad():
                seg = active[:, :, s0:s1] & (trans > min_weight)[..., None] if min_weight > 0 else active
            bi, ri, si = seg.nonzero(as_tuple=True)  # row-major: object, ray, sample
            si = si + s0
            p = pts[bi, ri, si]  # [P, 3] object frame
            x, idx = _padded(p / diag.index_select(0, bi)[:, None], bi, pad_rows)
            sig_p, feature = self.decoder.density(x, shape, index=idx)
            sig_p, feature = sig_p[: p.shape[0]], feature[: p.shape[0]]
            if support_margin is not None:
                sig_p = sig_p * box_support_window(p, wlh.index_select(0, bi), support_margin)
            sigma = sigma.index_put((bi, ri, si), sig_p.to(pts.dtype))
            packed.append((bi, ri, si, feature))
            if min_weight > 0 and s1 < s:
                with torch.no_grad():
                    dt = (t[:, :, s0 + 1 : s1 + 1] - t[:, :, s0:s1]).detach() * ray_norm[..., None]
                    trans = trans * torch.exp(-(torch.relu(sigma[:, :, s0:s1].detach()) * dt).sum(-1))
        bi, ri, si, feature = (torch.cat(x) for x in zip(*packed))
        if min_weight > 0:
            with torch.no_grad():
                w = compositing_weights(sigma.detach(), t.detach(), ray_norm)[bi, ri, si]
                sel = (w > min_weight).nonzero()[:, 0]
            bi, ri, si, feature = bi[sel], ri[sel], si[sel], feature[sel]
        view = torch.nn.functional.normalize(d_obj, dim=-1)[bi, ri]  # [P', 3]
        feature_pad, idx = _padded(feature, bi, pad_rows)
        view_pad, _ = _padded(view, bi, pad_rows)
        rgb_p = self.decoder.colour(feature_pad, view_pad, texture, index=idx)[: feature.shape[0]]
        rgb = pts.new_zeros(b, n, s, 3).index_put((bi, ri, si), rgb_p.to(pts.dtype))
        return sigma, rgb
