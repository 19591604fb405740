"""M: the MDN-RNN. An LSTM on (z_t, a_t) whose hidden state h_t parameterises a mixture of K
diagonal Gaussians over z_{t+1}, a done logit and (optionally) a reward prediction.

Sequence tensors are batch-first throughout: (B, T, ...). ``forward`` runs whole sequences
(training, the encoded real episodes); ``step`` advances one step with the same weights
(the dream, evaluation in the real env).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from vmavc.checkpoint import Loadable

LOG_2PI = math.log(2 * math.pi)


@dataclass
class MDNOutput:
    """logpi (..., K) log mixture weights; mu, logsigma (..., K, Z); done_logit (...);
    reward (...) or None: the reward of a step the episode goes on after (of every step
    without a terminal head); terminal_reward (...) or None: the reward of a step that ends
    the episode; h (..., H): the LSTM output that produced them."""

    logpi: torch.Tensor
    mu: torch.Tensor | None  # None from sample_step, which computes the drawn component's alone
    logsigma: torch.Tensor | None
    done_logit: torch.Tensor | None  # None until filled where the heads read z_{t+1}
    reward: torch.Tensor | None
    h: torch.Tensor
    terminal_reward: torch.Tensor | None = None
    done_members: torch.Tensor | None = None
    """(..., K): every done head's logit, member 0's the ``done_logit`` (an M with ``done_members`` K > 1)"""

    def reward_given(self, done: torch.Tensor) -> torch.Tensor | None:
        """The predicted reward of each step given whether it ended the episode."""
        if self.reward is None or self.terminal_reward is None:
            return self.reward
        return torch.where(done.bool(), self.terminal_reward, self.reward)

    def done_prob(self, failure_hazard: float = 1.0, pessimism: str = "none", pessimism_k: float = 1.0) -> torch.Tensor:
        """Each step's chance of ending the episode: sigmoid of the done logit, and where the
        terminal-reward head pays the ending below zero (a failure; every ending of an M without
        that head), 1 - (1 - p)^failure_hazard, as if the step's danger were faced that many
        times (the dream's pessimism). ``pessimism`` (an M with several done heads): a failure's
        chance from the members that does not under-rate where they disagree, ``max`` (the
        members' largest, never below any member's) or ``mean_std`` (their mean + ``pessimism_k`` x
        their standard deviation, at least member 0's); ``none``: member 0's. The keywords are the
        config's ``dream`` fields (:func:`vmavc.config.dream_chance`)."""
        p = torch.sigmoid(self.done_logit)
        failing = None if self.terminal_reward is None else self.terminal_reward < 0
        if pessimism != "none":
            if self.done_members is None:
                raise ValueError(f"pessimism {pessimism!r} needs an MDN-RNN with several done heads (--mdn.done-members)")
            q = torch.sigmoid(self.done_members)
            if pessimism == "max":
                pess = q.amax(-1)
            elif pessimism == "mean_std":
                pess = torch.maximum((q.mean(-1) + pessimism_k * q.std(-1, unbiased=False)).clamp(max=1.0), p)
            else:
                raise ValueError(f"pessimism must be 'none', 'max' or 'mean_std', got {pessimism!r}")
            p = pess if failing is None else torch.where(failing, pess, p)
        if failure_hazard != 1:
            p = torch.where(self.terminal_reward < 0, 1 - (1 - p).pow(failure_hazard), p)
        return p

    def disagreement(self) -> torch.Tensor:
        """(...): the standard deviation of the done heads' chances of ending the step (0 where
        they agree; an M with one done head: 0), high where the data is thin."""
        if self.done_members is None:
            return torch.zeros_like(self.done_logit)
        return torch.sigmoid(self.done_members).std(-1, unbiased=False)


class MDNRNN(Loadable, nn.Module):
    checkpoint_kind = "mdnrnn"

    def __init__(self, z_dim: int = 32, n_actions: int = 2, hidden: int = 256, n_gaussians: int = 5,
                 predict_reward: bool = False, terminal_reward: bool = False, head_hidden: int = 0,
                 heads_see_next: bool = False, done_members: int = 1):
        """``terminal_reward``: a second reward head for the step that ends the episode, so that
        a dream episode that ends is paid what an ending is worth there (the penetration
        mission's +1 at the target, -1 elsewhere) rather than the average over ending and not.
        ``head_hidden > 0``: the done and reward heads are an MLP on h (one ReLU layer of that
        width) instead of a linear map, for endings that are not a threshold on one feature
        (the penetration mission's "within 50 m of the target": a distance between two
        positions). ``heads_see_next``: the done and reward heads also read z_{t+1} (as
        Dreamer's read the state after the step): the frame after a step shows whether it
        reached the target or left the map, which h_t can only guess. Then ``step`` leaves
        them empty and :meth:`sample_step` (or :meth:`scalars` on a drawn z_{t+1}) fills them.
        ``done_members`` K > 1: K - 1 more done heads of the same shape on the same input, each
        trained on its own bootstrap of the sequences (:func:`bootstrap_weights`), so that they
        agree where the data is dense and part where it is thin (``MDNOutput.done_members``,
        ``disagreement``); member 0 is the done head of an M without them."""
        super().__init__()
        if terminal_reward and not predict_reward:
            raise ValueError("terminal_reward needs predict_reward")
        self.config = {"z_dim": z_dim, "n_actions": n_actions, "hidden": hidden, "n_gaussians": n_gaussians,
                       "predict_reward": predict_reward}
        # only when on, so that older checkpoints' configs still match
        if terminal_reward:
            self.config["terminal_reward"] = True
        if head_hidden:
            self.config["head_hidden"] = head_hidden
        if heads_see_next:
            self.config["heads_see_next"] = True
        if done_members < 1:
            raise ValueError(f"done_members must be at least 1, got {done_members}")
        if done_members > 1:
            self.config["done_members"] = done_members
        self.heads_see_next = heads_see_next
        self._gates: torch.Tensor | None = None  # the dream cell's gate buffer (in_place steps)
        self.z_dim, self.n_actions, self.hidden, self.k = z_dim, n_actions, hidden, n_gaussians
        self.predict_reward, self.terminal_reward = predict_reward, terminal_reward
        self.lstm = nn.LSTM(z_dim + n_actions, hidden, batch_first=True)
        n_scalar = 1 + int(predict_reward) + int(terminal_reward)  # done logit, reward, terminal reward
        d_in = hidden + (z_dim if heads_see_next else 0)
        if head_hidden or heads_see_next:
            self.head = nn.Linear(hidden, n_gaussians * (2 * z_dim + 1))
            self.scalar_head = (nn.Sequential(nn.Linear(d_in, head_hidden), nn.ReLU(), nn.Linear(head_hidden, n_scalar))
                                if head_hidden else nn.Linear(d_in, n_scalar))
        else:
            self.head = nn.Linear(hidden, n_gaussians * (2 * z_dim + 1) + n_scalar)
            self.scalar_head = None
        # made after every other layer: an M with one done head draws the same initial weights as before them
        self.members = nn.ModuleList(
            (nn.Sequential(nn.Linear(d_in, head_hidden), nn.ReLU(), nn.Linear(head_hidden, 1)) if head_hidden
             else nn.Linear(d_in, 1)) for _ in range(done_members - 1))

    def initial_state(self, batch: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Zero (h, c), each (B, H)."""
        device = device or self.head.weight.device
        z = torch.zeros(batch, self.hidden, device=device)
        return z, z.clone()

    def _inputs(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return torch.cat([z, F.one_hot(a.long(), self.n_actions).to(z.dtype)], dim=-1)

    def _heads(self, h: torch.Tensor, z_next: torch.Tensor | None = None) -> MDNOutput:
        out = self.head(h)
        k, zd = self.k, self.z_dim
        logits, rest = out[..., :k], out[..., k:]
        mu = rest[..., : k * zd].unflatten(-1, (k, zd))
        logsigma = rest[..., k * zd : 2 * k * zd].unflatten(-1, (k, zd)).clamp(-7.0, 3.0)
        res = MDNOutput(F.log_softmax(logits, -1), mu, logsigma, None, None, h, None)
        if self.scalar_head is None:
            return self._fill(res, rest[..., 2 * k * zd :], h)
        if not self.heads_see_next:
            return self._fill(res, self.scalar_head(h), h)
        return res if z_next is None else self.scalars(res, z_next)

    def _fill(self, out: MDNOutput, s: torch.Tensor, x: torch.Tensor) -> MDNOutput:
        """``out`` with the scalar heads' outputs ``s`` and the other done heads' on their input ``x``."""
        out.done_logit = s[..., 0]
        out.reward = s[..., 1] if self.predict_reward else None
        out.terminal_reward = s[..., 2] if self.terminal_reward else None
        if len(self.members):
            out.done_members = torch.cat([s[..., :1], *(m(x) for m in self.members)], dim=-1)
        return out

    def scalars(self, out: MDNOutput, z_next: torch.Tensor | None = None) -> MDNOutput:
        """Fill ``out``'s done and reward predictions from z_{t+1} where the heads read it
        (``heads_see_next``); otherwise ``out`` already has them and is returned as is."""
        if not self.heads_see_next:
            return out
        if z_next is None:
            raise ValueError("this MDN-RNN's done and reward heads read z_{t+1}: pass z_next")
        x = torch.cat([out.h, z_next], dim=-1)
        return self._fill(out, self.scalar_head(x), x)

    def forward(self, z: torch.Tensor, a: torch.Tensor, state=None, z_next: torch.Tensor | None = None
                ) -> tuple[MDNOutput, tuple]:
        """z (B, T, Z), a (B, T) int -> per-step MDNOutput (B, T, ...), final (h, c) (B, H).
        ``z_next`` (B, T, Z): the latents after each step, for heads that read them."""
        if state is not None:
            state = (state[0].unsqueeze(0), state[1].unsqueeze(0))
        h, (hn, cn) = self.lstm(self._inputs(z, a), state)
        # under bf16 autocast only the LSTM runs in bfloat16: the mixture's log-densities need float32
        with torch.autocast(h.device.type, enabled=False):
            return self._heads(h.float(), z_next), (hn.squeeze(0).float(), cn.squeeze(0).float())

    def hidden_states(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """z (B, T, Z), a (B, T) -> the LSTM's h_1..h_T (B, T, H) from a zero state: what
        :meth:`forward` computes before its heads (the AVF's inputs need no mixture)."""
        h, _ = self.lstm(self._inputs(z, a))
        return h.float()

    def sample_step(self, z: torch.Tensor, a: torch.Tensor, state, temperature: float = 1.0,
                    generator: torch.Generator | None = None, in_place: bool = False,
                    noise: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[MDNOutput, torch.Tensor, tuple]:
        """One dream step: (output with done and reward filled, drawn z_{t+1}, new state).

        Draws what :func:`sample_next` draws from :meth:`step`'s output, from the same random
        numbers in the same order (so the same z_{t+1} for a generator's state), but computes
        only what the draw needs: the mixture weights first, then the mean and sigma of each
        sub-environment's drawn component alone (a fifth of the mixture head's work for 5
        components). The output's ``mu`` and ``logsigma`` are therefore ``None``. The LSTM
        step is :meth:`_dream_cell`'s, equal to :meth:`step`'s up to float rounding.
        ``in_place``: write the new (h, c) over ``state``'s tensors, the gates in a buffer the
        model keeps (for a caller that owns ``state``, as the dream does: no new memory touched
        every step, which on the CPU costs more than the mixture head). ``noise``: the draw's
        random numbers given instead, uniform (B, K) for the component and standard normal (B, Z)
        for z_{t+1} (for a caller that draws each row from its own generator)."""
        h, c = self._dream_cell(self._inputs(z, a), state, in_place)
        k, zd = self.k, self.z_dim
        w, b = self.head.weight, self.head.bias
        logpi = F.log_softmax(F.linear(h, w[:k], b[:k]), -1)
        u, eps = noise if noise is not None else (None, None)
        comp = _gumbel_argmax(logpi / temperature, generator, u)
        if eps is None:
            eps = torch.randn(h.shape[0], zd, generator=generator, device=h.device, dtype=h.dtype)
        z_next = torch.empty_like(eps)
        scale = math.sqrt(temperature)
        # component j's rows of the head, [mu_j; logsigma_j]: (K, 2Z, H), (K, 2Z)
        w_j = torch.cat([w[k : k + k * zd].view(k, zd, -1), w[k + k * zd : k + 2 * k * zd].view(k, zd, -1)], 1)
        b_j = torch.cat([b[k : k + k * zd].view(k, zd), b[k + k * zd : k + 2 * k * zd].view(k, zd)], 1)
        for j in range(k):
            rows = (comp == j).nonzero().squeeze(1)
            if rows.numel() == 0:
                continue
            ms = F.linear(h.index_select(0, rows), w_j[j], b_j[j])
            sigma = ms[:, zd:].clamp(-7.0, 3.0).exp_().mul_(scale)
            z_next.index_copy_(0, rows, sigma.mul_(eps.index_select(0, rows)).add_(ms[:, :zd]))
        out = MDNOutput(logpi, None, None, None, None, h, None)
        if self.scalar_head is None:
            out = self._fill(out, F.linear(h, w[k + 2 * k * zd :], b[k + 2 * k * zd :]), h)
        elif not self.heads_see_next:
            out = self._fill(out, self.scalar_head(h), h)
        else:
            out = self.scalars(out, z_next)
        return out, z_next, (h, c)

    def _dream_cell(self, x: torch.Tensor, state, in_place: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """The LSTM cell for the dream: the gates accumulated in place by two matmuls into one
        buffer that starts as the summed biases, the nonlinearities in place on its slices
        (faster than ATen's cell on the CPU, which adds two gate buffers and the biases apart;
        the same function, summed in another order: equal up to float rounding).
        ``in_place``: the gates in the model's own buffer, the new (h, c) over ``state``'s tensors."""
        lstm, hd = self.lstm, self.hidden
        h, c = state
        g = None
        if in_place:  # the gates in the same memory every step (a fresh 4 MB buffer a step costs ~15%)
            g = self._gates
            if g is None or g.shape != (x.shape[0], 4 * hd) or g.device != x.device or g.dtype != x.dtype:
                g = self._gates = x.new_empty(x.shape[0], 4 * hd)
        g = torch.addmm(lstm.bias_ih_l0 + lstm.bias_hh_l0, x, lstm.weight_ih_l0.t(), out=g)
        g.addmm_(h, lstm.weight_hh_l0.t())
        g[:, : 2 * hd].sigmoid_()  # input and forget gates
        g[:, 3 * hd :].sigmoid_()  # output gate
        # the cell gate's tanh on a contiguous copy (the same values): ATen's tanh on a strided
        # slice took about 10x as long as a copy and tanh on this CPU. In place, the copy goes
        # into h's memory, which the matmuls above have read and the new h overwrites below.
        if in_place:
            cell = h.copy_(g[:, 2 * hd : 3 * hd]).tanh_()
            c.mul_(g[:, hd : 2 * hd]).addcmul_(g[:, :hd], cell)
            return torch.tanh(c, out=h).mul_(g[:, 3 * hd :]), c
        cell = g[:, 2 * hd : 3 * hd].contiguous().tanh_()
        c = torch.addcmul(g[:, hd : 2 * hd].mul_(c), g[:, :hd], cell)
        return c.tanh().mul_(g[:, 3 * hd :]), c

    def step(self, z: torch.Tensor, a: torch.Tensor, state) -> tuple[MDNOutput, tuple]:
        """One step: z (B, Z), a (B,), state (h, c) each (B, H) -> MDNOutput (B, ...), new state.

        ATen's fused LSTM cell (the op behind ``nn.LSTMCell``) on the ``nn.LSTM``'s own
        weights: no sequence-of-one overhead, identical numbers."""
        lstm = self.lstm
        h, c = torch.ops.aten.lstm_cell(
            self._inputs(z, a), [state[0], state[1]], lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0
        )
        return self._heads(h), (h, c)



def learnt_reward(checkpoint: dict) -> str:
    """The reward an MDN-RNN checkpoint learnt (``--mdn.reward``): ``env`` or a shaped one's name."""
    return checkpoint["extra"]["dream"].get("reward", "env")


def gmm_log_prob(z: torch.Tensor, logpi: torch.Tensor, mu: torch.Tensor, logsigma: torch.Tensor) -> torch.Tensor:
    """log sum_j pi_j N(z | mu_j, diag(sigma_j^2)).

    z (..., Z); logpi (..., K); mu, logsigma (..., K, Z) -> (...). Computed with
    ``logsumexp`` over the components (stable for tiny sigmas and far-off z)."""
    zs = z.unsqueeze(-2)  # (..., 1, Z)
    comp = (-0.5 * ((zs - mu) * torch.exp(-logsigma)).pow(2) - logsigma - 0.5 * LOG_2PI).sum(-1)  # (..., K)
    return torch.logsumexp(logpi + comp, dim=-1)


def mdn_loss(
    out: MDNOutput,
    z_next: torch.Tensor,
    done: torch.Tensor,
    mask: torch.Tensor,
    reward: torch.Tensor | None = None,
    scales: dict[str, float] | None = None,
    done_pos_weight: float = 1.0,
    done_weight: torch.Tensor | None = None,
    member_weight: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """The MDN-RNN loss: ``beta1 * L_G + beta2 * L_p (+ beta3 * L_r)``, averaged over real steps;
    with several done heads also ``members`` (:func:`member_loss`, ``member_weight`` (B, K - 1)).

    - ``L_G = -mean_t log sum_j pi_j N(z_{t+1} | mu_j, sigma_j)`` (nats per step, summed over Z)
    - ``L_p = -mean_t v_t [w d log q + (1 - d) log(1 - q)]``, q = sigmoid(done_logit), w = done_pos_weight,
      v_t = ``done_weight`` (B, T) (1 where not given)
    - ``L_r = mean_t (r_hat - r)^2`` when the model predicts reward; with a terminal head,
      ``r_hat`` is the terminal head's prediction on done steps and the reward head's elsewhere

    Shapes: out fields (B, T, ...); z_next (B, T, Z); done, mask, reward (B, T); mask is True
    on real steps (False on padding). ``scales`` maps "gmm", "done", "reward" to beta1..3
    (default 1 each); its keys must be the loss terms'. Returns {"loss", "gmm", "done", "reward"?}.
    """
    m = mask.to(z_next.dtype)
    n = m.sum().clamp_min(1.0)
    terms = {"gmm": -(gmm_log_prob(z_next, out.logpi, out.mu, out.logsigma) * m).sum() / n}
    bce = F.binary_cross_entropy_with_logits(
        out.done_logit, done.to(z_next.dtype), reduction="none",
        pos_weight=torch.tensor(done_pos_weight, dtype=z_next.dtype, device=z_next.device),
    )
    if done_weight is not None:
        bce = bce * done_weight.to(bce.dtype)
    terms["done"] = (bce * m).sum() / n
    if out.done_members is not None and out.done_members.shape[-1] > 1:
        if member_weight is None:
            raise ValueError("this MDN-RNN has several done heads: pass their bootstrap weights (bootstrap_weights)")
        terms["members"] = member_loss(out.done_members[..., 1:], done, m, member_weight, done_pos_weight, done_weight)
    if out.reward is not None:
        if reward is None:
            raise ValueError("this MDN-RNN predicts reward: pass the target rewards")
        terms["reward"] = ((out.reward_given(done) - reward).pow(2) * m).sum() / n
    scales = {k: 1.0 for k in terms} if scales is None else {k: v for k, v in scales.items() if k in terms}
    assert set(scales) == set(terms), f"loss scales {sorted(scales)} do not match loss terms {sorted(terms)}"
    terms["loss"] = sum(scales[k] * terms[k] for k in scales)
    return terms


def member_loss(logits: torch.Tensor, done: torch.Tensor, m: torch.Tensor, weight: torch.Tensor,
                pos_weight: float = 1.0, done_weight: torch.Tensor | None = None) -> torch.Tensor:
    """The extra done heads' loss: each head's BCE (as member 0's: ``pos_weight``, ``done_weight``)
    over the real steps ``m`` (B, T), each sequence weighted by that head's bootstrap weight
    ``weight`` (B, K - 1), averaged over the heads. ``logits`` (B, T, K - 1)."""
    bce = F.binary_cross_entropy_with_logits(
        logits, done.to(logits.dtype).unsqueeze(-1).expand_as(logits), reduction="none",
        pos_weight=torch.tensor(pos_weight, dtype=logits.dtype, device=logits.device))
    if done_weight is not None:
        bce = bce * done_weight.to(bce.dtype).unsqueeze(-1)
    w = (m.to(bce.dtype).unsqueeze(-1) * weight.to(bce.dtype).unsqueeze(1))  # (B, T, K - 1)
    return ((bce * w).sum((0, 1)) / w.sum((0, 1)).clamp_min(1.0)).mean()


def bootstrap_weights(batch: int, heads: int, seed: list[int]) -> torch.Tensor:
    """(batch, heads) Poisson(1) weights: each extra done head's bootstrap of a batch's sequences
    (the online bootstrap), from a generator of its own seeded by ``seed`` (the training's other
    random draws are those of an M without the heads)."""
    return torch.from_numpy(np.random.default_rng(seed).poisson(1.0, (batch, heads)).astype(np.float32))


@torch.no_grad()
def sample_next(out: MDNOutput, temperature: float = 1.0, generator: torch.Generator | None = None) -> torch.Tensor:
    """Sample z_{t+1} (B, Z) from a one-step MDNOutput with temperature tau: mixture logits
    divided by tau, sigma scaled by sqrt(tau) (World Models)."""
    comp = _gumbel_argmax(out.logpi / temperature, generator)  # (B,)
    idx = comp[:, None, None].expand(-1, 1, out.mu.shape[-1])
    mu = out.mu.gather(1, idx).squeeze(1)
    sigma = out.logsigma.gather(1, idx).squeeze(1).exp() * math.sqrt(temperature)
    eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
    return mu + sigma * eps


def _gumbel_argmax(logits: torch.Tensor, generator: torch.Generator | None, u: torch.Tensor | None = None) -> torch.Tensor:
    """A draw from softmax(logits) over the last axis by Gumbel-max (cheaper than multinomial),
    from the uniform numbers ``u`` where given (else drawn with ``generator``)."""
    if u is None:
        u = torch.rand(logits.shape, generator=generator, device=logits.device, dtype=logits.dtype)
    return (logits - torch.log(-torch.log(u.clamp_min(1e-20)))).argmax(-1)
