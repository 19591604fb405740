"""A trained VMAV-C agent acting in the real environment (the paper's Algorithm 4).

:class:`Agent` holds V, M and C and a batch of B memories: ``act(frames)`` encodes the
frames, picks actions from [z, h] and advances the MDN-RNN with (z, a). The collector's
``controller:DIR[:EPS]`` policy is :class:`ControllerPolicy`, a B = 1 agent with
epsilon-random actions (iterative data collection).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from vmavc.models.controller import load_controller
from vmavc.models.mdnrnn import MDNRNN
from vmavc.models.vae import VAE


class Agent:
    def __init__(self, ckpt_dir: str | Path, device: str | torch.device = "cpu", batch: int = 1):
        ckpt_dir = Path(ckpt_dir)
        self.device = torch.device(device)
        self.vae = VAE.load(ckpt_dir / "vae.pt", self.device).to(self.device)
        self.mdn = MDNRNN.load(ckpt_dir / "mdnrnn.pt", self.device).to(self.device)
        self.controller = load_controller(ckpt_dir / "controller.pt", self.device).to(self.device)
        self.batch = batch
        self.reset()

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Fresh memory (h = 0) for all rows, or for ``rows`` only."""
        if rows is None:
            self.state = self.mdn.initial_state(self.batch, self.device)
        else:
            for s in self.state:
                s[torch.as_tensor(rows, device=self.device)] = 0.0

    @torch.no_grad()
    def act(self, frames: np.ndarray, greedy: bool = True) -> tuple[np.ndarray, torch.Tensor]:
        """frames uint8 (B, H, W, 3) -> actions (B,) and z (B, Z); advances the memory."""
        z, _ = self.vae.encode(frames)  # the latent mean, as in the paper's test procedure
        a = self.controller.act(z, self.state[0], greedy=greedy)
        _, self.state = self.mdn.step(z, a, self.state)
        return a.cpu().numpy(), z


class ControllerPolicy:
    """Collector policy: the trained agent with probability ``1 - epsilon``, else uniform."""

    def __init__(self, ckpt_dir: str | Path, epsilon: float = 0.0, n_actions: int = 2):
        self.agent = Agent(ckpt_dir)
        self.epsilon, self.n_actions = epsilon, n_actions
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.agent.reset()

    def act(self, obs: np.ndarray, info: dict) -> int:
        a, _ = self.agent.act(obs[None])
        if self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        return int(a[0])
