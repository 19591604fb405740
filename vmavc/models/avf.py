"""AVF: the attention-based value function (the paper's contribution).

Over a window of the last n MDN-RNN hidden states H = [h_{t-n+1}, ..., h_t] and the current
latent z_t::

    e_i     = W [h_i, z_t] + b                 one score per hidden state
    alpha_i = exp(e_i) / sum_k exp(e_k)        (over the valid states of the window)
    c_t     = sum_i alpha_i h_i
    V(s_t)  = W_v [z_t, c_t] + b_v

V is linear in c_t, so each h_i enters only through two numbers, W_h h_i and W_v,h h_i
(``state_features``); PPO keeps windows of those instead of windows of hidden states.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from vmavc.checkpoint import Loadable


class AVF(Loadable, nn.Module):
    checkpoint_kind = "avf"

    def __init__(self, z_dim: int, hidden: int, window: int = 16):
        super().__init__()
        self.config = {"z_dim": z_dim, "hidden": hidden, "window": window}
        self.window = window
        self.score = nn.Linear(hidden + z_dim, 1)  # W, b
        self.value = nn.Linear(z_dim + hidden, 1)  # W_v, b_v

    def state_features(self, hist: torch.Tensor) -> torch.Tensor:
        """The two numbers of each hidden state the AVF uses, (..., H) -> (..., 2): its score
        term W_h h_i and its value term W_v,h h_i. V is linear in c_t, so
        W_v,h c_t = sum_i alpha_i W_v,h h_i, and a window of these features gives the same value
        as the window of hidden states (PPO gathers windows of 2 numbers instead of H)."""
        hd = hist.shape[-1]
        proj = torch.stack([self.score.weight[0, :hd], self.value.weight[0, -hd:]])  # (2, H)
        return hist @ proj.T

    def from_features(self, z: torch.Tensor, feats: torch.Tensor, mask: torch.Tensor | None = None):
        """``forward`` on a window of ``state_features`` (B, n, 2) instead of hidden states."""
        zd = z.shape[-1]
        w, wv = self.score.weight[0], self.value.weight[0]
        e = feats[..., 0] + (z @ w[-zd:] + self.score.bias).unsqueeze(1)  # (B, n)
        if mask is not None:
            e = e.masked_fill(~mask, float("-inf"))
        alpha = torch.softmax(e, dim=-1)
        return (alpha * feats[..., 1]).sum(-1) + z @ wv[:zd] + self.value.bias, alpha

    def forward(self, z: torch.Tensor, hist: torch.Tensor, mask: torch.Tensor | None = None):
        """z (B, Z); hist (B, n, H), oldest first, h_t last; mask (B, n) True where a state
        exists (episode starts have fewer than n). Returns value (B,), alpha (B, n)."""
        return self.from_features(z, self.state_features(hist), mask)



class MLPCritic(nn.Module):
    """A plain value network on [z_t, h_t], the baseline the paper compares the AVF with."""

    def __init__(self, z_dim: int, hidden: int, window: int = 1, width: int = 64):
        super().__init__()
        self.config = {"z_dim": z_dim, "hidden": hidden, "window": window, "width": width}
        self.window = window
        self.net = nn.Sequential(nn.Linear(z_dim + hidden, width), nn.Tanh(), nn.Linear(width, 1))

    def state_features(self, hist: torch.Tensor) -> torch.Tensor:
        """The hidden states themselves (the network is not linear in them)."""
        return hist

    def from_features(self, z, feats, mask=None):
        return self.forward(z, feats, mask)

    def forward(self, z, hist, mask=None):
        return self.net(torch.cat([z, hist[:, -1]], dim=-1)).squeeze(-1), None


def push_history(hist: torch.Tensor, count: torch.Tensor, h: torch.Tensor, reset: torch.Tensor | None = None):
    """Append h (B, H) to the window hist (B, n, H), oldest dropped; count (B,) valid states.
    Rows where ``reset`` is True start over with h alone. Returns (hist, count, mask (B, n))."""
    if reset is not None and reset.any():
        hist = hist.clone()
        hist[reset] = 0.0
        count = torch.where(reset, torch.zeros_like(count), count)
    hist = torch.cat([hist[:, 1:], h.unsqueeze(1)], dim=1)
    count = (count + 1).clamp(max=hist.shape[1])
    n = hist.shape[1]
    mask = torch.arange(n, device=h.device).unsqueeze(0) >= (n - count).unsqueeze(1)
    return hist, count, mask
