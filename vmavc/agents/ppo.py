"""C: PPO inside the dream, with the AVF (or a plain MLP) as the critic.

One controller's run reads top to bottom like CleanRL's ppo.py, its parts split out as SB3
splits a rollout buffer from the algorithm: :class:`RolloutBuffer` (one rollout's
num_steps x num_envs dream transitions, with the :class:`HistoryBuffer` of per-step MDN-RNN
hidden states from which each step's AVF window is rebuilt instead of being stored n times),
:func:`collect_rollout` (fills it, going on from where :class:`DreamCursor` left the dream),
:func:`ppo_update` (GAE, :func:`gae`, then the PPO epochs over minibatches of the clipped
objective, :func:`ppo_loss`). Every episode here is a **dream episode**; the real env is only
touched by evaluation.

A run is resumable: at most every ``checkpoint_seconds`` it writes its resume point
``<controller>_last.pt`` (:func:`save_resume`: weights, optimizer, the dream's state, the rollout's
carried state, RNG) at an update boundary; a killed run started again goes on from there
(:func:`restore_resume`) and ends with the same controller as an uninterrupted one.

A controller's checkpoint keeps ``SNAPSHOTS`` + 1 copies of its weights along the run (before
the first update, then evenly spaced; ``train_state["snapshots"]``, a few kB for the linear
controller): :func:`snapshot_controllers` gives them back, for the real return over training
(the comparison's Fig. 7).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
from tqdm import tqdm

from vmavc.checkpoint import check_env, load_checkpoint, save_checkpoint
from vmavc.config import DreamConfig, PPOConfig
from vmavc.envs.dream import DreamVecEnv, dream_from_config
from vmavc.errors import VmavcError
from vmavc.io import fault_point, file_sha256
from vmavc.models.avf import AVF, MLPCritic
from vmavc.models.controller import Controller, ControllerEnsemble
from vmavc.models.mdnrnn import MDNRNN
from vmavc.run import Run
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


def _beside(path: Path, name: str, *, last: bool = False) -> Path:
    """The model ``name`` (its resume point where ``last``) in ``path``'s folder, as :class:`Run`
    names it (``<name>.pt``, ``<name>_last.pt``)."""
    return Run(path.parent).model(name, last=last)


def member_path(path: Path, j: int) -> Path:
    """Where member ``j`` of the ensemble ``path`` (``controller.pt``) is kept."""
    return _beside(path, f"{path.stem}_member{j}")


def resume_point(path: Path) -> Path:
    """The resume point of the PPO run that writes controller ``path`` (``<stem>_last.pt``)."""
    return _beside(path, path.stem, last=True)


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
                     device: str = "auto", out_name: str | None = None) -> dict:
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
    mdn_path = Run(ckpt_dir).mdnrnn
    mdn = MDNRNN.load(mdn_path)  # for its sizes; each training reloads it on its device
    if env is not None:
        check_env(mdn.checkpoint, env, mdn_path)
    dream_env = mdn.checkpoint.get("extra", {}).get("dream", {}).get("env")
    for p in dream.members:
        other = MDNRNN.load(Path(p)).checkpoint.get("extra", {}).get("dream", {}).get("env")
        if other != dream_env:
            raise VmavcError(f"dream member {p} is a model of {other!r}, not {dream_env!r}")
    out_path, K = (Run(ckpt_dir).controller() if out_name is None else Path(ckpt_dir) / out_name), controllers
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
    return {"skipped": False, **metrics, "critic_init": members[0].get("critic_init"),
            "curve": members[0].get("curve", [])}


def init_critic(critic: nn.Module, kind: str, run: Run, mdn_sha: str) -> str:
    """Start the AVF critic from the run's pre-trained AVF (Algorithm 1 step 5) where that one
    has the critic's config (M's sizes z_dim and hidden, the window); says on stdout where there
    is none or it has another config (the critic starts untrained), and where it was pre-trained
    on another M than the one of sha ``mdn_sha`` (it is the start all the same). Returns how the
    critic starts: ``"pretrained"``, ``"pretrained (on another mdnrnn.pt)"`` or
    ``"untrained (<why>)"``."""
    if kind != "avf":
        return "untrained (the MLP critic has no pre-training)"
    pre = run.avf
    if not pre.exists():
        print(f"controller: no pre-trained AVF {pre}: the AVF critic starts untrained")
        return f"untrained (no {pre.name})"
    ck = load_checkpoint(pre, "avf")
    if ck["config"] != critic.config:
        have, want = ck["config"], critic.config
        diff = ", ".join(f"{k} {have.get(k)}, not {want.get(k)}" for k in {**want, **have} if have.get(k) != want.get(k))
        other_m = any(have.get(k) != want.get(k) for k in ("z_dim", "hidden"))
        why = f"was pre-trained with {diff}" + (" (for an M of other sizes)" if other_m else "")
        print(f"controller: {pre} {why}: the AVF critic starts untrained")
        return f"untrained ({pre.name} {why})"
    critic.load_state_dict(ck["state_dict"])
    if ck.get("dataset", {}).get("mdnrnn_sha256") != mdn_sha:
        print(f"controller: {pre} was pre-trained on another {run.mdnrnn.name} than this one (or does not say on "
              "which): the AVF critic starts from it all the same")
        return f"pretrained (on another {run.mdnrnn.name})"
    return "pretrained"


@dataclass
class DreamCursor:
    """Where the N dream episodes stand between rollouts: the current z (N, Z) and h (N, H), the
    states in each env's AVF window since its episode began (``count``), each episode's return
    so far; and the returns of the episodes finished so far."""

    z: torch.Tensor
    h: torch.Tensor
    count: torch.Tensor
    ep_ret: torch.Tensor
    finished_returns: list[float] = field(default_factory=list)

    @classmethod
    def start(cls, obs: torch.Tensor, z_dim: int, device) -> DreamCursor:
        """At the dream's first observation ``obs`` (N, Z + H)."""
        n = len(obs)
        return cls(obs[:, :z_dim], obs[:, z_dim:], torch.ones(n, dtype=torch.long, device=device),
                   torch.zeros(n, device=device))


@dataclass
class RolloutBuffer:
    """One rollout of T steps of N dream envs, each (T, N, ...): the states (z, h), the actions,
    their log-probabilities, rewards (truncations' bootstraps folded in), values and dones;
    ``c``: the chance of going on after each step, where the dream weighs failures instead of
    drawing them (None where it draws them); ``hist``: the per-step h the AVF windows are
    rebuilt from; ``v_last``: V of the state after the last step."""

    z: torch.Tensor
    h: torch.Tensor
    a: torch.Tensor
    logp: torch.Tensor
    r: torch.Tensor
    v: torch.Tensor
    d: torch.Tensor
    c: torch.Tensor | None
    hist: HistoryBuffer
    v_last: torch.Tensor | None = None

    @classmethod
    def empty(cls, steps: int, num_envs: int, z_dim: int, hidden: int, window: int, device, *,
              expected_failures: bool) -> RolloutBuffer:
        T, N = steps, num_envs
        z = torch.zeros(T, N, z_dim, device=device)
        h = torch.zeros(T, N, hidden, device=device)
        a = torch.zeros(T, N, dtype=torch.long, device=device)
        logp, r, v, d = (torch.zeros(T, N, device=device) for _ in range(4))
        c = torch.ones(T, N, device=device) if expected_failures else None
        return cls(z, h, a, logp, r, v, d, c, HistoryBuffer(window, T, N, hidden, device))

    @property
    def steps(self) -> int:
        return self.r.shape[0]

    @property
    def num_envs(self) -> int:
        return self.r.shape[1]


def collect_rollout(env: DreamVecEnv, actor: Controller, critic: nn.Module, buf: RolloutBuffer, cur: DreamCursor,
                    gamma: float) -> None:
    """Step the N dream envs T times from ``cur`` with the actor's sampled actions, into ``buf``
    (and ``cur`` moves on). The critic values each state on its window of per-state features
    (AVF: 2 numbers per h, see AVF.state_features), computed once per state with this rollout's
    critic; a truncated episode's reward gets gamma * p(continue) * V of the state it ended in."""
    hb, T, N, window = buf.hist, buf.steps, buf.num_envs, buf.hist.n
    Z = cur.z.shape[-1]
    z, h, count, ep_ret = cur.z, cur.h, cur.count, cur.ep_ret
    hb.carry_over(T)
    with torch.no_grad():
        feats = torch.empty(window + T, N, critic.state_features(h[:1]).shape[-1], device=buf.r.device)
        feats[: window - 1] = critic.state_features(hb.h[: window - 1])
        for t in range(T):
            logits = actor(z, h)
            dist = torch.distributions.Categorical(logits=logits)
            a = dist.sample()
            hb.put(t, h, count)
            feats[window - 1 + t] = critic.state_features(h)
            win = feats[t : t + window].transpose(0, 1)  # (N, n, F), oldest first
            v, _ = critic.from_features(z, win, hb.mask(count))
            buf.z[t], buf.h[t], buf.a[t], buf.logp[t], buf.v[t] = z, h, a, dist.log_prob(a), v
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
                cur.finished_returns += ep_ret[done].tolist()
                ep_ret[done] = 0
            count = torch.where(done, torch.ones_like(count), (count + 1).clamp(max=window))
            buf.r[t], buf.d[t] = r, done.float()
            if buf.c is not None:
                buf.c[t] = info["continue_prob"]
            z, h = next_z, next_h
        hb.put(T, h, count)
        feats[window - 1 + T] = critic.state_features(h)
        buf.v_last, _ = critic.from_features(z, feats[T : T + window].transpose(0, 1), hb.mask(count))
    cur.z, cur.h, cur.count = z, h, count


def ppo_update(actor: Controller, critic: nn.Module, opt: torch.optim.Optimizer, buf: RolloutBuffer, cfg: PPOConfig,
               *, update: int, out_path: Path) -> dict[str, float]:
    """GAE on the rollout ``buf``, then ``cfg.update_epochs`` passes over it in ``cfg.minibatches``
    shuffled minibatches of the PPO loss (advantages normalised per minibatch). Returns the loss
    parts of the last minibatch (update ``update``: for the error a non-finite loss raises)."""
    T, N, device = buf.steps, buf.num_envs, buf.r.device
    with torch.no_grad():
        # V(s_{t+1}) is the next step's value; after a done it is masked inside gae()
        next_v = torch.cat([buf.v[1:], buf.v_last.unsqueeze(0)])
        adv, ret = gae(buf.r, buf.v, next_v, buf.d, cfg.gamma, cfg.gae_lambda, buf.c)
    b_t = torch.arange(T, device=device).repeat_interleave(N)
    b_e = torch.arange(N, device=device).repeat(T)
    flat = lambda x: x.reshape(T * N, *x.shape[2:])  # noqa: E731
    bz, bh, ba, blogp, badv, bret = map(flat, (buf.z, buf.h, buf.a, buf.logp, adv, ret))
    mb = (T * N) // cfg.minibatches
    for _ in range(cfg.update_epochs):
        perm = torch.randperm(T * N, device=device)
        for k in range(cfg.minibatches):
            idx = perm[k * mb : (k + 1) * mb]
            dist = actor.dist(bz[idx], bh[idx])
            # the AVF needs 2 numbers per hidden state: project the buffer once, gather windows of those
            feats_b, mask_b = buf.hist.windows(b_t[idx], b_e[idx], source=critic.state_features(buf.hist.h))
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
    return {k: v.item() for k, v in parts.items()}


def snapshot(actor: Controller, step: int) -> dict:
    """A copy of the actor's weights after ``step`` dream steps (one of the run's snapshots)."""
    return {"step": step, "state_dict": {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()}}


@dataclass
class PPOState:
    """What one controller's PPO run changes as it goes, all of it in its resume point: the
    actor, critic and optimizer, the dream and the cursor in it, the rollout buffer (whose last
    ``window - 1`` hidden states the next rollout's windows reach back to), and the record so
    far (dream steps, the curve, the last update's stats, the snapshots)."""

    actor: Controller
    critic: nn.Module
    opt: torch.optim.Optimizer
    env: DreamVecEnv
    buf: RolloutBuffer
    cur: DreamCursor
    global_step: int = 0
    curve: list[dict] = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    snapshots: list[dict] = field(default_factory=list)

    def carried_h(self) -> torch.Tensor:
        """The hidden states the next rollout carries over from the last one."""
        T, window = self.buf.steps, self.buf.hist.n
        return self.buf.hist.h[T : T + window - 1]


def resume_state(st: PPOState, resume_id: dict, update: int) -> dict:
    """The resume point's ``train_state`` at the boundary before update ``update`` (its
    ``resume``: what a run must be to go on from it)."""
    cur = st.cur
    return {"resume": resume_id, "critic": st.critic.state_dict(), "optimizer": st.opt.state_dict(),
            "dream": st.env.get_state(), "z": cur.z, "h": cur.h, "count": cur.count, "ep_ret": cur.ep_ret,
            "carried_h": st.carried_h().clone(), "finished_returns": cur.finished_returns, "curve": st.curve,
            "stats": st.stats, "snapshots": st.snapshots, "global_step": st.global_step, "update": update,
            "torch_rng": torch.get_rng_state()}


def save_resume(path: Path, st: PPOState, resume_id: dict, update: int, dataset: dict) -> None:
    """Write the resume point ``path`` (the actor's weights and :func:`resume_state`)."""
    save_checkpoint(path, "controller", st.actor.config, st.actor.state_dict(), dataset=dataset,
                    train_state=resume_state(st, resume_id, update))
    fault_point(path.stem)


def restore_resume(path: Path, st: PPOState, resume_id: dict, device) -> int | None:
    """Go on from the resume point ``path`` where it is one of this run (``resume_id``): ``st``
    as it was saved, the torch RNG too. Returns the update to go on from (None: no resume
    point of this run, ``st`` untouched)."""
    if not path.exists():
        return None
    ck = load_checkpoint(path, "controller")
    r = ck["train_state"]
    if r.get("resume") != resume_id:
        return None
    st.actor.load_state_dict(ck["state_dict"])
    st.critic.load_state_dict(r["critic"])
    st.opt.load_state_dict(r["optimizer"])
    st.env.set_state(r["dream"])
    z, h, count, ep_ret = (r[k].to(device) for k in ("z", "h", "count", "ep_ret"))
    st.carried_h()[:] = r["carried_h"].to(device)
    st.cur = DreamCursor(z, h, count, ep_ret, list(r["finished_returns"]))
    st.curve, st.stats = list(r["curve"]), dict(r["stats"])
    st.snapshots = list(r.get("snapshots", []))
    st.global_step = r["global_step"]
    torch.set_rng_state(r["torch_rng"])
    return r["update"]


def _train_one(ckpt_dir: Path, *, ppo: PPOConfig, dream: DreamConfig, window: int, total_steps: int, identity: dict,
               seed: int, init: dict | None, out_path: Path, save_critic: bool, tb_name: str, progress: bool,
               tensorboard: bool, init_sha: str | None, mdn_sha: str, threads: int, device: str, fresh: bool) -> dict:
    """One controller's PPO run -> ``out_path``, resumable from :func:`resume_point`."""
    cfg = ppo
    device = setup_torch(threads, device, seed)
    run = Run(ckpt_dir)
    mdn = MDNRNN.load(run.mdnrnn, map_location=device)
    env = dream_from_config(mdn, cfg.num_envs, dream, device, seed)
    Z, H, A, N, T = mdn.z_dim, mdn.hidden, mdn.n_actions, cfg.num_envs, cfg.num_steps
    window = window if cfg.critic == "avf" else 1
    actor = Controller(Z, H, A, cfg.controller_width).to(device)
    if init is not None:
        actor.load_state_dict(init)
    critic = make_critic(cfg.critic, Z, H, window).to(device)
    critic_init = init_critic(critic, cfg.critic, run, mdn_sha)
    opt = torch.optim.Adam(list(actor.parameters()) + list(critic.parameters()), lr=cfg.lr, eps=1e-5)
    tb = TBLogger(run.tb(f"ppo_{cfg.critic}{tb_name}"), tensorboard)
    buf = RolloutBuffer.empty(T, N, Z, H, window, device, expected_failures=dream.failures == "expected")
    obs, _ = env.reset(seed=seed)
    st = PPOState(actor, critic, opt, env, buf, DreamCursor.start(obs, Z, device), snapshots=[snapshot(actor, 0)])
    n_updates = max(1, total_steps // (N * T))
    t0 = time.perf_counter()
    snap_at = {max(0, round(n_updates * k / SNAPSHOTS) - 1) for k in range(1, SNAPSHOTS + 1)}

    last_path = resume_point(out_path)
    resume_id = {"identity": identity, "seed": seed, "init_sha256": init_sha, "mdnrnn_sha256": mdn_sha}
    start_update = 0
    if fresh:
        last_path.unlink(missing_ok=True)
    elif (at := restore_resume(last_path, st, resume_id, device)) is not None:
        start_update = at
    last_save = time.monotonic()

    bar = tqdm(range(start_update, n_updates), desc=f"ppo[{cfg.critic}] in the dream", disable=not progress,
               dynamic_ncols=True, initial=start_update, total=n_updates)
    for update in bar:
        if update > start_update and time.monotonic() - last_save >= cfg.checkpoint_seconds:
            save_resume(last_path, st, resume_id, update, mdn.checkpoint["dataset"])
            last_save = time.monotonic()
        collect_rollout(env, actor, critic, buf, st.cur, cfg.gamma)
        st.global_step += N * T
        losses = ppo_update(actor, critic, opt, buf, cfg, update=update, out_path=out_path)
        recent = st.cur.finished_returns[-500:]
        st.stats = {**losses, "dream_return": float(np.mean(recent)) if recent else float("nan"),
                    "steps_per_s": st.global_step / (time.perf_counter() - t0)}
        st.curve.append({"step": st.global_step, **st.stats})
        if update in snap_at:
            st.snapshots.append(snapshot(actor, st.global_step))
        tb.scalars(st.global_step, **{f"ppo/{k}": v for k, v in st.stats.items()})
        bar.set_postfix(dream_ret=f"{st.stats['dream_return']:.1f}", v_loss=f"{st.stats['value']:.3f}",
                        ent=f"{st.stats['entropy']:.2f}", sps=f"{st.stats['steps_per_s']:.0f}")
    tb.close()
    elapsed = time.perf_counter() - t0
    metrics = {"dream_return": st.stats.get("dream_return"), "dream_steps": st.global_step, "seconds": elapsed,
               "steps_per_s": st.global_step / elapsed, "critic": cfg.critic, "gamma": cfg.gamma}
    dataset = {**mdn.checkpoint["dataset"], "mdnrnn_sha256": mdn_sha}
    if save_critic:
        save_checkpoint(run.critic(cfg.critic), "avf" if cfg.critic == "avf" else "critic",
                        critic.config, critic.state_dict(), dataset=dataset, metrics=metrics)
    save_checkpoint(out_path, "controller", actor.config, actor.state_dict(), dataset=dataset, metrics=metrics,
                    train_state={"complete": True, "identity": identity, "curve": st.curve, "seed": seed,
                                 "init_sha256": init_sha, "snapshots": st.snapshots})
    last_path.unlink(missing_ok=True)
    return {**metrics, "critic_init": critic_init, "curve": st.curve}
