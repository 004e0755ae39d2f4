"""Read the authors' released checkpoints (``epoch_39.pth`` / ``models.pth``) safely.

File layout (FORMAT.md sec. 2): a ``torch.save`` dict with ``model_params`` (the bare model's
``state_dict``), ``shape_code_params`` / ``texture_code_params`` (``{'weight': [n_inst, 256]}``),
``niter``, ``nepoch`` (ints), ``instoken2idx`` (instance token -> row) and ``optimized_idx``
(``[n_inst]``, 1 where the row was trained). The toolkit's own checkpoints
(:mod:`supnerf_bench.models.train`) are dicts with ``model`` and a config instead;
:func:`is_release_checkpoint` tells the two apart.

Loading never runs code from the file: ``torch.load(weights_only=True)`` admits tensors,
containers and plain values, which is all these files hold (checked on the files that
``make_state_dict.py`` writes; no allow-list is needed). A file that needs any other global is
refused with a message saying why; ``trust=True`` loads it as a full pickle (only for files
from a source you trust: a pickle can run arbitrary code).

Every failure raises :class:`ReleaseCheckpointError` (a ``ValueError``) naming the file and, where
there is one, the first offending key.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import torch

from supnerf_bench.fileio import CheckpointError, CheckpointFile, safe_torch_load
from supnerf_bench.models.release.network import ARCHS, ReleaseModel, ReleaseModelConfig, build_release_model

RELEASE_TOP_KEYS = (
    "model_params",
    "shape_code_params",
    "texture_code_params",
    "niter",
    "nepoch",
    "instoken2idx",
    "optimized_idx",
)
REQUIRED_TOP_KEYS = ("model_params", "shape_code_params", "texture_code_params")
TOOLKIT_MARKER_KEYS = ("model", "method", "config_sections")

# Keys that only one architecture has (the SUP-NeRF pose branch and refiner).
_SUPNERF_ONLY_PREFIXES = (
    "img_encoder.layer4_pose.",
    "img_encoder.fc_pose.",
    "img_encoder.fc_uv.",
    "pose_layer_",
    "regress_layer_",
    "out_delta_layer.",
)
_COMMON_MARKERS = ("img_encoder.conv1.weight", "encoding_xyz.0.weight")


class ReleaseCheckpointError(CheckpointError):
    """A file that is not a usable release checkpoint; the message names the file (and key)."""


@dataclass
class ReleaseCheckpoint:
    """A loaded release checkpoint.

    Attributes:
        path: the file.
        arch: ``"supnerf"`` or ``"autorfmix"``.
        model: the network with ``model_params`` loaded (strict), in float32 on the CPU.
        shape_codes, texture_codes: instance embeddings ``[n_inst, 256]``.
        optimized_idx: ``[n_inst]`` (``None`` if the file has none).
        mean_shape, mean_texture: ``[1, 256]`` mean of the rows with ``optimized_idx > 0`` (all
            rows without ``optimized_idx``), as the release's ``load_model`` computes them.
        instoken2idx: instance token -> embedding row (empty if absent).
        niter, nepoch: training counters (``None`` if absent).
        cast_keys: keys whose floating dtype was converted to float32 (normally none).
    """

    path: Path
    arch: str
    model: ReleaseModel
    shape_codes: torch.Tensor
    texture_codes: torch.Tensor
    optimized_idx: torch.Tensor | None
    mean_shape: torch.Tensor
    mean_texture: torch.Tensor
    instoken2idx: dict[str, int] = field(default_factory=dict)
    niter: int | None = None
    nepoch: int | None = None
    cast_keys: list[str] = field(default_factory=list)


def is_release_checkpoint(obj: object) -> bool:
    """Whether ``obj`` (a loaded ``torch.load`` result) has the release's top-level structure.

    True for a dict with ``model_params`` (a mapping) and both code tables and none of the toolkit
    checkpoint's ``model`` / ``method`` / ``config_sections`` keys.
    """
    if not isinstance(obj, Mapping):
        return False
    if any(k in obj for k in TOOLKIT_MARKER_KEYS):
        return False
    return all(k in obj for k in REQUIRED_TOP_KEYS) and isinstance(obj["model_params"], Mapping)


def detect_arch(model_params: Mapping[str, object]) -> str | None:
    """``"supnerf"`` / ``"autorfmix"`` from the keys of ``model_params``; ``None`` if neither."""
    keys = list(model_params.keys())
    if not all(m in model_params for m in _COMMON_MARKERS):
        return None
    if any(k.startswith(_SUPNERF_ONLY_PREFIXES) for k in keys):
        return "supnerf"
    return "autorfmix"


def read_checkpoint_file(path: str | Path, trust: bool = False) -> object:
    """``torch.load`` of ``path`` on the CPU through the toolkit's one safe loader
    (:func:`supnerf_bench.fileio.safe_torch_load`: ``weights_only`` unless ``trust``); failures
    raise :class:`ReleaseCheckpointError` naming the file."""
    try:
        return safe_torch_load(path, trust=trust)
    except CheckpointError as exc:
        raise ReleaseCheckpointError(str(exc)) from None


def check_model_params(
    path: Path, arch: str, params: Mapping[str, object], expected: Mapping[str, torch.Tensor]
) -> list[str]:
    """Validate ``params`` against the network's ``expected`` state dict; returns the keys whose
    floating dtype needs a cast to float32. Raises naming the first offending key."""
    for key in params:
        if not isinstance(key, str):
            raise ReleaseCheckpointError(f"checkpoint {path}: model_params has a non-string key {key!r}")
    unexpected = [k for k in params if k not in expected]
    missing = [k for k in expected if k not in params]
    if unexpected:
        raise ReleaseCheckpointError(
            f"checkpoint {path}: unexpected key {unexpected[0]!r} in model_params for arch {arch!r} "
            f"({len(unexpected)} unexpected, {len(missing)} missing)"
        )
    if missing:
        raise ReleaseCheckpointError(
            f"checkpoint {path}: missing key {missing[0]!r} in model_params for arch {arch!r} ({len(missing)} missing)"
        )
    cast = []
    for key, ref in expected.items():
        val = params[key]
        if not isinstance(val, torch.Tensor):
            raise ReleaseCheckpointError(
                f"checkpoint {path}: model_params[{key!r}] is a {type(val).__name__}, not a tensor"
            )
        if tuple(val.shape) != tuple(ref.shape):
            raise ReleaseCheckpointError(
                f"checkpoint {path}: model_params[{key!r}] has shape {tuple(val.shape)}, expected "
                f"{tuple(ref.shape)} for arch {arch!r}"
            )
        if ref.is_floating_point():
            if not val.is_floating_point():
                raise ReleaseCheckpointError(
                    f"checkpoint {path}: model_params[{key!r}] has dtype {val.dtype}, expected floating point"
                )
            if val.dtype != torch.float32:
                cast.append(key)
        elif val.is_floating_point() or val.is_complex():
            raise ReleaseCheckpointError(
                f"checkpoint {path}: model_params[{key!r}] has dtype {val.dtype}, expected {ref.dtype}"
            )
    return cast


def _code_table(path: Path, ckpt: Mapping[str, object], name: str, latent: int) -> torch.Tensor:
    table = ckpt[name]
    if not isinstance(table, Mapping) or "weight" not in table:
        raise ReleaseCheckpointError(f"checkpoint {path}: {name} is not an embedding state dict with 'weight'")
    w = table["weight"]
    if not isinstance(w, torch.Tensor) or w.ndim != 2 or w.shape[1] != latent or not w.is_floating_point():
        what = tuple(w.shape) if isinstance(w, torch.Tensor) else type(w).__name__
        raise ReleaseCheckpointError(f"checkpoint {path}: {name}['weight'] is {what}, expected [n_inst, {latent}]")
    extra = [k for k in table if k != "weight"]
    if extra:
        raise ReleaseCheckpointError(f"checkpoint {path}: unexpected key {extra[0]!r} in {name}")
    return w.to(torch.float32)


def load_release_checkpoint(
    path: str | Path,
    arch: str | None = None,
    trust: bool = False,
    cfg: ReleaseModelConfig | None = None,
    loaded: CheckpointFile | None = None,
    device: torch.device | str = "cpu",
) -> ReleaseCheckpoint:
    """Load a release checkpoint file into the release network.

    Args:
        path: ``epoch_39.pth`` / ``models.pth`` (or a file with the same structure).
        arch: expected architecture; ``None`` detects it from the keys of ``model_params``.
        trust: load with ``weights_only=False`` (see the module docstring) - never for files from
            an untrusted source.
        cfg: network configuration (default: the paper configuration of the arch).
        loaded: the file already read (:func:`supnerf_bench.fileio.read_checkpoint`): not read again.
        device: where the model and the code tables go. The file is always read on the CPU
            (:func:`~supnerf_bench.fileio.safe_torch_load`) and checked there, then moved.

    Returns:
        :class:`ReleaseCheckpoint` with the model loaded (``load_state_dict(strict=True)``).

    Raises:
        ReleaseCheckpointError: unreadable / refused file, a dict of another kind, another
            architecture, missing / unexpected keys, wrong shapes or dtypes, bad code tables.
    """
    path = Path(path)
    if arch is not None and arch not in ARCHS:
        raise ValueError(f"arch {arch!r}: one of {', '.join(ARCHS)}")
    ckpt = loaded.content if loaded is not None else read_checkpoint_file(path, trust=trust)
    _check_top_level(path, ckpt)
    params = ckpt["model_params"]
    arch = _checked_arch(path, params, arch)
    cfg = cfg or ReleaseModelConfig.paper(arch)
    model = build_release_model(arch, cfg)
    expected = model.state_dict()
    cast = check_model_params(path, arch, params, expected)
    state = {k: (v.to(torch.float32) if k in cast else v) for k, v in params.items()}
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:  # pragma: no cover - check_model_params catches these first
        raise ReleaseCheckpointError(f"checkpoint {path}: {str(exc).splitlines()[0]}") from None
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    shape_codes, texture_codes, opt_idx, rows = _code_tables(path, ckpt, cfg.decoder.latent_dim)
    tok = ckpt.get("instoken2idx") or {}
    if not isinstance(tok, Mapping):
        raise ReleaseCheckpointError(f"checkpoint {path}: instoken2idx is a {type(tok).__name__}, not a dict")
    for name in ("niter", "nepoch"):
        if ckpt.get(name) is not None and not isinstance(ckpt[name], int):
            raise ReleaseCheckpointError(f"checkpoint {path}: {name} is a {type(ckpt[name]).__name__}, not an int")
    device = torch.device(device)
    return ReleaseCheckpoint(
        path=path,
        arch=arch,
        model=model.to(device),
        shape_codes=shape_codes.to(device),
        texture_codes=texture_codes.to(device),
        optimized_idx=opt_idx,
        # The means are taken on the CPU (the same numbers on every device), then moved.
        mean_shape=shape_codes[rows].mean(0, keepdim=True).to(device),
        mean_texture=texture_codes[rows].mean(0, keepdim=True).to(device),
        instoken2idx=dict(tok),
        niter=ckpt.get("niter"),
        nepoch=ckpt.get("nepoch"),
        cast_keys=cast,
    )


def _check_top_level(path: Path, ckpt: object) -> None:
    """A release checkpoint's top level: a dict of the release's keys only (a toolkit checkpoint named as one)."""
    if not isinstance(ckpt, Mapping):
        raise ReleaseCheckpointError(f"checkpoint {path}: holds a {type(ckpt).__name__}, not a checkpoint dict")
    if not is_release_checkpoint(ckpt):
        if any(k in ckpt for k in TOOLKIT_MARKER_KEYS):
            raise ReleaseCheckpointError(
                f"checkpoint {path}: a supnerf-bench checkpoint (key 'model'), not an authors' release checkpoint; "
                f"load it with supnerf_bench.models.train.load_checkpoint"
            )
        missing = [k for k in REQUIRED_TOP_KEYS if k not in ckpt]
        first = missing[0] if missing else "model_params"
        keys = ", ".join(repr(k) for k in list(ckpt)[:6])
        raise ReleaseCheckpointError(
            f"checkpoint {path}: not a release checkpoint - key {first!r} missing or not a dict "
            f"(top-level keys: {keys or 'none'}; expected {', '.join(RELEASE_TOP_KEYS)})"
        )
    unknown = [k for k in ckpt if k not in RELEASE_TOP_KEYS]
    if unknown:
        raise ReleaseCheckpointError(f"checkpoint {path}: unexpected top-level key {unknown[0]!r}")


def _checked_arch(path: Path, params: Mapping, arch: str | None) -> str:
    """The architecture ``model_params`` holds, which must be ``arch`` where one is expected."""
    detected = detect_arch(params)
    if detected is None:
        first = next(iter(params), None)
        raise ReleaseCheckpointError(
            f"checkpoint {path}: model_params is neither SUP-NeRF nor AutoRF-mix (missing "
            f"{next(m for m in _COMMON_MARKERS if m not in params)!r}; first key {first!r})"
        )
    if arch is not None and detected != arch:
        if detected == "supnerf":
            first = next(k for k in params if k.startswith(_SUPNERF_ONLY_PREFIXES))
            why = f"has SUP-NeRF key {first!r}"
        else:
            why = "lacks SUP-NeRF key 'img_encoder.layer4_pose.0.conv1.weight'"
        raise ReleaseCheckpointError(f"checkpoint {path}: a {detected} checkpoint, not {arch} (model_params {why})")
    return detected


def _code_tables(
    path: Path, ckpt: Mapping, latent: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """The shape and texture code tables ``[N, latent]``, ``optimized_idx`` (or None) and the rows ``[N]``
    (bool) that were trained, whose mean is the test-time start."""
    shape_codes = _code_table(path, ckpt, "shape_code_params", latent)
    texture_codes = _code_table(path, ckpt, "texture_code_params", latent)
    if shape_codes.shape != texture_codes.shape:
        raise ReleaseCheckpointError(
            f"checkpoint {path}: shape_code_params has {shape_codes.shape[0]} rows, texture_code_params "
            f"{texture_codes.shape[0]}"
        )
    opt_idx = ckpt.get("optimized_idx")
    if opt_idx is None:
        return shape_codes, texture_codes, None, torch.ones(shape_codes.shape[0], dtype=torch.bool)
    if not isinstance(opt_idx, torch.Tensor) or tuple(opt_idx.shape) != (shape_codes.shape[0],):
        what = tuple(opt_idx.shape) if isinstance(opt_idx, torch.Tensor) else type(opt_idx).__name__
        raise ReleaseCheckpointError(
            f"checkpoint {path}: optimized_idx is {what}, expected a tensor [{shape_codes.shape[0]}]"
        )
    rows = opt_idx > 0
    if not bool(rows.any()):
        raise ReleaseCheckpointError(f"checkpoint {path}: optimized_idx marks no row as trained")
    return shape_codes, texture_codes, opt_idx, rows
