"""Object tables as training and evaluation batches.

An item is one row of the object table (SPEC 4.3): its square ROI crop and
occupancy crop, camera, true pose and size. The encoder sees the crop masked to
the target (occupancy 1) and the foreground mask, resized to ``input_size``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from supnerf_bench.curation.table import read_object_table

OCC_UNKNOWN = 2


@dataclass
class ObjectBatch:
    """A batch of ``B`` object views.

    Attributes:
        image: ``[B, 4, S, S]`` float32: masked RGB in [0, 1] and the foreground mask.
        roi: ``[B, 4]`` float32 square crop box ``x0, y0, x1, y1`` in image pixels.
        K, R_o2c, T_o2c, wlh: ``[B, 3, 3]``, ``[B, 3, 3]``, ``[B, 3]``, ``[B, 3]`` (true pose and size).
        instance: ``[B]`` int64 index of the instance (for per-instance training codes).
        index: ``[B]`` int64 row index in the table.
    """

    image: torch.Tensor
    roi: torch.Tensor
    K: torch.Tensor
    R_o2c: torch.Tensor
    T_o2c: torch.Tensor
    wlh: torch.Tensor
    instance: torch.Tensor
    index: torch.Tensor

    def to(self, device: torch.device | str) -> ObjectBatch:
        return ObjectBatch(**{k: v.to(device) for k, v in self.__dict__.items()})


def decode_png(data: bytes, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if arr is None:
        raise ValueError("undecodable PNG in the object table")
    return arr


def masked_encoder_input(rgb: np.ndarray, occ: np.ndarray, size: int) -> np.ndarray:
    """``[4, size, size]`` float32: ``rgb [S, S, 3]`` uint8 masked to the target (``occ [S, S] == 1``),
    in [0, 1], and the target mask, each resized by area averaging."""
    fg = (occ == 1).astype(np.float32)
    img = rgb.astype(np.float32) / 255.0 * fg[:, :, None]
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    fg_small = cv2.resize(fg, (size, size), interpolation=cv2.INTER_AREA)
    return np.concatenate([img.transpose(2, 0, 1), fg_small[None]], axis=0).astype(np.float32)


class ObjectTable:
    """An object table held in memory, crops decoded on first use."""

    def __init__(self, folder: str | Path, input_size: int = 128) -> None:
        self.folder = Path(folder)
        table = read_object_table(self.folder)
        order = np.argsort(np.asarray(table.column("object_id").to_pylist()), kind="stable")
        self.rows = table.take(order).to_pylist()
        self.input_size = input_size
        instances = sorted({r["instance_id"] for r in self.rows})
        self.instance_index = {k: i for i, k in enumerate(instances)}
        self._crops: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.rows)

    def crops(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """``rgb [S, S, 3]`` uint8 (RGB order) and ``occ [S, S]`` uint8 of row ``i`` at native size."""
        if i not in self._crops:
            r = self.rows[i]
            bgr = decode_png(r["rgb_png"], cv2.IMREAD_COLOR)
            occ = decode_png(r["occ_png"], cv2.IMREAD_UNCHANGED)
            self._crops[i] = (bgr[:, :, ::-1].copy(), occ)
        return self._crops[i]

    def encoder_input(self, i: int, size: int | None = None) -> np.ndarray:
        """``[4, S, S]`` float32: the crop masked to its target, and the target mask, at ``size`` (default
        ``input_size``)."""
        rgb, occ = self.crops(i)
        return masked_encoder_input(rgb, occ, self.input_size if size is None else size)

    def encoder_input_at(self, i: int, roi: np.ndarray) -> np.ndarray:
        """``[4, S, S]`` float32: :meth:`encoder_input` of row ``i`` as if it had been cropped to ``roi``.

        ``roi``: ``[4]`` integer square box ``x0, y0, x1, y1`` in image pixels. Its pixels outside the
        stored crop are background (0): the stored crop holds the target's whole mask, and the encoder
        sees the target alone, so this is exactly the input a curation with that ROI would give
        (the training's ROI jitter, :func:`supnerf_bench.models.train.jittered_rois`).
        """
        rgb, occ = self.crops(i)
        x0, y0 = (int(v) for v in self.rows[i]["crop_box"][:2])
        side = int(roi[2] - roi[0])
        if side <= 0 or int(roi[3] - roi[1]) != side:
            raise ValueError(f"row {i}: the ROI {list(roi)} is not a non-empty square")
        out_rgb = np.zeros((side, side, 3), np.uint8)
        out_occ = np.zeros((side, side), np.uint8)
        # Overlap of the new ROI and the stored crop, in the stored crop's pixels.
        ax, ay = int(roi[0]) - x0, int(roi[1]) - y0
        sx0, sy0 = max(ax, 0), max(ay, 0)
        sx1, sy1 = min(ax + side, occ.shape[1]), min(ay + side, occ.shape[0])
        if sx1 > sx0 and sy1 > sy0:
            out_rgb[sy0 - ay : sy1 - ay, sx0 - ax : sx1 - ax] = rgb[sy0:sy1, sx0:sx1]
            out_occ[sy0 - ay : sy1 - ay, sx0 - ax : sx1 - ax] = occ[sy0:sy1, sx0:sx1]
        return masked_encoder_input(out_rgb, out_occ, self.input_size)

    def batch(self, indices: list[int] | np.ndarray) -> ObjectBatch:
        rows = [self.rows[i] for i in indices]

        def stack(key: str, shape: tuple[int, ...]) -> torch.Tensor:
            return torch.tensor(np.array([np.reshape(r[key], shape) for r in rows]), dtype=torch.float32)

        return ObjectBatch(
            image=torch.from_numpy(np.stack([self.encoder_input(i) for i in indices])),
            roi=stack("crop_box", (4,)),
            K=stack("K", (3, 3)),
            R_o2c=stack("R_o2c", (3, 3)),
            T_o2c=stack("T_o2c", (3,)),
            wlh=stack("wlh", (3,)),
            instance=torch.tensor([self.instance_index[r["instance_id"]] for r in rows], dtype=torch.int64),
            index=torch.tensor(np.asarray(indices), dtype=torch.int64),
        )

    def pixel_targets(self, indices, uv: torch.Tensor, background: float = 0.0) -> tuple[torch.Tensor, ...]:
        """Observed colour and occupancy label at image pixels ``uv [B, N, 2]``.

        Returns ``rgb [B, N, 3]`` in [0, 1] (pixels that are not foreground get the
        ``background`` colour, as the masked input shows them), ``occ [B, N]`` (0 background,
        1 foreground, 2 unknown) and ``fg [B, N]`` bool.
        """
        rgbs, occs = [], []
        for b, i in enumerate(indices):
            rgb, occ = self.crops(int(i))
            x0, y0 = self.rows[int(i)]["crop_box"][:2]
            side = occ.shape[0]
            px = np.clip(np.floor(uv[b, :, 0].numpy() - x0).astype(int), 0, side - 1)
            py = np.clip(np.floor(uv[b, :, 1].numpy() - y0).astype(int), 0, side - 1)
            o = occ[py, px]
            c = rgb[py, px].astype(np.float32) / 255.0
            c[o != 1] = background
            rgbs.append(c)
            occs.append(o)
        occ_t = torch.from_numpy(np.stack(occs).astype(np.int64))
        return torch.from_numpy(np.stack(rgbs)), occ_t, occ_t == 1
