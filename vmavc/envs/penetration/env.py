"""The penetration mission's gymnasium environment, :class:`PenetrationEnv` (``vmavc/Penetration-v0``);
its class docstring is the specification. Dynamics live in :mod:`.dynamics`, drawing in :mod:`.render`.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from vmavc.envs.penetration.dynamics import (
    ALPHA_DIST,
    FAILURE_REWARD,
    FUEL_BASE,
    FUEL_TURN,
    LAMBDA_FUEL,
    MAP_SIZE,
    SUCCESS_REWARD,
    TARGET_RADIUS,
    _wrap_deg,
    advance,
    generate_map,
    shot_probability,
)
from vmavc.envs.penetration.render import DrawingMixin
from vmavc.errors import VmavcError

ENV_ID = "vmavc/Penetration-v0"
MAX_EPISODE_STEPS = 400


class PenetrationEnv(DrawingMixin, gym.Env):
    """
    ## Description

    An aircraft must fly through an air-defence area to a target on a 1000 m x 1000 m map
    (continuous positions, x to the east, y to the north). It flies at a constant 10 m per
    step; the agent only chooses its heading. Two to four air-defence sites stand between the
    start and the target. Each has a radar radius (detection, drawn as a warning zone; it has
    no effect of its own in version 0) and a smaller engagement radius inside which the
    aircraft may be shot down, with a per-step probability that grows towards the site's
    centre. The agent sees only the rendered top-down frame; it must read the sites, the
    target, its own heading and its fuel from pixels. This is the "intelligent penetration"
    task of the VMAV-C paper (reward formula, +1/-1, 400-step cap); everything else is this
    project's design (``shared/reference/penetration-mission.md``).

    ## Action Space

    ``Discrete(3)``:

    | Num | Action                                   |
    |-----|------------------------------------------|
    | 0   | turn left 15 degrees (counter-clockwise) |
    | 1   | keep heading                             |
    | 2   | turn right 15 degrees (clockwise)        |

    The turn is applied, then the aircraft moves 10 m along the new heading. Full turning
    gives a circle of 24 steps, radius about 38 m.

    ## Observation Space

    ``Box(0, 255, (H, W, 3), uint8)``, ``(H, W) = obs_size`` (default 64x64): the top-down
    frame, north up, drawn with pygame on an off-screen surface directly at ``obs_size``
    (measured at 64x64 over 1,000 random poses: crisp colours, the aircraft covers 10-26
    pixels, always including the pixel of its position, and its farthest pixel points within
    9 degrees of the heading; drawing at 256x256 and smooth-scaling down blurred it to about
    6 white pixels in a smear of mixed colours, and was slower). Drawn in this order:

    | Element           | Colour (RGB)      | Geometry                                          |
    |-------------------|-------------------|---------------------------------------------------|
    | background        | (24, 32, 48)      | whole frame                                       |
    | radar circles     | (40, 72, 112)     | filled disc of radius r_radar                     |
    | engagement circles| (200, 50, 50)     | filled disc of radius r_engage                    |
    | target            | (60, 200, 80)     | filled disc of radius 50 m                        |
    | fuel gauge        | (240, 200, 40)    | top rows (1/32 of the height, >= 2 px), filled    |
    |                   | on (72, 72, 72)   | from the left over ``fuel`` of the width          |
    | aircraft          | (255, 255, 255)   | triangle: nose 70 m ahead of its position, tail   |
    |                   |                   | corners 25 m behind and 26 m to either side       |

    Sizes are drawn to scale (map metres -> pixels), so the aircraft's triangle is larger
    than life to stay visible. :func:`world_to_pixel` gives the pixel of a map position.
    The true state is never part of the observation; it is in ``info`` (below) for tests
    and plots only.

    :meth:`draw_egocentric` draws the aircraft's own heading-up view of the same state (the
    sensor of vmavc's agent views, presets ``ego4*``; default ``ego4zt``); it is not part of this
    observation and changes nothing of the env.

    ## Rewards

    Every step: ``r_t = -lambda * fuel_burned_t + alpha * (dist_{t-1} - dist_t)``, where
    ``dist`` is the distance (m) from the aircraft to the target's centre and

    - ``alpha = 1e-3`` per metre (a step straight at the target earns 0.01);
    - ``lambda = 0.5`` per unit of fuel (a tank is 1.0): a straight step costs 0.002 and a
      turning step 0.004, i.e. 20-40 % of the best progress a step can earn. The progress
      term sums to ``alpha * (dist_0 - dist_T)`` whatever the route, so fuel is the only
      term that prefers short, smooth routes; a whole tank is worth 0.5, half the terminal
      reward, so fuel matters without outweighing reaching the target or staying alive;
    - plus ``+1`` on the step that reaches the target, ``-1`` on the step that fails
      (shot down, fuel empty, off the map).

    ## Fuel

    Starts at 1.0. Each step burns ``0.004``; a turn burns ``0.004`` more (0.008 in all). A
    straight-ish route of 100-130 steps with some turns burns about half the tank
    (e.g. 115 steps with 20 turns: 0.54; the scripted reference's routes, measured over 200
    maps: 78-143 steps, 91 on average, burning 0.42 on average and 0.71 at most). The tank
    lasts 250 steps flying straight and 125 steps turning every step, so only wandering
    policies run dry, always well before the 400-step truncation (which, with these
    constants, is a backstop that cannot be reached).

    ## Air defence

    ``n ~ U{2, 3, 4}`` sites, with ``r_engage ~ U(90, 140)`` m and
    ``r_radar = r_engage * U(1.5, 1.8)``. Site 0 lies on the start-target line (35-65 % of
    the way, within 60 m of the line) so the straight route is always defended; the others
    are uniform in x in [250, 750], y in [100, 900]. Engagement circles keep 100 m from the
    start and 50 m from the target circle, and a map is redrawn until an 8-connected path on
    a 20 m grid joins the start to the target while keeping 40 m (about one turning radius)
    clear of every engagement circle and of the map edge: a flyable corridor always exists.

    Inside a site's engagement circle, at distance ``d`` from its centre, the per-step
    shot-down probability is ``p = 0.3 * (1 - d / r_engage) ** 2`` (:func:`engagement_probability`:
    0.3 at the centre, 0.075 half way in, 0 at the edge); sites fire independently,
    ``p_step = 1 - prod_i (1 - p_i)``. Each step draws exactly one ``u ~ U[0, 1)`` from
    ``self.np_random`` after moving, and the aircraft is shot down when ``u < p_step``.
    Flying straight through a site's centre survives 5-14 % of the time (8 % at 115 m);
    flying straight at the target, ignoring the sites, succeeds in about 1 episode in 6.

    ## Starting State

    Aircraft at ``x ~ U(40, 100)``, ``y ~ U(150, 850)``, heading ``U(-20, 20)`` degrees
    (0 = east, counter-clockwise positive), fuel 1.0. Target centre at ``x ~ U(860, 920)``,
    ``y ~ U(150, 850)``. All drawn from ``self.np_random``: the same seed gives the same map,
    the same shots and the same frames.

    ## Episode End

    Termination, checked in this order after the move:

    1. success: distance to the target centre <= 50 m (reward +1);
    2. off the map: x or y outside [0, 1000] (-1);
    3. shot down, as above (-1);
    4. fuel empty: the tank reached 0 (-1).

    Truncation: after 400 steps, by gymnasium's ``TimeLimit`` (``gymnasium.make`` adds it,
    ``max_episode_steps=400``); the environment itself never truncates.

    ``info`` on every reset and step carries the true state: ``x``, ``y`` (m), ``heading``
    (degrees in (-180, 180], 0 = east, counter-clockwise), ``fuel``, ``target`` (x, y),
    ``sites`` [(x, y, r_radar, r_engage), ...], ``distance`` (m, to the target centre),
    ``outcome`` (None while flying, then one of "success", "shot_down", "fuel_empty",
    "off_map").

    ## Arguments

    ```python
    import gymnasium as gym
    import vmavc  # registers vmavc/Penetration-v0
    env = gym.make("vmavc/Penetration-v0", render_mode="rgb_array", obs_size=(64, 64))
    ```

    - ``render_mode``: None, ``"rgb_array"`` (``render()`` returns a ``render_size`` frame,
      default 400x400x3 uint8) or ``"human"`` (a pygame window at ``render_fps`` = 30).
    - ``obs_size``: (H, W) of the observation, default (64, 64). A non-square size stretches
      the map to fit; circles keep the horizontal scale.
    - ``render_size``: (H, W) of ``render()``'s frame, default (400, 400).

    ## Version History

    - v0: initial version (this project).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 30}

    def __init__(
        self,
        render_mode: str | None = None,
        obs_size: tuple[int, int] = (64, 64),
        render_size: tuple[int, int] = (400, 400),
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise VmavcError(
                f"render_mode={render_mode!r} is not supported; use None, 'rgb_array' or 'human'"
            )
        for name, size in (("obs_size", obs_size), ("render_size", render_size)):
            if len(tuple(size)) != 2 or min(int(s) for s in size) < 16:
                raise VmavcError(f"{name}={size!r} must be (H, W) with both at least 16 pixels")
        self.render_mode = render_mode
        self.obs_size = (int(obs_size[0]), int(obs_size[1]))
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.action_space = spaces.Discrete(3)
        self.observation_space = spaces.Box(0, 255, (*self.obs_size, 3), dtype=np.uint8)

        self.x = self.y = self.heading = 0.0
        self.fuel = 1.0
        self.target = (0.0, 0.0)
        self.sites: list[tuple[float, float, float, float]] = []
        self.distance = 0.0
        self.outcome: str | None = None
        self._needs_reset = True
        self._init_drawing()

    # ---- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x, self.y, self.heading, self.target, self.sites = generate_map(self.np_random)
        self.fuel = 1.0
        self.distance = self._distance()
        self.outcome = None
        self._needs_reset = False
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), self._get_info()

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("PenetrationEnv.step() called before reset() or after the episode ended; call reset()")
        if not self.action_space.contains(action):
            raise VmavcError(f"action={action!r} is invalid; use 0 (left), 1 (keep) or 2 (right)")
        a = int(action)
        self.x, self.y, self.heading = advance(self.x, self.y, self.heading, a)

        burn = FUEL_BASE + (FUEL_TURN if a != 1 else 0.0)
        burned = min(burn, self.fuel)
        self.fuel -= burned
        if self.fuel <= 1e-9:
            self.fuel = 0.0

        dist_prev, self.distance = self.distance, self._distance()
        reward = -LAMBDA_FUEL * burned + ALPHA_DIST * (dist_prev - self.distance)

        u = float(self.np_random.random())  # exactly one draw per step
        if self.distance <= TARGET_RADIUS:
            self.outcome = "success"
        elif not (0.0 <= self.x <= MAP_SIZE and 0.0 <= self.y <= MAP_SIZE):
            self.outcome = "off_map"
        elif u < shot_probability(self.x, self.y, self.sites):
            self.outcome = "shot_down"
        elif self.fuel <= 0.0:
            self.outcome = "fuel_empty"
        terminated = self.outcome is not None
        if terminated:
            reward += SUCCESS_REWARD if self.outcome == "success" else FAILURE_REWARD
            self._needs_reset = True
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), float(reward), terminated, False, self._get_info()

    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                "You can specify the render_mode at initialization, "
                f'e.g. gym.make("{ENV_ID}", render_mode="rgb_array")'
            )
            return None
        if self.render_mode == "rgb_array":
            return self._draw(self.render_size)
        self._show_window()
        return None

    def close(self):
        self._close_window()

    # ---- state access -----------------------------------------------------------------
    def _set_state(
        self,
        x: float | None = None,
        y: float | None = None,
        heading: float | None = None,
        fuel: float | None = None,
        target: tuple[float, float] | None = None,
        sites: list[tuple[float, float, float, float]] | None = None,
    ) -> dict:
        """For tests only: overwrite parts of the true state after ``reset()`` (None keeps a
        field). ``heading`` in degrees, ``sites`` as ``(x, y, r_radar, r_engage)``; ``fuel`` may
        exceed 1 (the gauge is clipped). Recomputes the distance and clears the outcome, so
        the next ``step()`` measures progress from the new position. Returns the new ``info``."""
        if x is not None:
            self.x = float(x)
        if y is not None:
            self.y = float(y)
        if heading is not None:
            self.heading = _wrap_deg(float(heading))
        if fuel is not None:
            self.fuel = float(fuel)
        if target is not None:
            self.target = (float(target[0]), float(target[1]))
        if sites is not None:
            self.sites = [tuple(float(v) for v in s) for s in sites]
        self.distance = self._distance()
        self.outcome = None
        self._needs_reset = False
        return self._get_info()

    def _distance(self) -> float:
        return math.hypot(self.x - self.target[0], self.y - self.target[1])

    def _get_info(self) -> dict:
        return {
            "x": self.x,
            "y": self.y,
            "heading": self.heading,
            "fuel": self.fuel,
            "target": tuple(self.target),
            "sites": [tuple(s) for s in self.sites],
            "distance": self.distance,
            "outcome": self.outcome,
        }

    def _get_obs(self) -> np.ndarray:
        return self._draw(self.obs_size)


def register_envs() -> None:
    """Register ``vmavc/Penetration-v0`` with gymnasium unless it is already registered."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="vmavc.envs.penetration.env:PenetrationEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
        )
