"""Model-free agents from the same pixels: Stable-Baselines3's PPO and DQN (``CnnPolicy``,
4 stacked frames), trained in the real env for a given number of real steps, then evaluated on
the comparison's evaluation episodes through the one real-env loop.

The observation is the env's pixel preset (the frame the VAE sees, e.g. CartPole's 48x80
strip, with its action repeat), so the model-free rows differ from VMAV-C only in how they
learn. The budget counts env steps, as the world model's data does (with an action repeat of k
a decision plays up to k of them): training stops before the next step could pass it, as the
world model's collection does. Settings: RL Zoo's
Atari defaults for both, scaled to a budget of tens of thousands of steps (DQN: replay as
large as the budget up to RL Zoo's Atari 100,000 transitions, learning from step 1,000, the
target net every 1,000 steps, exploration over the first 10%).

Double DQN (``ddqn``, van Hasselt et al. 2016) is SB3's DQN with one change, its TD target: the
online network chooses the next action, the target network values it (:func:`double_q_target`);
everything else (settings, budget, replay, resume, evaluation) is the DQN row's.

A run is resumable: every ``save_every`` seconds of training the model (and DQN's replay) is
written beside ``out`` as ``<out>.partial-<k>.zip`` (and ``.replay-<k>.pkl``), then
``<out>.partial.json`` that names them, with the env steps played and the training episodes so
far. A killed run started again with the same settings goes on from there: its counts and
schedules continue, its envs start fresh episodes (from reset seeds of their own, so that no
episode is played twice) and the episodes that were in flight are lost, their env steps counted.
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
from vmavc.io import atomic_path, atomic_write_bytes, atomic_write_json
from vmavc.seeding import MAX_SEED, episode_seed

ALGOS = ("ppo", "dqn", "ddqn")
N_STACK = 4
CURVE_BINS = 20
DQN_REPLAY = 100_000  # RL Zoo's Atari DQN replay: a budget's replay of 4-frame stacks beyond it would not fit 24 GB
SAVE_EVERY = 600.0  # seconds of training between the resumable partial saves


def _algo(name: str):
    from stable_baselines3 import DQN, PPO

    if name not in ALGOS:
        raise VmavcError(f"unknown model-free algorithm {name!r}; choose one of: {', '.join(ALGOS)}")
    return {"ppo": PPO, "dqn": DQN, "ddqn": ddqn_class()}[name]


def double_q_target(q_net, q_net_target, next_obs, rewards, dones, discounts):
    """Double DQN's TD target: ``r + (1 - done) * discount * Q_target(s', argmax_a Q_online(s', a))``
    (DQN's is ``max_a Q_target(s', a)``); every tensor (N, 1) but ``next_obs``; no gradient."""
    import torch as th

    with th.no_grad():
        best = q_net(next_obs).argmax(dim=1, keepdim=True)  # the online network chooses
        next_q = th.gather(q_net_target(next_obs), dim=1, index=best)  # the target network values
        return rewards + (1 - dones) * discounts * next_q


_DDQN = None


def ddqn_class():
    """SB3's DQN with Double DQN's target (:func:`double_q_target`): a subclass whose ``train``
    is SB3 2.x's ``DQN.train`` with only the target changed (SB3 imported on first use)."""
    global _DDQN
    if _DDQN is not None:
        return _DDQN
    import torch as th
    import torch.nn.functional as F
    from stable_baselines3 import DQN

    class DDQN(DQN):
        """Double DQN: SB3's DQN, the next action chosen by the online network."""

        def train(self, gradient_steps: int, batch_size: int = 100) -> None:
            self.policy.set_training_mode(True)
            self._update_learning_rate(self.policy.optimizer)
            losses = []
            for _ in range(gradient_steps):
                replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
                discounts = replay_data.discounts if getattr(replay_data, "discounts", None) is not None else self.gamma
                target_q_values = double_q_target(self.q_net, self.q_net_target, replay_data.next_observations,
                                                  replay_data.rewards, replay_data.dones, discounts)
                current_q_values = th.gather(self.q_net(replay_data.observations), dim=1, index=replay_data.actions.long())
                loss = F.smooth_l1_loss(current_q_values, target_q_values)
                losses.append(loss.item())
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
            self._n_updates += gradient_steps
            self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
            self.logger.record("train/loss", np.mean(losses))

    DDQN.__module__, DDQN.__qualname__ = __name__, "DDQN"
    _DDQN = DDQN
    return DDQN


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
    return {"n_envs": 1, "kwargs": dict(buffer_size=min(max(1000, steps), DQN_REPLAY), learning_rate=1e-4, batch_size=32,
                                        learning_starts=min(1000, steps // 2), target_update_interval=1000, train_freq=4,
                                        gradient_steps=1, exploration_fraction=0.1, exploration_final_eps=0.01,
                                        optimize_memory_usage=False)}


def train(algo: str, env: str, obs: str, steps: int, out: Path, *, seed: int = 0, device: str = "cpu",
          progress: bool = False, save_every: float = SAVE_EVERY) -> dict:
    """Train SB3 ``algo`` on ``steps`` real env steps of ``env``'s pixels -> ``out`` (the SB3
    zip) and ``out.json`` (its settings, ``real_env_steps`` played, the agent's ``decisions``
    and the training time); skipped when complete for the same settings, resumed from its
    partial save when one was left by a run with the same settings (the module's docstring)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecFrameStack

    cls, s = _algo(algo), settings(algo, steps)
    repeat = get_spec(env).preset(obs).action_repeat
    if steps < s["n_envs"] * repeat:
        raise VmavcError(f"sb3 {algo}: a budget of {steps} env steps is less than one step of its {s['n_envs']} envs "
                         f"({s['n_envs'] * repeat} env steps at an action repeat of {repeat})")
    identity = {"algo": algo, "env": env, "obs": obs, "steps": int(steps), "seed": seed, "n_stack": N_STACK,
                "n_envs": s["n_envs"], "kwargs": s["kwargs"]}
    part = Partial(out)
    if (done := trained(out, identity)) is not None:
        part.remove()  # a save left by a kill after the model was written
        return {"skipped": True, **done}
    state = part.load(identity)
    resumes = 0 if state is None else state["resumes"] + 1
    env_seed = seed if state is None else episode_seed(seed, resumes) % MAX_SEED
    vec = VecFrameStack(make_vec_env(lambda: make_pixel_env(env, obs), n_envs=s["n_envs"], seed=env_seed), N_STACK)
    if state is None:
        model = silence(cls("CnnPolicy", vec, seed=seed, device=device, verbose=0, **s["kwargs"]))
    else:
        model = silence(cls.load(part.folder / state["model"], env=vec, device=device))
        model.set_random_seed(env_seed)
        if state.get("replay"):
            model.load_replay_buffer(part.folder / state["replay"])
        print(f"sb3 {algo}: resuming {out.name} after {state['env_steps']} of {steps} env steps (resume {resumes})")
    budget = _EnvStepBudget(int(steps), s["n_envs"], f"sb3 {algo} (real env)" if progress else None, repeat=repeat,
                            start=state, save=lambda b, sec: part.save(model, identity, b, sec, resumes), every=save_every)
    model.learn(total_timesteps=int(steps) - model.num_timesteps, callback=budget,  # a decision is at least one env step
                reset_num_timesteps=state is None)  # resumed: SB3's schedules go on over the same total
    vec.close()
    meta = {"identity": identity, "real_env_steps": budget.env_steps, "decisions": int(model.num_timesteps),
            "seconds": budget.seconds(), "learning_curve": learning_curve(budget.episodes, int(steps))}
    meta = save_model(model, out, {**meta, "resumes": resumes} if resumes else meta)
    part.remove()
    return {"skipped": False, **meta}


class Partial:
    """The resumable save of an SB3 run that writes ``out``: ``<out>.partial.json`` names the
    model zip and (DQN) replay of save ``k``, written before it; older saves are removed after."""

    def __init__(self, out: Path):
        self.out, self.folder = out, out.parent
        self.meta = out.with_name(out.stem + ".partial.json")
        self.next = 0  # the number of the next save (after the loaded one's)

    def load(self, identity: dict) -> dict | None:
        """The last save's record when it is for ``identity`` and its files are there (else None:
        a run with other settings starts afresh)."""
        if not self.meta.exists():
            return None
        state = json.loads(self.meta.read_text())
        names = [state["model"]] + ([state["replay"]] if state.get("replay") else [])
        if state.get("identity") != identity or not all((self.folder / n).exists() for n in names):
            return None
        self.next = state["save"] + 1
        return state

    def save(self, model, identity: dict, budget, seconds: float, resumes: int) -> None:
        k, stem = self.next, self.out.stem
        state = {"identity": identity, "save": k, "model": f"{stem}.partial-{k}.zip", "replay": None,
                 "env_steps": budget.env_steps, "episodes": budget.episodes, "seconds": seconds, "resumes": resumes}
        buf = io.BytesIO()
        model.save(buf)
        atomic_write_bytes(self.folder / state["model"], buf.getvalue())
        if getattr(model, "replay_buffer", None) is not None:
            state["replay"] = f"{stem}.replay-{k}.pkl"
            with atomic_path(self.folder / state["replay"]) as tmp:
                model.save_replay_buffer(tmp)
        atomic_write_json(self.meta, state)
        self.next = k + 1
        self._remove_saves(keep=k)  # the older saves, and any a run with other settings left

    def _remove_saves(self, keep: int | None) -> None:
        stem = self.out.stem
        for p in [*self.folder.glob(f"{stem}.partial-*.zip"), *self.folder.glob(f"{stem}.replay-*.pkl")]:
            if keep is None or p.stem.rsplit("-", 1)[-1] != str(keep):
                p.unlink(missing_ok=True)

    def remove(self) -> None:
        """After the run completed: its partial saves are no longer needed."""
        self._remove_saves(keep=None)
        self.meta.unlink(missing_ok=True)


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


def _EnvStepBudget(budget: int, n_envs: int, desc: str | None, start: dict | None = None, save=None,
                   every: float = SAVE_EVERY, repeat: int = 1):
    """An SB3 callback that counts the env steps played (each env's ``info["env_steps"]``,
    below any action repeat) and stops training before the next step of the ``n_envs`` envs could
    pass ``budget`` (each decision plays up to ``repeat`` env steps): the budget is never exceeded,
    and training stops less than ``n_envs * repeat`` env steps under it; a tqdm bar over
    them when ``desc`` is given (SB3's own bar needs ``rich``). ``episodes``: each finished
    training episode's (env steps played when it ended, its return from SB3's ``Monitor``).
    ``start``: a partial save's counts to go on from; ``save(callback, seconds)`` is called at the
    first rollout's start after every ``every`` seconds of training."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class EnvStepBudget(BaseCallback):
        def __init__(self):
            super().__init__()
            self.env_steps = 0 if start is None else int(start["env_steps"])
            self.episodes = [] if start is None else [(int(e), float(r)) for e, r in start["episodes"]]
            self.before = 0.0 if start is None else float(start["seconds"])
            self.last, self.bar = np.zeros(n_envs, np.int64), None
            self.t0 = self.saved = time.perf_counter()

        def seconds(self) -> float:
            """Training time over every resume."""
            return self.before + time.perf_counter() - self.t0

        def _on_training_start(self) -> None:
            self.t0 = self.saved = time.perf_counter()
            self.bar = tqdm(total=budget, initial=min(self.env_steps, budget), desc=desc, dynamic_ncols=True) if desc else None

        def _on_step(self) -> bool:
            for i, (info, done) in enumerate(zip(self.locals["infos"], self.locals["dones"])):
                n = int(info["env_steps"])
                self.env_steps += n - int(self.last[i])
                self.last[i] = 0 if done else n  # the next step's count starts after the reset
                if done and "episode" in info:
                    self.episodes.append((self.env_steps, float(info["episode"]["r"])))
            go_on = self.env_steps + n_envs * repeat <= budget
            if self.bar is not None and (self.n_calls % 256 == 0 or not go_on):
                self.bar.n = min(self.env_steps, budget)
                self.bar.refresh()
            return go_on

        def _on_rollout_start(self) -> None:
            # between rollouts every step played is in the model (PPO trained on it, DQN's replay holds it)
            if self.env_steps < budget and save is not None and time.perf_counter() - self.saved >= every:
                save(self, self.seconds())
                self.saved = time.perf_counter()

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
