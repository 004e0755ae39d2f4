"""Claim 4: the cross-task shortcut helps (``tab:ablation:model:training``).

The demo configuration trained twice from scratch for a short schedule
(``benchmarks/claims-supnerf-short.yaml``), with and without ``--no-shortcut``, on the mini world's
nuScenes train split, seed 0; FF on the val objects and FF + 50 iterations on a subset.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from supnerf_bench.claims.base import Claim, ClaimSection
from supnerf_bench.claims.plan import FF_ONLY, N_FF, N_TTO, TTO, PlanContext, planned, shared_manifest, training_seconds
from supnerf_bench.claims.runs import ClaimsFolder, summary_row
from supnerf_bench.claims.verdicts import VerdictConfig, verdict_shortcut
from supnerf_bench.evaluation.conventions import iteration_label

ROOT = Path(__file__).resolve().parents[2]  # the checkout: benchmarks/claims.py runs from one
TRAIN_CARD = ROOT / "benchmarks" / "claims-supnerf-short.yaml"
VARIANTS = ("sc", "nosc")  # with and without the shortcut
MODELS = ("w/o shortcut", "with shortcut")


def train_variant(ctx: PlanContext, variant: str, manifest_path: Path) -> None:
    """Train (or resume) one of the two models and record it in the manifest's ``trainings``."""
    from supnerf_bench.models.methods import get_method
    from supnerf_bench.models.train import train

    cfg = get_method("supnerf", preset="demo", config_path=TRAIN_CARD)
    cfg.encoder.shortcut = variant == "sc"
    folder = ctx.train_dir / f"supnerf-{variant}"
    summary = train(cfg, ctx.tables["nuscenes-train"], folder, progress=False, log=lambda _m: None)
    with shared_manifest(manifest_path) as manifest:
        prior = manifest["trainings"].get(variant, {})
        manifest["trainings"][variant] = {
            "folder": str(folder),
            "steps": summary["steps"],
            "shortcut": variant == "sc",
            "data": str(ctx.tables["nuscenes-train"]),
            "card": str(TRAIN_CARD.relative_to(ROOT)),
            # A resumed (already finished) training reports ~0 s: keep the first measurement.
            "seconds": (prior.get("seconds") or training_seconds(folder))
            if summary["resumed_from"] == summary["steps"]
            else summary["seconds"],
            "parameters": summary["parameters"],
        }
    print(f"train {variant}: {manifest['trainings'][variant]['seconds']} s", flush=True)


def shortcut_rows(d: pd.DataFrame) -> list[dict]:
    rows = []
    for (model, stage), g in d.groupby(["c_model", "c_stage"]):
        for k in sorted(g.iteration.unique()):
            if stage == "ff" or k > 0:
                rows.append(
                    {
                        "model": "with shortcut" if model == "sc" else "w/o shortcut",
                        "stage": stage,
                        "iteration": iteration_label(k),
                        **summary_row(g, int(k)),
                    }
                )
    return rows


def _ff(t: pd.DataFrame, column: str) -> dict[str, float]:
    return {m: t[(t.model == m) & (t.stage == "ff")][column].iloc[0] for m in MODELS}


class Shortcut(Claim):
    id = "4"

    def plan(self, ctx: PlanContext) -> list[dict]:
        runs = []
        for variant in VARIANTS:
            c = ctx.train_dir / f"supnerf-{variant}"
            base = {"method": "supnerf", "data": ctx.tables["nuscenes"], "checkpoint": c}
            runs.append(
                planned(self.id, f"{variant}-ff", {"model": variant, "stage": "ff"}, **base, **FF_ONLY, limit=N_FF)
            )
            runs.append(
                planned(self.id, f"{variant}-tto", {"model": variant, "stage": "tto"}, **base, **TTO, limit=N_TTO)
            )
        return runs

    def priority(self, condition: dict) -> int:
        return 4  # after the trainings, the slowest part

    def prepare(self, ctx: PlanContext, manifest_path: Path) -> None:
        for variant in VARIANTS:
            train_variant(ctx, variant, manifest_path)

    def experiment(self, steps: dict) -> str:
        return (
            "The demo configuration trained twice from scratch (a short training: "
            f"{steps.get('sc', '?')} steps, `benchmarks/claims-supnerf-short.yaml`), on the same data "
            "(nuScenes-synth train split of the mini world) with the same seed, with and without the "
            "cross-task shortcut (`supbench train --no-shortcut`); then FF on the val objects and FF + 50 "
            "iterations on a subset."
        )

    def analyse(self, runs: ClaimsFolder, config: VerdictConfig) -> ClaimSection:
        tr = runs.manifest.get("trainings", {})
        s = ClaimSection(self.id, self.experiment({k: v.get("steps") for k, v in tr.items()}))
        rows = shortcut_rows(runs.claim(self.id))
        if not rows:
            return s.not_run("the trainings or their runs did not finish")
        t = pd.DataFrame(rows)
        s.tables["claim4_shortcut"] = t
        for v in VARIANTS:
            if v in tr:
                s.notes.append(
                    f"Training {'with' if v == 'sc' else 'without'} the shortcut: {tr[v].get('steps')} steps in "
                    f"{tr[v].get('seconds') or float('nan'):.0f} s on one thread."
                )
        try:
            ff = _ff(t, "RE mean (deg)")
            last = t[t.stage == "tto"].iteration.map(lambda x: int(x[:-2])).max()
            r50 = {
                m: t[(t.model == m) & (t.stage == "tto") & (t.iteration == f"{last}it")]["RE mean (deg)"].iloc[0]
                for m in MODELS
            }
        except (IndexError, ValueError):
            return s.not_run("one of the four runs is missing")
        s.verdict = verdict_shortcut((ff[MODELS[0]], ff[MODELS[1]]), (r50[MODELS[0]], r50[MODELS[1]]), config)
        med = _ff(t, "RE median (deg)")
        s.notes.append(
            f"Both short trainings are far from converged (FF RE median {med['w/o shortcut']:.1f} deg without, "
            f"{med['with shortcut']:.1f} deg with the shortcut; the 3000-step demo checkpoint: the FF runs of "
            "claim 3 at scale 1): one seed of undertrained models, so a difference of this size says little."
        )
        return s

    def account(self, section: ClaimSection, manifest: dict) -> None:
        super().account(section, manifest)
        section.seconds += sum(float(t.get("seconds") or 0) for t in manifest.get("trainings", {}).values())
