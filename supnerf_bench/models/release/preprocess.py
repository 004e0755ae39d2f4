"""Preprocessing of the release pipeline (FORMAT.md sec. 4): ROIs, masked crops, the encoder input,
the render targets and the lidar pixels of ``B`` objects, in the release's float32 arithmetic.

Conventions (FORMAT.md sec. 1): pixels as integers without a half-pixel offset; ROIs ``[x0, y0,
x1, y1]`` int32.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from supnerf_bench.models.release.config import ReleaseProtocolConfig
from supnerf_bench.models.release.rendering import grid_pixels


def process_roi(box2d: np.ndarray | torch.Tensor, H: int, W: int, margin: int, sq_pad: bool) -> np.ndarray:
    """The release's ``roi_process``: ``[x0, y0, x1, y1]`` int box -> int32 ROI ``(4,)``.

    ``box +- margin``; with ``sq_pad`` the shorter side grows to the longer about the centre, the
    float results stored back into int32 (truncation toward zero); then clipped to
    ``x0, y0 >= 0``, ``x1 <= W - 1``, ``y1 <= H - 1``.
    """
    roi = np.asarray(box2d, dtype=np.int64).reshape(4).copy()
    roi[:2] -= margin
    roi[2:] += margin
    if sq_pad:
        cx = np.float32(roi[0] + roi[2]) / np.float32(2)
        cy = np.float32(roi[1] + roi[3]) / np.float32(2)
        half = np.float32(max(roi[2] - roi[0], roi[3] - roi[1])) / np.float32(2)
        square = np.array([cx - half, cy - half, cx + half, cy + half], dtype=np.float32)
        roi = np.trunc(square).astype(np.int64)
    roi[0] = max(roi[0], 0)
    roi[1] = max(roi[1], 0)
    roi[2] = min(roi[2], W - 1)
    roi[3] = min(roi[3], H - 1)
    return roi.astype(np.int32)


def masked_crop(image: torch.Tensor, mask_occ: torch.Tensor, roi: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """``image [H, W, 3]`` in [0, 1], ``mask_occ [H, W]`` (1 target, 0 unknown, -1 background) ->
    ``crop [h, w, 3]`` (``img[y0:y1, x0:x1]``, every pixel with mask <= 0 set to white) and
    ``mask [h, w]``."""
    x0, y0, x1, y1 = (int(v) for v in roi)
    img = image[y0:y1, x0:x1]
    m = mask_occ[y0:y1, x0:x1].unsqueeze(-1)
    # The release's own arithmetic: img * (m > 0) + (m <= 0).
    return img * (m > 0) + (m <= 0), m[..., 0]


def _resize(x: torch.Tensor, size: tuple[int, int], antialias: bool) -> torch.Tensor:
    """torchvision ``Resize`` on a ``[N, C, h, w]`` float tensor: bilinear, ``align_corners=False``."""
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=antialias)


def preprocess_img_square(crop: torch.Tensor, size: int = 128, antialias: bool = False) -> torch.Tensor:
    """The release's ``preprocess_img_square``: ``crop [h, w, 3]`` -> ``[3, size, size]``.

    The longest side is resized to ``size`` (``new = int(side * size / max_side)``) and the
    result placed at ``int(size/2 - new/2)`` on a white canvas.
    """
    h, w = crop.shape[:2]
    ratio = size / max(h, w)
    nh, nw = int(h * ratio), int(w * ratio)
    img = _resize(crop.permute(2, 0, 1).unsqueeze(0), (nh, nw), antialias)[0]
    out = torch.ones((3, size, size), dtype=torch.float32, device=crop.device)
    ys, xs = int(size / 2 - nh / 2), int(size / 2 - nw / 2)
    out[:, ys : ys + nh, xs : xs + nw] = img
    return out


def resize_targets(crop: torch.Tensor, mask: torch.Tensor, size: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    """Render targets of ``render_rays_v2``: ``crop [h, w, 3]``, ``mask [h, w]`` ->
    ``rgb [size*size, 3]`` and ``occ [size*size]`` (bilinear; the mask cast to int, truncating,
    so only exact +-1 survive). Row-major: ray ``k`` is grid row ``k // size``, column ``k % size``."""
    rgb = _resize(crop.permute(2, 0, 1).unsqueeze(0), (size, size), False)[0].permute(1, 2, 0).reshape(-1, 3)
    occ = _resize(mask[None, None], (size, size), False)[0, 0].to(torch.int32).to(torch.float32)
    return rgb, occ.reshape(-1)


def lidar_pixels(depth_map: np.ndarray, mask_occ: np.ndarray, roi: np.ndarray) -> tuple[np.ndarray, ...]:
    """Lidar pixels of the target inside ``roi``: ``(x, y, z)`` with ``x, y`` relative to the ROI's
    top-left (``np.where`` order: row-major) and the lidar z-depth ``z`` (float32)."""
    x0, y0, x1, y1 = (int(v) for v in roi)
    d = np.asarray(depth_map)[y0:y1, x0:x1]
    m = np.asarray(mask_occ)[y0:y1, x0:x1]
    yv, xv = np.where(np.logical_and(d > 0, m > 0))
    return xv, yv, d[yv, xv].astype(np.float32)


# --------------------------------------------------------------------------- the objects


@dataclass
class ReleaseInputs:
    """``B`` objects as the release's dataset hands them to the optimiser.

    Attributes:
        images: ``B`` float32 ``[H, W, 3]`` in [0, 1] (uint8 / 255); sizes may differ.
        masks_occ: ``B`` ``[H, W]``: 1 target, 0 other instance (unknown), -1 no instance.
        depth_maps: ``B`` ``[H, W]`` lidar camera z-depth (0 = none), or ``None`` (no DE).
        K: ``[B, 3, 3]``; box2d ``[B, 4]`` int (projected GT box extent); wlh ``[B, 3]`` (w, l, h).
        pose_gt: ``[B, 3, 4]`` O2C ground truth (for RE / TE).
        pose_init: ``[B, 3, 4]`` O2C start pose, or ``None``: the release's random start
            (``--add_pose_err 2``) from each object's seed.
    """

    images: list[torch.Tensor]
    masks_occ: list[torch.Tensor]
    depth_maps: list[np.ndarray] | None
    K: torch.Tensor
    box2d: np.ndarray
    wlh: torch.Tensor
    pose_gt: torch.Tensor
    pose_init: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.images)

    def subset(self, idx: list[int]) -> ReleaseInputs:
        """The objects ``idx``, in that order."""
        return ReleaseInputs(
            [self.images[i] for i in idx],
            [self.masks_occ[i] for i in idx],
            None if self.depth_maps is None else [self.depth_maps[i] for i in idx],
            self.K[idx],
            np.asarray(self.box2d)[idx],
            self.wlh[idx],
            self.pose_gt[idx],
            None if self.pose_init is None else self.pose_init[idx],
        )


@dataclass
class PreparedObjects:
    """What the loop needs of ``B`` objects, computed once before it (``R = render_im_sz^2`` rays).

    Every tensor lives on the run's device; the ROIs, ``diag`` and ``lidar`` are host values (the
    loop reads them only as shapes and python numbers fixed before it starts).

    Attributes:
        K: ``[B, 3, 3]`` float32; wlh ``[B, 3]`` float32; pose_gt ``[B, 3, 4]`` float32 O2C.
        diag: ``B`` floats, ``||wlh||`` rounded to float32 (the decoder's scene scale); diag_t the
            same ``[B]`` float32 on the device.
        roi_enc, roi_render: ``[B, 4]`` int32 ROIs of the encoder crop and of the render grid.
        enc_in: ``[B, 3, in_img_sz, in_img_sz]`` encoder inputs built from the images.
        rgb_tgt: ``[B, R, 3]`` and occ_tgt ``[B, R]``: the render targets.
        grid: ``B`` pixel grids ``(x [R], y [R])`` over ``roi_render`` (:func:`~.rendering.grid_pixels`).
        lidar: ``B`` tuples ``(x, y, z)`` of :func:`lidar_pixels` (ROI-relative pixels, lidar z-depth).
        lidar_px: ``B`` pairs ``(x [P_b], y [P_b])`` int64 on the device: the same pixels in the
            full image (what the depth metric's rays go through).
    """

    K: torch.Tensor
    wlh: torch.Tensor
    pose_gt: torch.Tensor
    diag: list[float]
    roi_enc: np.ndarray
    roi_render: np.ndarray
    enc_in: torch.Tensor
    rgb_tgt: torch.Tensor
    occ_tgt: torch.Tensor
    grid: list[tuple[torch.Tensor, torch.Tensor]]
    lidar: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
    diag_t: torch.Tensor
    lidar_px: list[tuple[torch.Tensor, torch.Tensor]]

    def __len__(self) -> int:
        return len(self.diag)


def prepare_objects(
    inputs: ReleaseInputs, cfg: ReleaseProtocolConfig, device: torch.device | str | None = None
) -> PreparedObjects:
    """ROIs, crops, encoder inputs, render targets and lidar pixels of every object of ``inputs``.

    ``device`` (default: ``inputs.K``'s): where the crops, targets and every other tensor are
    made; the ROIs and the lidar pixel selection are host arithmetic on host copies of the inputs.
    """
    device = torch.device(device) if device is not None else inputs.K.device
    wlh_host = inputs.wlh.to(torch.float32).cpu()
    roi_enc, roi_ren, enc_in, tgt_rgb, tgt_occ, lidar = [], [], [], [], [], []
    for b in range(len(inputs)):
        img = inputs.images[b].to(device=device, dtype=torch.float32)
        mask = inputs.masks_occ[b].to(device=device, dtype=torch.float32)
        H, W = img.shape[:2]
        r2 = process_roi(inputs.box2d[b], H, W, cfg.roi_margin, sq_pad=True)
        # SUP-NeRF crops its encoder input without squaring the ROI; AutoRF-mix uses the square one.
        r1 = process_roi(inputs.box2d[b], H, W, cfg.roi_margin, sq_pad=False) if cfg.arch == "supnerf" else r2
        crop1, _ = masked_crop(img, mask, r1)
        enc_in.append(preprocess_img_square(crop1, cfg.in_img_sz, cfg.antialias))
        crop2, m2 = masked_crop(img, mask, r2)
        rgb_t, occ_t = resize_targets(crop2, m2, cfg.render_im_sz)
        tgt_rgb.append(rgb_t)
        tgt_occ.append(occ_t)
        roi_enc.append(r1)
        roi_ren.append(r2)
        if inputs.depth_maps is not None:
            mask_host = inputs.masks_occ[b].to(torch.float32).cpu().numpy()
            lidar.append(lidar_pixels(inputs.depth_maps[b], mask_host, r2))
        else:
            lidar.append((np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)))
    roi_ren_a = np.stack(roi_ren)
    diag = [float(np.linalg.norm(wlh_host[b].numpy()).astype(np.float32)) for b in range(len(inputs))]

    def full_image(v: np.ndarray, offset: int) -> torch.Tensor:
        return torch.from_numpy(np.asarray(v, dtype=np.int64) + offset).to(device)

    return PreparedObjects(
        K=inputs.K.to(device=device, dtype=torch.float32),
        wlh=wlh_host.to(device),
        pose_gt=inputs.pose_gt.to(device=device, dtype=torch.float32),
        diag=diag,
        roi_enc=np.stack(roi_enc),
        roi_render=roi_ren_a,
        enc_in=torch.stack(enc_in),
        rgb_tgt=torch.stack(tgt_rgb),
        occ_tgt=torch.stack(tgt_occ),
        grid=[grid_pixels(roi_ren_a[b], cfg.render_im_sz, device) for b in range(len(inputs))],
        lidar=lidar,
        diag_t=torch.tensor(diag, dtype=torch.float32, device=device),
        lidar_px=[
            (full_image(x, int(roi_ren_a[b, 0])), full_image(y, int(roi_ren_a[b, 1])))
            for b, (x, y, _) in enumerate(lidar)
        ],
    )
