"""The toolkit protocol's options: its render and ablation settings, and the controlled test-time variants.

Declared with :func:`supnerf_bench.options.option`; :class:`supnerf_bench.run.config.RunConfig` holds them
as its ``toolkit`` and ``variants`` sections. The functions that apply the variants are in
:mod:`supnerf_bench.protocols.variants`. Needs no torch.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import ClassVar, Literal, get_args

from supnerf_bench.models.registry import SAMPLING_MODES
from supnerf_bench.options import flag_of, option

Precision = Literal["auto", "float32", "bfloat16", "tf32"]
PRECISIONS: tuple[str, ...] = get_args(Precision)
TestTimePoseModule = Literal["pnp"]
TEST_TIME_POSE_MODULES: tuple[str, ...] = get_args(TestTimePoseModule)
InitAxis = Literal["vertical", "random"]
INIT_AXES: tuple[str, ...] = get_args(InitAxis)
PoseFrame = Literal["o2c", "c2o"]
POSE_FRAMES: tuple[str, ...] = get_args(PoseFrame)
PoseTranslation = Literal["absolute", "relative"]
POSE_TRANSLATIONS: tuple[str, ...] = get_args(PoseTranslation)
BoxCode = Literal["roi", "pixels"]
BOX_CODES: tuple[str, ...] = get_args(BoxCode)
EncoderBN = Literal["running", "per-image"]
ENCODER_BN: tuple[str, ...] = get_args(EncoderBN)
RotationUpdate = Literal["compose", "additive"]
ROTATION_UPDATES: tuple[str, ...] = get_args(RotationUpdate)
DepthMetric = Literal["z", "ray"]
DEPTH_METRICS: tuple[str, ...] = get_args(DepthMetric)


@dataclass(frozen=True)
class ToolkitOptions:
    """Options of the toolkit protocol (refused by the release protocol, which has the release's fixed settings)."""

    protocols: ClassVar[tuple[str, ...]] = ("toolkit",)
    title: ClassVar[str] = "toolkit protocol"

    freeze_pose: bool = option(False, "optimise codes only (the paper's PF ablation)", results=True)
    pose_module: TestTimePoseModule | None = option(
        None, "ablation: corners + PnP instead of the trained refiner", TEST_TIME_POSE_MODULES, results=True
    )
    refiner_iterations: int | None = option(None, "ablation: refiner iterations at test time", results=True)
    sampling: str | None = option(
        None,
        "samples through the decoder: sphere (the paper's protocol, default), packed (only those that can "
        "contribute, all objects in one pass), box (packed, inside the box only)",
        SAMPLING_MODES,
        results=True,
    )
    min_weight: float | None = option(
        None, "packed/box: skip samples whose compositing weight is below this (e.g. 1e-4)", results=True
    )
    precision: Precision | None = option(
        None,
        "decoder precision: float32 (default, exact), bfloat16, tf32 (TensorFloat-32 matmuls: the release "
        "protocol on CUDA only), or auto (bfloat16 only where the hardware multiplies it natively: AMX or "
        "AVX512-BF16 on a CPU, compute capability 8.0+ on CUDA; else tf32 on CUDA or float32); the resolved one "
        "is recorded in run_settings.json. The one option of this section the release protocol reads too",
        PRECISIONS,
        results=True,
        protocols=("toolkit", "release"),
    )


@dataclass(frozen=True)
class TestTimeVariants:
    """The controlled variants of one run (docs/claims.md).

    The functions that apply them are in :mod:`~supnerf_bench.protocols.variants`.
    """

    __test__ = False  # not a pytest test class, whatever its name
    protocols: ClassVar[tuple[str, ...]] = ("toolkit",)
    title: ClassVar[str] = "controlled variants (docs/claims.md)"

    init_rotation_deg: float | None = option(
        None, "with --init gt: start X degrees (geodesic) from the true rotation", metavar="X", results=True
    )
    init_axis: InitAxis | None = option(
        None,
        "axis of --init-rotation-deg: the object's vertical axis (default) or a random one per object",
        INIT_AXES,
        results=True,
    )
    init_depth_ratio: float | None = option(
        None, "with --init gt: start at R times the true distance along the centre's ray", metavar="R", results=True
    )
    pose_frame: PoseFrame = option(
        "o2c",
        "pose variables of test-time optimisation: object-to-camera (default) or camera-to-object",
        POSE_FRAMES,
        results=True,
    )
    pose_translation: PoseTranslation = option(
        "absolute",
        "translation variables: metres (default) or image position + log depth ratio (O2C)",
        POSE_TRANSLATIONS,
        results=True,
    )
    intrinsics_scale: float | None = option(
        None,
        "test on a camera with A times the focal length (crops, ROI and lidar pixels transformed)",
        metavar="A",
        results=True,
    )
    box_code: BoxCode = option(
        "roi",
        "refiner box code: ROI-normalised (as trained) or in the native camera's pixels (ablation)",
        BOX_CODES,
        results=True,
    )
    encoder_bn: EncoderBN = option(
        "running",
        "BatchNorm statistics: running (default) or of each image alone (the release)",
        ENCODER_BN,
        results=True,
    )
    refiner_rotation_update: RotationUpdate = option(
        "compose",
        "refiner rotation update: composed (the paper) or added rotation vectors (the release)",
        ROTATION_UPDATES,
        results=True,
    )
    depth_metric: DepthMetric = option(
        "z",
        "DE of rendered z-depth (default) or ray distance (the release) against lidar z-depth",
        DEPTH_METRICS,
        results=True,
    )

    def non_default(self) -> dict:
        """The options that differ from the plain runner (what enters the settings fingerprint)."""
        default = TestTimeVariants()
        return {
            f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(default, f.name)
        }

    @property
    def perturbs_init(self) -> bool:
        return self.init_rotation_deg is not None or self.init_depth_ratio is not None

    def check_ranges(self) -> None:
        """The numeric options alone, each finite and in range (``run`` checks them before loading anything)."""
        # NaN fails every comparison, so each test is written as "not inside the range".
        if self.init_rotation_deg is not None and not 0.0 <= self.init_rotation_deg <= 180.0:
            raise ValueError(f"--init-rotation-deg {self.init_rotation_deg}: must lie in 0..180")
        if self.init_depth_ratio is not None and not (
            math.isfinite(self.init_depth_ratio) and self.init_depth_ratio > 0
        ):
            raise ValueError(f"--init-depth-ratio {self.init_depth_ratio}: must be a positive number")
        if self.intrinsics_scale is not None and not (
            math.isfinite(self.intrinsics_scale) and 0.05 <= self.intrinsics_scale <= 20.0
        ):
            raise ValueError(f"--intrinsics-scale {self.intrinsics_scale}: must lie in 0.05..20")

    def check(self, init: str, freeze_pose: bool, has_refiner: bool) -> None:
        """One clear ``ValueError`` for a bad or contradictory combination (the CLI prints it, exit 2)."""
        for f in fields(self):
            value, allowed = getattr(self, f.name), f.metadata.get("choices")
            if allowed and value is not None and value not in allowed:
                raise ValueError(f"{flag_of(f)} {value!r}: one of {', '.join(allowed)}")
        if self.perturbs_init and init != "gt":
            opt = "--init-rotation-deg" if self.init_rotation_deg is not None else "--init-depth-ratio"
            raise ValueError(f"{opt} perturbs the true pose: it needs --init gt (got --init {init})")
        if self.init_axis is not None and self.init_rotation_deg is None:
            raise ValueError("--init-axis needs --init-rotation-deg")
        self.check_ranges()
        if self.pose_translation == "relative" and self.pose_frame == "c2o":
            raise ValueError(
                "--pose-translation relative is the object centre's image position and depth: "
                "an O2C parametrisation (not with --pose-frame c2o)"
            )
        if freeze_pose and (self.pose_frame != "o2c" or self.pose_translation != "absolute"):
            raise ValueError("--pose-frame/--pose-translation: the pose is not optimised with --freeze-pose")
        if not has_refiner and (self.box_code != "roi" or self.refiner_rotation_update != "compose"):
            opt = "--box-code" if self.box_code != "roi" else "--refiner-rotation-update"
            raise ValueError(f"{opt}: a setting of the pose refiner; this model has none")

    def as_dict(self) -> dict:
        return asdict(self)
