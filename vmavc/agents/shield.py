"""A look-ahead in the world model before each real decision (a model-based shield).

Before the agent acts in the real env, M is run forward from its memory of the real episode for
each possible first action: ``draws`` dream branches per action, ``horizon`` decisions deep, the
controller choosing every later action. The risk of an action is the branches' mean chance of a
failure ending (an ending the terminal-reward head pays below zero) within the horizon. The
controller's action stands unless its risk exceeds the least risky action's by more than
``margin``; then the least risky action is taken.

The dream that trained the controller drifts away from the real episode over a long rollout (the
sites' places are M's guess); the look-ahead starts from M's memory of the real frames every
decision, where the dream is closest to the real env, and asks only a few decisions ahead.
"""

from __future__ import annotations

import math
import numbers

import torch

from vmavc.errors import VmavcError
from vmavc.models.mdnrnn import MDNRNN


class Shield:
    def __init__(self, mdn: MDNRNN, batch: int = 1, horizon: int = 8, draws: int = 16, margin: float = 0.05,
                 failure_hazard: float = 1.0, pessimism: str = "none", pessimism_k: float = 1.0):
        """``batch``: the agent's rows (real episodes in lockstep), each with its own random
        numbers, seeded by its episode's reset seed (:meth:`begin`): an episode's look-ahead does
        not depend on which other episodes share the batch, so the evaluation's outcomes do not
        depend on its number of workers. ``failure_hazard`` k: a branch's chance of a failure
        ending each step is 1 - (1 - p)^k, as in the dream (:meth:`~vmavc.models.mdnrnn.MDNOutput.done_prob`);
        ``pessimism``: the failure chance from M's several done heads, as the dream reads them."""
        if not mdn.terminal_reward:
            raise VmavcError("the shield needs an MDN-RNN with a terminal-reward head (which endings are failures?)")
        for name, v, integer in (("horizon", horizon, True), ("draws", draws, True), ("margin", margin, False),
                                 ("failure_hazard", failure_hazard, False)):
            kind = numbers.Integral if integer else numbers.Real
            if isinstance(v, bool) or not isinstance(v, kind) or not math.isfinite(v):
                raise VmavcError(f"the shield's {name} must be {'an integer' if integer else 'a finite number'}, got {v!r}")
        if horizon < 1 or draws < 1:
            raise VmavcError(f"the shield's horizon and draws must be positive, got {horizon} and {draws}")
        if not 0 <= margin <= 1:
            raise VmavcError(f"the shield's margin is a difference of probabilities in [0, 1], got {margin}")
        if failure_hazard < 1:
            raise VmavcError(f"the shield's failure_hazard must be >= 1, got {failure_hazard}")
        self.mdn, self.horizon, self.draws, self.margin = mdn, horizon, draws, margin
        self.failure_hazard = failure_hazard
        if pessimism != "none" and not len(mdn.members):
            raise VmavcError(f"the shield's pessimism {pessimism!r} reads M's several done heads: this MDN-RNN has one")
        self.pessimism, self.pessimism_k = pessimism, float(pessimism_k)
        device = mdn.head.weight.device
        self.generators = [torch.Generator(device=device) for _ in range(batch)]
        for j, g in enumerate(self.generators):
            g.manual_seed(j)
        self.live = [True] * batch
        self.decisions = 0
        self.overrides = 0

    def begin(self, slot: int, seed: int) -> None:
        """A new episode in row ``slot``, reset with ``seed``: its look-ahead's random numbers start anew."""
        self.generators[slot].manual_seed(int(seed))
        self.live[slot] = True

    def idle(self, slot: int) -> None:
        """Row ``slot`` holds no episode any more: no look-ahead there, no decisions counted."""
        self.live[slot] = False

    @torch.no_grad()
    def risks(self, controller, z: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        """(B, A): each first action's chance of a failure ending within the horizon, from the
        latents ``z`` (B, Z) seen now and M's memory ``state`` before them (row j's branches
        drawn with row j's generator)."""
        if len(z) != len(self.generators):
            raise VmavcError(f"the shield was made for {len(self.generators)} rows, got {len(z)}")
        n_act, d = self.mdn.n_actions, self.draws
        rep, k, zd = n_act * d, self.mdn.k, self.mdn.z_dim
        live = [j for j, on in enumerate(self.live) if on]
        out = torch.zeros(len(z), n_act, device=z.device)
        if not live:
            return out
        rows = torch.tensor(live, device=z.device)
        zz = z[rows].repeat_interleave(rep, 0)
        st = tuple(s[rows].repeat_interleave(rep, 0) for s in state)
        a = torch.arange(n_act, device=z.device).repeat_interleave(d).repeat(len(live))
        alive = torch.ones(len(zz), device=z.device)
        risk = torch.zeros_like(alive)
        gens = [self.generators[j] for j in live]
        for t in range(self.horizon):
            # every row's branches drawn from that row's own generator, the step batched over rows
            u = torch.cat([torch.rand(rep, k, generator=g, device=z.device) for g in gens])
            eps = torch.cat([torch.randn(rep, zd, generator=g, device=z.device) for g in gens])
            o, zz, st = self.mdn.sample_step(zz, a, st, 1.0, noise=(u, eps))
            p = o.done_prob(self.failure_hazard, self.pessimism, self.pessimism_k)
            failing = o.terminal_reward < 0
            risk += alive * p * failing
            alive = alive * (1 - p)
            if t + 1 < self.horizon:
                a = controller.act(zz, st[0], greedy=True)
        out[rows] = risk.view(len(live), n_act, d).mean(-1)
        return out

    @torch.no_grad()
    def filter(self, controller, z: torch.Tensor, state, actions: torch.Tensor) -> torch.Tensor:
        """The actions to take: the controller's ``actions`` (B,), each replaced by its row's
        least risky action where its own risk is more than ``margin`` above that one's."""
        r = self.risks(controller, z, state)
        own = r.gather(1, actions.long().view(-1, 1)).squeeze(1)
        low, safest = r.min(1)
        live = torch.tensor(self.live, device=r.device)
        replace = (own > low + self.margin) & live
        self.decisions += int(live.sum())
        self.overrides += int(replace.sum())
        return torch.where(replace, safest.to(actions.dtype), actions)
