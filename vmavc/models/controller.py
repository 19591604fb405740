"""C: the controller (actor) on [z_t, h_t] with a categorical action distribution."""

from __future__ import annotations

import torch
import torch.nn as nn
from torch.distributions import Categorical

from vmavc.checkpoint import Loadable


class Controller(Loadable, nn.Module):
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

    def dist(self, z, h) -> Categorical:
        return Categorical(logits=self(z, h))

    @torch.no_grad()
    def act(self, z, h, greedy: bool = True) -> torch.Tensor:
        logits = self(z, h)
        if greedy:
            return logits.argmax(-1)
        u = torch.rand_like(logits).clamp_min(1e-20)
        return (logits - torch.log(-torch.log(u))).argmax(-1)  # Gumbel-max draw from softmax(logits)

