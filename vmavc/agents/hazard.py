"""Is the dream's shot-down hazard where the real one is? (penetration mission)

For every decision of the agent's seeded real episodes (the evaluation's own: episode ``i``
reset with ``episode_seed(seed, i)``), the true probability of being shot down over the
decision's env steps, from the true state, beside the MDN-RNN's p(done) for that step:
teacher-forced (its done head given the real next latent, where the head reads z_{t+1}) and
as the dream draws it (z_{t+1} drawn from the mixture, ``draws`` times, p averaged). A
controller trained in the dream cuts through engagement circles if the dream's p(done)
there falls short of the true hazard; ``bins`` shows by how much.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from vmavc.agents.policy import Agent
from vmavc.data.collect import episode_seed
from vmavc.envs.penetration import MAP_SIZE, SPEED, TARGET_RADIUS, TURN_DEG, shot_probability
from vmavc.envs.pixels import get_obs_preset, make_pixel_env
from vmavc.errors import VmavcError
from vmavc.models.mdnrnn import MDNOutput, sample_next

# Bins of the true per-decision hazard: exactly 0 (outside every circle), then these edges.
HAZARD_EDGES = (0.0, 0.02, 0.05, 0.1, 0.2, 1.0)


def decision_hazard(before: dict, action: int, after: dict, repeat: int) -> float:
    """True probability of being shot down during one decision: the env steps from the true
    state ``before`` (``info``: x, y, heading, sites, target) with ``action`` repeated, as many
    as it took to reach ``after``'s position (fewer than ``repeat`` where the episode ended),
    each step's shot probability at the position it reaches, unless that step reached the
    target or left the map (the env checks those first)."""
    x, y, heading = before["x"], before["y"], before["heading"]
    tx, ty = before["target"]
    survive = 1.0
    for _ in range(repeat):
        heading += (1 - int(action)) * TURN_DEG
        x += SPEED * math.cos(math.radians(heading))
        y += SPEED * math.sin(math.radians(heading))
        if math.hypot(x - tx, y - ty) > TARGET_RADIUS and 0.0 <= x <= MAP_SIZE and 0.0 <= y <= MAP_SIZE:
            survive *= 1.0 - shot_probability(x, y, before["sites"])
        if math.hypot(x - after["x"], y - after["y"]) < 1e-6:
            return 1.0 - survive
    raise VmavcError(f"decision_hazard: {repeat} steps of action {action} from ({before['x']:.1f}, {before['y']:.1f}) "
                     f"do not reach ({after['x']:.1f}, {after['y']:.1f})")


def hazard_bins(true: np.ndarray, teacher: np.ndarray, dream: np.ndarray, shot: np.ndarray,
                edges: tuple[float, ...] = HAZARD_EDGES) -> list[dict]:
    """Mean true hazard, mean p(done) (teacher-forced and dream) and shot-downs per bin of the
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
                    "shot_down": int(shot[m].sum())})
    return out


@torch.no_grad()
def hazard_calibration(ckpt_dir: Path, episodes: int = 100, seed: int = 1000, draws: int = 16,
                       temperature: float = 1.0, draw_seed: int = 0) -> dict:
    """The agent in ``ckpt_dir`` (greedy, as the evaluation flies it) over ``episodes`` seeded
    real episodes; per decision its true hazard and the MDN-RNN's p(done). Decisions that end
    the episode by success, leaving the map or running dry are left out of the bins (their
    p(done) is rightly high for another reason)."""
    if episodes < 1 or draws < 1:
        raise VmavcError(f"--episodes and --draws must be positive, got {episodes} and {draws}")
    agent = Agent(ckpt_dir, batch=1)
    env_name = agent.mdn.checkpoint["extra"]["dream"]["env"]
    if env_name != "penetration":
        raise VmavcError(f"the hazard calibration is for the penetration mission, not {env_name}")
    preset = agent.vae.checkpoint["dataset"]["obs_preset"]
    repeat = get_obs_preset(env_name, preset).action_repeat
    env = make_pixel_env(env_name, preset)
    mdn, g = agent.mdn, torch.Generator().manual_seed(draw_seed)
    true, teacher, dream, shot, other, outcomes = [], [], [], [], [], Counter()
    for i in range(episodes):
        obs, info = env.reset(seed=episode_seed(seed, i))
        state = mdn.initial_state(1)
        z, _ = agent.vae.encode(obs[None])
        while True:
            a = agent.controller.act(z, state[0], greedy=True)
            out, state = mdn.step(z, a, state)
            before = info
            obs, _, term, trunc, info = env.step(int(a[0]))
            z_next, _ = agent.vae.encode(obs[None])
            true.append(decision_hazard(before, int(a[0]), info, repeat))
            teacher.append(float(torch.sigmoid(mdn.scalars(out, z_next).done_logit)[0]))
            if mdn.heads_see_next:
                many = MDNOutput(out.logpi.expand(draws, -1), out.mu.expand(draws, -1, -1),
                                 out.logsigma.expand(draws, -1, -1), None, None, out.h.expand(draws, -1))
                zs = sample_next(many, temperature, g)
                dream.append(float(torch.sigmoid(mdn.scalars(many, zs).done_logit).mean()))
            else:
                dream.append(teacher[-1])  # p(done) does not depend on the drawn z_{t+1}
            oc = info.get("outcome")
            shot.append(oc == "shot_down")
            other.append(oc is not None and oc != "shot_down")
            z = z_next
            if term or trunc:
                outcomes[oc or "truncated"] += 1
                break
    env.close()
    true_a, teacher_a, dream_a, shot_a = (np.asarray(v, np.float64) for v in (true, teacher, dream, shot))
    keep = ~np.asarray(other, bool)
    return {
        "episodes": episodes, "seed": seed, "decisions": len(true), "action_repeat": repeat, "draws": draws,
        "temperature": temperature, "outcomes": dict(outcomes),
        "expected_shot_downs": float(true_a.sum()), "observed_shot_downs": int(shot_a.sum()),
        "sum_p_teacher": float(teacher_a[keep].sum()), "sum_p_dream": float(dream_a[keep].sum()),
        "bins": hazard_bins(true_a[keep], teacher_a[keep], dream_a[keep], shot_a[keep]),
        "true_hazard": true, "p_done_teacher": teacher, "p_done_dream": dream, "shot_down": shot,
        "ended_otherwise": other,
    }
