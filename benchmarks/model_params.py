"""Parameter counts of every method at its paper and demo configurations.

Usage: python benchmarks/model_params.py
"""

from __future__ import annotations

from supnerf_bench.models.methods import METHODS, get_method
from supnerf_bench.models.model import ObjectReconstructor


def parameter_counts(name: str, preset: str) -> dict[str, int]:
    """Parameters per part; per-instance training codes are left out (they are not used at test time)."""
    model = ObjectReconstructor(get_method(name, preset), num_instances=1)
    parts = {"encoder": model.encoder, "decoder": model.decoder}
    if model.refiner is not None:
        parts["refiner"] = model.refiner
    # A part a method does not have (CodeNeRF's encoder, PNet's decoder) counts 0.
    counts = {k: sum(p.numel() for p in m.parameters()) if m is not None else 0 for k, m in parts.items()}
    counts["total"] = sum(counts.values())
    return counts


def main() -> None:
    print(f"{'method':<12} {'preset':<6} {'encoder':>10} {'refiner':>9} {'decoder':>9} {'total (M)':>10}")
    for name in METHODS:
        for preset in ("paper", "demo"):
            c = parameter_counts(name, preset)
            print(
                f"{name:<12} {preset:<6} {c['encoder']:>10,} {c.get('refiner', 0):>9,} {c['decoder']:>9,} "
                f"{c['total'] / 1e6:>10.2f}"
            )
    print("paper (SPEC 7): SUP-NeRF 49.8 M; AutoRF+FCOS3D 91.1 M including the detector")


if __name__ == "__main__":
    main()
