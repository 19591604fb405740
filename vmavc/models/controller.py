"""C: the controller (actor) on [z_t, h_t] with a categorical action distribution."""

from __future__ import annotations

import math
from pathlib import Path

import torch
import torch.nn as nn
from torch.distributions import Categorical

from vmavc.checkpoint import Loadable, load_checkpoint
from vmavc.errors import VmavcError


class _Policy:
    """dist() and act() over a module whose forward(z, h) gives action logits."""

    def dist(self, z, h) -> Categorical:
        return Categorical(logits=self(z, h))

    @torch.no_grad()
    def act(self, z, h, greedy: bool = True) -> torch.Tensor:
        logits = self(z, h)
        if greedy:
            return logits.argmax(-1)
        u = torch.rand_like(logits).clamp_min(1e-20)
        return (logits - torch.log(-torch.log(u))).argmax(-1)  # Gumbel-max draw from softmax(logits)


class Controller(_Policy, Loadable, nn.Module):
    checkpoint_kind = "controller"

    """The paper's single fully connected layer [z, h] -> action logits (``width=0``), or one
    hidden tanh layer of ``width`` units."""

    def __init__(self, z_dim: int, hidden: int, n_actions: int, width: int = 0):
        super().__init__()
        self.config = {"z_dim": z_dim, "hidden": hidden, "n_actions": n_actions, "width": width}
        d = z_dim + hidden
        if width > 0:
            self.net = nn.Sequential(nn.Linear(d, width), nn.Tanh(), nn.Linear(width, n_actions))
            nn.init.zeros_(self.net[-1].weight)
            nn.init.zeros_(self.net[-1].bias)
        else:
            self.net = nn.Linear(d, n_actions)
            nn.init.zeros_(self.net.weight)
            nn.init.zeros_(self.net.bias)
        # zero output weights: the first policy is uniform, as random data was

    def forward(self, z: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """z (B, Z), h (B, H) -> logits (B, A)."""
        return self.net(torch.cat([z, h], dim=-1))




class ControllerEnsemble(_Policy, Loadable, nn.Module):
    """``members`` controllers of one shape acting as one: the action distribution is the mean
    of the members' (a soft vote), so ``forward`` returns log(mean_k softmax(logits_k)). The
    members are trained apart (PPO with their own seeds, from the same start): the committee
    evens out the draw of any one training run."""

    checkpoint_kind = "controller_ensemble"

    def __init__(self, z_dim: int, hidden: int, n_actions: int, width: int = 0, members: int = 2):
        super().__init__()
        if members < 2:
            raise VmavcError(f"an ensemble needs at least 2 controllers, got {members}")
        self.config = {"z_dim": z_dim, "hidden": hidden, "n_actions": n_actions, "width": width, "members": members}
        self.members = nn.ModuleList(Controller(z_dim, hidden, n_actions, width) for _ in range(members))

    def forward(self, z: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        logp = torch.stack([m(z, h).log_softmax(-1) for m in self.members])  # (K, B, A)
        return torch.logsumexp(logp, 0) - math.log(len(self.members))


CONTROLLER_KINDS = {c.checkpoint_kind: c for c in (Controller, ControllerEnsemble)}


def load_controller(path: str | Path, map_location: str | torch.device = "cpu") -> Controller | ControllerEnsemble:
    """A controller checkpoint of either kind (one controller, or an ensemble of them)."""
    ckpt = load_checkpoint(path, map_location=map_location)
    cls = CONTROLLER_KINDS.get(ckpt["kind"])
    if cls is None:
        raise VmavcError(f"{path} holds a {ckpt['kind']} checkpoint, not a controller")
    return cls.from_checkpoint(ckpt)
