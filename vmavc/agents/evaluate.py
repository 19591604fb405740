"""Evaluation in the real environment (Algorithm 4) and in the dream, written to eval.json.

Real episodes run B at a time in lockstep through the one real-env loop
(:func:`vmavc.envs.episodes.run_episodes`; one batched VAE/MDN-RNN/controller call per
step); episode i is reset with ``episode_seed(seed, i)``, so a run is reproducible. The
env's reference policies (its spec's ``references``: the random floor, a scripted ceiling)
run the same episodes at the agent's decision rate.
"""

from __future__ import annotations

import copy
import json
import os
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vmavc.agents.agent import Agent
from vmavc.agents.policies import make_policy
from vmavc.config import CONTROLLER_POLICIES, parse_policy
from vmavc.data.store import EpisodeStore
from vmavc.envs.dream import DreamVecEnv
from vmavc.envs.episodes import run_episodes
from vmavc.envs.registry import EnvSpec, get_spec, make_pixel_env
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_json, write_gif
from vmavc.models.controller import ControllerEnsemble
from vmavc.models.mdnrnn import MDNOutput, learnt_reward
from vmavc.run import Run
from vmavc.seeding import episode_seed
from vmavc.workers import context, start_worker


class _VideoRecorder:
    """Wraps the agent as the loop's policy and keeps, for the episodes (by their index in the
    loop's seeds) that ``videos`` has keys for, each frame the agent saw beside the VAE's
    reconstruction of it."""

    def __init__(self, agent: Agent, videos: dict[int, list]):
        self.agent, self.videos = agent, videos
        self.slot_ep = [-1] * agent.batch
        self.started = 0

    def begin(self, slot: int, seed: int) -> None:
        self.slot_ep[slot] = self.started
        self.started += 1
        self.agent.begin(slot, seed)

    def idle(self, slot: int) -> None:
        self.agent.idle(slot)

    def act(self, frames: np.ndarray, infos: list[dict]) -> np.ndarray:
        actions = self.agent.act(frames, infos)
        slots = [s for s, e in enumerate(self.slot_ep) if e in self.videos]
        if slots:
            recon = (self.agent.vae.decode(self.agent.last_z).cpu().numpy() * 255).astype(np.uint8)
            for s in slots:
                self.videos[self.slot_ep[s]].append((frames[s], recon[s]))
        return actions


def summarise(spec: EnvSpec, returns: list[float], lengths: list[int], final_infos: list[dict]) -> dict:
    """Mean return and length and, where the env's spec names outcomes, each episode's outcome
    and the rate of each outcome (its ``outcomes`` keys)."""
    out = {"mean_return": float(np.mean(returns)), "mean_length": float(np.mean(lengths))}
    if spec.outcomes:
        outcomes = [i.get("outcome") for i in final_infos]
        out["outcomes"] = outcomes  # per episode, in the seeded order
        for key, name in spec.outcomes.items():
            hits = sum(o == name for o in outcomes)
            out[key] = hits / len(outcomes)
            out[f"{key}_ci95"] = rate_interval(hits, len(outcomes))
    return out


def rate_interval(hits: int, n: int, confidence: float = 0.95) -> list[float]:
    """The Wilson score interval of a rate of ``hits`` in ``n`` episodes (``scipy.stats``):
    ``[low, high]``, which keeps inside [0, 1] and does not collapse at 0 or n hits."""
    from scipy.stats import binomtest

    ci = binomtest(int(hits), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return [float(ci.low), float(ci.high)]


def returns_summary(spec: EnvSpec, returns: list[float], lengths: list[int], final_infos: list[dict]) -> dict:
    """:func:`summarise` without the per-episode outcomes, with the returns and the episode
    count: one method's row of a comparison."""
    s = summarise(spec, returns, lengths, final_infos)
    s.pop("outcomes", None)
    return {**s, "returns": [float(r) for r in returns], "episodes": len(returns)}


class _EndingChances:
    """Along the agent's real episodes, M's chance that each step ends the episode, as the dream
    the controller was trained in draws it (``done_prob(**chance)``: its failure hazard and
    pessimism; teacher-forced: the
    heads that read z_{t+1} are given the real next frame's), split by the sign of its terminal
    reward, as the dream tells a failure from a success: per episode (by its index in the
    loop's seeds) the lists of each step's chance of a failure and of another ending; and the
    same of the done head alone (``head_fail`` / ``head_other``: ``done_prob()``, member 0's
    chance without the dream's failure hazard or pessimism), to tell M's calibration from the
    pessimism the dream adds on purpose."""

    def __init__(self, agent: Agent, chance: dict):
        self.agent, self.chance = agent, dict(chance)
        self.fail: dict[int, list[float]] = {}
        self.other: dict[int, list[float]] = {}
        self.head_fail: dict[int, list[float]] = {}
        self.head_other: dict[int, list[float]] = {}

    @torch.no_grad()
    def on_step(self, slot, index, next_obs, action, reward, term, trunc, before, after) -> None:
        mdn, o = self.agent.mdn, self.agent.last_out
        row = MDNOutput(**{f.name: None if (v := getattr(o, f.name)) is None else v[slot : slot + 1] for f in fields(o)})
        if mdn.heads_see_next:
            row = mdn.scalars(row, self.agent.encode(next_obs[None]))
        failure = float(row.terminal_reward[0]) < 0
        for p, fail, other in ((float(row.done_prob(**self.chance)[0]), self.fail, self.other),
                               (float(row.done_prob()[0]), self.head_fail, self.head_other)):
            fail.setdefault(index, []).append(p if failure else 0.0)
            other.setdefault(index, []).append(0.0 if failure else p)


def calibrates(agent: Agent) -> bool:
    """Whether an evaluation reports the dream's calibration along the real episodes: an env
    with a failure outcome (its spec's ``failure``) and an M that pays endings (a terminal-reward head)."""
    return get_spec(agent.env).failure is not None and bool(agent.mdn.config.get("terminal_reward"))


def ending_calibration(spec: EnvSpec, fail: list[list[float]], other: list[list[float]], outcomes: list[str | None],
                       truncated: list[bool], chance: dict) -> dict:
    """The dream's chances along the real episodes against what happened. ``fail`` / ``other``:
    per episode each step's chance of a failure ending (a negative terminal reward) and of
    another; ``outcomes``: each episode's real outcome (its spec's success: the outcome of its
    ``solved`` key; any other ending of a terminated episode: a failure); ``truncated``: ended by
    the time limit (no ending). Gives the failures that happened beside the summed chances of a
    failure over every step, the Brier score of the steps' failure chances (the failure step of
    a failed episode the event), and the dream's predicted success and failure rates (each
    episode's chance of that ending before any other, along its real route) beside the real ones;
    and, at the step each real ending happened, the mean chance of that ending there (of a
    success: the step's chance of another ending; of a failure: of a failure; None where none
    happened), which tells an ending the dream misses at its step from one it spreads over the route."""
    success = spec.outcomes.get(spec.solved[0]) if spec.solved else None
    real_fail = [(not t) and oc != success for oc, t in zip(outcomes, truncated)]
    pf_ep, ps_ep, sq, n = [], [], 0.0, 0
    at_success, at_failure = [], []
    for f, o, failed, oc, cut in zip(fail, other, real_fail, outcomes, truncated):
        if len(f) and failed:
            at_failure.append(f[-1])
        elif len(f) and not cut and oc == success:
            at_success.append(o[-1])
        f, o = np.asarray(f, np.float64), np.asarray(o, np.float64)
        alive = np.concatenate([[1.0], np.cumprod(1.0 - np.clip(f + o, 0.0, 1.0))[:-1]])  # no ending before step t
        pf_ep.append(float((alive * f).sum()))
        ps_ep.append(float((alive * o).sum()))
        event = np.zeros_like(f)
        if failed and len(event):
            event[-1] = 1.0
        sq += float(((f - event) ** 2).sum())
        n += len(f)
    failures = int(sum(real_fail))
    summed = float(sum(sum(f) for f in fail))
    return {**chance, "decisions": n, "failures": failures, "sum_p_failure": summed,
            "p_failure_over_failures": summed / failures if failures else None, "brier": sq / max(n, 1),
            "predicted_success_rate": float(np.mean(ps_ep)) if ps_ep else None,
            "success_rate": float(np.mean([oc == success for oc in outcomes])) if outcomes else None,
            "predicted_failure_rate": float(np.mean(pf_ep)) if pf_ep else None,
            "failure_rate": failures / max(len(outcomes), 1),
            "chance_at_success": float(np.mean(at_success)) if at_success else None,
            "chance_at_failure": float(np.mean(at_failure)) if at_failure else None}


def _play_share(agent: Agent, indices: list[int], seeds: list[int], video_episodes: int, bar=None,
                chance: dict | None = None) -> dict:
    """Episodes ``indices`` (reset with ``seeds``, the same order) through the real-env loop,
    ``agent.batch`` at a time: {index: (return, length, outcome info)} and the videos of the
    indices below ``video_episodes``; with ``chance`` (the dream's ``done_prob`` settings), each
    step's chances of the dream's endings (:class:`_EndingChances`)."""
    envs = [make_pixel_env(agent.env, agent.obs_preset) for _ in range(agent.batch)]
    if agent.shield is not None:
        decisions0, overrides0 = agent.shield.decisions, agent.shield.overrides
    videos: dict[int, list] = {j: [] for j, i in enumerate(indices) if i < video_episodes}
    out = {}
    chances = _EndingChances(agent, chance) if chance is not None else None
    hook = None if chances is None else chances.on_step
    for rec in run_episodes(envs, _VideoRecorder(agent, videos), seeds, on_step=hook):
        out[indices[rec.index]] = (rec.ret, rec.length, {k: v for k, v in rec.final_info.items() if k in ("outcome", "env_steps")})
        if bar is not None:
            bar.update(1)
    for e in envs:
        e.close()
    counts = {}
    if agent.shield is not None:  # this share's decisions and overrides (a worker's agent is a copy)
        counts = {"shield_decisions": agent.shield.decisions - decisions0, "shield_overrides": agent.shield.overrides - overrides0}
    if chances is not None:
        counts["chances"] = {indices[j]: (chances.fail[j], chances.other[j], chances.head_fail[j], chances.head_other[j])
                             for j in chances.fail}
    return {"episodes": out, "videos": {indices[j]: v for j, v in videos.items()}, **counts}


_WORKER_AGENT: Agent | None = None


def _start_eval_worker(parent: int, agent: Agent) -> None:
    global _WORKER_AGENT
    start_worker(parent)
    _WORKER_AGENT = agent


def _worker_share(job: tuple[list[int], list[int], int, dict | None]) -> dict:
    indices, seeds, video_episodes, chance = job
    return _play_share(_WORKER_AGENT, indices, seeds, video_episodes, chance=chance)


def evaluate_real(agent: Agent, episodes: int = 100, seed: int = 0, video_episodes: int = 0,
                  progress: bool = True, workers: int = 1, chance: dict | None = None) -> dict:
    """Greedy controller in the real pixel env on reset seeds ``episode_seed(seed, i)``.
    Returns returns, lengths, final infos and, for the first ``video_episodes`` episodes,
    frames and the VAE's view of them. ``workers`` > 1 (a CPU agent): shares of ``2 x
    agent.batch`` episodes are played by that many worker processes, each with a copy of the
    agent (the same episodes; the rendering, most of the time, runs on every core).
    ``chance``: also the dream's calibration along the episodes (``calibration``:
    :func:`ending_calibration`, the dream's chances drawn with these ``done_prob`` settings; its
    ``done_head``: the same of the done head's own chances, member 0's without failure hazard or
    pessimism)."""
    spec = get_spec(agent.env)
    seeds = [episode_seed(seed, i) for i in range(episodes)]
    bar = tqdm(total=episodes, desc="evaluate (real)", disable=not progress, dynamic_ncols=True)
    share = 2 * agent.batch
    if workers <= 1 or episodes <= share or agent.device.type != "cpu":
        parts = [_play_share(agent, list(range(episodes)), seeds, video_episodes, bar, chance)]
    else:
        jobs = [(list(range(i, min(i + share, episodes))), seeds[i : i + share], video_episodes, chance)
                for i in range(0, episodes, share)]
        parts = []
        with context().Pool(min(workers, len(jobs)), _start_eval_worker, (os.getpid(), agent)) as pool:
            for part in pool.imap_unordered(_worker_share, jobs):
                parts.append(part)
                bar.update(len(part["episodes"]))
    bar.close()
    played = {i: r for p in parts for i, r in p["episodes"].items()}
    videos = {i: v for p in parts for i, v in p["videos"].items()}
    returns, lengths, infos = ([played[i][k] for i in range(episodes)] for k in range(3))
    counts = {k: sum(p[k] for p in parts) for k in ("shield_decisions", "shield_overrides") if agent.shield is not None}
    if chance is not None:
        chances = {i: c for p in parts for i, c in p["chances"].items()}
        ends = [played[i][2].get("outcome") for i in range(episodes)]
        cut = [oc is None for oc in ends]
        counts["calibration"] = {
            **ending_calibration(spec, [chances[i][0] for i in range(episodes)], [chances[i][1] for i in range(episodes)],
                                 ends, cut, chance),
            "done_head": ending_calibration(spec, [chances[i][2] for i in range(episodes)],
                                            [chances[i][3] for i in range(episodes)], ends, cut, {})}
    return {"returns": returns, "lengths": lengths, "infos": infos, "videos": videos, "env": agent.env,
            "action_repeat": spec.preset(agent.obs_preset).action_repeat, **counts}


_POLICY_RESULTS: dict[tuple, dict] = {}


def evaluate_policy(env: str, obs: str, policy: str, episodes: int, seed: int) -> dict:
    """A policy by spec string (``random``, ``scripted``, ...) on the real episodes
    ``episode_seed(seed, i)``, deciding as often as the agent does; its :func:`summarise`.
    A policy that reads no checkpoint (not ``controller:`` or ``shielded:``) plays the same
    episodes the same way every time: its result is kept for the process, so that the
    references of every round's evaluation are flown once."""
    key = (env, obs, policy, int(episodes), int(seed))
    fixed = parse_policy(policy, env)[0] not in CONTROLLER_POLICIES
    if fixed and key in _POLICY_RESULTS:
        return copy.deepcopy(_POLICY_RESULTS[key])
    e = make_pixel_env(env, obs)
    pol = make_policy(policy, env, int(e.action_space.n))
    recs = list(run_episodes([e], pol, [episode_seed(seed, i) for i in range(episodes)]))
    e.close()
    out = {**summarise(get_spec(env), [r.ret for r in recs], [r.length for r in recs], [r.final_info for r in recs]),
           "episodes": episodes}
    if fixed:
        _POLICY_RESULTS[key] = copy.deepcopy(out)
    return out


DREAM_RATE_EPISODES = 1000
"""dream episodes behind the dream's own outcome rates (:func:`dream_outcomes`): a rate's
standard error at most 1.6 points"""


@torch.no_grad()
def evaluate_dream(agent: Agent, episodes: int = 256, seed: int = 0, temperature: float = 1.0,
                   chance: dict | None = None) -> dict:
    """The same greedy controller in the dream: mean return of ``episodes`` dream episodes, the
    dream drawing its endings with ``chance`` (``done_prob``'s settings; none: M as fitted). Where
    M has a terminal-reward head, also how many episodes ended in a ``failure`` (a step paid a
    negative terminal reward: the dream's failures) and in any ``other`` ending; the rest met the
    time limit."""
    env = DreamVecEnv(model=agent.mdn, num_envs=episodes, temperature=temperature, as_tensors=True, seed=seed,
                      **(chance or {}))
    obs, _ = env.reset(seed=seed)
    Z = env.z_dim
    ret = torch.zeros(episodes)
    finished = torch.zeros(episodes, dtype=torch.bool)
    final = torch.zeros(episodes)
    failed = torch.zeros(episodes, dtype=torch.bool)
    other = torch.zeros(episodes, dtype=torch.bool)
    for _ in range(env.max_episode_steps):
        a = agent.controller.act(obs[:, :Z], obs[:, Z:])
        obs, r, term, trunc, _ = env.step(a)
        ret += torch.where(finished, torch.zeros_like(r), r)
        done = (term | trunc) & ~finished
        ending = term & ~finished  # a terminal step is paid the terminal head's reward: its sign tells the ending
        failed |= ending & (r < 0)
        other |= ending & (r >= 0)
        final[done] = ret[done]
        finished |= done
        if finished.all():
            break
    out = {"dream_returns": final.tolist(), "dream_mean_return": float(final.mean())}
    if agent.mdn.terminal_reward:
        out["endings"] = {"failure": int(failed.sum()), "other": int(other.sum())}
    return out


def dream_outcomes(agent: Agent, seed: int, chance: dict | None = None, episodes: int = DREAM_RATE_EPISODES,
                   temperature: float = 1.0) -> dict:
    """The dream's own prediction of the agent's outcome rates: the greedy controller flown for
    ``episodes`` dream episodes from the dream's starts (the training episodes' first frames) at
    the dream's ``temperature``, the endings drawn with ``chance`` (:func:`evaluate_dream`), the
    shares of its successes (an ending paid a non-negative terminal reward), failures and time limits."""
    n = evaluate_dream(agent, episodes, seed=seed, chance=chance, temperature=temperature)["endings"]
    return {"episodes": episodes, "temperature": float(temperature), "success_rate": n["other"] / episodes,
            "failure_rate": n["failure"] / episodes, "limit_rate": (episodes - n["other"] - n["failure"]) / episodes}


def write_video(videos: dict[int, list], path: Path, fps: int = 30, scale: int = 3) -> Path | None:
    """GIF of real episodes: the real frame beside the VAE reconstruction of it (the
    controller's view), episodes one after another."""
    frames = []
    for e in sorted(videos):
        for real, seen in videos[e]:
            pair = np.concatenate([real, np.full((real.shape[0], 2, 3), 128, np.uint8), seen], axis=1)
            frames.append(pair.repeat(scale, 0).repeat(scale, 1))
    if not frames:
        return None
    return write_gif(path, np.stack(frames), fps)


def evaluate(ckpt_dir: Path, episodes_path: Path, *, env: str, episodes: int = 100, seed: int = 0, video_episodes: int = 3,
             dream_episodes: int = 256, progress: bool = True, split: dict | None = None, workers: int = 1,
             shield: dict | None = None, members: bool = False, chance: dict | None = None,
             rollout_temperature: float = 1.0, dream_temperature: float = 1.0) -> dict:
    """Real and dream evaluation of the agent in ``ckpt_dir``; writes ``eval.json`` (and
    ``eval_real.gif``) there and returns the report. ``members``: an ensemble controller's
    members are also evaluated on the same real episodes, each alone, after the ensemble (the report's
    ``members``: each one's summary; nothing for a single controller). ``workers``:
    processes playing the real episodes (:func:`evaluate_real`). ``shield``: the agent's
    look-ahead in M (:class:`~vmavc.agents.shield.Shield`'s settings) in every real episode
    (the members' too); the report gives the settings and how often it overrode the controller.
    Where the env has a failure outcome and M a terminal-reward head (:func:`calibrates`), the
    report's ``calibration`` sets the dream's chances along the agent's real episodes (``chance``:
    the dream's own ``done_prob`` settings, its failure hazard and pessimism) against what
    happened (:func:`ending_calibration`), and its ``done_head`` the done head's own chances
    (member 0's, without the hazard or the pessimism) against the same; each with its
    ``dream_rollouts``, the dream's own outcome rates for the controller (:func:`dream_outcomes`:
    the controller alone, without the shield, from the dream's starts, at ``rollout_temperature``)
    and, where the training dream's ``dream_temperature`` is another, its ``dream_rollouts_training``
    at that one."""
    if episodes <= 0:
        raise VmavcError(f"--eval.episodes must be positive, got {episodes}")
    run = Run(ckpt_dir)
    models = (run.vae, run.mdnrnn, run.controller())
    for path in models:
        if not path.exists():
            raise VmavcError(f"no {path.name} in {ckpt_dir}: run the training stages first")
    spec = get_spec(env)
    t0 = time.perf_counter()
    agent = Agent(ckpt_dir, batch=10, env=env, shield=shield)  # 10 real episodes in lockstep
    real = evaluate_real(agent, episodes, seed=seed, video_episodes=video_episodes, progress=progress, workers=workers,
                         chance=(chance or {}) if calibrates(agent) else None)
    dream = evaluate_dream(agent, dream_episodes, seed=seed)
    member_reports = []
    if members and isinstance(agent.controller, ControllerEnsemble):  # each member alone, on the same episodes
        ensemble = agent.controller
        for j, member in enumerate(ensemble.members):
            agent.controller = member
            m = evaluate_real(agent, episodes, seed=seed, progress=progress, workers=workers)
            member_reports.append({"member": j, **summarise(spec, m["returns"], m["lengths"], m["infos"])})
        agent.controller = ensemble
    with EpisodeStore(episodes_path) as store:
        header, decisions, env_steps = store.attrs, store.n_steps, store.n_env_steps
    if env_steps is None and real["action_repeat"] == 1:
        env_steps = decisions  # an older file: without action repeat a decision is an env step
    r = np.array(real["returns"], np.float64)
    report = {
        "env": env, "env_id": spec.gym_id, "episodes": episodes,
        "mean_return": float(r.mean()), "std_return": float(r.std()), "returns": real["returns"],
        "mean_length": float(np.mean(real["lengths"])), "lengths": real["lengths"],
        # each episode's env steps (its decisions times the action repeat, less where it ended
        # inside a repeated action)
        "env_lengths": [int(i["env_steps"]) for i in real["infos"]] if all("env_steps" in i for i in real["infos"]) else None,
        # the world model's data: env steps, and the agent's decisions (fewer where actions repeat;
        # None: an older episode file with action repeat, which did not count its env steps)
        "real_env_steps": env_steps, "real_decisions": decisions, "seed": seed,
        "reset_seeds": f"episode_seed({seed}, i) for i in 0..{episodes - 1}", "action_repeat": real["action_repeat"],
        **({"split": split} if split else {}),
        "checkpoints": {p.name: str(p.resolve()) for p in models},
        "dataset": {"path": str(Path(episodes_path).resolve()), "updated": header["updated"],
                    "policies": json.loads(header["policies"])},
        "dream_mean_return": dream["dream_mean_return"], "dream_episodes": dream_episodes,
        # the reward the dream pays (its return is in it); the real return is always the env's own
        "dream_reward": learnt_reward(agent.mdn.checkpoint),
        "seconds": time.perf_counter() - t0,
    }
    report.update({k: v for k, v in summarise(spec, real["returns"], real["lengths"], real["infos"]).items()
                   if k not in ("mean_return", "mean_length")})
    if "calibration" in real:  # the dream's own rollouts of the agent beside its chances along the real routes
        temps = {"dream_rollouts": rollout_temperature}
        if dream_temperature != rollout_temperature:
            temps["dream_rollouts_training"] = dream_temperature
        report["calibration"] = {**real["calibration"], **{k: dream_outcomes(agent, seed, chance, temperature=t)
                                                           for k, t in temps.items()}}
        report["calibration"]["done_head"] = {**real["calibration"]["done_head"],
                                              **{k: dream_outcomes(agent, seed, temperature=t) for k, t in temps.items()}}
    if member_reports:
        report["members"] = member_reports
    if shield:
        report["shield"] = {**shield, "decisions": real["shield_decisions"], "overrides": real["shield_overrides"],
                            "override_rate": real["shield_overrides"] / max(real["shield_decisions"], 1)}
    if spec.references:  # on the same episodes, deciding as often as the agent
        report["references"] = {p: evaluate_policy(env, agent.obs_preset, p, episodes, seed) for p in spec.references}
    atomic_write_json(run.eval_json(), report)
    if video_episodes:
        write_video(real["videos"], run.eval_gif)
    return report


def record_episodes(ckpt_dir: Path, env: str, episodes: int = 12, seed: int = 0, shield: dict | None = None) -> list[dict]:
    """Greedy real episodes of the agent in ``ckpt_dir`` (through ``shield`` where given, as
    :func:`evaluate`), one at a time: per episode the info after the reset and after each
    decision (``infos``), the ``actions`` and the ``outcome`` (for the env's episode figure,
    e.g. the penetration mission's routes)."""
    if episodes < 1:
        raise VmavcError(f"--episodes must be positive, got {episodes}")
    agent = Agent(ckpt_dir, batch=1, env=env, shield=shield)
    e = make_pixel_env(env, agent.obs_preset)
    out = [{"infos": rec.infos, "actions": rec.actions, "outcome": rec.final_info.get("outcome") or "truncated"}
           for rec in run_episodes([e], agent, [episode_seed(seed, i) for i in range(episodes)], record=True)]
    e.close()
    return out


def outcome_counts(episodes: list[dict]) -> dict[str, int]:
    names, counts = np.unique([r["outcome"] for r in episodes], return_counts=True)
    return {str(n): int(c) for n, c in zip(names, counts)}
