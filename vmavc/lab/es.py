"""C trained by evolution strategies inside the dream: CMA-ES (World Models' own controller,
"VM-C") and PGPE with the optimal vector baseline (:mod:`vmavc.lab.pgpe`).

Both search over the flat parameter vector of the same controller that PPO trains (the
paper's linear layer on [z, h], or the ``width`` hidden-layer one), so the trained result is
an ordinary ``controller`` checkpoint that :class:`vmavc.agents.agent.Agent` evaluates in the
real env exactly as it evaluates PPO's. A candidate's fitness is its mean return over ``rollouts``
dream episodes, acting greedily (the real evaluation's rule); the whole population x rollouts
steps as one batched dream, each candidate's parameters applied to its own rows with
``torch.func.vmap``. Every ``eval_every`` generations (and at the end) the search
distribution's centre is scored on ``eval_rollouts`` fresh dream episodes; the best-scored
centre is the controller kept (World Models kept its best agent the same way).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch.func import functional_call, vmap
from tqdm import tqdm

from vmavc.checkpoint import check_env, load_checkpoint, save_checkpoint
from vmavc.config import DreamConfig
from vmavc.envs.dream import DreamVecEnv, dream_from_config
from vmavc.errors import VmavcError
from vmavc.io import file_sha256
from vmavc.lab.config import ESConfig
from vmavc.lab.pgpe import BASELINES, gradient
from vmavc.models.controller import Controller
from vmavc.models.mdnrnn import MDNRNN
from vmavc.run import Run
from vmavc.train.common import TBLogger, setup_torch

METHODS = ("cma", "pgpe")


class Population:
    """Controllers of one shape as rows of a parameter matrix theta (P, D), in the order of
    ``Controller.parameters()`` (``torch.nn.utils.parameters_to_vector``'s)."""

    def __init__(self, z_dim: int, hidden: int, n_actions: int, width: int = 0):
        self.shape = {"z_dim": z_dim, "hidden": hidden, "n_actions": n_actions, "width": width}
        self.base = Controller(**self.shape)
        self.names = [n for n, _ in self.base.named_parameters()]
        self.shapes = [p.shape for p in self.base.parameters()]
        self.sizes = [p.numel() for p in self.base.parameters()]
        self.dim = sum(self.sizes)
        self._forward = vmap(lambda p, z, h: functional_call(self.base, p, (z, h)))

    def unflatten(self, theta: torch.Tensor) -> dict[str, torch.Tensor]:
        parts = torch.split(theta, self.sizes, dim=1)
        return {n: p.reshape(len(theta), *s) for n, p, s in zip(self.names, parts, self.shapes)}

    def logits(self, theta: torch.Tensor, z: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """theta (P, D), z (P, K, Z), h (P, K, H) -> logits (P, K, A): row p acts with theta_p."""
        return self._forward(self.unflatten(theta), z, h)

    def controller(self, theta: torch.Tensor) -> Controller:
        c = Controller(**self.shape)
        torch.nn.utils.vector_to_parameters(theta.detach().to(torch.float32).cpu(), c.parameters())
        return c


@torch.no_grad()
def dream_returns(env: DreamVecEnv, pop: Population, theta: torch.Tensor, seed: int) -> tuple[torch.Tensor, int]:
    """Greedy returns (P, K) of P candidates over K = num_envs / P dream episodes each (the
    first episode of every sub-environment, from the reset with ``seed``), and the dream steps
    they took."""
    P, N = len(theta), env.num_envs
    if N % P:
        raise VmavcError(f"the dream's {N} environments do not split evenly over {P} candidates")
    K, Z = N // P, env.z_dim
    theta = theta.to(env.device, torch.float32)
    obs, _ = env.reset(seed=seed)
    ret = torch.zeros(N, device=env.device)
    alive = torch.ones(N, dtype=torch.bool, device=env.device)
    weight = torch.ones(N, device=env.device)  # the chance of still running (expected failures)
    steps = 0
    for _ in range(env.max_episode_steps):
        x = obs.view(P, K, -1)
        a = pop.logits(theta, x[..., :Z], x[..., Z:]).argmax(-1).reshape(N)
        obs, r, term, trunc, info = env.step(a)
        ret += torch.where(alive, weight * r, torch.zeros_like(r))
        if "continue_prob" in info:
            weight = weight * info["continue_prob"]
        steps += int(alive.sum())
        alive &= ~(term | trunc)
        if not alive.any():
            break
    return ret.view(P, K), steps



def es_identity(method: str, es: ESConfig, dream: DreamConfig, width: int) -> dict:
    """What an ES controller's training depends on (a complete one with the same identity is skipped)."""
    fields = asdict(es)
    later = ("cma_diagonal", "dream_steps")  # options named only when set: runs from before them stay complete
    keep = {"cma": ("popsize", "rollouts", "generations", "sigma0", "eval_every", "eval_rollouts"),
            "pgpe": tuple(k for k in fields if k not in later)}[method]
    e = {k: fields[k] for k in keep}
    if method == "cma" and es.cma_diagonal:
        e["cma_diagonal"] = True
    if es.dream_steps:
        e["dream_steps"] = es.dream_steps
    return {"method": method, "es": e, "dream": dream.identity(), "width": width}


def train_es(ckpt_dir: Path, method: str, es: ESConfig, dream: DreamConfig, *, width: int = 0, seed: int = 0,
             env: str | None = None, progress: bool = True, tensorboard: bool = True, fresh: bool = False,
             threads: int = 0, device: str = "auto", out: str | Path | None = None) -> dict:
    """Train a controller for ``es.generations`` generations (fewer where ``es.dream_steps`` is
    reached first) with ``method`` (``cma`` or ``pgpe``) in the dream of the run's M in
    ``ckpt_dir`` -> ``out`` (a bare file name: one of ``ckpt_dir``; default the run's
    ``controller_<method>.pt``; skipped when complete for this M, settings and seed). Returns
    its metrics and per-generation ``curve``."""
    if method not in METHODS:
        raise VmavcError(f"unknown evolution strategy {method!r}; choose one of: {', '.join(METHODS)}")
    run = Run(ckpt_dir)
    mdn_path, out = run.mdnrnn, run.controller(method) if out is None else ckpt_dir / out
    if not mdn_path.exists():
        raise VmavcError(f"no {mdn_path.name} in {ckpt_dir}: train the world model first (stages 1-4)")
    mdn_sha = file_sha256(mdn_path)
    identity = es_identity(method, es, dream, width)
    if not fresh and out.exists():
        done = load_checkpoint(out)
        ts = done.get("train_state", {})
        if (done["kind"] == "controller" and ts.get("complete") and ts.get("identity") == identity
                and ts.get("seed") == seed and done["dataset"].get("mdnrnn_sha256") == mdn_sha):
            return {"skipped": True, **done["metrics"], "curve": ts.get("curve", [])}
    dev = setup_torch(threads, device, seed)
    mdn = MDNRNN.load(mdn_path, map_location=dev)
    if env is not None:
        check_env(mdn.checkpoint, env, mdn_path)
    pop = Population(mdn.z_dim, mdn.hidden, mdn.n_actions, width)
    P, K, D = es.popsize, es.rollouts, pop.dim
    symmetric = method == "pgpe" and es.pgpe_sampling == "symmetric"
    if symmetric and P % 2:
        raise VmavcError(f"symmetric PGPE samples pairs: --es.popsize must be even, got {P}")
    train_env = dream_from_config(mdn, P * K, dream, dev, seed)
    eval_env = dream_from_config(mdn, es.eval_rollouts, dream, dev, seed + 1)
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    if method == "cma":
        import cma

        # cma's seed 0 means "from the clock": shift by one so that every seed is reproducible
        opt = cma.CMAEvolutionStrategy(np.zeros(D), es.sigma0, {"popsize": P, "seed": seed + 1, "verbose": -9,
                                                                 "CMA_diagonal": es.cma_diagonal})
        centre = lambda: torch.as_tensor(np.asarray(opt.mean), dtype=torch.float32)  # noqa: E731
    else:
        mu = torch.zeros(D, requires_grad=True)
        sigma = torch.full((D,), es.sigma0, requires_grad=True)
        opt = torch.optim.Adam([{"params": [mu], "lr": es.lr_mu}, {"params": [sigma], "lr": es.lr_sigma}])
        centre = lambda: mu.detach().clone()  # noqa: E731
    tb = TBLogger(run.tb(f"es_{method}"), tensorboard)
    curve: list[dict] = []
    best_score, best_theta, steps, t0 = -math.inf, centre(), 0, time.perf_counter()
    bar = tqdm(range(es.generations), desc=f"{method} in the dream", disable=not progress, dynamic_ncols=True)
    for g in bar:
        if method == "cma":
            X = np.asarray(opt.ask(), dtype=np.float64)
            theta = torch.as_tensor(X, dtype=torch.float32)
        else:
            n = P // 2 if symmetric else P
            eps = torch.randn(n, D, generator=gen) * sigma.detach()
            theta = torch.cat([mu.detach() + eps, mu.detach() - eps]) if symmetric else mu.detach() + eps
        R, n_steps = dream_returns(train_env, pop, theta, seed=int(rng.integers(2**31)))
        steps += n_steps
        fit = R.mean(1).cpu()
        if method == "cma":
            opt.tell(X, (-fit.double()).tolist())  # cma minimises
        else:
            ret = torch.stack([fit[: P // 2], fit[P // 2:]], 1) if symmetric else fit
            g_mu, g_sigma = gradient(eps, sigma.detach(), ret, es.pgpe_baseline, symmetric)
            opt.zero_grad()
            mu.grad, sigma.grad = -g_mu, -g_sigma  # gradient ascent on the return
            opt.step()
            with torch.no_grad():
                sigma.clamp_(min=es.sigma_min)
        row = {"generation": g + 1, "dream_steps": steps, "mean_fitness": float(fit.mean()), "best_fitness": float(fit.max())}
        last = g + 1 == es.generations or (es.dream_steps and steps >= es.dream_steps)
        if (g + 1) % es.eval_every == 0 or last:
            c = centre()
            Rc, n_steps = dream_returns(eval_env, pop, c[None], seed=int(rng.integers(2**31)))
            steps += n_steps
            row["centre_return"] = float(Rc.mean())
            if row["centre_return"] > best_score:
                best_score, best_theta = row["centre_return"], c
        if method == "pgpe":
            row["mean_sigma"] = float(sigma.detach().mean())
        curve.append(row)
        tb.scalars(steps, **{f"{method}/{k}": v for k, v in row.items() if k not in ("generation", "dream_steps")})
        bar.set_postfix(fit=f"{row['mean_fitness']:.1f}", best=f"{best_score:.1f}")
        if last:
            break
    tb.close()
    seconds = time.perf_counter() - t0
    ctrl = pop.controller(best_theta)
    metrics = {"dream_return": best_score, "dream_steps": steps, "seconds": seconds, "steps_per_s": steps / seconds,
               "method": method, "generations": len(curve), "parameters": D}
    train_state = {"complete": True, "identity": identity, "seed": seed, "curve": curve}
    if method == "pgpe":
        train_state["search"] = {"mu": mu.detach().clone(), "sigma": sigma.detach().clone()}
    save_checkpoint(out, "controller", ctrl.config, ctrl.state_dict(),
                    dataset={**mdn.checkpoint["dataset"], "mdnrnn_sha256": mdn_sha}, metrics=metrics,
                    train_state=train_state)
    return {"skipped": False, **metrics, "curve": curve}


@torch.no_grad()
def gradient_variance(ckpt_dir: Path, mu: torch.Tensor, sigma: torch.Tensor, dream: DreamConfig, *, width: int = 0,
                      samples: int = 64, rollouts: int = 4, repeats: int = 16, seed: int = 0, device: str = "cpu") -> dict:
    """The vector-baseline paper's claim measured on this dream: at the search distribution
    rho = (mu, sigma), ``repeats`` independent batches of ``samples`` plain (non-symmetric)
    PGPE samples, each scored on ``rollouts`` dream episodes; from each batch the gradient
    estimate with no, the scalar and the vector baseline (the same samples for all three).
    Returns the variance over batches of every dimension of the estimate, summed over the mu
    part and the sigma part, and the share of dimensions where the vector baseline's variance
    is below the scalar one's."""
    dev = torch.device(device)
    mdn = MDNRNN.load(Run(ckpt_dir).mdnrnn, map_location=dev)
    pop = Population(mdn.z_dim, mdn.hidden, mdn.n_actions, width)
    if mu.shape != (pop.dim,) or sigma.shape != (pop.dim,):
        raise VmavcError(f"mu and sigma must have the controller's {pop.dim} parameters, got {tuple(mu.shape)}, "
                         f"{tuple(sigma.shape)}")
    env = dream_from_config(mdn, samples * rollouts, dream, dev, seed)
    gen = torch.Generator().manual_seed(seed)
    est: dict[str, list[torch.Tensor]] = {k: [] for k in BASELINES}
    for r in range(repeats):
        eps = torch.randn(samples, pop.dim, generator=gen) * sigma
        R, _ = dream_returns(env, pop, mu + eps, seed=seed * 7919 + r)
        fit = R.mean(1).cpu()
        for kind in BASELINES:
            est[kind].append(torch.cat(gradient(eps, sigma, fit, kind)))
    D = pop.dim
    var = {k: torch.stack(v).var(0, unbiased=True) for k, v in est.items()}
    return {"samples": samples, "rollouts": rollouts, "repeats": repeats, "dimensions": 2 * D,
            "variance_mu": {k: float(v[:D].sum()) for k, v in var.items()},
            "variance_sigma": {k: float(v[D:].sum()) for k, v in var.items()},
            "variance_total": {k: float(v.sum()) for k, v in var.items()},
            "share_dims_vector_below_scalar": float((var["vector"] < var["scalar"]).float().mean())}
