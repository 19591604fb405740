"""C: PPO inside the dream, with the AVF (or a plain MLP) as the critic.

Reads top to bottom like CleanRL's ppo.py, with the pieces tests need pulled out:
:func:`ppo_loss` (the clipped objective, value and entropy terms), :func:`gae`
(advantages), :class:`HistoryBuffer` (each step's window of MDN-RNN hidden states for the
AVF, rebuilt at update time from the per-step h instead of being stored n times).
Every episode here is a **dream episode**; the real env is only touched by evaluation.

A run is resumable: at most every ``checkpoint_seconds`` it writes ``controller_last.pt``
(weights, optimizer, the dream's state, the rollout's carried state, RNG) at an update
boundary; a killed run started again goes on from there and ends with the same controller
as an uninterrupted one.

A controller's checkpoint keeps ``SNAPSHOTS`` + 1 copies of its weights along the run (before
the first update, then evenly spaced; ``train_state["snapshots"]``, a few kB for the linear
controller): :func:`snapshot_controllers` gives them back, for the real return over training
(the comparison's Fig. 7).
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
from tqdm import tqdm

from vmavc.checkpoint import check_env, load_checkpoint, save_checkpoint
from vmavc.config import DreamConfig, PPOConfig
from vmavc.envs.dream import DreamVecEnv
from vmavc.errors import VmavcError
from vmavc.io import fault_point, file_sha256
from vmavc.models.avf import AVF, MLPCritic
from vmavc.models.controller import Controller, ControllerEnsemble
from vmavc.models.mdnrnn import MDNRNN
from vmavc.train.common import TBLogger, check_finite, setup_torch


def gae(rewards, values, next_values, dones, gamma: float, lam: float, continues=None):
    """Generalised advantage estimation. rewards, values, dones (T, N); next_values (T, N):
    V(s_{t+1}) of the same episode (0 after termination; truncation bootstraps are folded into
    the rewards by the caller). dones[t] cuts the recursion after step t. ``continues`` (T, N),
    optional: the chance that the episode goes on after step t where its ending is not drawn
    (the dream's expected failures), multiplied into the discount of what follows. Returns
    (advantages, returns), each (T, N)."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        nonterminal = 1.0 - dones[t]
        if continues is not None:
            nonterminal = nonterminal * continues[t]
        delta = rewards[t] + gamma * next_values[t] * nonterminal - values[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    return adv, adv + values


def ppo_loss(new_logp, old_logp, adv, entropy, new_v, returns, clip: float, vf_coef: float, ent_coef: float):
    """PPO's clipped surrogate (to minimise). All inputs (B,). Returns a dict with
    ``loss = -mean(min(r A, clip(r, 1-eps, 1+eps) A)) + vf_coef * mean((V - R)^2) / 2 - ent_coef * mean(H)``
    and its parts, plus approx_kl and clip_frac diagnostics."""
    ratio = (new_logp - old_logp).exp()
    pg = -torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
    v_loss = 0.5 * (new_v - returns).pow(2).mean()
    ent = entropy.mean()
    with torch.no_grad():
        approx_kl = ((ratio - 1) - (new_logp - old_logp)).mean()
        clip_frac = ((ratio - 1).abs() > clip).float().mean()
    return {"loss": pg + vf_coef * v_loss - ent_coef * ent, "policy": pg, "value": v_loss, "entropy": ent,
            "approx_kl": approx_kl, "clip_frac": clip_frac}


class HistoryBuffer:
    """The per-step h of a rollout, with the last ``window - 1`` steps of the previous one,
    so that each step's AVF window (B, n, H) and mask (B, n) can be rebuilt on demand."""

    def __init__(self, window: int, steps: int, num_envs: int, hidden: int, device):
        self.n = window
        self.h = torch.zeros(window - 1 + steps + 1, num_envs, hidden, device=device)
        self.count = torch.zeros(steps + 1, num_envs, dtype=torch.long, device=device)

    def mask(self, count: torch.Tensor) -> torch.Tensor:
        """(B, n): True at the last ``count`` places of a window (the states since the episode began)."""
        return torch.arange(self.n, device=count.device)[None, :] >= (self.n - count)[:, None]

    def carry_over(self, steps: int) -> None:
        self.h[: self.n - 1] = self.h[steps : steps + self.n - 1].clone()

    def put(self, t: int, h: torch.Tensor, count: torch.Tensor) -> None:
        self.h[self.n - 1 + t] = h
        self.count[t] = count

    def windows(self, t_idx: torch.Tensor, env_idx: torch.Tensor, source: torch.Tensor | None = None):
        """Windows (B, n, H) of the steps ``t_idx`` of envs ``env_idx``, and their masks; from
        ``source`` (per-state features of ``self.h``, shape (rows, envs, F)) instead where given."""
        src = self.h if source is None else source
        offs = torch.arange(self.n, device=t_idx.device)
        n_env, fdim = src.shape[1], src.shape[2]
        rows = ((t_idx[:, None] + offs[None, :]) * n_env + env_idx[:, None]).reshape(-1)
        hist = src.reshape(-1, fdim).index_select(0, rows).view(len(t_idx), self.n, fdim)  # (B, n, F)
        return hist, self.mask(self.count[t_idx, env_idx])


def make_critic(kind: str, z_dim: int, hidden: int, window: int) -> nn.Module:
    return AVF(z_dim, hidden, window) if kind == "avf" else MLPCritic(z_dim, hidden, window=1)


MEMBER_SEED_STRIDE = 1000  # member j of an ensemble trains with PPO seed seed + 1000 j


SNAPSHOTS = 10


def member_path(path: Path, j: int) -> Path:
    """Where member ``j`` of the ensemble ``path`` (``controller.pt``) is kept."""
    return path.with_name(f"{path.stem}_member{j}.pt")


def run_record(path: Path) -> dict | None:
    """The checkpoint whose ``train_state`` records the PPO run behind controller ``path``
    (an ensemble's: its member 0's; None where that member is gone)."""
    ck = load_checkpoint(path)
    if ck["kind"] == "controller_ensemble":
        member = member_path(path, 0)
        return load_checkpoint(member, "controller") if member.exists() else None
    return ck


def snapshot_controllers(path: Path) -> list[tuple[int, Controller]]:
    """The weights a PPO run kept along its training, as (dream steps, controller) pairs,
    oldest first; an ensemble's are its member 0's. Empty for a checkpoint without them."""
    ck = run_record(path)
    if ck is None:
        return []
    out = []
    for snap in ck.get("train_state", {}).get("snapshots", []):
        c = Controller(**ck["config"])
        c.load_state_dict(snap["state_dict"])
        c.checkpoint = ck
        out.append((int(snap["step"]), c.eval()))
    return out


def run_identity(ppo: PPOConfig, dream: DreamConfig, window: int, total_steps: int) -> dict:
    """What a controller's training depends on (a complete one with the same identity is skipped)."""
    p = {k: v for k, v in asdict(ppo).items() if k not in ("final_controllers", "total_steps", "round_steps",
                                                             "checkpoint_seconds")}
    return {"ppo": p, "dream": dream.identity(), "window": window, "total_steps": int(total_steps)}


def train_controller(ckpt_dir: Path, ppo: PPOConfig, dream: DreamConfig, *, window: int, total_steps: int,
                     controllers: int = 1, seed: int = 0, env: str | None = None, progress: bool = True,
                     tensorboard: bool = True, fresh: bool = False, init_from: Path | None = None, threads: int = 0,
                     device: str = "auto", out_name: str = "controller.pt") -> dict:
    """PPO in the dream of ``ckpt_dir/mdnrnn.pt`` for ``total_steps`` dream steps; writes
    ``controller.pt`` and the trained critic (``critic_<kind>.pt``). ``window``: the AVF's.
    ``init_from``: start the actor from that controller checkpoint's weights instead of random
    ones (an iterative round goes on from the previous round's controller; an ensemble's member
    j from member j of an ensemble there, or every member from a single controller).
    ``controllers`` K > 1: K controllers trained one after another (member j with seed
    ``seed + 1000 j``, written to ``controller_member<j>.pt``; a complete member is not trained
    again), and ``controller.pt`` holds their ensemble; the critic kept is member 0's.
    ``out_name``: another file name than ``controller.pt`` (members: ``<stem>_member<j>.pt``),
    e.g. the comparison's controller trained with the MLP critic."""
    mdn_path = ckpt_dir / "mdnrnn.pt"
    mdn = MDNRNN.load(mdn_path)  # for its sizes; each training reloads it on its device
    if env is not None:
        check_env(mdn.checkpoint, env, mdn_path)
    dream_env = mdn.checkpoint.get("extra", {}).get("dream", {}).get("env")
    for p in dream.members:
        other = MDNRNN.load(Path(p)).checkpoint.get("extra", {}).get("dream", {}).get("env")
        if other != dream_env:
            raise VmavcError(f"dream member {p} is a model of {other!r}, not {dream_env!r}")
    out_path, K = ckpt_dir / out_name, controllers
    mdn_sha = file_sha256(mdn_path)
    init_sha = file_sha256(init_from) if init_from is not None else None
    shape = {"z_dim": mdn.z_dim, "hidden": mdn.hidden, "n_actions": mdn.n_actions, "width": ppo.controller_width}
    identity = run_identity(ppo, dream, window, total_steps)

    def complete(path: Path, kind: str, **state) -> dict | None:
        if fresh or not path.exists():
            return None
        done = load_checkpoint(path)
        ts = done["train_state"]
        ok = (done["kind"] == kind and ts.get("complete") and done["dataset"].get("mdnrnn_sha256") == mdn_sha
              and ts.get("identity") == identity and all(ts.get(k) == v for k, v in state.items()))
        return done if ok else None

    if (done := complete(out_path, "controller" if K == 1 else "controller_ensemble", seed=seed, init_sha256=init_sha)) \
            is not None and done["config"].get("members", 1) == K:
        return {"skipped": True, **done["metrics"]}
    inits: list[dict | None] = [None] * K
    if init_from is not None:
        init = load_checkpoint(init_from)
        if init["kind"] == "controller" and init["config"] == shape:
            inits = [init["state_dict"]] * K
        elif init["kind"] == "controller_ensemble" and init["config"] == {**shape, "members": K}:
            ens = ControllerEnsemble(**init["config"])
            ens.load_state_dict(init["state_dict"])
            inits = [m.state_dict() for m in ens.members]
        else:
            raise VmavcError(f"--init-from {init_from} is another controller ({init['kind']} {init['config']}), "
                             f"not {shape}" + (f" x {K}" if K > 1 else ""))
    common = dict(ppo=ppo, dream=dream, window=window, total_steps=total_steps, identity=identity, progress=progress,
                  tensorboard=tensorboard, init_sha=init_sha, mdn_sha=mdn_sha, threads=threads, device=device,
                  fresh=fresh)
    if K == 1:
        return {"skipped": False, **_train_one(ckpt_dir, seed=seed, init=inits[0], out_path=out_path, save_critic=True,
                                               tb_name="", **common)}
    members, member_seeds = [], [seed + MEMBER_SEED_STRIDE * j for j in range(K)]
    for j, member_seed in enumerate(member_seeds):
        path = member_path(out_path, j)
        done = complete(path, "controller", seed=member_seed, init_sha256=init_sha)
        if done is not None:
            members.append({"state_dict": done["state_dict"], **done["metrics"]})
            continue
        m = _train_one(ckpt_dir, seed=member_seed, init=inits[j], out_path=path, save_critic=j == 0,
                       tb_name=f"_member{j}", **common)
        members.append({"state_dict": load_checkpoint(path, "controller")["state_dict"], **m})
    ens = ControllerEnsemble(**shape, members=K)
    for mod, m in zip(ens.members, members):
        mod.load_state_dict(m["state_dict"])
    seconds = sum(m["seconds"] for m in members)
    metrics = {"dream_return": float(np.mean([m["dream_return"] for m in members])),
               "member_dream_returns": [m["dream_return"] for m in members],
               "dream_steps": sum(m["dream_steps"] for m in members), "seconds": seconds,
               "steps_per_s": sum(m["dream_steps"] for m in members) / max(seconds, 1e-9),
               "critic": ppo.critic, "gamma": ppo.gamma}
    save_checkpoint(out_path, "controller_ensemble", ens.config, ens.state_dict(),
                    dataset={**mdn.checkpoint["dataset"], "mdnrnn_sha256": mdn_sha}, metrics=metrics,
                    train_state={"complete": True, "identity": identity, "seed": seed, "init_sha256": init_sha,
                                 "member_seeds": member_seeds})
    return {"skipped": False, **metrics, "curve": members[0].get("curve", [])}


def _train_one(ckpt_dir: Path, *, ppo: PPOConfig, dream: DreamConfig, window: int, total_steps: int, identity: dict,
               seed: int, init: dict | None, out_path: Path, save_critic: bool, tb_name: str, progress: bool,
               tensorboard: bool, init_sha: str | None, mdn_sha: str, threads: int, device: str, fresh: bool) -> dict:
    """One controller's PPO run -> ``out_path``, resumable from ``<out_path stem>_last.pt``."""
    cfg = ppo
    device = setup_torch(threads, device, seed)
    mdn = MDNRNN.load(ckpt_dir / "mdnrnn.pt", map_location=device)
    gamma = cfg.gamma
    env = DreamVecEnv(model=mdn, num_envs=cfg.num_envs, temperature=dream.temperature, device=str(device),
                      done_mode=dream.done_mode, as_tensors=True, seed=seed, failure_hazard=dream.failure_hazard,
                      members=[MDNRNN.load(Path(p), map_location=device) for p in dream.members],
                      failures=dream.failures)
    Z, H, A, N, T = mdn.z_dim, mdn.hidden, mdn.n_actions, cfg.num_envs, cfg.num_steps
    window = window if cfg.critic == "avf" else 1
    actor = Controller(Z, H, A, cfg.controller_width).to(device)
    if init is not None:
        actor.load_state_dict(init)
    critic = make_critic(cfg.critic, Z, H, window).to(device)
    pre = ckpt_dir / "avf.pt"
    if cfg.critic == "avf" and pre.exists():
        ck = load_checkpoint(pre, "avf")
        if ck["config"] == critic.config:
            critic.load_state_dict(ck["state_dict"])  # Algorithm 1 step 5: the pre-trained AVF
    opt = torch.optim.Adam(list(actor.parameters()) + list(critic.parameters()), lr=cfg.lr, eps=1e-5)
    tb = TBLogger(ckpt_dir / "tb" / f"ppo_{cfg.critic}{tb_name}", tensorboard)

    buf_z = torch.zeros(T, N, Z, device=device)
    buf_h = torch.zeros(T, N, H, device=device)
    buf_a = torch.zeros(T, N, dtype=torch.long, device=device)
    buf_logp, buf_r, buf_v, buf_d = (torch.zeros(T, N, device=device) for _ in range(4))
    # the chance of going on after each step, where the dream weighs failures instead of drawing them
    buf_c = torch.ones(T, N, device=device) if dream.failures == "expected" else None
    hb = HistoryBuffer(window, T, N, H, device)

    obs, _ = env.reset(seed=seed)
    z, h = obs[:, :Z], obs[:, Z:]
    count = torch.ones(N, dtype=torch.long, device=device)  # states in each env's window since its episode began
    ep_ret = torch.zeros(N, device=device)
    finished_returns: list[float] = []
    n_updates = max(1, total_steps // (N * T))
    t0, global_step, curve = time.perf_counter(), 0, []
    snap_at = {max(0, round(n_updates * k / SNAPSHOTS) - 1) for k in range(1, SNAPSHOTS + 1)}
    snapshot = lambda: {"step": global_step, "state_dict": {k: v.detach().cpu().clone()  # noqa: E731
                                                            for k, v in actor.state_dict().items()}}
    snapshots = [snapshot()]
    stats: dict = {}
    start_update = 0
    last_path = out_path.with_name(f"{out_path.stem}_last.pt")
    resume_id = {"identity": identity, "seed": seed, "init_sha256": init_sha, "mdnrnn_sha256": mdn_sha}
    if fresh:
        last_path.unlink(missing_ok=True)
    elif last_path.exists():
        ck = load_checkpoint(last_path, "controller")
        r = ck["train_state"]
        if r.get("resume") == resume_id:
            actor.load_state_dict(ck["state_dict"])
            critic.load_state_dict(r["critic"])
            opt.load_state_dict(r["optimizer"])
            env.set_state(r["dream"])
            z, h, count, ep_ret = (r[k].to(device) for k in ("z", "h", "count", "ep_ret"))
            hb.h[T : T + window - 1] = r["carried_h"].to(device)
            finished_returns, curve, stats = list(r["finished_returns"]), list(r["curve"]), dict(r["stats"])
            snapshots = list(r.get("snapshots", []))
            global_step, start_update = r["global_step"], r["update"]
            torch.set_rng_state(r["torch_rng"])
    last_save = time.monotonic()

    def save_resume_point(update: int) -> None:
        save_checkpoint(last_path, "controller", actor.config, actor.state_dict(), dataset=mdn.checkpoint["dataset"],
                        train_state={"resume": resume_id, "critic": critic.state_dict(), "optimizer": opt.state_dict(),
                                     "dream": env.get_state(), "z": z, "h": h, "count": count,
                                     "ep_ret": ep_ret, "carried_h": hb.h[T : T + window - 1].clone(),
                                     "finished_returns": finished_returns, "curve": curve, "stats": stats,
                                     "snapshots": snapshots,
                                     "global_step": global_step, "update": update, "torch_rng": torch.get_rng_state()})
        fault_point(last_path.stem)

    bar = tqdm(range(start_update, n_updates), desc=f"ppo[{cfg.critic}] in the dream", disable=not progress,
               dynamic_ncols=True, initial=start_update, total=n_updates)
    for update in bar:
        if update > start_update and time.monotonic() - last_save >= cfg.checkpoint_seconds:
            save_resume_point(update)
            last_save = time.monotonic()
        hb.carry_over(T)
        with torch.no_grad():
            # the critic reads windows of per-state features (AVF: 2 numbers per h, see
            # AVF.state_features), computed once per state with this rollout's critic
            feats = torch.empty(window + T, N, critic.state_features(h[:1]).shape[-1], device=device)
            feats[: window - 1] = critic.state_features(hb.h[: window - 1])
            for t in range(T):
                logits = actor(z, h)
                dist = torch.distributions.Categorical(logits=logits)
                a = dist.sample()
                hb.put(t, h, count)
                feats[window - 1 + t] = critic.state_features(h)
                win = feats[t : t + window].transpose(0, 1)  # (N, n, F), oldest first
                v, _ = critic.from_features(z, win, hb.mask(count))
                buf_z[t], buf_h[t], buf_a[t], buf_logp[t], buf_v[t] = z, h, a, dist.log_prob(a), v
                obs, r, term, trunc, info = env.step(a)
                done = term | trunc
                ep_ret += r
                r = r.clone()
                next_z, next_h = obs[:, :Z], obs[:, Z:]
                if done.any():
                    # value of the state the episode ended in (for truncation bootstraps)
                    fo = info["final_obs"]
                    f_win = torch.cat([win[:, 1:], critic.state_features(fo[:, Z:]).unsqueeze(1)], dim=1)
                    v_final, _ = critic.from_features(fo[:, :Z], f_win, hb.mask((count + 1).clamp(max=window)))
                    r = torch.where(trunc, r + gamma * info.get("continue_prob", 1.0) * v_final, r)
                    finished_returns += ep_ret[done].tolist()
                    ep_ret[done] = 0
                count = torch.where(done, torch.ones_like(count), (count + 1).clamp(max=window))
                buf_r[t], buf_d[t] = r, done.float()
                if buf_c is not None:
                    buf_c[t] = info["continue_prob"]
                z, h = next_z, next_h
            hb.put(T, h, count)
            feats[window - 1 + T] = critic.state_features(h)
            v_last, _ = critic.from_features(z, feats[T : T + window].transpose(0, 1), hb.mask(count))
            # V(s_{t+1}) is the next step's value; after a done it is masked inside gae()
            next_v = torch.cat([buf_v[1:], v_last.unsqueeze(0)])
            adv, ret = gae(buf_r, buf_v, next_v, buf_d, gamma, cfg.gae_lambda, buf_c)
        global_step += N * T
        # ---- update
        b_t = torch.arange(T, device=device).repeat_interleave(N)
        b_e = torch.arange(N, device=device).repeat(T)
        flat = lambda x: x.reshape(T * N, *x.shape[2:])  # noqa: E731
        bz, bh, ba, blogp, badv, bret = map(flat, (buf_z, buf_h, buf_a, buf_logp, adv, ret))
        mb = (T * N) // cfg.minibatches
        for _ in range(cfg.update_epochs):
            perm = torch.randperm(T * N, device=device)
            for k in range(cfg.minibatches):
                idx = perm[k * mb : (k + 1) * mb]
                dist = actor.dist(bz[idx], bh[idx])
                # the AVF needs 2 numbers per hidden state: project the buffer once, gather windows of those
                feats_b, mask_b = hb.windows(b_t[idx], b_e[idx], source=critic.state_features(hb.h))
                v, _ = critic.from_features(bz[idx], feats_b, mask_b)
                a_n = badv[idx]
                a_n = (a_n - a_n.mean()) / (a_n.std() + 1e-8)
                parts = ppo_loss(dist.log_prob(ba[idx]), blogp[idx], a_n, dist.entropy(), v, bret[idx],
                                 cfg.clip, cfg.vf_coef, cfg.ent_coef)
                check_finite(parts["loss"].item(), f"PPO loss at update {update}", out_path)
                opt.zero_grad(set_to_none=True)
                parts["loss"].backward()
                nn.utils.clip_grad_norm_(list(actor.parameters()) + list(critic.parameters()), cfg.max_grad_norm)
                opt.step()
        recent = finished_returns[-500:]
        stats = {k: v.item() for k, v in parts.items()}
        stats["dream_return"] = float(np.mean(recent)) if recent else float("nan")
        stats["steps_per_s"] = global_step / (time.perf_counter() - t0)
        curve.append({"step": global_step, **stats})
        if update in snap_at:
            snapshots.append(snapshot())
        tb.scalars(global_step, **{f"ppo/{k}": v for k, v in stats.items()})
        bar.set_postfix(dream_ret=f"{stats['dream_return']:.1f}", v_loss=f"{stats['value']:.3f}",
                        ent=f"{stats['entropy']:.2f}", sps=f"{stats['steps_per_s']:.0f}")
    tb.close()
    elapsed = time.perf_counter() - t0
    metrics = {"dream_return": stats.get("dream_return"), "dream_steps": global_step, "seconds": elapsed,
               "steps_per_s": global_step / elapsed, "critic": cfg.critic, "gamma": gamma}
    dataset = {**mdn.checkpoint["dataset"], "mdnrnn_sha256": mdn_sha}
    if save_critic:
        save_checkpoint(ckpt_dir / f"critic_{cfg.critic}.pt", "avf" if cfg.critic == "avf" else "critic",
                        critic.config, critic.state_dict(), dataset=dataset, metrics=metrics)
    save_checkpoint(out_path, "controller", actor.config, actor.state_dict(), dataset=dataset, metrics=metrics,
                    train_state={"complete": True, "identity": identity, "curve": curve, "seed": seed,
                                 "init_sha256": init_sha, "snapshots": snapshots})
    last_path.unlink(missing_ok=True)
    return {**metrics, "curve": curve}
