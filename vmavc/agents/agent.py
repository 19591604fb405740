"""A trained VMAV-C agent acting in the real environment (the paper's Algorithm 4).

:class:`Agent` holds V, M and C and a batch of B memories; as a policy of the real-env loop
(:func:`vmavc.envs.episodes.run_episodes`) it encodes the frames, picks actions from
[z, h] and advances the MDN-RNN with (z, a). :class:`ControllerPolicy` is the collector's
``controller:DIR[:EPS]`` policy (``shielded:DIR[:EPS]`` with the evaluation's shield): one
agent whose action is replaced by a uniform random one with probability ``epsilon``, its memory
advanced with the action it really took.

The three checkpoints must belong together: M trained on latents of this V, C trained in the
dream of this M, all for the same env; :func:`load_world_model` and :class:`Agent` refuse
anything else with a clear error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from vmavc.agents.shield import Shield
from vmavc.checkpoint import check_env
from vmavc.errors import VmavcError
from vmavc.io import file_sha256
from vmavc.models.controller import load_controller
from vmavc.models.mdnrnn import MDNRNN
from vmavc.models.vae import VAE
from vmavc.run import Run


def _file(ckpt_dir: Path, f: str | Path | None, default: Path) -> Path:
    """``f`` as a file of the run in ``ckpt_dir``: a bare file name is one of its folder, a path
    is taken as it is, None is the run's own (``default``)."""
    if f is None:
        return default
    f = Path(f)
    return ckpt_dir / f if f.parent == Path(".") else f


def load_world_model(ckpt_dir: str | Path, env: str | None = None, device: str | torch.device = "cpu",
                     mdnrnn: str | Path | None = None, vae: str | Path | None = None) -> tuple[VAE, MDNRNN]:
    """V and M of the run in ``ckpt_dir`` (its own, or the files ``vae`` and ``mdnrnn``: names in
    its folder or paths), checked to be of ``env`` (when given) and to belong together."""
    ckpt_dir = Path(ckpt_dir)
    run = Run(ckpt_dir)
    vae_path, mdn_path = _file(ckpt_dir, vae, run.vae), _file(ckpt_dir, mdnrnn, run.mdnrnn)
    v = VAE.load(vae_path, device)
    mdn = MDNRNN.load(mdn_path, device)
    env = env or v.checkpoint["dataset"].get("env")
    check_env(v.checkpoint, env, vae_path)
    check_env(mdn.checkpoint, env, mdn_path)
    want = mdn.checkpoint["dataset"].get("vae_sha256")
    if want is not None and want != file_sha256(vae_path):
        raise VmavcError(f"{mdn_path} was trained on the latents of another VAE than {vae_path}: "
                         f"rerun stages 3-4 (encode, train M) or restore the matching {vae_path.name}")
    return v, mdn


class Agent:
    def __init__(self, ckpt_dir: str | Path, device: str | torch.device = "cpu", batch: int = 1, env: str | None = None,
                 controller=None, mdnrnn: str | Path | None = None, vae: str | Path | None = None,
                 shield: dict | None = None):
        """``controller``: the run's own controller (None), another controller checkpoint (a
        file name in ``ckpt_dir`` or a path; checked to be trained in the dream of M, the run's
        own or the checkpoint ``mdnrnn``, whose latents are those of V, the run's own or the
        checkpoint ``vae``), or any object with ``act(z, h, greedy) -> actions``.
        ``shield``: :class:`~vmavc.agents.shield.Shield`'s settings (``horizon``, ``draws``,
        ``margin``, ``failure_hazard``): M looks ahead before each decision and overrides the
        controller's action where it is riskier than another by more than the margin."""
        ckpt_dir = Path(ckpt_dir)
        self.device = torch.device(device)
        self.vae, self.mdn = load_world_model(ckpt_dir, env, self.device, mdnrnn, vae)
        self.vae, self.mdn = self.vae.to(self.device), self.mdn.to(self.device)
        self.env = self.vae.checkpoint["dataset"]["env"]
        if controller is None or isinstance(controller, (str, Path)):
            run = Run(ckpt_dir)
            path, mdn_path = _file(ckpt_dir, controller, run.controller()), _file(ckpt_dir, mdnrnn, run.mdnrnn)
            self.controller = load_controller(path, self.device).to(self.device)
            check_env(self.controller.checkpoint, self.env, path)
            if self.controller.checkpoint["dataset"].get("mdnrnn_sha256") != file_sha256(mdn_path):
                raise VmavcError(f"{path} was trained in the dream of another MDN-RNN than {mdn_path}: "
                                 f"retrain the controller (stage 6) or restore the matching {mdn_path.name}")
        elif callable(getattr(controller, "act", None)):  # e.g. an SB3 policy (vmavc.envs.sb3.SB3Controller)
            self.controller = controller
        else:
            raise VmavcError(f"controller must be a checkpoint file name or have act(z, h, greedy), got {controller!r}")
        self.batch = batch
        self.shield = Shield(self.mdn, batch, **shield) if shield else None
        self.last_z: torch.Tensor | None = None
        self.last_out = None
        self.reset()

    @property
    def obs_preset(self) -> str:
        return self.vae.checkpoint["dataset"]["obs_preset"]

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Fresh memory (h = 0) for all rows, or for ``rows`` only."""
        if rows is None:
            self.state = self.mdn.initial_state(self.batch, self.device)
        else:
            for s in self.state:
                s[torch.as_tensor(rows, device=self.device)] = 0.0

    # the real-env loop's policy protocol
    def begin(self, slot: int, seed: int) -> None:
        self.reset(np.array([slot]))
        if self.shield is not None:
            self.shield.begin(slot, seed)

    def idle(self, slot: int) -> None:
        """The real-env loop has no more episodes for row ``slot``."""
        if self.shield is not None:
            self.shield.idle(slot)

    @torch.no_grad()
    def encode(self, frames: np.ndarray) -> torch.Tensor:
        """frames uint8 (B, H, W, 3) -> z (B, Z): the latent mean, as in the paper's test procedure."""
        z, _ = self.vae.encode(frames)
        return z

    @torch.no_grad()
    def decide(self, z: torch.Tensor, greedy: bool = True) -> torch.Tensor:
        """The controller's actions for the latents ``z`` seen now (and M's memory), through the
        shield where the agent has one."""
        a = self.controller.act(z, self.state[0], greedy=greedy)
        if self.shield is not None:
            a = self.shield.filter(self.controller, z, self.state, a)
        return a

    @torch.no_grad()
    def advance(self, z: torch.Tensor, a: torch.Tensor) -> None:
        """Advance the memory with what happened: the latent seen and the action taken
        (``last_out``: M's prediction of that step, e.g. its chance of ending the episode)."""
        self.last_out, self.state = self.mdn.step(z, a, self.state)

    @torch.no_grad()
    def act(self, frames: np.ndarray, infos: list[dict] | None = None, greedy: bool = True) -> np.ndarray:
        """frames uint8 (B, H, W, 3) -> actions (B,); advances the memory (``last_z`` keeps z)."""
        z = self.encode(frames)
        a = self.decide(z, greedy)
        self.advance(z, a)
        self.last_z = z
        return a.cpu().numpy()


class ControllerPolicy:
    """Collector policy (one slot): the trained agent's greedy action (through ``shield``, the
    :class:`Agent`'s, where given) with probability ``1 - epsilon``, else a uniform random one;
    either way M's memory advances with the action taken, so the agent's memory always matches
    what it did."""

    def __init__(self, ckpt_dir: str | Path, epsilon: float = 0.0, n_actions: int = 2, env: str | None = None,
                 shield: dict | None = None):
        self.agent = Agent(ckpt_dir, env=env, shield=shield)
        if self.agent.mdn.n_actions != n_actions:
            raise VmavcError(f"the controller in {ckpt_dir} has {self.agent.mdn.n_actions} actions, the env {n_actions}")
        self.epsilon, self.n_actions = epsilon, n_actions
        self.rng = np.random.default_rng(0)

    def begin(self, slot: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.agent.begin(0, seed)

    @torch.no_grad()
    def act(self, obs: np.ndarray, infos: list[dict]) -> np.ndarray:
        z = self.agent.encode(obs[:1])
        a = self.agent.decide(z)
        if self.rng.random() < self.epsilon:
            a = torch.full_like(a, int(self.rng.integers(self.n_actions)))
        self.agent.advance(z, a)
        return a.cpu().numpy()
