"""Look at the dream (the paper's Figs. 13-15).

``compare``: for one real test episode, side by side, the real frames, their VAE
reconstructions, and the MDN-RNN's open-loop dream from the same start frame under the same
actions, decoded by the VAE; below them a bar of the dream's done probability.
``free``: start from a real frame and let a policy (random or the trained controller) act
inside the dream only. Both write a GIF and a PNG plot of done probability (and predicted
reward, where the model has one) over time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from vmavc.agents.agent import Agent, load_world_model
from vmavc.data.store import EpisodeStore
from vmavc.errors import VmavcError
from vmavc.io import atomic_path, write_gif


def _to_u8(x: torch.Tensor) -> np.ndarray:
    return (x.clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)


def _bar(p: float, width: int, height: int = 4) -> np.ndarray:
    bar = np.full((height, width, 3), 230, np.uint8)
    bar[:, : int(round(p * width))] = (220, 40, 40)
    return bar


def _compose(panels: list[np.ndarray], p_done: float, scale: int) -> np.ndarray:
    sep = np.full((panels[0].shape[0], 2, 3), 128, np.uint8)
    row = np.concatenate([x for p in panels for x in (p, sep)][:-1], axis=1)
    row = np.concatenate([row, _bar(p_done, row.shape[1])], axis=0)
    return row.repeat(scale, 0).repeat(scale, 1)


@torch.no_grad()
def compare(ckpt_dir: Path, episodes_path: Path, episode: int | None = None, temperature: float = 1.0,
            seed: int = 0, env: str | None = None) -> dict:
    vae, mdn = load_world_model(ckpt_dir, env)
    g = torch.Generator().manual_seed(seed)
    with EpisodeStore(episodes_path) as store:
        ids = store.episode_ids("test")
        ids = ids if len(ids) else store.episode_ids(None)
        if episode is None:
            episode = int(ids[np.argmax(store.lengths[ids])])  # the longest: most to look at
        if not 0 <= episode < store.n_episodes:
            raise VmavcError(f"--episode {episode} is out of range (0..{store.n_episodes - 1})")
        ep = store.episode(episode)
    frames, actions = ep["frames"], torch.as_tensor(ep["actions"])
    mu, _ = vae.encode(frames)
    recon = _to_u8(vae.decode(mu))
    z, state = mu[:1], mdn.initial_state(1)
    dream, p_done, reward = [recon[0]], [0.0], [0.0]
    for t in range(len(actions)):
        out, z, state = mdn.sample_step(z, actions[t : t + 1], state, temperature, g)
        dream.append(_to_u8(vae.decode(z))[0])
        p_done.append(float(torch.sigmoid(out.done_logit)[0]))
        reward.append(float(out.reward[0]) if out.reward is not None else float("nan"))
    return {"panels": [frames, recon, np.stack(dream)], "p_done": p_done, "reward": reward, "episode": episode,
            "labels": ["real", "VAE", "dream"], "terminated": bool(ep["terminated"][-1])}


@torch.no_grad()
def free(ckpt_dir: Path, episodes_path: Path, policy: str = "random", steps: int = 200, temperature: float = 1.0,
         seed: int = 0, env: str | None = None) -> dict:
    if policy not in ("random", "controller"):
        raise VmavcError(f"--policy must be 'random' or 'controller', got {policy!r}")
    if steps < 1:
        raise VmavcError(f"--steps must be positive, got {steps}")
    controller = None
    if policy == "controller":
        agent = Agent(ckpt_dir, env=env)
        vae, mdn, controller = agent.vae, agent.mdn, agent.controller
    else:
        vae, mdn = load_world_model(ckpt_dir, env)
    g = torch.Generator().manual_seed(seed)
    with EpisodeStore(episodes_path) as store:
        e = int(np.random.default_rng(seed).choice(store.episode_ids(None)))
        start = store.episode(e)["frames"][:1]
    z, _ = vae.encode(start)
    state = mdn.initial_state(1)
    frames, p_done, reward = [_to_u8(vae.decode(z))[0]], [0.0], [0.0]
    for _ in range(steps):
        if controller is not None:
            a = controller.act(z, state[0])
        else:
            a = torch.randint(mdn.n_actions, (1,), generator=g)
        out, z, state = mdn.sample_step(z, a, state, temperature, g)
        frames.append(_to_u8(vae.decode(z))[0])
        p_done.append(float(torch.sigmoid(out.done_logit)[0]))
        reward.append(float(out.reward[0]) if out.reward is not None else float("nan"))
        if torch.rand(1, generator=g).item() < p_done[-1]:
            break  # the dream says the episode ended
    return {"panels": [np.stack(frames)], "p_done": p_done, "reward": reward, "labels": [f"dream ({policy})"]}


def write_outputs(result: dict, out_gif: Path, fps: int = 15, scale: int = 3) -> tuple[Path, Path]:
    """GIF of the panels side by side (done probability as a red bar) and a PNG plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = min(len(p) for p in result["panels"])
    frames = np.stack([_compose([p[t] for p in result["panels"]], result["p_done"][t], scale) for t in range(n)])
    write_gif(out_gif, frames, fps)
    fig, ax = plt.subplots(figsize=(7, 2.6))
    ax.plot(result["p_done"], label="dream P(done)")
    if not np.all(np.isnan(result["reward"])):
        ax.plot(result["reward"], label="dream reward")
    ax.set_xlabel("step")
    ax.set_title(" | ".join(result["labels"]))
    ax.legend(loc="upper left")
    fig.tight_layout()
    png = out_gif.with_suffix(".png")
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return out_gif, png


@torch.no_grad()
def attention_weights(ckpt_dir: Path, episodes_path: Path, episode: int | None = None, env: str | None = None) -> dict:
    """The AVF's attention weights over its window of hidden states, step by step along one
    real test episode (default: the longest): ``alpha`` (T+1, n), oldest state first, the
    value estimate (T+1,), the episode and the AVF file used (``critic_avf.pt``, the critic
    trained with the controller, else the pre-trained ``avf.pt``)."""
    from vmavc.models.avf import AVF
    from vmavc.train.avf import hidden_windows

    path = ckpt_dir / "critic_avf.pt"
    path = path if path.exists() else ckpt_dir / "avf.pt"
    avf = AVF.load(path)
    vae, mdn = load_world_model(ckpt_dir, env)
    with EpisodeStore(episodes_path) as store:
        ids = store.episode_ids("test")
        ids = ids if len(ids) else store.episode_ids(None)
        e = int(ids[np.argmax(store.lengths[ids])]) if episode is None else episode
        ep = store.episode(e)
    mu, _ = vae.encode(ep["frames"])  # (T+1, Z)
    out_seq, _ = mdn(mu[None, :-1], torch.as_tensor(ep["actions"])[None])
    h_seq = torch.cat([torch.zeros_like(out_seq.h[:, :1]), out_seq.h], dim=1)  # (1, T+1, H)
    wins, mask = hidden_windows(h_seq, avf.window)
    value, alpha = avf(mu, wins[0], mask[0])  # (T+1,), (T+1, n)
    return {"alpha": alpha, "value": value, "episode": e, "path": path, "window": avf.window}


def attention_figure(ckpt_dir: Path, episodes_path: Path, out: Path, episode: int | None = None,
                     env: str | None = None) -> Path:
    """:func:`attention_weights` as the paper's Fig. 8: a heat map (window position x time) and the value estimate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = attention_weights(ckpt_dir, episodes_path, episode, env)
    alpha, value, e, path, window = a["alpha"], a["value"], a["episode"], a["path"], a["window"]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    im = a1.imshow(alpha.T.numpy(), aspect="auto", origin="lower", cmap="viridis",
                   extent=(-0.5, len(alpha) - 0.5, -window + 0.5, 0.5))
    a1.set_ylabel("hidden state h_{t-k}, k")
    a1.set_title(f"AVF attention weights along real test episode {e} ({path.name})")
    fig.colorbar(im, ax=a1, label="alpha")
    a2.plot(value.numpy())
    a2.set_xlabel("step t")
    a2.set_ylabel("V(s_t)")
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return out
