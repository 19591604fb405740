"""Is the dream's failure hazard where the real one is? (envs whose spec gives the true
hazard of a decision, ``decision_hazard``, and the outcome that counts as the failure, ``failure``)

For every decision of the agent's seeded real episodes (the evaluation's own: episode ``i``
reset with ``episode_seed(seed, i)``), the true probability of a failure ending over the
decision, from the true state, beside the MDN-RNN's p(done) for that step: teacher-forced
(its done head given the real next latent, where the head reads z_{t+1}) and as the dream
draws it (z_{t+1} drawn from the mixture, ``draws`` times, p averaged). A controller trained
in the dream cuts through danger if the dream's p(done) there falls short of the true hazard;
``bins`` shows by how much.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import torch

from vmavc.agents.agent import Agent
from vmavc.envs.episodes import run_episodes
from vmavc.envs.registry import get_spec, make_pixel_env
from vmavc.errors import VmavcError
from vmavc.models.mdnrnn import MDNOutput, sample_next
from vmavc.seeding import episode_seed

# Bins of the true per-decision hazard: exactly 0 (no danger), then these edges.
HAZARD_EDGES = (0.0, 0.02, 0.05, 0.1, 0.2, 1.0)


def hazard_bins(true: np.ndarray, teacher: np.ndarray, dream: np.ndarray, failed: np.ndarray,
                edges: tuple[float, ...] = HAZARD_EDGES) -> list[dict]:
    """Mean true hazard, mean p(done) (teacher-forced and dream) and failures per bin of the
    true hazard: [0, 0] first, then (edges[0], edges[1]), [edges[1], edges[2]), ..., the last
    bin closed."""
    masks = [(0.0, 0.0, true == 0.0)]
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        last = i == len(edges) - 2
        m = ((true > lo) if i == 0 else (true >= lo)) & ((true <= hi) if last else (true < hi))
        masks.append((lo, hi, m))
    out = []
    for lo, hi, m in masks:
        n = int(m.sum())
        out.append({"low": lo, "high": hi, "decisions": n,
                    "mean_true": float(true[m].mean()) if n else None,
                    "mean_p_teacher": float(teacher[m].mean()) if n else None,
                    "mean_p_dream": float(dream[m].mean()) if n else None,
                    "failures": int(failed[m].sum())})
    return out


class _Probe:
    """The greedy agent as the loop's policy, keeping each decision's MDN-RNN output."""

    def __init__(self, agent: Agent):
        self.agent, self.out, self.z = agent, None, None

    def begin(self, slot: int, seed: int) -> None:
        self.agent.reset()

    @torch.no_grad()
    def act(self, frames: np.ndarray, infos: list[dict]) -> np.ndarray:
        self.z = self.agent.encode(frames)
        a = self.agent.decide(self.z)
        self.out, self.agent.state = self.agent.mdn.step(self.z, a, self.agent.state)
        return a.cpu().numpy()


@torch.no_grad()
def hazard_calibration(ckpt_dir: Path, env: str, episodes: int = 100, seed: int = 1000, draws: int = 16,
                       temperature: float = 1.0, draw_seed: int = 0) -> dict:
    """The agent in ``ckpt_dir`` (greedy, as the evaluation runs it) over ``episodes`` seeded
    real episodes; per decision its true hazard and the MDN-RNN's p(done). Decisions that end
    the episode otherwise than by the env's failure outcome (its spec's ``failure``) are left
    out of the bins (their p(done) is rightly high for another reason)."""
    if episodes < 1 or draws < 1:
        raise VmavcError(f"--episodes and --draws must be positive, got {episodes} and {draws}")
    spec = get_spec(env)
    if spec.decision_hazard is None:
        raise VmavcError(f"{env}'s spec has no decision_hazard: the hazard calibration needs the true failure hazard")
    failure = spec.failure
    if failure is None:
        raise VmavcError(f"{env}'s spec names no failure outcome (its failure): the hazard calibration counts failures")
    agent = Agent(ckpt_dir, batch=1, env=env)
    repeat = spec.preset(agent.obs_preset).action_repeat
    e = make_pixel_env(env, agent.obs_preset)
    mdn, g, probe = agent.mdn, torch.Generator().manual_seed(draw_seed), _Probe(agent)
    true, teacher, dream, failed, other, outcomes = [], [], [], [], [], Counter()

    def on_step(slot, index, next_obs, action, reward, term, trunc, before, after) -> None:
        out = probe.out
        z_next = agent.encode(next_obs[None])
        true.append(spec.decision_hazard(before, action, after, repeat))
        teacher.append(float(torch.sigmoid(mdn.scalars(out, z_next).done_logit)[0]))
        if mdn.heads_see_next:
            many = MDNOutput(out.logpi.expand(draws, -1), out.mu.expand(draws, -1, -1),
                             out.logsigma.expand(draws, -1, -1), None, None, out.h.expand(draws, -1))
            zs = sample_next(many, temperature, g)
            dream.append(float(torch.sigmoid(mdn.scalars(many, zs).done_logit).mean()))
        else:
            dream.append(teacher[-1])  # p(done) does not depend on the drawn z_{t+1}
        oc = after.get("outcome")
        failed.append(oc == failure)
        other.append(oc is not None and oc != failure)
        if term or trunc:
            outcomes[oc or "truncated"] += 1

    for _ in run_episodes([e], probe, [episode_seed(seed, i) for i in range(episodes)], on_step=on_step):
        pass
    e.close()
    true_a, teacher_a, dream_a, failed_a = (np.asarray(v, np.float64) for v in (true, teacher, dream, failed))
    keep = ~np.asarray(other, bool)
    return {
        "episodes": episodes, "seed": seed, "decisions": len(true), "action_repeat": repeat, "draws": draws,
        "temperature": temperature, "outcomes": dict(outcomes), "failure": failure,
        "expected_failures": float(true_a.sum()), "observed_failures": int(failed_a.sum()),
        "sum_p_teacher": float(teacher_a[keep].sum()), "sum_p_dream": float(dream_a[keep].sum()),
        "bins": hazard_bins(true_a[keep], teacher_a[keep], dream_a[keep], failed_a[keep]),
        "true_hazard": true, "p_done_teacher": teacher, "p_done_dream": dream, "failed": failed,
        "ended_otherwise": other,
    }
