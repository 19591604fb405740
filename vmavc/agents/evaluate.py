"""Evaluation in the real environment (Algorithm 4) and in the dream, written to eval.json.

Real episodes run B at a time in lockstep (one batched VAE/MDN-RNN/controller call per
step); episode i is reset with ``episode_seed(seed, i)``, so a run is reproducible.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vmavc.agents.policy import Agent
from vmavc.data.collect import episode_seed
from vmavc.data.store import EpisodeStore
from vmavc.envs.dream import DreamVecEnv
from vmavc.envs.pixels import ENV_IDS, get_obs_preset, make_pixel_env
from vmavc.errors import VmavcError
from vmavc.models.controller import ControllerEnsemble


def evaluate_real(agent: Agent, episodes: int = 100, seed: int = 0, video_episodes: int = 0,
                  progress: bool = True) -> dict:
    """Greedy controller in the real pixel env. Returns returns, lengths, outcomes (info)
    and, for the first ``video_episodes`` episodes, frames and the VAE's view of them."""
    batch = agent.batch
    env_name = agent.mdn.checkpoint["extra"]["dream"]["env"]
    preset = agent.vae.checkpoint["dataset"]["obs_preset"]
    envs = [make_pixel_env(env_name, preset) for _ in range(batch)]
    returns, lengths, final_infos = [None] * episodes, [None] * episodes, [None] * episodes
    videos: dict[int, list] = {i: [] for i in range(min(video_episodes, episodes))}
    slot_ep = [-1] * batch
    obs = [None] * batch
    ret, length = np.zeros(batch), np.zeros(batch, int)
    next_ep = 0
    bar = tqdm(total=episodes, desc="evaluate (real)", disable=not progress, dynamic_ncols=True)

    def start(slot):
        nonlocal next_ep
        if next_ep >= episodes:
            slot_ep[slot] = -1
            return
        slot_ep[slot] = next_ep
        obs[slot], _ = envs[slot].reset(seed=episode_seed(seed, next_ep))
        ret[slot], length[slot] = 0.0, 0
        agent.reset(np.array([slot]))
        next_ep += 1

    for s in range(batch):
        start(s)
    while any(e >= 0 for e in slot_ep):
        frames = np.stack([o if o is not None else np.zeros_like(obs[0]) for o in obs])
        actions, z = agent.act(frames)
        if videos:
            recon = None
            for s, e in enumerate(slot_ep):
                if e in videos:
                    if recon is None:
                        recon = (agent.vae.decode(z).cpu().numpy() * 255).astype(np.uint8)
                    videos[e].append((frames[s], recon[s]))
        for s, e in enumerate(slot_ep):
            if e < 0:
                continue
            obs[s], r, term, trunc, info = envs[s].step(int(actions[s]))
            ret[s] += r
            length[s] += 1
            if term or trunc:
                returns[e], lengths[e] = float(ret[s]), int(length[s])
                final_infos[e] = {k: v for k, v in info.items() if k in ("outcome",)}
                bar.update(1)
                start(s)
    bar.close()
    return {"returns": returns, "lengths": lengths, "infos": final_infos, "videos": videos, "env": env_name,
            "action_repeat": get_obs_preset(env_name, preset).action_repeat}


@torch.no_grad()
def evaluate_dream(agent: Agent, episodes: int = 256, seed: int = 0, temperature: float = 1.0) -> dict:
    """The same greedy controller in the dream: mean return of ``episodes`` dream episodes."""
    env = DreamVecEnv(model=agent.mdn, num_envs=episodes, temperature=temperature, as_tensors=True, seed=seed)
    obs, _ = env.reset(seed=seed)
    Z = env.z_dim
    ret = torch.zeros(episodes)
    finished = torch.zeros(episodes, dtype=torch.bool)
    final = torch.zeros(episodes)
    for _ in range(env.max_episode_steps):
        a = agent.controller.act(obs[:, :Z], obs[:, Z:])
        obs, r, term, trunc, _ = env.step(a)
        ret += torch.where(finished, torch.zeros_like(r), r)
        done = (term | trunc) & ~finished
        final[done] = ret[done]
        finished |= done
        if finished.all():
            break
    return {"dream_returns": final.tolist(), "dream_mean_return": float(final.mean())}


def write_video(videos: dict[int, list], path: Path, fps: int = 30, scale: int = 3) -> Path | None:
    """GIF of real episodes: the real frame beside the VAE reconstruction of it (the
    controller's view), episodes one after another."""
    import imageio.v3 as iio

    frames = []
    for e in sorted(videos):
        for real, seen in videos[e]:
            pair = np.concatenate([real, np.full((real.shape[0], 2, 3), 128, np.uint8), seen], axis=1)
            frames.append(pair.repeat(scale, 0).repeat(scale, 1))
    if not frames:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.gif")
    iio.imwrite(tmp, np.stack(frames), duration=1000 / fps, loop=0)
    os.replace(tmp, path)
    return path


def _summary(real: dict) -> dict:
    """Mean return and length and, where the env reports outcomes, each episode's outcome
    and the penetration mission's rates."""
    out = {"mean_return": float(np.mean(real["returns"])), "mean_length": float(np.mean(real["lengths"]))}
    outcomes = [i.get("outcome") for i in real["infos"] if i]
    if any(o is not None for o in outcomes):
        out["outcomes"] = outcomes  # per episode, in the seeded order
        for key, name in (("success_rate", "success"), ("shot_down_rate", "shot_down"), ("fuel_out_rate", "fuel_empty")):
            out[key] = float(np.mean([o == name for o in outcomes]))
    return out


def evaluate(ckpt_dir: Path, episodes_path: Path, episodes: int = 100, seed: int = 0, video_episodes: int = 3,
             dream_episodes: int = 256, progress: bool = True) -> dict:
    """Real and dream evaluation of the agent in ``ckpt_dir``; writes ``eval.json`` (and
    ``eval_real.gif``) there and returns the report. An ensemble controller's members are also
    evaluated alone on the same real episodes (``members``: each one's summary)."""
    if episodes <= 0:
        raise VmavcError(f"--episodes must be positive, got {episodes}")
    for name in ("vae.pt", "mdnrnn.pt", "controller.pt"):
        if not (ckpt_dir / name).exists():
            raise VmavcError(f"no {name} in {ckpt_dir}: run the training stages first")
    t0 = time.perf_counter()
    agent = Agent(ckpt_dir, batch=10)  # 10 real episodes in lockstep
    real = evaluate_real(agent, episodes, seed=seed, video_episodes=video_episodes, progress=progress)
    dream = evaluate_dream(agent, dream_episodes, seed=seed)
    members = []
    if isinstance(agent.controller, ControllerEnsemble):  # each member alone, on the same episodes
        ensemble = agent.controller
        for j, member in enumerate(ensemble.members):
            agent.controller = member
            m = evaluate_real(agent, episodes, seed=seed, progress=progress)
            members.append({"member": j, **_summary(m)})
        agent.controller = ensemble
    with EpisodeStore(episodes_path) as store:
        header, real_steps = store.attrs, store.n_steps
    r = np.array(real["returns"], np.float64)
    report = {
        "env": real["env"], "env_id": ENV_IDS[real["env"]], "episodes": episodes,
        "mean_return": float(r.mean()), "std_return": float(r.std()), "returns": real["returns"],
        "mean_length": float(np.mean(real["lengths"])), "lengths": real["lengths"],
        "real_env_steps": real_steps, "seed": seed, "action_repeat": real["action_repeat"],
        "checkpoints": {n: str((ckpt_dir / n).resolve()) for n in ("vae.pt", "mdnrnn.pt", "controller.pt")},
        "dataset": {"path": str(Path(episodes_path).resolve()), "updated": header["updated"],
                    "policies": json.loads(header["policies"])},
        "dream_mean_return": dream["dream_mean_return"], "dream_episodes": dream_episodes,
        "seconds": time.perf_counter() - t0,
    }
    report.update({k: v for k, v in _summary(real).items() if k not in ("mean_return", "mean_length")})
    if members:
        report["members"] = members
    if real["env"] == "penetration":
        from vmavc.envs.penetration import evaluate_reference

        # on the same scale: the random floor and the scripted (true-state) reference, both
        # deciding as often as the agent does
        report["references"] = {p: evaluate_reference(p, episodes, seed, real["action_repeat"])
                                for p in ("random", "scripted")}
    out = ckpt_dir / "eval.json"
    tmp = out.with_name(".eval.json.tmp")
    tmp.write_text(json.dumps(report, indent=2))
    os.replace(tmp, out)
    if video_episodes:
        write_video(real["videos"], ckpt_dir / "eval_real.gif")
    return report

