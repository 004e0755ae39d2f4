"""The model zoo: methods as named presets, each its parts plus a config.

A method's card (``models/<name>.yaml`` at the repository top level) holds a
``paper`` configuration (the published one) and a ``demo`` configuration that
trains on a laptop CPU. Adding a method is one card and one entry in
:data:`supnerf_bench.models.registry.METHODS`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from supnerf_bench.models.decoder import DecoderConfig
from supnerf_bench.models.encoder import EncoderConfig
from supnerf_bench.models.refiner import RefinerConfig
from supnerf_bench.models.registry import CARD_DIR, METHODS


@dataclass
class RenderConfig:
    """How an ROI is rendered: a ``grid x grid`` image at test time, random rays in training.

    ``sampling`` says which of the ``samples`` points per ray (between the near and far points of
    the sphere of the box diagonal) go through the decoder (see ``ObjectReconstructor.render_rays``):
    ``sphere``, every one on every ray (the paper's protocol, the default of every preset);
    ``packed``, only those that can contribute (rays that hit the sphere; colour where the
    compositing weight exceeds ``min_weight``), all objects in one packed decoder call; ``box``,
    ``packed`` restricted to the object's box (exact only for a field empty outside the box).
    ``precision``: ``float32`` or ``bfloat16``: the decoder's precision (for a CPU with AMX, or CUDA).
    At test time the runner holds the frozen decoder weights in bfloat16
    (``ObjectReconstructor.set_decoder_precision``); in training it is autocast over float32 weights.

    ``support``: where the field may have density. ``sphere`` (the paper): anywhere the samples
    are; ``box``: the density is multiplied by :func:`~supnerf_bench.models.rendering.box_support_window`,
    1 inside the box, 0 beyond the box scaled by ``1 + support_margin``. A method trained with
    ``support: box`` renders the same with every ``sampling``, and ``box`` skips what is 0.
    """

    grid: int = 32
    samples: int = 64
    margin: float = 5.0
    train_rays: int = 1024
    background: float = 0.0
    sampling: str = "sphere"
    min_weight: float = 0.0
    precision: str = "float32"
    support: str = "sphere"
    support_margin: float = 0.1


@dataclass
class LossConfig:
    """Loss weights of SPEC 5: RGB + w_occ occupancy + w_pose (direct + every refiner iteration).

    ``pose_loss``: ``corners``, the mean corner distance of each refiner pose (the paper), or
    ``disentangled``, the mean over three poses that each take one group (rotation, image-plane
    centre, depth) from the prediction and the rest from the truth
    (:func:`~supnerf_bench.models.pose_ops.pose_with_parts`), which a short CPU training needs.

    ``w_rotation``: adds, to every refiner iteration's corner loss, this many times its geodesic rotation
    error in radians (:func:`~supnerf_bench.models.pose_ops.geodesic_angle`; the corner loss is in pixels
    of the encoder's input, so the weight is pixels per radian). 0 (the paper) leaves it out. Why: the
    corner loss hardly moves a front/back-flipped pose (its slope fades at 180 degrees), the angle does.
    """

    w_occ: float = 0.1
    w_pose: float = 0.01
    pose_loss: str = "corners"
    w_rotation: float = 0.0


@dataclass
class TrainConfig:
    lr: float = 1e-4
    weight_decay: float = 1e-2
    batch_size: int = 48
    steps: int = 40_000
    log_every: int = 10
    checkpoint_every: int = 500
    seed: int = 0
    amp: bool = False
    grad_clip: float = 0.0  # max global gradient norm; 0 = no clipping (the release does not clip)
    # ``constant`` (the release) or ``cosine``: lr * (0.1 + 0.9 * (1 + cos(pi * step / steps)) / 2),
    # which a short run needs to settle instead of drifting out of its basin late in training.
    lr_schedule: str = "constant"
    # ROI jitter of the encoder's input and the pose loss (models.train.jittered_rois): the square ROI's
    # side times U(roi_scale), its centre moved by U(-roi_shift, roi_shift) pixels. (1, 1) and 0: none (the
    # release's default). The authors' released model: (0.9, 1.1) and 5 (their aug_box2d).
    roi_scale: tuple[float, float] = (1.0, 1.0)
    roi_shift: float = 0.0

    def __post_init__(self) -> None:
        self.roi_scale = tuple(float(v) for v in self.roi_scale)
        if len(self.roi_scale) != 2 or not 0 < self.roi_scale[0] <= self.roi_scale[1]:
            raise ValueError(f"train.roi_scale {list(self.roi_scale)}: two numbers, 0 < low <= high")
        if self.roi_shift < 0:
            raise ValueError(f"train.roi_shift {self.roi_shift}: pixels, >= 0")


@dataclass
class TestTimeConfig:
    """Test-time optimisation of codes and pose (SPEC 5)."""

    iters: int = 50
    lr_code: float = 0.02
    lr_pose: float = 0.01
    record: tuple[int, ...] = (0, 20, 50)
    optimise_pose: bool = True
    # Most samples in one render of the optimisation (0: no limit); larger batches render in ray chunks.
    max_points: int = 1 << 21


@dataclass
class MethodConfig:
    """Everything that defines a method.

    ``pose_module``: ``refiner`` (SUP-NeRF), ``direct`` (an MLP regressing the pose),
    ``none`` (AutoRF: the pose comes from the initialisation and NeRF gradients only).
    ``init``: ``random`` (the seeded sampler of SPEC 5), ``detections`` (a 3D detector's box) or
    ``pose-network`` (the pose a separately trained pose network gives, the paper's "+PNet").
    ``codes``: where the decoder's codes come from. ``encoder`` (AutoRF, SUP-NeRF): the mean of the
    encoder's code and the instance's embedding in training, of the encoder's code and the mean
    embedding at test time; ``embedding`` (CodeNeRF, an auto-decoder): the instance's embedding in
    training, the mean embedding at test time (the encoder's code branches are then not built).
    ``nerf``: False for a pose network alone (the paper's PNet, E + P): no decoder, trained on the
    pose loss only; it renders nothing and gives other methods their start (``--init pose-network``).

    The paper's ablation "Impact of object NeRF framework" in these terms: CodeNeRF (D) is
    ``codes: embedding, pose_module: none``; AutoRF (E+D) ``codes: encoder, pose_module: none``;
    SUP-NeRF (E+D+P) ``codes: encoder, pose_module: refiner``; PNet (E+P) ``nerf: false,
    pose_module: refiner``.
    """

    name: str
    pose_module: str = "refiner"
    init: str = "random"
    codes: str = "encoder"
    nerf: bool = True
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    refiner: RefinerConfig = field(default_factory=RefinerConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    test_time: TestTimeConfig = field(default_factory=TestTimeConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _build(cls: type, values: dict[str, Any] | None, where: str) -> Any:
    values = dict(values or {})
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown} for {cls.__name__}")
    if "record" in values:
        values["record"] = tuple(values["record"])
    return cls(**values)


def config_from_dict(name: str, data: dict[str, Any], where: str = "<config>") -> MethodConfig:
    """A :class:`MethodConfig` from a card section (nested dicts), checking every key."""
    parts = {
        "encoder": EncoderConfig,
        "decoder": DecoderConfig,
        "refiner": RefinerConfig,
        "render": RenderConfig,
        "loss": LossConfig,
        "train": TrainConfig,
        "test_time": TestTimeConfig,
    }
    top = {k: v for k, v in data.items() if k not in parts}
    unknown = sorted(set(top) - {"pose_module", "init", "codes", "nerf"})
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}")
    kwargs = {k: _build(cls, data.get(k), f"{where}.{k}") for k, cls in parts.items()}
    return MethodConfig(name=name, **top, **kwargs)


def load_card(name: str, card_dir: Path = CARD_DIR) -> dict:
    if name not in METHODS:
        raise KeyError(f"unknown method {name!r}: choose from {sorted(METHODS)}")
    path = card_dir / f"{name}.yaml"
    with open(path) as fh:
        return yaml.safe_load(fh)


def get_method(
    name: str, preset: str = "demo", config_path: str | Path | None = None, **overrides: Any
) -> MethodConfig:
    """The configuration of method ``name`` at ``preset`` (``demo`` or ``paper``).

    ``config_path`` replaces the card (a YAML with the same ``paper``/``demo`` layout, or a
    flat section); ``overrides`` are ``section__key=value`` pairs applied last.
    """
    if config_path is not None:
        with open(config_path) as fh:
            card = yaml.safe_load(fh)
        where = str(config_path)
    else:
        card = load_card(name)
        where = str(CARD_DIR / f"{name}.yaml")
    section = card.get(preset, card) if isinstance(card, dict) else None
    if not isinstance(section, dict):
        raise ValueError(f"{where}: no {preset!r} configuration")
    cfg = config_from_dict(name, section, f"{where}:{preset}")
    for key, value in overrides.items():
        part, _, attr = key.partition("__")
        target = getattr(cfg, part) if attr else cfg
        setattr(target, attr or part, value)
    return cfg
