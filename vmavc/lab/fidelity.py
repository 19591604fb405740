"""Dream fidelity: does the dream pay real action sequences what the real env paid them?

Each held-out real episode's own actions are replayed open-loop in the dream, ``repeats``
times, from the latent of the episode's first frame (the dream's own start rule): z' drawn
from the mixture, done drawn from the done head, the terminal head's reward on a drawn
ending where M has one. The replay stops when the dream ends the episode or the real actions
run out. Per collecting policy, the real and the dream mean return of the same action
sequences are compared, with their correlation over episodes. A controller trained in the
dream can only be as good as this agreement: a dream that pays a policy's real successes
less than a simpler behaviour will teach that behaviour.
"""

from __future__ import annotations

import numpy as np
import torch

from vmavc.agents.agent import load_world_model
from vmavc.data.latents import LatentEpisodes
from vmavc.data.store import EpisodeStore
from vmavc.models.mdnrnn import MDNRNN, learnt_reward
from vmavc.run import Run


@torch.no_grad()
def replay_in_dream(mdn: MDNRNN, data: LatentEpisodes, episodes: np.ndarray, repeats: int = 8,
                    temperature: float = 1.0, seed: int = 0) -> dict[str, np.ndarray]:
    """Dream mean return (E,) and share of replays the dream ended early (E,) for ``episodes``."""
    dream = mdn.checkpoint["extra"]["dream"]  # a loaded MDN-RNN: its start rule and constant reward
    g = torch.Generator().manual_seed(seed)
    E, R = len(episodes), repeats
    lengths = data.lengths[episodes].astype(np.int64)
    T = int(lengths.max())
    acts = np.ones((E, T), np.int64)
    for i, e in enumerate(episodes):
        s = int(data.step_start[e])
        acts[i, : lengths[i]] = data.actions[s : s + lengths[i]]
    mu0 = torch.from_numpy(data.mu[data.frame_start[episodes]])
    std0 = torch.from_numpy(data.logstd[data.frame_start[episodes]]).exp()
    z = (mu0 + std0 * torch.randn(mu0.shape, generator=g)).repeat_interleave(R, 0)
    a_all = torch.from_numpy(acts).repeat_interleave(R, 0)
    live = torch.from_numpy(lengths).repeat_interleave(R, 0)
    state = mdn.initial_state(E * R)
    ret = torch.zeros(E * R)
    alive = torch.ones(E * R, dtype=torch.bool)
    ended = torch.zeros(E * R, dtype=torch.bool)
    const = float(dream["constant_reward"])
    for t in range(T):
        alive &= t < live
        if not alive.any():
            break
        out, z, state = mdn.sample_step(z, a_all[:, t], state, temperature, g)
        term = torch.rand(E * R, generator=g) < torch.sigmoid(out.done_logit)
        r = out.reward_given(term) if out.reward is not None else torch.full((E * R,), const)
        ret += torch.where(alive, r, torch.zeros_like(r))
        ended |= alive & term & (t < live - 1)
        alive &= ~term
    return {"dream_return": ret.view(E, R).mean(1).numpy(), "ended_early": ended.view(E, R).float().mean(1).numpy()}


def dream_fidelity(run: Run, split: str = "test", repeats: int = 8, max_episodes: int = 200,
                   temperature: float = 1.0, seed: int = 0, env: str | None = None) -> dict:
    """Real vs dream return of the held-out episodes' own actions, per collecting policy, in
    ``run`` (its world model and its data)."""
    _, mdn = load_world_model(run.ckpt, env)
    data = LatentEpisodes(run.latents, run.episodes, learnt_reward(mdn.checkpoint))
    with EpisodeStore(run.episodes) as store:
        policy_ids, policies = store.policy, store.policies
    # the real return in the reward the dream pays (the env's own, or the shaped one M learnt)
    real = np.add.reduceat(data.rewards.astype(np.float64), data.step_start) if len(data.rewards) else np.zeros(0)
    ids = np.asarray(data.episode_ids(split))
    rows = {}
    for p, name in enumerate(policies):
        eps = ids[policy_ids[ids] == p][:max_episodes]
        if len(eps) == 0:
            continue
        d = replay_in_dream(mdn, data, eps, repeats, temperature, seed)
        rr = real[eps]
        corr = float(np.corrcoef(rr, d["dream_return"])[0, 1]) if len(eps) > 2 and rr.std() > 0 else float("nan")
        rows[name] = {"episodes": int(len(eps)), "real_return": float(rr.mean()),
                      "dream_return": float(d["dream_return"].mean()), "correlation": corr,
                      "dream_ended_early": float(d["ended_early"].mean())}
    return {"split": split, "repeats": repeats, "temperature": temperature, "policies": rows}
