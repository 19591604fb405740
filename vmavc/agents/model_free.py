"""Model-free agents from the same pixels: Stable-Baselines3's PPO and DQN (``CnnPolicy``,
4 stacked frames), trained in the real env for a given number of real steps, then flown on
the comparison's evaluation episodes through the one real-env loop.

The observation is the env's pixel preset (the frame the VAE sees, e.g. CartPole's 48x80
strip, with its action repeat), so the model-free rows differ from VMAV-C only in how they
learn. The budget counts env steps, as the world model's data does (with an action repeat of k
a decision plays up to k of them): training stops when the env steps played reach it. Settings: RL Zoo's
Atari defaults for both, scaled to a budget of tens of thousands of steps (DQN: replay as
large as the budget, learning from step 1,000, the target net every 1,000 steps, exploration
over the first 10%).
"""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np

from vmavc.envs.episodes import run_episodes
from vmavc.envs.registry import get_spec, make_pixel_env
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_bytes
from vmavc.seeding import episode_seed

ALGOS = ("ppo", "dqn")
N_STACK = 4
CURVE_BINS = 20


def _algo(name: str):
    from stable_baselines3 import DQN, PPO

    if name not in ALGOS:
        raise VmavcError(f"unknown model-free algorithm {name!r}; choose one of: {', '.join(ALGOS)}")
    return {"ppo": PPO, "dqn": DQN}[name]


def silence(model):
    """Give an SB3 model a logger that writes nothing: with ``verbose=0`` and no tensorboard
    folder, ``learn()`` would otherwise make an empty ``SB3-<date>`` folder in the system's
    temporary directory on every call."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(None, []))
    return model


def settings(algo: str, steps: int) -> dict:
    """The SB3 keyword arguments of ``algo`` for a budget of ``steps`` real steps."""
    if algo == "ppo":  # RL Zoo's Atari PPO (8 envs x 128 steps, 4 epochs, clip 0.1)
        return {"n_envs": 8, "kwargs": dict(n_steps=128, n_epochs=4, batch_size=256, learning_rate=2.5e-4, clip_range=0.1,
                                            vf_coef=0.5, ent_coef=0.01)}
    return {"n_envs": 1, "kwargs": dict(buffer_size=max(1000, steps), learning_rate=1e-4, batch_size=32,
                                        learning_starts=min(1000, steps // 2), target_update_interval=1000, train_freq=4,
                                        gradient_steps=1, exploration_fraction=0.1, exploration_final_eps=0.01,
                                        optimize_memory_usage=False)}


def train(algo: str, env: str, obs: str, steps: int, out: Path, *, seed: int = 0, device: str = "cpu",
          progress: bool = False) -> dict:
    """Train SB3 ``algo`` on ``steps`` real env steps of ``env``'s pixels -> ``out`` (the SB3
    zip) and ``out.json`` (its settings, ``real_env_steps`` played, the agent's ``decisions``
    and the training time); skipped when complete for the same settings."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecFrameStack

    cls, s = _algo(algo), settings(algo, steps)
    identity = {"algo": algo, "env": env, "obs": obs, "steps": int(steps), "seed": seed, "n_stack": N_STACK,
                "n_envs": s["n_envs"], "kwargs": s["kwargs"]}
    if (done := trained(out, identity)) is not None:
        return {"skipped": True, **done}
    vec = VecFrameStack(make_vec_env(lambda: make_pixel_env(env, obs), n_envs=s["n_envs"], seed=seed), N_STACK)
    model = silence(cls("CnnPolicy", vec, seed=seed, device=device, verbose=0, **s["kwargs"]))
    budget = _EnvStepBudget(int(steps), s["n_envs"], f"sb3 {algo} (real env)" if progress else None)
    t0 = time.perf_counter()
    model.learn(total_timesteps=int(steps), callback=budget)  # a decision is at least one env step
    seconds = time.perf_counter() - t0
    vec.close()
    return {"skipped": False, **save_model(model, out, {"identity": identity, "real_env_steps": budget.env_steps,
                                                        "decisions": int(model.num_timesteps), "seconds": seconds,
                                                        "learning_curve": learning_curve(budget.episodes, int(steps))})}


def learning_curve(episodes: list[tuple[int, float]], budget: int, bins: int = CURVE_BINS) -> dict:
    """Training episodes (env steps played when each ended, its return; exploration included) ->
    the mean return of the episodes that ended in each of ``bins`` equal spans of the budget,
    at the span's end (None where none ended in it): the model-free rows' real return against
    real env steps."""
    edges = np.linspace(0, budget, bins + 1)
    ends = np.array([e for e, _ in episodes], np.float64)
    rets = np.array([r for _, r in episodes], np.float64)
    which = np.clip(np.searchsorted(edges, ends, side="left") - 1, 0, bins - 1)
    means = [float(rets[which == b].mean()) if (which == b).any() else None for b in range(bins)]
    return {"env_steps": [int(x) for x in edges[1:]], "mean_return": means,
            "episodes": [int((which == b).sum()) for b in range(bins)]}


def trained(out: Path, identity: dict) -> dict | None:
    """The record beside the SB3 model ``out`` (``out.json``) when that model is complete for ``identity``."""
    meta_path = out.with_suffix(".json")
    if out.exists() and meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta.get("identity") == identity:
            return meta
    return None


def save_model(model, out: Path, meta: dict) -> dict:
    """An SB3 model -> ``out`` (its zip) and ``meta`` -> ``out.json``, each written atomically."""
    buf = io.BytesIO()
    model.save(buf)
    atomic_write_bytes(out, buf.getvalue())
    atomic_write_bytes(out.with_suffix(".json"), json.dumps(meta, indent=2).encode())
    return meta


def _EnvStepBudget(budget: int, n_envs: int, desc: str | None):
    """An SB3 callback that counts the env steps played (each env's ``info["env_steps"]``,
    below any action repeat) and stops training when they reach ``budget``; a tqdm bar over
    them when ``desc`` is given (SB3's own bar needs ``rich``). ``episodes``: each finished
    training episode's (env steps played when it ended, its return from SB3's ``Monitor``)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class EnvStepBudget(BaseCallback):
        def __init__(self):
            super().__init__()
            self.env_steps, self.last = 0, np.zeros(n_envs, np.int64)
            self.bar, self.episodes = None, []

        def _on_training_start(self) -> None:
            self.bar = tqdm(total=budget, desc=desc, dynamic_ncols=True) if desc else None

        def _on_step(self) -> bool:
            for i, (info, done) in enumerate(zip(self.locals["infos"], self.locals["dones"])):
                n = int(info["env_steps"])
                self.env_steps += n - int(self.last[i])
                self.last[i] = 0 if done else n  # the next step's count starts after the reset
                if done and "episode" in info:
                    self.episodes.append((self.env_steps, float(info["episode"]["r"])))
            if self.bar is not None and (self.n_calls % 256 == 0 or self.env_steps >= budget):
                self.bar.n = min(self.env_steps, budget)
                self.bar.refresh()
            return self.env_steps < budget

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    return EnvStepBudget()


class SB3Policy:
    """An SB3 model as a policy of the real-env loop: each slot keeps its own stack of the last
    ``N_STACK`` frames (zeros at an episode's start, as ``VecFrameStack`` does); greedy actions."""

    def __init__(self, model, batch: int, frame_shape: tuple[int, int, int]):
        self.model = model
        h, w, c = frame_shape
        self.stack = np.zeros((batch, h, w, c * N_STACK), np.uint8)
        self.c = c

    def begin(self, slot: int, seed: int) -> None:
        self.stack[slot] = 0

    def act(self, obs: np.ndarray, infos: list[dict]) -> np.ndarray:
        self.stack = np.roll(self.stack, -self.c, axis=-1)
        self.stack[..., -self.c:] = obs
        actions, _ = self.model.predict(self.stack, deterministic=True)
        return np.asarray(actions)


def evaluate(algo: str, path: Path, env: str, obs: str, episodes: int, base_seed: int, batch: int = 10) -> dict:
    """The trained model greedy on episodes ``episode_seed(base_seed, i)``: returns per episode."""
    from vmavc.agents.evaluate import returns_summary

    model = _algo(algo).load(path, device="cpu")
    envs = [make_pixel_env(env, obs) for _ in range(min(batch, episodes))]
    policy = SB3Policy(model, len(envs), envs[0].observation_space.shape)
    recs = sorted(run_episodes(envs, policy, [episode_seed(base_seed, i) for i in range(episodes)]), key=lambda r: r.index)
    for e in envs:
        e.close()
    return returns_summary(get_spec(env), [r.ret for r in recs], [r.length for r in recs], [r.final_info for r in recs])
