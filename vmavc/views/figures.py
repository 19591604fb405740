"""Look at the dream (the paper's Figs. 13-15).

``compare``: for one real test episode, side by side, the real frames, their VAE
reconstructions, and the MDN-RNN's open-loop dream from the same start frame under the same
actions, decoded by the VAE; below them a bar of the dream's done probability.
``free``: start from a real frame and let a policy (random or the trained controller) act
inside the dream only. :func:`write_outputs` writes both as a GIF and, beside it, a PNG
filmstrip (:func:`filmstrip`): a row of frames per panel (real | VAE | dream, or the dream
alone) at evenly spaced steps, over a strip of the dream's p(done) (against the real
episode's end) and its predicted reward, where the model has one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from vmavc.agents.agent import Agent, load_world_model
from vmavc.data.store import EpisodeStore
from vmavc.errors import VmavcError
from vmavc.io import atomic_path, write_gif
from vmavc.run import Run


def _env_title(env: str | None) -> str:
    if env is None:
        return "the dream"
    try:
        from vmavc.envs.registry import get_spec

        return f"{get_spec(env).gym_id} ({env})"
    except Exception:  # an env this install does not know: its short name alone
        return env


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
    env = env or vae.checkpoint["dataset"].get("env")
    return {"panels": [frames, recon, np.stack(dream)], "p_done": p_done, "reward": reward, "episode": episode,
            "labels": ["real", "VAE", "dream"], "terminated": bool(ep["terminated"][-1]), "env": env,
            "row_labels": ["real", "VAE\nrecon.", "dream\n(open loop)"],
            "title": f"{_env_title(env)}: real test episode {episode} ({len(actions)} steps)",
            "subtitle": "real frames | V's reconstruction of each | M's open-loop dream from the same first frame "
                        "under the same actions, decoded by V"}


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
    env = env or vae.checkpoint["dataset"].get("env")
    return {"panels": [np.stack(frames)], "p_done": p_done, "reward": reward, "labels": [f"dream ({policy})"],
            "episode": e, "env": env, "row_labels": [f"dream\n({policy})"],
            "title": f"{_env_title(env)}: a {policy} policy in the dream only, {len(frames) - 1} steps",
            "subtitle": f"M's dream decoded by V, from V's view of the first frame of real episode {e}; no real env"}


def write_outputs(result: dict, out_gif: Path, fps: int = 15, scale: int = 3, *, columns: int = 8) -> tuple[Path, Path]:
    """GIF of the panels side by side (done probability as a red bar) and, beside it as
    ``.png``, their :func:`filmstrip` at ``columns`` steps."""
    out_gif = Path(out_gif)
    n = min(len(p) for p in result["panels"])
    frames = np.stack([_compose([p[t] for p in result["panels"]], result["p_done"][t], scale) for t in range(n)])
    write_gif(out_gif, frames, fps)
    return out_gif, filmstrip(result, out_gif.with_suffix(".png"), columns)


def _rgb(frame: np.ndarray) -> np.ndarray:
    frame = np.asarray(frame)
    if frame.ndim == 2:
        frame = frame[..., None]
    if frame.shape[-1] == 1:
        frame = frame.repeat(3, -1)
    if frame.dtype != np.uint8:  # frames in [0, 1]
        frame = (np.clip(frame, 0, 1) * 255).round().astype(np.uint8)
    return frame[..., :3]


def strip_steps(n: int, columns: int = 8) -> np.ndarray:
    """The ``min(columns, n)`` evenly spaced steps of an ``n``-frame episode a filmstrip shows
    (the first and the last among them)."""
    if n < 1 or columns < 1:
        raise VmavcError(f"a filmstrip needs frames and columns, got {n} frames and {columns} columns")
    return np.unique(np.linspace(0, n - 1, min(columns, n)).round().astype(int))


# the filmstrip's layout, in pixels at _DPI
_DPI, _CELL_W, _PAD, _LEFT, _RIGHT, _TOP, _STEP_TITLE, _GAP, _STRIP, _BOTTOM = 100, 150, 6, 96, 64, 54, 20, 34, 150, 44


def filmstrip(result: dict, out: Path, columns: int = 8) -> Path:
    """The panels of ``result`` (:func:`compare`'s or :func:`free`'s) as a filmstrip PNG: one
    row of frames per panel (row labels on the left) at :func:`strip_steps`' steps (their
    numbers above the columns), each frame scaled up nearest-neighbour to about 150 pixels
    wide and drawn pixel for pixel; beneath them the dream's p(done) per step against the real
    episode's end (where there is a real episode) and the dream's reward (where M predicts
    one), the columns' steps marked on it; the whole titled with the env and episode."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import ConnectionPatch

    panels = [np.asarray(p) for p in result["panels"]]
    n = min(len(p) for p in panels)
    steps = strip_steps(n, columns)
    k, rows = len(steps), len(panels)
    h, w = _rgb(panels[0][0]).shape[:2]
    s = max(1, int(np.ceil(_CELL_W / w)))  # whole pixels per frame pixel: crisp
    cw, ch = w * s, h * s
    grid_w = k * cw + (k - 1) * _PAD
    width = max(_LEFT + grid_w + _RIGHT, 480)
    height = _TOP + _STEP_TITLE + rows * ch + (rows - 1) * _PAD + _GAP + _STRIP + _BOTTOM
    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI)

    def box(x, y_top, bw, bh):  # pixels from the top-left corner -> figure fraction
        return [x / width, 1 - (y_top + bh) / height, bw / width, bh / height]

    title = result.get("title") or " | ".join(result["labels"])
    fig.text(0.5, 1 - 8 / height, title, ha="center", va="top", fontsize=12, weight="bold")
    if result.get("subtitle"):
        fig.text(0.5, 1 - 30 / height, result["subtitle"], ha="center", va="top", fontsize=8.5, color="#333")
    labels = result.get("row_labels") or [lab.replace(" (", "\n(") for lab in result["labels"]]
    y, bottom = _TOP + _STEP_TITLE, []
    for r, panel in enumerate(panels):
        for c, t in enumerate(steps):
            ax = fig.add_axes(box(_LEFT + c * (cw + _PAD), y, cw, ch))
            img = _rgb(panel[t])
            ax.imshow(img.repeat(s, 0).repeat(s, 1), interpolation="nearest", aspect="auto", resample=False)
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_color("#888")
            if r == 0:
                ax.set_title(f"t = {t}", fontsize=9, pad=3)
            if r == rows - 1:
                bottom.append(ax)
        fig.text((_LEFT - 8) / width, 1 - (y + ch / 2) / height, labels[r], ha="right", va="center", fontsize=10)
        y += ch + _PAD
    y += _GAP - _PAD

    ax = fig.add_axes(box(_LEFT, y, grid_w, _STRIP))
    x = np.arange(n)
    p_done = np.asarray(result["p_done"][:n], float)
    ax.plot(x, p_done, color="#d62728", lw=1.5)
    handles = [Line2D([], [], color="#d62728", lw=1.5, label="dream p(done)")]
    if "terminated" in result:  # a real episode beside the dream: where it ended
        ended = result["terminated"]
        real = np.zeros(n)
        real[-1] = 1.0 if ended else 0.0
        ax.step(x, real, where="mid", color="k", lw=1.2, ls="--")
        handles.append(Line2D([], [], color="k", lw=1.2, ls="--",
                              label="real done" + ("" if ended else " (never: the episode was cut off)")))
    reward = np.asarray(result.get("reward", [np.nan] * n)[:n], float)
    reward[:1] = np.nan  # step 0 is the start frame: no step, no reward predicted
    if not np.all(np.isnan(reward)):
        ax2 = ax.twinx()
        ax2.plot(x, reward, color="#1f77b4", lw=1.0, alpha=0.9)
        ax2.set_ylabel("dream reward", fontsize=8, color="#1f77b4")
        ax2.tick_params(labelsize=7, colors="#1f77b4")
        handles.append(Line2D([], [], color="#1f77b4", lw=1.0, label="dream reward (right)"))
    for t, cell in zip(steps, bottom):  # each column's step on the strip, a thin line from the column to it
        ax.axvline(t, color="#bbb", lw=0.6, zorder=0)
        fig.add_artist(ConnectionPatch(xyA=(0.5, 0.0), coordsA=cell.transAxes, xyB=(t, 1.0),
                                       coordsB=ax.get_xaxis_transform(), color="#bbb", lw=0.6))
    # step steps[0] under the first column's middle, steps[-1] under the last's
    if k > 1:
        a = (cw / 2) * (steps[-1] - steps[0]) / (grid_w - cw)
        ax.set_xlim(steps[0] - a, steps[-1] + a)
    else:
        ax.set_xlim(-0.5, n - 0.5)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xticks(steps)
    ax.tick_params(labelsize=8)
    ax.set_xlabel("step t", fontsize=9)
    ax.set_ylabel("p(done)", fontsize=9)
    ax.legend(handles=handles, loc="upper left", fontsize=7.5, ncol=len(handles), framealpha=0.85)
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=_DPI, format="png")
    return out


@torch.no_grad()
def attention_weights(ckpt_dir: Path, episodes_path: Path, episode: int | None = None, env: str | None = None) -> dict:
    """The AVF's attention weights over its window of hidden states, step by step along one
    real test episode (default: the longest): ``alpha`` (T+1, n), oldest state first, the
    value estimate (T+1,), the episode and the AVF file used (:attr:`Run.attention_critic`: the
    critic trained with the controller, else the pre-trained AVF)."""
    from vmavc.models.avf import AVF
    from vmavc.train.avf import hidden_windows

    path = Run(ckpt_dir).attention_critic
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
