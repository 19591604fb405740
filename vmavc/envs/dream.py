"""The dream: a trained MDN-RNN run on its own, as a batched gymnasium vector environment.

``gymnasium.make_vec("vmavc/Dream-v0", num_envs=N, checkpoint_dir="checkpoints/cartpole",
temperature=tau)`` (after ``import vmavc``) builds :class:`DreamVecEnv`.

- Observation of each sub-environment: ``[z_t, h_t]`` (Z + H floats): the latent and the
  MDN-RNN hidden state that summarises the dream so far (what the controller sees).
- A dream episode starts from the latent of a real starting frame drawn from the training
  episodes (z ~ N(mu, sigma) of that frame) and h = 0.
- ``step(a)``: the MDN-RNN advances on (z_t, a_t); z_{t+1} is sampled with temperature tau;
  done is drawn as Bernoulli(sigmoid(done logit)) (``done_mode="sample"``) or thresholded at
  0.5 (``"threshold"``); the reward is the MDN-RNN's prediction (its terminal head's on a step
  drawn as terminal, where it has one), or the env's known constant reward (CartPole's +1)
  when the model was trained without one. Episodes are truncated at
  the real env's step limit.
- ``failure_hazard=k`` (default 1: the model as fitted) makes the dream pessimistic about
  failures: on a step whose ending would be paid a negative reward (the terminal head's
  prediction is below 0: shot down, off the map, out of fuel), the chance of ending becomes
  ``1 - (1 - p)^k``, as if the step's danger were faced k times; successes are left as fitted.
  For a done head that under-rates rare, dangerous endings (``make hazard``).
- ``failures="expected"`` (default ``"sampled"``) takes the expectation over failure endings
  instead of drawing them, as Dreamer weights imagined returns by the predicted continuation:
  a step whose ending would be paid a negative reward never ends the episode; it pays the
  expected reward ``(1 - p) r + p r_end`` and reports its chance of going on,
  ``info["continue_prob"] = 1 - p``, which the learner must multiply into the discount of
  everything that follows (our PPO does). Successes are drawn as before. Every brush with a
  danger is then charged at once and in full, not only in the rare dream episodes that happen
  to end there. An agent that ignores ``continue_prob`` would learn as if failures were free
  beyond their immediate reward, so only agents that read it should use this mode.
- ``members`` (other MDN-RNNs trained on the same latents): an ensemble dream. Sub-environment
  ``i`` draws its next z, done and reward from member ``i % (1 + len(members))`` (0: ``model``),
  while the observation's h is always ``model``'s, the one the real agent runs: a controller
  must do well in every member's dream, so it cannot exploit one model's mistakes.
- Finished sub-environments reset in the same step (``AutoresetMode.SAME_STEP``): the
  returned observation is the new episode's first, and ``info["final_obs"]`` /
  ``info["_final_obs"]`` hold the last observation of the finished ones.
- ``step()`` before ``reset()`` is an error, and so are actions of the wrong shape, dtype
  or range (one integer action per sub-environment, in ``[0, n_actions)``).
- The whole batch lives in torch tensors on ``device`` (CPU or CUDA): no Python loop over
  sub-environments. ``step`` takes numpy or torch actions and returns numpy arrays unless
  ``as_tensors=True``, which returns torch tensors (the fast path for our PPO).
"""

from __future__ import annotations

import math
from dataclasses import fields
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv

from vmavc.checkpoint import resolve_device
from vmavc.errors import VmavcError
from vmavc.models.mdnrnn import MDNRNN, MDNOutput, sample_next
from vmavc.run import Run
from vmavc.seeding import GENERATOR_MAX_SEED, check_seed


class DreamVecEnv(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        checkpoint_dir: str | Path | None = None,
        num_envs: int = 64,
        temperature: float = 1.0,
        device: str = "cpu",
        done_mode: str = "sample",
        max_episode_steps: int | None = None,
        as_tensors: bool = False,
        model: MDNRNN | None = None,
        seed: int | None = None,
        failure_hazard: float = 1.0,
        members: tuple[MDNRNN, ...] | list[MDNRNN] = (),
        failures: str = "sampled",
        pessimism: str = "none",
        pessimism_k: float = 1.0,
    ):
        if model is None:
            if checkpoint_dir is None:
                raise VmavcError("the dream needs checkpoint_dir (a run's checkpoint folder, holding its M) or a model")
            model = MDNRNN.load(Run(checkpoint_dir).mdnrnn)
        if not isinstance(model, MDNRNN):
            raise VmavcError(f"model must be an MDNRNN, got {type(model).__name__}")
        _number("temperature", temperature, 0, 100, low_open=True)
        if done_mode not in ("sample", "threshold"):
            raise VmavcError(f"done_mode must be 'sample' or 'threshold', got {done_mode!r}")
        _number("failure_hazard", failure_hazard, 1, 1e4)
        if failures not in ("sampled", "expected"):
            raise VmavcError(f"failures must be 'sampled' or 'expected', got {failures!r}")
        if failures == "expected" and not model.terminal_reward:
            raise VmavcError("failures='expected' needs an MDN-RNN with a terminal-reward head (which endings are failures?)")
        if failures == "expected" and done_mode != "sample":
            raise VmavcError("failures='expected' takes the expectation of sampled dones; it needs done_mode='sample'")
        self.failures = failures
        if pessimism not in ("none", "max", "mean_std"):
            raise VmavcError(f"pessimism must be 'none', 'max' or 'mean_std', got {pessimism!r}")
        if pessimism != "none" and not len(model.members):
            raise VmavcError(f"pessimism {pessimism!r} reads M's several done heads: this MDN-RNN has one "
                             "(train it with --mdn.done-members 2 or more)")
        if pessimism != "none" and members:
            raise VmavcError("pessimism reads one MDN-RNN's done heads, not an ensemble dream of whole models (members)")
        _number("pessimism_k", pessimism_k, 0, 100)
        self.pessimism, self.pessimism_k = pessimism, float(pessimism_k)
        if failure_hazard != 1 and not model.terminal_reward:
            raise VmavcError("failure_hazard needs an MDN-RNN with a terminal-reward head (which endings are failures?)")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or not 1 <= num_envs <= 2**20:
            raise VmavcError(f"num_envs must be an integer in [1, {2**20}], got {num_envs!r}")
        if max_episode_steps is not None and (isinstance(max_episode_steps, bool) or not isinstance(
                max_episode_steps, (int, np.integer)) or not 1 <= max_episode_steps <= 10**9):
            raise VmavcError(f"max_episode_steps must be an integer in [1, 1e9], got {max_episode_steps!r}")
        seed = None if seed is None else check_seed(seed, "seed", GENERATOR_MAX_SEED)
        self.failure_hazard = float(failure_hazard)
        for m in members:
            if (m.z_dim, m.n_actions, m.predict_reward, m.terminal_reward) != (
                    model.z_dim, model.n_actions, model.predict_reward, model.terminal_reward):
                raise VmavcError("every dream member must have the main MDN-RNN's z size, actions and reward heads")
        num_envs = int(num_envs)
        dream = getattr(model, "checkpoint", {}).get("extra", {}).get("dream")
        if dream is None:
            raise VmavcError("the MDN-RNN checkpoint holds no dream start states; retrain it with stages/04_train_mdnrnn.py")
        self.device = resolve_device(device)
        self.model = model.to(self.device).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.num_envs, self.temperature, self.done_mode, self.as_tensors = num_envs, temperature, done_mode, as_tensors
        self.z_dim, self.hidden = model.z_dim, model.hidden
        self.max_episode_steps = max_episode_steps or int(dream["max_episode_steps"])
        self.constant_reward = float(dream["constant_reward"])
        self.start_mu = dream["start_mu"].to(self.device)
        self.start_std = dream["start_logstd"].to(self.device).exp()
        self.env_name = dream["env"]
        d = self.z_dim + self.hidden
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (d,), np.float32)
        self.single_action_space = gym.spaces.Discrete(model.n_actions)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.members = [model.to(self.device).eval()] + [m.to(self.device).eval() for m in members]
        for m in self.members[1:]:
            for p in m.parameters():
                p.requires_grad_(False)
        self.slots = [torch.arange(k, num_envs, len(self.members), device=self.device) for k in range(len(self.members))]
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(0 if seed is None else seed)
        self.z = torch.zeros(num_envs, self.z_dim, device=self.device)
        self.state = model.initial_state(num_envs, self.device)
        self.member_state = [m.initial_state(len(s), self.device) for m, s in zip(self.members[1:], self.slots[1:])]
        self.t = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self._needs_reset = True

    # ------------------------------------------------------------------ internals
    def _start_z(self, n: int) -> torch.Tensor:
        idx = torch.randint(len(self.start_mu), (n,), generator=self.generator, device=self.device)
        eps = torch.randn(n, self.z_dim, generator=self.generator, device=self.device)
        return self.start_mu[idx] + self.start_std[idx] * eps

    def _obs(self) -> torch.Tensor:
        return torch.cat([self.z, self.state[0]], dim=-1)

    def _out(self, x):
        return x if self.as_tensors else x.cpu().numpy()

    def _ensemble_step(self, a: torch.Tensor) -> MDNOutput:
        """Advance every member on its own sub-environments (the main model on all of them, for
        the observation's h); draw each sub-environment's z_{t+1}, done and reward from its member."""
        z, n = self.z, self.num_envs
        main_out, self.state = self.model.step(z, a, self.state)
        z_next = torch.empty_like(z)
        done_logit = torch.empty(n, device=self.device)
        reward = torch.empty(n, device=self.device) if self.model.predict_reward else None
        terminal = torch.empty(n, device=self.device) if self.model.terminal_reward else None
        for k, (m, s) in enumerate(zip(self.members, self.slots)):
            if k == 0:  # the main model's output on its own sub-environments
                o = MDNOutput(**{f.name: None if (v := getattr(main_out, f.name)) is None else v[s] for f in fields(main_out)})
            else:
                o, self.member_state[k - 1] = m.step(z[s], a[s], self.member_state[k - 1])
            zk = sample_next(o, self.temperature, self.generator)
            o = m.scalars(o, zk)
            z_next[s], done_logit[s] = zk, o.done_logit
            if reward is not None:
                reward[s] = o.reward
            if terminal is not None:
                terminal[s] = o.terminal_reward
        self.z = z_next
        return MDNOutput(main_out.logpi, main_out.mu, main_out.logsigma, done_logit, reward, main_out.h, terminal)

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            if isinstance(seed, (list, tuple)) or (isinstance(seed, np.ndarray) and seed.ndim == 1):
                if len(seed) == 0:
                    raise VmavcError("reset(seed=...) takes a seed or a list of them, got an empty list")
                seed = seed[0]  # the batch shares one generator: the first sub-environment's seed
            if seed is not None:  # the constructor's rule, so that no seed torch refuses gets this far
                self.generator.manual_seed(check_seed(seed, "seed", GENERATOR_MAX_SEED))
        self.z = self._start_z(self.num_envs)
        self.state = self.model.initial_state(self.num_envs, self.device)
        self.member_state = [m.initial_state(len(s), self.device) for m, s in zip(self.members[1:], self.slots[1:])]
        self.t.zero_()
        self._needs_reset = False
        return self._out(self._obs()), {}

    def _actions(self, actions) -> torch.Tensor:
        if self._needs_reset:
            raise VmavcError("DreamVecEnv.step() called before reset(); call reset() first")
        n = self.model.n_actions
        if isinstance(actions, torch.Tensor):
            a = actions.to(self.device)
        else:
            arr = np.asarray(actions)
            if arr.dtype.kind not in "biuf":
                raise VmavcError(f"actions must be integers, got {actions!r}")
            if arr.dtype.kind == "u" and arr.size and arr.max() >= n:  # before torch, which wraps uint64 above 2**63
                raise VmavcError(f"actions must be in [0, {n}), got {arr[arr >= n][:3].tolist()}")
            if not arr.flags.writeable:  # torch warns on a read-only array: copy that one (it is small)
                arr = arr.copy()
            a = torch.as_tensor(arr, device=self.device)
        if a.dtype.is_complex or a.dtype == torch.bool:
            raise VmavcError(f"actions must be integers in [0, {n}), got dtype {a.dtype}")
        if a.dtype.is_floating_point:  # whole-valued floats are actions too; NaN, inf and 0.5 are not
            bad = ~torch.isfinite(a) | (a != a.round()) | (a < 0) | (a >= n)
            if bad.any():
                raise VmavcError(f"actions must be finite integers in [0, {n}), got {a[bad][:3].tolist()}")
        if a.numel() != self.num_envs or a.dim() > 1:
            raise VmavcError(f"step() takes one action per sub-environment, shape ({self.num_envs},), got shape {tuple(a.shape)}")
        a = a.long().reshape(self.num_envs)
        lo, hi = torch.aminmax(a)
        if lo < 0 or hi >= self.model.n_actions:
            bad = (a < 0) | (a >= self.model.n_actions)
            raise VmavcError(f"actions must be in [0, {self.model.n_actions}), got {a[bad][:3].tolist()}")
        return a

    @torch.no_grad()
    def step(self, actions):
        a = self._actions(actions)
        if len(self.members) == 1:
            out, self.z, self.state = self.model.sample_step(self.z, a, self.state, self.temperature, self.generator,
                                                               in_place=True)
        else:
            out = self._ensemble_step(a)
        p_done = out.done_prob(self.failure_hazard, self.pessimism, self.pessimism_k)
        if self.done_mode == "sample":
            terminated = torch.rand(self.num_envs, generator=self.generator, device=self.device) < p_done
        else:
            terminated = p_done > 0.5
        reward = out.reward_given(terminated) if out.reward is not None else torch.full_like(p_done, self.constant_reward)
        info: dict = {"done_prob": self._out(p_done)}
        if self.failures == "expected":
            # a failure-like ending is not drawn: its chance weighs the step's reward and the future
            failing = out.terminal_reward < 0
            p_fail = torch.where(failing, p_done, torch.zeros_like(p_done))
            terminated = terminated & ~failing
            reward = torch.where(failing, (1 - p_fail) * out.reward + p_fail * out.terminal_reward, reward)
            info["continue_prob"] = self._out(1 - p_fail)
        self.t += 1
        truncated = (self.t >= self.max_episode_steps) & ~terminated
        done = terminated | truncated
        obs = self._obs()
        ended = done.nonzero().squeeze(1)
        if len(ended):
            info["final_obs"] = self._out(obs)
            info["_final_obs"] = self._out(done)
            # the finished rows start new episodes (written by index: the others are untouched)
            self.z.index_copy_(0, ended, self._start_z(len(ended)))
            self.state[0].index_fill_(0, ended, 0.0)
            self.state[1].index_fill_(0, ended, 0.0)
            for st, s in zip(self.member_state, self.slots[1:]):
                st[0][done[s]] = 0.0
                st[1][done[s]] = 0.0
            self.t.index_fill_(0, ended, 0)
            obs = self._obs()
        return self._out(obs), self._out(reward), self._out(terminated), self._out(truncated), info


    # ---------------------------------------------------------------- resume
    def get_state(self) -> dict:
        """Everything that the next steps depend on (a resumable PPO run saves it)."""
        return {"z": self.z.clone(), "state": tuple(s.clone() for s in self.state), "t": self.t.clone(),
                "member_state": [tuple(s.clone() for s in ms) for ms in self.member_state],
                "generator": self.generator.get_state(), "needs_reset": self._needs_reset}

    def set_state(self, st: dict) -> None:
        self.z, self.t = st["z"].to(self.device), st["t"].to(self.device)
        self.state = tuple(s.to(self.device).clone() for s in st["state"])  # stepped in place
        self.member_state = [tuple(s.to(self.device) for s in ms) for ms in st["member_state"]]
        self.generator.set_state(st["generator"])
        self._needs_reset = st["needs_reset"]


def _number(name: str, v, lo: float, hi: float, low_open: bool = False) -> None:
    ok = not isinstance(v, bool) and isinstance(v, (int, float, np.number)) and math.isfinite(v) and \
        (v > lo if low_open else v >= lo) and v <= hi
    if not ok:
        raise VmavcError(f"{name} must be a finite number in {'(' if low_open else '['}{lo:g}, {hi:g}], got {v!r}")


def dream_from_config(mdn: MDNRNN, num_envs: int, dream, device, seed: int) -> DreamVecEnv:
    """The training dream of a run's ``dream`` settings (``vmavc.config.DreamConfig``) on ``mdn``,
    tensors in and out: PPO's and the ES rows'."""
    return DreamVecEnv(model=mdn, num_envs=num_envs, temperature=dream.temperature, device=str(device),
                       done_mode=dream.done_mode, as_tensors=True, seed=seed, failure_hazard=dream.failure_hazard,
                       members=[MDNRNN.load(Path(p), map_location=device) for p in dream.members],
                       failures=dream.failures, pessimism=dream.pessimism, pessimism_k=dream.pessimism_k)


def make_dream_vec_env(num_envs: int = 64, **kwargs) -> DreamVecEnv:
    """Vector entry point of ``vmavc/Dream-v0`` (``gymnasium.make_vec``)."""
    kwargs.pop("vectorization_mode", None)
    kwargs.pop("vector_kwargs", None)
    return DreamVecEnv(num_envs=num_envs, **kwargs)
