"""Detector weights from a file the user names: torchvision's COCO files as published, or the demo detector's.

Both are read with :func:`supnerf_bench.fileio.safe_torch_load` (``weights_only``: a file that
needs arbitrary Python objects is refused unless the user trusts it). A torchvision file is a
plain state dict; the demo detector's ``detector.pt`` carries its architecture, network sizes
and class names beside the weights. A file that does not fit the architecture asked for gets
one error that says what was expected and where torchvision publishes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from supnerf_bench.fileio import TRUST_HINT, CheckpointError, atomic_torch_save, safe_torch_load, sha256_file
from supnerf_bench.segmentation.architectures import (
    ARCHITECTURES,
    DemoDetectorConfig,
    build_demo_detector,
    build_network,
)

DEMO_CHECKPOINT_FORMAT = "supbench-maskrcnn-demo/1"


class WeightsError(ValueError):
    """A weights file that is missing, unreadable or of another architecture; the message names the file."""


@dataclass
class LoadedDetector:
    """A network with its weights, and where they came from.

    Attributes:
        model: the network in eval mode.
        arch: its ``--arch`` name.
        classes: class names by output label index (0: background).
        sha256: SHA-256 of the weights file.
        published: True when the file is the torchvision file of ``arch`` (its name's hash
            prefix matches the content); None for the demo detector.
        training: how the demo detector was trained (empty for torchvision files).
    """

    model: nn.Module
    arch: str
    classes: tuple[str, ...]
    sha256: str
    published: bool | None
    training: dict


def _expected(arch: str) -> str:
    spec = ARCHITECTURES[arch]
    if spec.published_file is None:
        return "the demo detector's file is models/maskrcnn-demo.pt (or detector.pt of `supbench train-masks`)"
    return f"torchvision publishes its COCO weights as {spec.published_file} ({spec.published_url})"


def _all_expected() -> str:
    """Where each known weights file comes from (the download URL of each torchvision file)."""
    published = [
        f"{spec.published_file} ({spec.published_url}) for --arch {name}"
        for name, spec in ARCHITECTURES.items()
        if spec.published_file is not None
    ]
    return f"torchvision publishes its COCO weights as {', '.join(published)}; {_expected('maskrcnn_demo')}"


def _guess_arch(state: dict) -> str | None:
    """The torchvision architecture whose parameter names a state dict has, if any."""
    if "backbone.body.layer4.0.conv1.weight" not in state:
        return None
    if "roi_heads.box_head.0.0.weight" in state:  # v2: a conv box head
        return "maskrcnn_resnet50_fpn_v2"
    if "roi_heads.box_head.fc6.weight" in state:
        return "maskrcnn_resnet50_fpn"
    return None


def _load_strict(model: nn.Module, state: dict, path: Path, arch: str) -> None:
    """``load_state_dict(strict=True)``, its failure turned into one line that says what was expected.

    torchvision's own loading hooks run first (the published v1 file predates a renaming of the
    RPN head's parameters, which its ``_load_from_state_dict`` undoes), so the comparison of
    names is made only to explain a failure.
    """
    try:
        model.load_state_dict(state, strict=True)
        return
    except RuntimeError:
        pass
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    wrong = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    detail = "; ".join(
        f"{what} {len(names)} (e.g. {names[0]})"
        for what, names in (("missing", missing), ("unexpected", unexpected), ("of another shape", wrong))
        if names
    )
    raise WeightsError(
        f"{path} does not hold the weights of --arch {arch}: tensors {detail or 'do not fit'}; {_expected(arch)}"
    )


def load_detector(path: str | Path, arch: str | None = None, trust: bool = False) -> LoadedDetector:
    """The detector of a weights file, in eval mode on the CPU.

    Args:
        path: a torchvision COCO Mask R-CNN file, or a demo detector file.
        arch: ``--arch``; None: the architecture the file states (demo) or whose parameter
            names it has (torchvision files).
        trust: load a file that holds arbitrary Python objects (a full pickle).
    """
    path = Path(path)
    if arch is not None and arch not in ARCHITECTURES:
        raise WeightsError(f"unknown --arch {arch!r}: choose from {', '.join(ARCHITECTURES)}")
    if not path.is_file():
        # Without --arch every file this command reads is named, with where it is published.
        hint = _expected(arch) if arch else _all_expected()
        raise WeightsError(f"weights file {path} not found; {hint} (weights are never downloaded)")
    obj = _load_file(path, trust)
    if not isinstance(obj, dict):
        raise WeightsError(f"{path} holds a {type(obj).__name__}, not a state dict of detector weights")
    digest = sha256_file(path)
    if obj.get("format") == DEMO_CHECKPOINT_FORMAT:
        file_arch = str(obj.get("arch"))
        if arch is not None and arch != file_arch:
            raise WeightsError(f"{path} is a {file_arch} file, not --arch {arch}; {_expected(arch)}")
        cfg = _demo_network(path, obj)
        state = obj.get("state_dict")
        if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
            raise WeightsError(
                f"{path} [state_dict]: not a state dict of tensors (a demo detector file holds its weights there)"
            )
        try:
            model = build_demo_detector(cfg)
        except (TypeError, ValueError, RuntimeError, IndexError) as exc:
            raise WeightsError(f"{path} [network]: these sizes build no network ({exc})") from None
        _load_strict(model, state, path, file_arch)
        training = obj.get("training", {})
        return LoadedDetector(
            model.eval(),
            file_arch,
            tuple(cfg.classes),
            digest,
            None,
            dict(training) if isinstance(training, dict) else {},
        )
    if "model" in obj and "optimizer" in obj:
        raise WeightsError(
            f"{path} is a training checkpoint (model and optimiser state): pass the detector.pt "
            "that `supbench train-masks` writes beside it, or torchvision's published file"
        )
    if not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise WeightsError(f"{path} is not a state dict of tensors (keys {sorted(map(str, obj))[:4]})")
    guessed = _guess_arch(obj)
    chosen = arch or guessed
    if chosen is None:
        raise WeightsError(f"{path}: its tensors fit no known architecture; pass --arch ({', '.join(ARCHITECTURES)})")
    if chosen == "maskrcnn_demo":
        raise WeightsError(f"{path} is a bare state dict; {_expected(chosen)}")
    model = build_network(chosen)
    _load_strict(model, obj, path, chosen)
    prefix = ARCHITECTURES[chosen].published_file.rsplit("-", 1)[1].split(".")[0]  # type: ignore[union-attr]
    return LoadedDetector(model.eval(), chosen, ARCHITECTURES[chosen].classes, digest, digest.startswith(prefix), {})


# A pickle starts with its PROTO opcode (0x80) and the protocol number; ``torch.save``'s own files
# are zip archives ("PK"), and its legacy format's first pickle is a magic number (a LONG1 of 10 bytes).
_TORCH_LEGACY_START = b"\x80\x02\x8a\x0a"


def _is_plain_pickle(path: Path) -> bool:
    """Whether ``path`` is a pickle written by ``pickle.dump`` (not by ``torch.save``)."""
    with open(path, "rb") as fh:
        head = fh.read(4)
    return len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5 and not head.startswith(_TORCH_LEGACY_START)


def _load_file(path: Path, trust: bool) -> object:
    """The object in a weights file: ``weights_only`` loading, or a full unpickling when ``trust``.

    ``torch.load`` reads only ``torch.save``'s formats, so a plain pickle (``pickle.dump``) is
    said to be one, and is loaded with :mod:`pickle` when the user trusts it.
    """
    import pickle

    hint = TRUST_HINT.replace("--trust-checkpoint", "--trust-weights")
    if path.stat().st_size and _is_plain_pickle(path):
        if not trust:
            raise WeightsError(
                f"weights file {path} is a plain Python pickle (pickle.dump, not torch.save): it holds "
                f"Python objects, and loading it would run code from the file; refused; {hint}"
            )
        try:
            with open(path, "rb") as fh:
                return pickle.load(fh)  # noqa: S301 - the user passed --trust-weights
        except Exception as exc:  # a trusted pickle may raise anything while it runs
            raise WeightsError(f"weights file {path}: unpickling it failed ({type(exc).__name__}: {exc})") from None
    try:
        return safe_torch_load(path, trust=trust)
    except CheckpointError as exc:
        raise WeightsError(
            str(exc).replace("checkpoint ", "weights file ", 1).replace("--trust-checkpoint", "--trust-weights")
        ) from None


def _demo_network(path: Path, obj: dict) -> DemoDetectorConfig:
    """The :class:`DemoDetectorConfig` of a demo detector file's ``network`` block, each field checked.

    A malformed block (not a mapping, an unknown or mistyped field) raises :class:`WeightsError`
    naming the file and the field, instead of failing somewhere inside the network's constructor.
    """
    from dataclasses import fields

    net = obj.get("network")
    if not isinstance(net, dict):
        raise WeightsError(
            f"{path} [network]: {type(net).__name__} where a demo detector file holds a mapping of the network's sizes"
        )
    known = {f.name: f for f in fields(DemoDetectorConfig)}
    defaults = DemoDetectorConfig()
    values: dict[str, object] = {}
    for name, value in net.items():
        if name not in known:
            raise WeightsError(
                f"{path} [network.{name}]: not a field of the demo detector's network ({', '.join(known)})"
            )
        default = getattr(defaults, name)
        if isinstance(default, tuple):
            item = str if name == "classes" else int
            ok = (
                isinstance(value, (list, tuple))
                and len(value) > 0
                and all(isinstance(v, item) and not isinstance(v, bool) and (item is str or v > 0) for v in value)
            )
            if not ok:
                what = "names" if item is str else "positive integers"
                raise WeightsError(f"{path} [network.{name}]: {value!r} is not a non-empty list of {what}")
            value = tuple(value)
        elif not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
            raise WeightsError(f"{path} [network.{name}]: {value!r} is not a positive integer")
        values[name] = value
    classes = values.get("classes", defaults.classes)
    if len(classes) < 2:  # type: ignore[arg-type]
        raise WeightsError(
            f"{path} [network.classes]: {list(classes)!r} names no class besides the "  # type: ignore[call-overload]
            "background"
        )
    return DemoDetectorConfig(**values)  # type: ignore[arg-type]


def write_demo_detector(path: str | Path, model: nn.Module, network: DemoDetectorConfig, training: dict) -> Path:
    """Save a demo detector, atomically, in the format :func:`load_detector` reads.

    The file holds the weights, the sizes, the classes and the training record.
    """
    import json
    from dataclasses import asdict

    return atomic_torch_save(
        {
            "format": DEMO_CHECKPOINT_FORMAT,
            "arch": "maskrcnn_demo",
            "network": json.loads(json.dumps(asdict(network))),
            "state_dict": model.state_dict(),
            "training": training,
        },
        path,
    )


@dataclass
class Prediction:
    """One image's detections: ``boxes [N, 4]`` (x1, y1, x2, y2 pixels), ``labels`` (N names),
    ``scores [N]`` in ``[0, 1]``, ``masks [N, H, W]`` bool."""

    boxes: np.ndarray
    labels: list[str]
    scores: np.ndarray
    masks: np.ndarray


class TorchvisionDetector:
    """A loaded Mask R-CNN as a function of a batch of ``[H, W, 3]`` uint8 RGB images.

    Mask probabilities are cut at ``mask_threshold`` (0.5, Detectron2's and torchvision's
    choice). Class ids become names through the detector's class list.
    """

    def __init__(self, loaded: LoadedDetector, device: str = "cpu", mask_threshold: float = 0.5) -> None:
        self.loaded = loaded
        self.device = torch.device(device)
        self.model = loaded.model.to(self.device)
        self.mask_threshold = mask_threshold

    @torch.no_grad()
    def __call__(self, images: list[np.ndarray]) -> list[Prediction]:
        x = [
            torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1).float().div(255.0).to(self.device)
            for im in images
        ]
        out = []
        for o in self.model(x):
            labels = [
                self.loaded.classes[int(i)] if int(i) < len(self.loaded.classes) else f"class_{int(i)}"
                for i in o["labels"].tolist()
            ]
            masks = (o["masks"][:, 0] >= self.mask_threshold).cpu().numpy()
            out.append(
                Prediction(
                    o["boxes"].cpu().numpy().astype(np.float64),
                    labels,
                    o["scores"].cpu().numpy().astype(np.float64),
                    masks,
                )
            )
        return out
