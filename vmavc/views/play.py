"""A person inside the dream: ``make play ENV=cartpole``.

:class:`DreamPlay` holds one real episode and the dream run beside it from the same start
(the dream's first z is the VAE's encoding of the real first frame) and fed the same actions,
so switching the view to the real env shows it at the same moment. The display is the VAE's
decoding of the dream's current z (or the real frame beside the VAE's view of it), scaled up,
with the dream's p(done) and reward; a trained controller can take over (it acts on the shown
world's [z, h]) and hand back. :func:`run` is the pygame loop: one step per action key
(the env's own ``action_keys``: CartPole's left/right, the penetration mission's three turns),
and while the controller drives, one step per frame.

Keys: the env's action keys; ``TAB`` dream / real view; ``C`` controller on / off; ``+``/``-``
temperature; ``R`` new episode; ``Q`` or ``Esc`` quit. ``record=PATH`` writes every frame
shown to a GIF (``.gif``) or an MP4 (``.mp4``, needs ``imageio-ffmpeg``) at the end.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from vmavc.agents.agent import load_world_model
from vmavc.envs.pixels import DUMMY_SET_BY_VMAVC
from vmavc.envs.registry import get_spec, make_pixel_env
from vmavc.errors import VmavcError
from vmavc.models.controller import load_controller
from vmavc.run import Run
from vmavc.seeding import episode_seed

CONTROL_KEYS = {"tab": "switch", "c": "controller", "+": "hotter", "=": "hotter", "-": "colder", "r": "reset",
                "q": "quit", "escape": "quit"}


@dataclass
class Step:
    """What one step did: the action, who chose it, the dream's p(done) and reward, the real reward."""

    action: int
    by: str
    p_done: float
    dream_reward: float
    real_reward: float


@dataclass
class DreamPlay:
    ckpt_dir: Path
    env: str
    seed: int = 0
    temperature: float = 1.0
    scale: int = 4
    history: list[Step] = field(default_factory=list)
    shown: list[np.ndarray] = field(default_factory=list)
    view: str = "dream"
    driver: str = "person"

    def __post_init__(self):
        self.ckpt_dir = Path(self.ckpt_dir)
        run = Run(self.ckpt_dir)
        for path in (run.vae, run.mdnrnn):
            if not path.exists():
                raise VmavcError(f"no trained world model for {self.env} in {self.ckpt_dir} ({path.name} is missing): "
                                 f"run `make pipeline ENV={self.env}` (or stages 1-4) first")
        self.spec = get_spec(self.env)
        self.vae, self.mdn = load_world_model(self.ckpt_dir, self.env)
        self.controller_file = run.controller()
        self.controller = load_controller(self.controller_file) if self.controller_file.exists() else None
        self.obs_preset = self.vae.checkpoint["dataset"]["obs_preset"]
        self.real = make_pixel_env(self.env, self.obs_preset)
        self.n_actions = int(self.real.action_space.n)
        self.keys = tuple(self.spec.action_keys) or tuple(str(i + 1) for i in range(self.n_actions))
        if len(self.keys) != self.n_actions:
            raise VmavcError(f"{self.env}'s action_keys name {len(self.keys)} keys for {self.n_actions} actions")
        self.generator = torch.Generator().manual_seed(self.seed)
        self.episode = -1
        self.reset()

    # ---- the two worlds
    @torch.no_grad()
    def reset(self) -> None:
        """A new real episode; the dream starts from the VAE's view of its first frame."""
        self.episode += 1
        self.frame, _ = self.real.reset(seed=episode_seed(self.seed, self.episode))
        z, _ = self.vae.encode(self.frame[None])
        self.z_real, self.z_dream = z, z.clone()
        self.state_real = self.mdn.initial_state(1)
        self.state_dream = self.mdn.initial_state(1)
        self.p_done, self.dream_reward, self.real_done, self.dream_done = 0.0, 0.0, False, False
        self.t = 0

    @torch.no_grad()
    def controller_action(self) -> int:
        if self.controller is None:
            raise VmavcError(f"no {self.controller_file.name} in {self.ckpt_dir}: train one (stage 6) to hand it "
                             "control")
        z, state = (self.z_dream, self.state_dream) if self.view == "dream" else (self.z_real, self.state_real)
        return int(self.controller.act(z, state[0])[0])

    @torch.no_grad()
    def step(self, action: int, by: str = "person") -> Step:
        """Both worlds advance with ``action``: the dream draws its next z, done and reward; the
        real env steps and the agent's memory of it advances with the real frame's z."""
        if not 0 <= int(action) < self.n_actions:
            raise VmavcError(f"action {action} is outside [0, {self.n_actions})")
        a = torch.tensor([int(action)])
        out, z_next, self.state_dream = self.mdn.sample_step(self.z_dream, a, self.state_dream, self.temperature,
                                                             self.generator)
        self.p_done = float(torch.sigmoid(out.done_logit)[0])
        self.dream_done = self.dream_done or bool(torch.rand(1, generator=self.generator)[0] < self.p_done)
        reward = out.reward_given(torch.tensor([self.dream_done])) if out.reward is not None else None
        self.dream_reward = float(reward[0]) if reward is not None else float(self.mdn.checkpoint["extra"]["dream"]
                                                                               ["constant_reward"])
        self.z_dream = z_next
        real_reward = 0.0
        if not self.real_done:
            _, self.state_real = self.mdn.step(self.z_real, a, self.state_real)
            self.frame, real_reward, term, trunc, _ = self.real.step(int(action))
            self.real_done = bool(term or trunc)
            self.z_real, _ = self.vae.encode(self.frame[None])
        self.t += 1
        s = Step(int(action), by, self.p_done, self.dream_reward, float(real_reward))
        self.history.append(s)
        return s

    # ---- what is shown
    @torch.no_grad()
    def picture(self) -> np.ndarray:
        """The frame shown (uint8, scaled up): the dream's decoding, or the real frame beside the
        VAE's view of it; under it a bar of the dream's p(done)."""
        if self.view == "dream":
            img = (self.vae.decode(self.z_dream)[0].numpy() * 255).astype(np.uint8)
        else:
            seen = (self.vae.decode(self.z_real)[0].numpy() * 255).astype(np.uint8)
            img = np.concatenate([self.frame, np.full((self.frame.shape[0], 2, 3), 128, np.uint8), seen], axis=1)
        img = img.repeat(self.scale, 0).repeat(self.scale, 1)
        bar = np.full((6 * self.scale, img.shape[1], 3), 40, np.uint8)
        bar[:, : int(round(self.p_done * img.shape[1]))] = (220, 60, 60)
        return np.concatenate([img, bar], 0)

    def caption(self) -> str:
        ended = " (dream episode ended: R for a new one)" if self.dream_done else ""
        return (f"{self.view} | t {self.t} | p(done) {self.p_done:.2f} | reward {self.dream_reward:.2f} | tau "
                f"{self.temperature:.2f} | {self.driver}{ended} | keys: {'/'.join(self.keys)} TAB C +/- R Q")

    def show(self) -> np.ndarray:
        img = self.picture()
        self.shown.append(img)
        return img

    # ---- the controls
    def control(self, name: str) -> bool:
        """Apply a control (see ``CONTROL_KEYS``); False on quit."""
        if name == "switch":
            self.view = "real" if self.view == "dream" else "dream"
        elif name == "controller":
            if self.controller is None and self.driver == "person":
                raise VmavcError(f"no {self.controller_file.name} in {self.ckpt_dir}: train one (stage 6) to hand it "
                             "control")
            self.driver = "controller" if self.driver == "person" else "person"
        elif name == "hotter":
            self.temperature = round(min(self.temperature + 0.1, 3.0), 2)
        elif name == "colder":
            self.temperature = round(max(self.temperature - 0.1, 0.1), 2)
        elif name == "reset":
            self.reset()
        elif name == "quit":
            return False
        return True

    def write(self, path: Path, fps: int = 15) -> Path:
        """Every frame shown so far -> a GIF or MP4."""
        import imageio.v3 as iio

        from vmavc.io import atomic_path, write_gif

        if not self.shown:
            raise VmavcError("nothing was shown: no frames to record")
        path = Path(path)
        if path.suffix not in (".gif", ".mp4"):
            raise VmavcError(f"--record must end in .gif or .mp4, got {path.name}")
        h = max(f.shape[0] for f in self.shown)
        w = max(f.shape[1] for f in self.shown)
        frames = np.stack([np.pad(f, ((0, h - f.shape[0]), (0, w - f.shape[1]), (0, 0))) for f in self.shown])
        if path.suffix == ".gif":
            return write_gif(path, frames, fps)
        with atomic_path(path) as tmp:
            try:
                iio.imwrite(tmp, frames, fps=fps, extension=".mp4")
            except Exception as e:  # imageio without its ffmpeg plugin
                raise VmavcError(f"writing {path.name} needs imageio-ffmpeg (pip install imageio-ffmpeg): {e}") from e
        return path


def use_a_real_window() -> None:
    """Undo the headless default of :mod:`vmavc.envs.pixels` where a display exists (call
    before the first frame is rendered); a driver the user chose is kept."""
    if DUMMY_SET_BY_VMAVC and (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.pop("SDL_VIDEODRIVER", None)


def run(play: DreamPlay, *, fps: int = 15, max_frames: int | None = None, record: Path | None = None) -> DreamPlay:
    """The pygame window loop (``max_frames``: stop after that many frames, for tests)."""
    import pygame

    pygame.display.init()
    pygame.font.init()
    keymap = {pygame.key.key_code(k): i for i, k in enumerate(play.keys)}
    controls = {pygame.key.key_code(k): v for k, v in CONTROL_KEYS.items()}
    h, w = play.frame.shape[:2]  # room for the wider real view (frame | VAE's view)
    screen = pygame.display.set_mode(((2 * w + 2) * play.scale, (h + 6) * play.scale + 24))
    font = pygame.font.Font(None, 18)
    clock = pygame.time.Clock()
    frames, going = 0, True
    try:
        while going:
            for ev in pygame.event.get():
                if ev.type == pygame.QUIT:
                    going = False
                elif ev.type == pygame.KEYDOWN:
                    if ev.key in keymap and play.driver == "person":
                        play.step(keymap[ev.key])
                    elif ev.key in controls:
                        going = play.control(controls[ev.key]) and going
            if going and play.driver == "controller":
                play.step(play.controller_action(), by="controller")
            img = play.show()
            screen.fill((0, 0, 0))
            screen.blit(pygame.surfarray.make_surface(img.swapaxes(0, 1)), (0, 0))
            screen.blit(font.render(play.caption(), True, (230, 230, 230)), (4, img.shape[0] + 4))
            pygame.display.flip()
            clock.tick(fps)
            frames += 1
            if max_frames is not None and frames >= max_frames:
                going = False
    finally:
        pygame.display.quit()
        pygame.font.quit()
    if record is not None:
        play.write(record, fps)
    return play
