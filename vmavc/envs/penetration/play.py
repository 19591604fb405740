"""Fly the penetration mission yourself: :func:`play` opens a pygame window and reads the
arrow keys (``python -m vmavc.envs.penetration``; needs a display).
"""

from __future__ import annotations

import os
import sys

import gymnasium as gym

from vmavc.envs.penetration.env import MAX_EPISODE_STEPS, PenetrationEnv
from vmavc.envs.penetration.render import _import_pygame


def play(seed: int = 0) -> str | None:
    """Fly one episode yourself in a window: left/right arrow keys turn, no key keeps the
    heading; closing the window ends it. Prints and returns the outcome."""
    has_display = not sys.platform.startswith("linux") or bool(
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )
    if has_display and os.environ.get("SDL_VIDEODRIVER") == "dummy":
        del os.environ["SDL_VIDEODRIVER"]  # headless modules (vmavc.envs.pixels) set it on import
    env = gym.wrappers.TimeLimit(PenetrationEnv(render_mode="human"), MAX_EPISODE_STEPS)
    pygame = _import_pygame(window=True)
    _, info = env.reset(seed=seed)
    total, steps, done = 0.0, 0, False
    while not done:
        quit_now = any(event.type == pygame.QUIT for event in pygame.event.get())
        if quit_now:
            break
        keys = pygame.key.get_pressed()
        action = 0 if keys[pygame.K_LEFT] else 2 if keys[pygame.K_RIGHT] else 1
        _, reward, terminated, truncated, info = env.step(action)
        total += reward
        steps += 1
        done = terminated or truncated
    outcome = info["outcome"] or ("truncated" if done else "quit")
    print(f"outcome: {outcome}  steps: {steps}  return: {total:+.3f}  fuel left: {info['fuel']:.2f}")
    env.close()
    return outcome
