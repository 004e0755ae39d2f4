"""Can BootInv's GAN be trained on this CPU? A scaled-down attempt, resumable, with its curves.

BootInv's generator (:mod:`supnerf_bench.methods.bootinv.generator`) is a triplane StyleGAN2 trained
adversarially on masked object crops; the authors train it on GPUs (their checkpoint's name says
300,000 iterations for the encoder). This script does what can be done here:

1. ``--measure``: one generator forward + backward at the authors' size (512-wide, 3 x 32 x 256 x 256
   planes, 128 x 128 renders, 64 + 64 samples per ray), timed, for the projection.
2. A training of a scaled-down generator (``GeneratorConfig`` sizes below) against a small
   discriminator on the object table's crops, the recipe reduced to its core: the non-saturating
   logistic loss, lazy R1 on reals, Adam (0, 0.99), an EMA of the generator, the fake cameras drawn
   from the real poses (pose-conditioned rendering, as BootInv's training on posed crops), the
   discriminator seeing RGB composited on white and the alpha (mask) channel. Left out: ADA, path
   length regularisation, the progressive resolution and the NOCS encoder's bootstrapping.

Every random draw of step ``k`` comes from generators seeded by ``(seed, k)``; a checkpoint holds the
networks, the optimisers and the step, so an interrupted run resumes exactly. Writes ``OUT/metrics.jsonl``
(one line per logged step), ``OUT/checkpoint.pt``, ``OUT/curves.png`` and ``OUT/samples.png`` (the EMA
generator at fixed latents and real poses beside the real crops).

    python benchmarks/bootinv_gan_attempt.py --data TABLE --out OUT [--steps N] [--measure]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from supnerf_bench.fileio import atomic_torch_save
from supnerf_bench.hardware import cpu_description
from supnerf_bench.methods.bootinv.generator import GeneratorConfig, TriplaneGenerator
from supnerf_bench.methods.bootinv.inputs import crop_sample
from supnerf_bench.methods.bootinv.pose import o2c_to_cam2world
from supnerf_bench.methods.bootinv.rendering import RenderConfig, render
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.protocols.release import row_to_full_inputs

# The scaled-down generator: about 1/60 of the authors' parameters, 32 x 32 planes and renders.
SMALL = GeneratorConfig(
    latent_dim=128,
    w_dim=128,
    plane_resolution=32,
    plane_channels=16,
    channel_base=2048,
    channel_max=128,
    decoder_hidden=32,
    colour_hidden=64,
)


@dataclasses.dataclass
class AttemptConfig:
    size: int = 32  # render and crop side
    samples: int = 16  # coarse samples per ray (as many fine ones)
    batch: int = 8
    steps: int = 600
    lr: float = 0.002
    r1_gamma: float = 1.0
    r1_every: int = 4
    ema_beta: float = 0.99
    # VolSDF's lower bound on the Laplace scale (normalised units; 0: none, the evaluation code's raw beta):
    # without it beta fell from 0.1 to 0.001 in 250 steps and the density's gradient (1 / beta^2) blew up.
    beta_min: float = 0.0
    log_every: int = 10
    checkpoint_every: int = 50
    seed: int = 0


class Discriminator(nn.Module):
    """``[B, 4, S, S]`` (RGB in [-1, 1] on white, alpha in [0, 1]) -> ``[B]`` logits: strided convs with
    leaky ReLUs halving the side down to 4 x 4, then a linear layer."""

    def __init__(self, size: int, width: int = 32) -> None:
        super().__init__()
        layers: list[nn.Module] = [nn.Conv2d(4, width, 3, padding=1), nn.LeakyReLU(0.2)]
        channels, side = width, size
        while side > 4:
            out = min(channels * 2, 256)
            layers += [nn.Conv2d(channels, out, 3, stride=2, padding=1), nn.LeakyReLU(0.2)]
            channels, side = out, side // 2
        self.features = nn.Sequential(*layers)
        self.head = nn.Linear(channels * 16, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x).flatten(1))[:, 0]


class RealCrops:
    """The table's objects as the fork crops them (square box of the projected true box, white off the
    mask), at ``size``: images ``[N, 4, S, S]``, and each one's camera (``cam2world [N, 4, 4]``, normalised
    focal ``[N]``, centre ``[N, 2]``)."""

    def __init__(self, table: ObjectTable, size: int) -> None:
        images, cams, focals, centres = [], [], [], []
        for i, r in enumerate(table.rows):
            image, labels, depth = row_to_full_inputs(table, i)
            crop = crop_sample(
                image.numpy(), labels.numpy(), depth, np.reshape(r["K"], (3, 3)), np.asarray(r["box2d_gt"]), size
            )
            images.append(torch.cat([crop.image.permute(2, 0, 1), crop.mask[None]], 0))
            R = torch.tensor(r["R_o2c"], dtype=torch.float64).reshape(1, 3, 3)
            T = torch.tensor(r["T_o2c"], dtype=torch.float64).reshape(1, 3)
            cams.append(o2c_to_cam2world(R, T).float()[0])
            focals.append(crop.focal.float())
            centres.append(crop.center.float())
        self.images, self.cams = torch.stack(images), torch.stack(cams)
        self.focals, self.centres = torch.stack(focals), torch.stack(centres)


def render_fakes(gen: TriplaneGenerator, z: torch.Tensor, reals: RealCrops, idx: torch.Tensor, cfg: AttemptConfig):
    """``[B, 4, S, S]`` renders of latents ``z [B, latent_dim]`` at the cameras of real crops ``idx``."""
    out = render(
        gen,
        gen.latent_to_ws(z),
        reals.cams[idx],
        reals.focals[idx],
        reals.centres[idx],
        cfg.size,
        cfg.size,
        RenderConfig(depth_samples_per_ray=cfg.samples),
    )
    return torch.cat([out.rgb.permute(0, 3, 1, 2), out.alpha[:, None]], 1)


def step_generators(seed: int, step: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(np.random.SeedSequence([seed, step]).generate_state(1)[0]))


@dataclasses.dataclass
class Networks:
    """The generator, its EMA, the discriminator and both optimisers."""

    gen: TriplaneGenerator
    ema: TriplaneGenerator
    disc: Discriminator
    opt_g: torch.optim.Adam
    opt_d: torch.optim.Adam

    def state(self) -> dict:
        """The networks' and optimisers' state dicts, by the checkpoint's keys."""
        return {
            "gen": self.gen.state_dict(),
            "ema": self.ema.state_dict(),
            "disc": self.disc.state_dict(),
            "opt_g": self.opt_g.state_dict(),
            "opt_d": self.opt_d.state_dict(),
        }


@dataclasses.dataclass
class StepResult:
    """What one training step logs: its losses, logits and the batches' mean alpha."""

    d_loss: torch.Tensor
    g_loss: torch.Tensor
    r1: torch.Tensor
    d_real: torch.Tensor
    d_fake: torch.Tensor
    fake: torch.Tensor
    real: torch.Tensor


def build_networks(cfg: AttemptConfig) -> Networks:
    """The scaled-down generator (its EMA a copy), the discriminator, and Adam (0, 0.99) for both."""
    gen, disc = TriplaneGenerator(dataclasses.replace(SMALL)), Discriminator(cfg.size)
    ema = TriplaneGenerator(dataclasses.replace(SMALL))
    ema.load_state_dict(gen.state_dict())
    opt_g = torch.optim.Adam(gen.parameters(), lr=cfg.lr, betas=(0.0, 0.99))
    opt_d = torch.optim.Adam(disc.parameters(), lr=cfg.lr, betas=(0.0, 0.99))
    return Networks(gen, ema, disc, opt_g, opt_d)


def resume(nets: Networks, ckpt_path: Path, cfg: AttemptConfig, log=print) -> int:
    """Load ``ckpt_path`` into ``nets`` if it exists (refusing another configuration); the step to start at."""
    if not ckpt_path.exists():
        return 0
    ckpt = torch.load(ckpt_path, weights_only=True)  # our own file, tensors only
    if ckpt["config"] != dataclasses.asdict(cfg) | {"steps": ckpt["config"]["steps"]}:
        raise ValueError(f"{ckpt_path} was trained with another configuration; use a fresh --out")
    for module, key in (
        (nets.gen, "gen"),
        (nets.ema, "ema"),
        (nets.disc, "disc"),
        (nets.opt_g, "opt_g"),
        (nets.opt_d, "opt_d"),
    ):
        module.load_state_dict(ckpt[key])
    start = int(ckpt["step"])
    log(f"resuming from step {start}")
    return start


def train_step(
    nets: Networks, reals: RealCrops, n_real: int, step: int, cfg: AttemptConfig, log=print
) -> StepResult | None:
    """One discriminator and one generator step, every draw from ``(seed, step)``; None if the render diverged."""
    g = step_generators(cfg.seed, step)
    real_idx = torch.randint(n_real, (cfg.batch,), generator=g)
    cam_idx = torch.randint(n_real, (cfg.batch,), generator=g)
    z = torch.randn(cfg.batch, SMALL.latent_dim, generator=g)
    torch.manual_seed(int(torch.randint(2**31 - 1, (1,), generator=g)))  # the renderer's jitter
    # Discriminator: logistic loss on reals and (detached) fakes, lazy R1 on reals.
    real = reals.images[real_idx].clone().requires_grad_(step % cfg.r1_every == 0)
    fake = render_fakes(nets.gen, z, reals, cam_idx, cfg)
    if not bool(torch.isfinite(fake).all()):
        # A NaN render would reach grid_sample's backward with NaN coordinates (a crash on the CPU).
        log(f"step {step + 1}: the generator's render is not finite: the training diverged; stopping")
        return None
    d_real, d_fake = nets.disc(real), nets.disc(fake.detach())
    d_loss = F.softplus(d_fake).mean() + F.softplus(-d_real).mean()
    r1 = torch.zeros(())
    if step % cfg.r1_every == 0:
        (grad,) = torch.autograd.grad(d_real.sum(), real, create_graph=True)
        r1 = grad.square().sum((1, 2, 3)).mean()
        d_loss = d_loss + 0.5 * cfg.r1_gamma * cfg.r1_every * r1
    nets.opt_d.zero_grad(set_to_none=True)
    d_loss.backward()
    nets.opt_d.step()
    # Generator: non-saturating loss through the same renders.
    g_loss = F.softplus(-nets.disc(fake)).mean()
    nets.opt_g.zero_grad(set_to_none=True)
    g_loss.backward()
    nets.opt_g.step()
    if cfg.beta_min > 0:
        with torch.no_grad():
            nets.gen.beta.clamp_(min=cfg.beta_min)
    with torch.no_grad():
        for pe, p in zip(nets.ema.parameters(), nets.gen.parameters()):
            pe.lerp_(p, 1 - cfg.ema_beta)
    return StepResult(d_loss, g_loss, r1, d_real, d_fake, fake, real)


def metrics_line(done: int, result: StepResult, seconds: float) -> dict:
    """The ``metrics.jsonl`` line of step ``done``."""
    return {
        "step": done,
        "d_loss": float(result.d_loss.detach()),
        "g_loss": float(result.g_loss.detach()),
        "r1": float(result.r1.detach()),
        "d_real": float(result.d_real.detach().mean()),
        "d_fake": float(result.d_fake.detach().mean()),
        "fake_alpha_mean": float(result.fake[:, 3].detach().mean()),
        "real_alpha_mean": float(result.real[:, 3].detach().mean()),
        "seconds": seconds,
    }


def train(data: Path, out: Path, cfg: AttemptConfig, log=print) -> None:
    """Train (or resume) the scaled-down GAN on ``data``'s crops into ``out``, then draw its figures."""
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    table = ObjectTable(data)
    reals = RealCrops(table, cfg.size)
    nets = build_networks(cfg)
    ckpt_path = out / "checkpoint.pt"
    start = resume(nets, ckpt_path, cfg, log)
    params = sum(p.numel() for p in nets.gen.parameters())
    log(
        f"{len(table)} real crops at {cfg.size} px; generator {params / 1e6:.2f} M parameters; "
        f"steps {start}..{cfg.steps}"
    )
    t0 = time.perf_counter()
    with open(out / "metrics.jsonl", "a") as metrics:
        for step in range(start, cfg.steps):
            result = train_step(nets, reals, len(table), step, cfg, log)
            if result is None:
                metrics.write(json.dumps({"step": step + 1, "diverged": True}) + "\n")
                break
            done = step + 1
            if done % cfg.log_every == 0 or done == cfg.steps:
                line = metrics_line(done, result, time.perf_counter() - t0)
                metrics.write(json.dumps(line) + "\n")
                metrics.flush()
                log(" ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in line.items()))
            if done % cfg.checkpoint_every == 0 or done == cfg.steps:
                atomic_torch_save(
                    {**nets.state(), "step": done, "config": dataclasses.asdict(cfg)},
                    ckpt_path,
                )
    figures(out, nets.ema, reals, cfg)


def figures(out: Path, ema: TriplaneGenerator, reals: RealCrops, cfg: AttemptConfig) -> None:
    """``curves.png`` from ``metrics.jsonl``; ``samples.png``: 8 real crops over 8 EMA renders at their poses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # A resumed run logs again the steps after its checkpoint: the last line of each step counts.
    by_step = {r["step"]: r for r in map(json.loads, (out / "metrics.jsonl").read_text().splitlines()) if "d_loss" in r}
    rows = [by_step[k] for k in sorted(by_step)]
    steps = [r["step"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    for key in ("d_loss", "g_loss"):
        axes[0].plot(steps, [r[key] for r in rows], label=key)
    axes[0].axhline(2 * math.log(2), ls=":", c="k", lw=0.8, label="D at chance (2 ln 2)")
    axes[0].set_title("losses")
    axes[1].plot(steps, [r["d_real"] for r in rows], label="D(real)")
    axes[1].plot(steps, [r["d_fake"] for r in rows], label="D(fake)")
    axes[1].set_title("discriminator logits")
    axes[2].plot(steps, [r["fake_alpha_mean"] for r in rows], label="fake")
    axes[2].plot(steps, [r["real_alpha_mean"] for r in rows], label="real")
    axes[2].set_title("mean mask / alpha coverage")
    for ax in axes:
        ax.set_xlabel("step")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    plt.close(fig)
    g = step_generators(cfg.seed, -1 % 2**31)
    idx = torch.randint(len(reals.images), (8,), generator=g)
    z = torch.randn(8, SMALL.latent_dim, generator=g)
    with torch.no_grad():
        torch.manual_seed(0)
        fake = render_fakes(ema.eval(), z, reals, idx, cfg)
    real = reals.images[idx]

    def rgb(x: torch.Tensor) -> np.ndarray:
        return ((x[:, :3].clamp(-1, 1) + 1) / 2).permute(0, 2, 3, 1).numpy()

    grid = np.concatenate([np.concatenate(list(rgb(real)), 1), np.concatenate(list(rgb(fake)), 1)], 0)
    plt.imsave(out / "samples.png", np.repeat(np.repeat(grid, 3, 0), 3, 1))


def measure_authors_size(log=print) -> None:
    """One forward + backward of the authors'-size generator and renderer (batch 1, 128 x 128)."""
    torch.manual_seed(0)
    gen = TriplaneGenerator()
    cam = o2c_to_cam2world(
        torch.eye(3, dtype=torch.float64)[None], torch.tensor([[0.0, 0.0, 8.0]], dtype=torch.float64)
    )
    cam = cam.float()
    z = torch.randn(1, gen.config.latent_dim)
    for trial in range(2):
        t0 = time.perf_counter()
        out = render(gen, gen.latent_to_ws(z), cam, torch.tensor([1.5]), None, 128, 128)
        out.rgb.mean().backward()
        log(f"authors' size, trial {trial + 1}: forward + backward {time.perf_counter() - t0:.1f} s (batch 1, 128 px)")
    log(f"generator parameters {sum(p.numel() for p in gen.parameters()) / 1e6:.1f} M")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, help="object table (supbench curate)")
    p.add_argument("--out", type=Path, default=Path("data/bootinv-gan"))
    p.add_argument("--steps", type=int, default=AttemptConfig.steps)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--lr", type=float, default=AttemptConfig.lr, help="Adam's rate of both networks")
    p.add_argument("--beta-min", type=float, default=AttemptConfig.beta_min, help="lower bound of the SDF's beta")
    p.add_argument("--measure", action="store_true", help="time the authors'-size generator instead")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(f"CPU: {cpu_description()}; torch {torch.__version__}; threads {args.threads}")
    if args.measure:
        measure_authors_size()
        return
    if args.data is None:
        p.error("--data is required for a training")
    train(args.data, args.out, AttemptConfig(steps=args.steps, lr=args.lr, beta_min=args.beta_min))


if __name__ == "__main__":
    main()
