"""The dream as a Stable-Baselines3 ``VecEnv``: any SB3 agent trains inside it, no glue code.

SB3 has its own vector API (``reset() -> obs``; ``step() -> obs, rewards, dones, infos``, a
finished env reset in the same step with its last observation in
``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]`` set when the
episode was cut by the step limit rather than ended). :class:`DreamSB3VecEnv` presents
:class:`vmavc.envs.dream.DreamVecEnv` that way::

    from stable_baselines3 import PPO
    import vmavc

    model = PPO("MlpPolicy", vmavc.envs.dream_sb3("checkpoints/cartpole", num_envs=64)).learn(200_000)

The observation is the dream's ``[z, h]``; the trained policy acts in the real env through the
agent loop (encode the frame, act on [z, h], advance M) with :class:`SB3Controller`::

    agent = Agent("checkpoints/cartpole", controller=SB3Controller(model))
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnv

from vmavc.errors import VmavcError


class DreamSB3VecEnv(VecEnv):
    """A :class:`vmavc.envs.dream.DreamVecEnv` (``vmavc/Dream-v0``) behind SB3's ``VecEnv``
    interface (numpy in and out)."""

    def __init__(self, dream):
        if not (isinstance(dream, gym.vector.VectorEnv) and hasattr(dream, "as_tensors") and hasattr(dream, "z_dim")):
            raise VmavcError(f"DreamSB3VecEnv wraps the dream (vmavc/Dream-v0), got {type(dream).__name__}")
        if getattr(dream.unwrapped, "failures", "sampled") != "sampled":
            raise VmavcError("SB3's agents do not read the dream's continue_prob: wrap a dream with failures='sampled'")
        dream.as_tensors = True
        self.dream = dream
        self.render_mode = None
        super().__init__(dream.num_envs, dream.single_observation_space, dream.single_action_space)
        self._actions: torch.Tensor | None = None
        self._started = False

    def reset(self) -> np.ndarray:
        seed = self._seeds[0]
        obs, _ = self.dream.reset(seed=seed)
        self._seeds = [None] * self.num_envs
        self._started = True
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs.cpu().numpy()

    def step_async(self, actions: np.ndarray) -> None:
        if not self._started:
            raise VmavcError("DreamSB3VecEnv.step() called before reset(); call reset() first")
        a = np.asarray(actions)
        if a.size == self.num_envs:  # SB3 may hand (N, 1)
            a = a.reshape(self.num_envs)
        # the dream's own check (NaN, inf, 0.5, out of range, wrong count: one clear error), not a cast
        self._actions = self.dream.unwrapped._actions(a)

    def step_wait(self):
        obs, r, term, trunc, info = self.dream.step(self._actions)
        obs, r, term, trunc = (x.cpu().numpy() for x in (obs, r, term, trunc))
        dones = term | trunc
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            final = info["final_obs"].cpu().numpy()
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = final[i]
                infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
        return obs, r.astype(np.float32), dones, infos

    def close(self) -> None:
        pass

    # SB3's per-env attribute access: the dream's sub-environments share one model
    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "render_mode":
            return [None] * len(self._indices(indices))
        value = getattr(self.dream, attr_name)
        return [value] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.dream, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise VmavcError(f"the dream's sub-environments have no methods of their own ({method_name!r})")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


def dream_sb3(checkpoint_dir=None, num_envs: int = 64, **kwargs) -> DreamSB3VecEnv:
    """``vmavc/Dream-v0`` (same arguments as :class:`vmavc.envs.dream.DreamVecEnv`) as an SB3 ``VecEnv``."""
    return DreamSB3VecEnv(gym.make_vec("vmavc/Dream-v0", num_envs=num_envs, checkpoint_dir=checkpoint_dir, **kwargs))


class SB3Controller:
    """A trained SB3 policy on [z, h] as the agent's controller (``act(z, h, greedy)``)."""

    def __init__(self, model):
        self.model = model

    @torch.no_grad()
    def act(self, z: torch.Tensor, h: torch.Tensor, greedy: bool = True) -> torch.Tensor:
        obs = torch.cat([z, h], -1).cpu().numpy()
        a, _ = self.model.predict(obs, deterministic=greedy)
        return torch.as_tensor(np.asarray(a), dtype=torch.long, device=z.device)
