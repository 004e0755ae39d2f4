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
        s = self.input_size if size is None else size
        fg = (occ == 1).astype(np.float32)
        img = rgb.astype(np.float32) / 255.0 * fg[:, :, None]
        img = cv2.resize(img, (s, s), interpolation=cv2.INTER_AREA)
        fg_small = cv2.resize(fg, (s, s), interpolation=cv2.INTER_AREA)
        return np.concatenate([img.transpose(2, 0, 1), fg_small[None]], axis=0).astype(np.float32)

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
