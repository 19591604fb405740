"""The penetration mission: fly an aircraft through an air-defence area to a target, from pixels.

The environment is :class:`PenetrationEnv` (gymnasium id ``vmavc/Penetration-v0``); its class
docstring is the specification. The module also holds a hand-written reference policy that
reads the true state (:func:`scripted_policy`), :func:`evaluate_reference` for the random and
scripted reference success rates, and :func:`play` for a person with a keyboard.

Run ``python -m vmavc.envs.penetration`` to fly one episode yourself (needs a display).
"""

from __future__ import annotations

import functools
import heapq
import math
import os
import sys
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from vmavc.errors import VmavcError

ENV_ID = "vmavc/Penetration-v0"
MAX_EPISODE_STEPS = 400

# ---- world -------------------------------------------------------------------------------
MAP_SIZE = 1000.0  # metres, square map, x to the east, y to the north
SPEED = 10.0  # metres per step
TURN_DEG = 15.0  # heading change of actions 0 (left) and 2 (right)
TARGET_RADIUS = 50.0

# start and target boxes: (x_low, x_high), (y_low, y_high)
START_X, START_Y = (40.0, 100.0), (150.0, 850.0)
START_HEADING_DEG = 20.0  # initial heading uniform in [-20, 20] degrees (0 = east)
TARGET_X, TARGET_Y = (860.0, 920.0), (150.0, 850.0)

# ---- fuel and reward ---------------------------------------------------------------------
FUEL_BASE = 0.004  # burned every step: 250 straight steps empty the tank
FUEL_TURN = 0.004  # extra for a turn step: a turning step burns 0.008
LAMBDA_FUEL = 0.5  # reward per unit of fuel burned (a full tank is worth 0.5)
ALPHA_DIST = 1e-3  # reward per metre of progress towards the target centre
SUCCESS_REWARD = 1.0
FAILURE_REWARD = -1.0

# ---- air defence -------------------------------------------------------------------------
N_SITES = (2, 4)  # inclusive
R_ENGAGE = (90.0, 140.0)  # engagement radius, metres, uniform
RADAR_FACTOR = (1.5, 1.8)  # r_radar = r_engage * uniform(RADAR_FACTOR)
SITE_X, SITE_Y = (250.0, 750.0), (100.0, 900.0)
BLOCKER_T = (0.35, 0.65)  # site 0 sits this far along the start -> target line ...
BLOCKER_OFFSET = 60.0  # ... within this many metres of it, so the straight route is defended
P_MAX = 0.3  # per-step shot-down probability at a site's centre
P_EXPONENT = 2.0  # p = P_MAX * (1 - d / r_engage) ** P_EXPONENT inside r_engage
START_CLEARANCE = 100.0  # engagement circles keep this far from the start ...
TARGET_CLEARANCE = 50.0  # ... and this far from the target circle's edge
CORRIDOR_MARGIN = 40.0  # a path must exist keeping this far from every engagement circle
CORRIDOR_CELL = 20.0  # grid resolution of that check
MAX_MAP_TRIES = 1000

# ---- drawing -----------------------------------------------------------------------------
COLOR_BACKGROUND = (24, 32, 48)
COLOR_RADAR = (40, 72, 112)
COLOR_ENGAGE = (200, 50, 50)
COLOR_TARGET = (60, 200, 80)
COLOR_AIRCRAFT = (255, 255, 255)
COLOR_FUEL = (240, 200, 40)
COLOR_FUEL_EMPTY = (72, 72, 72)
COLOR_OFF_MAP = (110, 110, 110)  # egocentric view only: outside the map
EGO_VIEW = 1200.0  # metres across the egocentric view
EGO_BEHIND = 0.2  # share of it behind the aircraft
EGO_PIP = 3  # pixels: side of the square marking the bearing of a target out of view
COLOR_TAPE = (0, 0, 0)  # egocentric view only: the bearing tape's strip
# aircraft triangle in metres around its position: nose ahead, two tail corners behind
AIRCRAFT_NOSE, AIRCRAFT_TAIL, AIRCRAFT_HALF_WIDTH = 70.0, 25.0, 26.0
FUEL_BAR_FRACTION = 1.0 / 32.0  # gauge height as a fraction of the frame height (>= 2 px)

OUTCOMES = (None, "success", "shot_down", "fuel_empty", "off_map")

_WE_SET_DUMMY_DRIVER = False


def _import_pygame(window: bool = False):
    """Import pygame for drawing (gymnasium's pattern: only when drawing).

    Off-screen drawing never opens a display, so ``SDL_VIDEODRIVER`` defaults to ``dummy``.
    For a window the dummy driver is removed again where this module set it and a display
    exists; on a Linux machine without ``DISPLAY``/``WAYLAND_DISPLAY`` it stays (a headless
    "window", as in tests).
    """
    global _WE_SET_DUMMY_DRIVER
    headless = sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )
    if "SDL_VIDEODRIVER" not in os.environ and (headless or not window):
        os.environ["SDL_VIDEODRIVER"] = "dummy"
        _WE_SET_DUMMY_DRIVER = True
    if window and not headless and _WE_SET_DUMMY_DRIVER:
        if os.environ.get("SDL_VIDEODRIVER") == "dummy":
            del os.environ["SDL_VIDEODRIVER"]
        _WE_SET_DUMMY_DRIVER = False
    try:
        import pygame
    except ImportError as e:  # pragma: no cover
        raise gym.error.DependencyNotInstalled(
            'pygame is not installed, run `pip install "gymnasium[classic-control]"`'
        ) from e
    return pygame


def engagement_probability(d: float, r_engage: float, p_max: float = P_MAX, k: float = P_EXPONENT) -> float:
    """Per-step shot-down probability at distance ``d`` (m) from a site with radius ``r_engage``.

    ``p = p_max * (1 - d / r_engage) ** k`` for ``d < r_engage``, else 0: ``p_max`` at the centre,
    falling to 0 at the edge (k = 2: half way in, p = p_max / 4).
    """
    if d >= r_engage:
        return 0.0
    return float(p_max * (1.0 - d / r_engage) ** k)


def shot_probability(x: float, y: float, sites) -> float:
    """Probability of being shot down this step at ``(x, y)``: sites fire independently,
    ``1 - prod_i (1 - p_i)``. ``sites`` as in ``info["sites"]``: ``(x, y, r_radar, r_engage)``."""
    survive = 1.0
    for sx, sy, _, r_e in sites:
        survive *= 1.0 - engagement_probability(math.hypot(x - sx, y - sy), r_e)
    return 1.0 - survive


def world_to_pixel(x: float, y: float, size: tuple[int, int]) -> tuple[float, float]:
    """Map position (m) -> continuous pixel coordinates ``(col, row)`` in a frame of
    ``size = (H, W)``. North is up: row 0 is y = MAP_SIZE. The pixel holding the point is
    ``(int(row), int(col))`` (clip to the frame at the far edges)."""
    h, w = size
    return x * w / MAP_SIZE, (MAP_SIZE - y) * h / MAP_SIZE


def _corridor_exists(start, target, sites) -> bool:
    """True when a grid path (8-connected, CORRIDOR_CELL m cells) joins ``start`` to the target
    circle while keeping CORRIDOR_MARGIN m clear of every engagement circle and of the map edge."""
    n = int(MAP_SIZE / CORRIDOR_CELL)
    c = (np.arange(n) + 0.5) * CORRIDOR_CELL
    gx, gy = np.meshgrid(c, c, indexing="xy")  # (n, n), row = y index
    free = (gx > CORRIDOR_MARGIN) & (gx < MAP_SIZE - CORRIDOR_MARGIN)
    free &= (gy > CORRIDOR_MARGIN) & (gy < MAP_SIZE - CORRIDOR_MARGIN)
    for sx, sy, _, r_e in sites:
        free &= np.hypot(gx - sx, gy - sy) > r_e + CORRIDOR_MARGIN
    goal = free & (np.hypot(gx - target[0], gy - target[1]) <= TARGET_RADIUS)
    reach = np.zeros_like(free)
    i, j = int(start[1] // CORRIDOR_CELL), int(start[0] // CORRIDOR_CELL)
    if not free[i, j] or not goal.any():
        return False
    reach[i, j] = True
    while True:
        grown = reach.copy()
        grown[1:, :] |= reach[:-1, :]
        grown[:-1, :] |= reach[1:, :]
        g2 = grown.copy()
        g2[:, 1:] |= grown[:, :-1]
        g2[:, :-1] |= grown[:, 1:]
        g2 &= free
        if (g2 & goal).any():
            return True
        if (g2 == reach).all():
            return False
        reach = g2


class PenetrationEnv(gym.Env):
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
        self._surfaces: dict[tuple[int, int], Any] = {}
        self.window = None
        self.clock = None

    # ---- map generation -----------------------------------------------------------------
    def _generate_map(self) -> None:
        rng = self.np_random
        self.x = float(rng.uniform(*START_X))
        self.y = float(rng.uniform(*START_Y))
        self.heading = float(rng.uniform(-START_HEADING_DEG, START_HEADING_DEG))
        self.target = (float(rng.uniform(*TARGET_X)), float(rng.uniform(*TARGET_Y)))
        start = (self.x, self.y)
        for _ in range(MAX_MAP_TRIES):
            sites = self._draw_sites(start)
            if sites is not None and _corridor_exists(start, self.target, sites):
                self.sites = sites
                return
        raise RuntimeError("could not place air-defence sites with a corridor")  # pragma: no cover

    def _draw_sites(self, start):
        rng = self.np_random
        n = int(rng.integers(N_SITES[0], N_SITES[1] + 1))
        tx, ty = self.target
        dx, dy = tx - start[0], ty - start[1]
        length = math.hypot(dx, dy)
        sites = []
        for i in range(n):
            for _ in range(100):
                r_e = float(rng.uniform(*R_ENGAGE))
                r_r = r_e * float(rng.uniform(*RADAR_FACTOR))
                if i == 0:
                    t = rng.uniform(*BLOCKER_T)
                    off = rng.uniform(-BLOCKER_OFFSET, BLOCKER_OFFSET)
                    sx = start[0] + t * dx - off * dy / length
                    sy = start[1] + t * dy + off * dx / length
                else:
                    sx, sy = rng.uniform(*SITE_X), rng.uniform(*SITE_Y)
                if (
                    math.hypot(sx - start[0], sy - start[1]) >= r_e + START_CLEARANCE
                    and math.hypot(sx - tx, sy - ty) >= r_e + TARGET_RADIUS + TARGET_CLEARANCE
                ):
                    sites.append((float(sx), float(sy), r_r, r_e))
                    break
            else:
                return None
        return sites

    # ---- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._generate_map()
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
        turn = (1 - a) * TURN_DEG  # 0 -> +15 (left, counter-clockwise), 2 -> -15
        self.heading = _wrap_deg(self.heading + turn)
        h = math.radians(self.heading)
        self.x += SPEED * math.cos(h)
        self.y += SPEED * math.sin(h)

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
        pygame = _import_pygame(window=True)
        h, w = self.render_size
        if self.window is None:
            pygame.display.init()  # display only: pygame.init() would also open audio
            pygame.display.set_caption("vmavc penetration mission")
            self.window = pygame.display.set_mode((w, h))
        if self.clock is None:
            self.clock = pygame.time.Clock()
        surf = self._draw_surface(self.render_size)
        self.window.blit(surf, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self.clock.tick(self.metadata["render_fps"])
        return None

    def close(self):
        if self.window is not None:
            pygame = _import_pygame(window=True)
            pygame.display.quit()
            pygame.quit()
            self.window = None
            self.clock = None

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

    # ---- drawing ------------------------------------------------------------------------
    def _draw_surface(self, size: tuple[int, int]):
        """Draw the frame on a cached off-screen surface of ``size = (H, W)``; return it."""
        pygame = _import_pygame()
        w = size[1]
        surf = self._surface(size, size)
        sx = w / MAP_SIZE  # pixels per metre (circles use the width's scale)
        surf.fill(COLOR_BACKGROUND)
        for x, y, r_r, _ in self.sites:
            pygame.draw.circle(surf, COLOR_RADAR, world_to_pixel(x, y, size), r_r * sx)
        for x, y, _, r_e in self.sites:
            pygame.draw.circle(surf, COLOR_ENGAGE, world_to_pixel(x, y, size), r_e * sx)
        pygame.draw.circle(surf, COLOR_TARGET, world_to_pixel(*self.target, size), TARGET_RADIUS * sx)
        self._draw_fuel(surf, size)

        h_rad = math.radians(self.heading)
        fx, fy = math.cos(h_rad), math.sin(h_rad)  # forward, map frame
        lx, ly = -fy, fx  # left
        pts_m = [
            (self.x + AIRCRAFT_NOSE * fx, self.y + AIRCRAFT_NOSE * fy),
            (self.x - AIRCRAFT_TAIL * fx + AIRCRAFT_HALF_WIDTH * lx,
             self.y - AIRCRAFT_TAIL * fy + AIRCRAFT_HALF_WIDTH * ly),
            (self.x - AIRCRAFT_TAIL * fx - AIRCRAFT_HALF_WIDTH * lx,
             self.y - AIRCRAFT_TAIL * fy - AIRCRAFT_HALF_WIDTH * ly),
        ]
        pygame.draw.polygon(surf, COLOR_AIRCRAFT, [world_to_pixel(px, py, size) for px, py in pts_m])
        return surf

    def _surface(self, key, size: tuple[int, int]):
        """The cached off-screen surface ``key`` of ``size = (H, W)``."""
        surf = self._surfaces.get(key)
        if surf is None:
            pygame = _import_pygame()
            surf = self._surfaces[key] = pygame.Surface((size[1], size[0]))
        return surf

    def _draw_fuel(self, surf, size: tuple[int, int]) -> int:
        """The fuel gauge along the top rows; returns its height in pixels."""
        h, w = size
        bar_h = max(2, round(h * FUEL_BAR_FRACTION))
        surf.fill(COLOR_FUEL_EMPTY, (0, 0, w, bar_h))
        fuel_w = round(w * min(max(self.fuel, 0.0), 1.0))
        if fuel_w > 0:
            surf.fill(COLOR_FUEL, (0, 0, fuel_w, bar_h))
        return bar_h

    @staticmethod
    def _array(surf) -> np.ndarray:
        """A surface as a new uint8 array ``(H, W, 3)``."""
        pygame = _import_pygame()
        return np.ascontiguousarray(np.transpose(pygame.surfarray.array3d(surf), (1, 0, 2)))

    def draw_egocentric(self, size: tuple[int, int], view: float = EGO_VIEW, behind: float = EGO_BEHIND,
                        tape: int = 0) -> np.ndarray:
        """The aircraft's own view as a new uint8 array ``(H, W, 3)``: a ``view`` x ``view`` m
        window that moves and turns with the aircraft, heading up, the aircraft fixed at the
        horizontal centre and ``behind`` of the height from the bottom (default: 960 m ahead,
        240 m behind, 600 m to either side; 18.75 m per pixel at 64x64). Outside the map is
        grey (COLOR_OFF_MAP); sites, target and fuel gauge as in the top-down frame. A target
        out of view is marked on the frame's edge by an EGO_PIP-pixel green square where the
        line from the aircraft to it leaves the frame (a bearing pointer, as head-up displays
        have). ``tape > 0``: a bearing tape, ``tape`` rows high under the fuel gauge: a black
        strip on which a ``tape`` x ``tape`` green square sits at the target's bearing relative
        to the heading, 360 degrees across the frame's width (centre: dead ahead; left of
        centre: to the left; the edges: behind), whether or not the target is in view
        (:meth:`tape_column`).

        Not the env's observation (that is the top-down frame of the spec); an agent's sensor
        for observation presets (``vmavc.envs.pixels``, kind ``"ego"``). Pixel of a map
        position: :meth:`ego_pixel`.
        """
        pygame = _import_pygame()
        h, w = size
        surf = self._surface(("ego", h, w), size)
        scale = w / view
        surf.fill(COLOR_OFF_MAP)
        corners = [(0.0, 0.0), (MAP_SIZE, 0.0), (MAP_SIZE, MAP_SIZE), (0.0, MAP_SIZE)]
        pygame.draw.polygon(surf, COLOR_BACKGROUND, [self.ego_pixel(x, y, size, view, behind) for x, y in corners])
        for x, y, r_r, _ in self.sites:
            pygame.draw.circle(surf, COLOR_RADAR, self.ego_pixel(x, y, size, view, behind), r_r * scale)
        for x, y, _, r_e in self.sites:
            pygame.draw.circle(surf, COLOR_ENGAGE, self.ego_pixel(x, y, size, view, behind), r_e * scale)
        tc, tr = self.ego_pixel(*self.target, size, view, behind)
        pygame.draw.circle(surf, COLOR_TARGET, (tc, tr), TARGET_RADIUS * scale)
        bar_h = self._draw_fuel(surf, size)
        if tape > 0:
            surf.fill(COLOR_TAPE, (0, bar_h, w, tape))
            c = self.tape_column(w)
            for left in {c - tape / 2.0, c - tape / 2.0 + w if c < tape / 2.0 else c - tape / 2.0 - w}:  # wraps at the edges
                surf.fill(COLOR_TARGET, pygame.Rect(round(left), bar_h, tape, tape))
            bar_h += tape
        cx, cy = w / 2.0, h * (1.0 - behind)  # the aircraft's pixel
        lo_c, hi_c, lo_r, hi_r = 0.0, w - EGO_PIP, float(bar_h), h - EGO_PIP  # pip corner range
        r_t = TARGET_RADIUS * scale
        if not (-r_t < tc < w + r_t and bar_h - r_t < tr < h + r_t):  # no part of the disc is in view
            dc, dr = tc - cx, tr - cy
            f = min(
                ((lo_c + EGO_PIP / 2 - cx) / dc if dc < 0 else (hi_c + EGO_PIP / 2 - cx) / dc) if dc else math.inf,
                ((lo_r + EGO_PIP / 2 - cy) / dr if dr < 0 else (hi_r + EGO_PIP / 2 - cy) / dr) if dr else math.inf,
            )
            pc = min(max(cx + f * dc - EGO_PIP / 2, lo_c), hi_c)
            pr = min(max(cy + f * dr - EGO_PIP / 2, lo_r), hi_r)
            surf.fill(COLOR_TARGET, pygame.Rect(round(pc), round(pr), EGO_PIP, EGO_PIP))
        pygame.draw.polygon(surf, COLOR_AIRCRAFT, [
            (cx, cy - AIRCRAFT_NOSE * scale),
            (cx - AIRCRAFT_HALF_WIDTH * scale, cy + AIRCRAFT_TAIL * scale),
            (cx + AIRCRAFT_HALF_WIDTH * scale, cy + AIRCRAFT_TAIL * scale),
        ])
        return self._array(surf)

    def tape_column(self, width: int) -> float:
        """Continuous column of the target's bearing on :meth:`draw_egocentric`'s bearing tape:
        ``width / 2`` dead ahead, less to the left, 0 or ``width`` straight behind."""
        rel = _wrap_deg(math.degrees(math.atan2(self.target[1] - self.y, self.target[0] - self.x)) - self.heading)
        return width / 2.0 - rel / 360.0 * width

    def ego_pixel(self, x: float, y: float, size: tuple[int, int], view: float = EGO_VIEW,
                  behind: float = EGO_BEHIND) -> tuple[float, float]:
        """Map position (m) -> continuous ``(col, row)`` in :meth:`draw_egocentric`'s frame."""
        h, w = size
        hd = math.radians(self.heading)
        dx, dy = x - self.x, y - self.y
        ahead = dx * math.cos(hd) + dy * math.sin(hd)
        left = -dx * math.sin(hd) + dy * math.cos(hd)
        return w / 2.0 - left * w / view, h * (1.0 - behind) - ahead * h / view

    def _draw(self, size: tuple[int, int]) -> np.ndarray:
        """The frame as a new uint8 array ``(H, W, 3)``."""
        return self._array(self._draw_surface(size))


def _wrap_deg(a: float) -> float:
    """Wrap an angle in degrees to (-180, 180]."""
    a = math.fmod(a, 360.0)
    if a <= -180.0:
        a += 360.0
    elif a > 180.0:
        a -= 360.0
    return a


# ---- registration -------------------------------------------------------------------------
def register_envs() -> None:
    """Register ``vmavc/Penetration-v0`` with gymnasium unless it is already registered."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="vmavc.envs.penetration:PenetrationEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
        )


# ---- scripted reference policy ------------------------------------------------------------
FIELD_CELL = 20.0  # metres, grid of the cost-to-go field
FIELD_DANGER = 40.0  # extra cost per metre inside an engagement circle
FIELD_MARGIN = 50.0  # danger ramps from 0 at r_engage + margin to full at r_engage
FIELD_EDGE = 40.0  # metres from the map edge where an edge penalty ramps in
LOOKAHEAD = 10  # steps simulated per candidate manoeuvre


def _cost_density(x: float, y: float, sites) -> float:
    """Cost per metre of flying through ``(x, y)`` for the scripted policy's planner."""
    c = 1.0
    for sx, sy, _, r_e in sites:
        d = math.hypot(x - sx, y - sy)
        if d < r_e + FIELD_MARGIN:
            c += FIELD_DANGER * min(1.0, (r_e + FIELD_MARGIN - d) / FIELD_MARGIN)
    edge = min(x, y, MAP_SIZE - x, MAP_SIZE - y)
    if edge < FIELD_EDGE:
        c += FIELD_DANGER * min(1.0, (FIELD_EDGE - edge) / FIELD_EDGE)
    return c


@functools.lru_cache(maxsize=16)
def _cost_to_go(target: tuple[float, float], sites: tuple) -> np.ndarray:
    """Dijkstra cost-to-go (weighted metres to the target circle) on a FIELD_CELL grid,
    ``(n, n)`` indexed ``[row = y cell, col = x cell]``."""
    n = int(MAP_SIZE / FIELD_CELL)
    centres = (np.arange(n) + 0.5) * FIELD_CELL
    dens = np.array([[_cost_density(cx, cy, sites) for cx in centres] for cy in centres])
    field = np.full((n, n), np.inf)
    heap = []
    for i in range(n):
        for j in range(n):
            if math.hypot(centres[j] - target[0], centres[i] - target[1]) <= TARGET_RADIUS - 10.0:
                field[i, j] = 0.0
                heap.append((0.0, i, j))
    heapq.heapify(heap)
    steps = [(di, dj, FIELD_CELL * math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
    while heap:
        f, i, j = heapq.heappop(heap)
        if f > field[i, j]:
            continue
        for di, dj, length in steps:
            a, b = i + di, j + dj
            if 0 <= a < n and 0 <= b < n:
                nf = f + length * 0.5 * (dens[i, j] + dens[a, b])
                if nf < field[a, b]:
                    field[a, b] = nf
                    heapq.heappush(heap, (nf, a, b))
    return field


def _field_at(field: np.ndarray, x: float, y: float) -> float:
    """Bilinear interpolation of the cost-to-go at ``(x, y)``."""
    n = field.shape[0]
    u = min(max(x / FIELD_CELL - 0.5, 0.0), n - 1.0)
    v = min(max(y / FIELD_CELL - 0.5, 0.0), n - 1.0)
    j0, i0 = min(int(u), n - 2), min(int(v), n - 2)
    fu, fv = u - j0, v - i0
    return float(
        (1 - fv) * ((1 - fu) * field[i0, j0] + fu * field[i0, j0 + 1])
        + fv * ((1 - fu) * field[i0 + 1, j0] + fu * field[i0 + 1, j0 + 1])
    )


def scripted_policy(info: dict) -> int:
    """Hand-written reference that reads the true state in ``info`` (never the pixels).

    Plans a cost-to-go field to the target once per map (Dijkstra on a 20 m grid where an
    engagement circle, plus a 50 m margin, costs up to 41x a free metre and the map edge is
    penalised), then every step simulates the manoeuvres "turn left/right for j = 1..8
    steps, then fly straight" and "straight" over 10 steps and picks the first action of
    the cheapest (path cost so far + cost-to-go at the end; leaving the map is infinite).
    """
    target = tuple(info["target"])
    sites = tuple(tuple(s) for s in info["sites"])
    field = _cost_to_go(target, sites)
    best_a, best_c = 1, math.inf
    for a, turns in [(1, 0)] + [(a, j) for a in (0, 2) for j in range(1, 9)]:
        x, y, hdg = info["x"], info["y"], info["heading"]
        cost = 0.0
        for k in range(LOOKAHEAD):
            if k < turns:
                hdg += (1 - a) * TURN_DEG
            r = math.radians(hdg)
            x += SPEED * math.cos(r)
            y += SPEED * math.sin(r)
            if not (0.0 <= x <= MAP_SIZE and 0.0 <= y <= MAP_SIZE):
                cost = math.inf
                break
            cost += SPEED * _cost_density(x, y, sites)
            if math.hypot(x - target[0], y - target[1]) <= TARGET_RADIUS:
                break
        else:
            cost += _field_at(field, x, y)
        if cost < best_c - 1e-9:
            best_a, best_c = a, cost
    return best_a


def evaluate_reference(policy: str, episodes: int = 100, seed: int = 0, action_repeat: int = 1) -> dict:
    """Run ``policy`` ("random" or "scripted") for ``episodes`` real episodes of
    ``vmavc/Penetration-v0`` with reset seeds ``seed, seed + 1, ...`` (the random policy's
    actions come from ``numpy.random.default_rng(seed)``). With ``action_repeat`` k > 1 the
    policy decides every k env steps and its action is held in between (an agent's decision
    rate; the episode still ends on the env step where it ends).

    Returns rates ``success``, ``shot_down``, ``fuel_empty``, ``off_map``, ``truncated``
    (fractions of episodes), ``mean_return``, ``mean_length`` (env steps), ``mean_decisions``
    (the policy's decisions: env steps / ``action_repeat``, rounded up; an agent's
    ``eval.json`` ``mean_length`` counts these) and ``episodes``.
    """
    if policy not in ("random", "scripted"):
        raise VmavcError(f"policy={policy!r} is unknown; use 'random' or 'scripted'")
    if episodes < 1:
        raise VmavcError(f"episodes={episodes} must be at least 1")
    if not (isinstance(action_repeat, int) and action_repeat >= 1):
        raise VmavcError(f"action_repeat={action_repeat!r} must be a positive integer")
    register_envs()
    env = gym.make(ENV_ID)
    rng = np.random.default_rng(seed)
    counts = {k: 0 for k in ("success", "shot_down", "fuel_empty", "off_map", "truncated")}
    returns, lengths = [], []
    for ep in range(episodes):
        _, info = env.reset(seed=seed + ep)
        total, length, done = 0.0, 0, False
        while not done:
            if length % action_repeat == 0:
                action = int(rng.integers(3)) if policy == "random" else scripted_policy(info)
            _, reward, terminated, truncated, info = env.step(action)
            total += reward
            length += 1
            done = terminated or truncated
        counts[info["outcome"] or "truncated"] += 1
        returns.append(total)
        lengths.append(length)
    env.close()
    out: dict[str, float] = {k: v / episodes for k, v in counts.items()}
    out.update(mean_return=float(np.mean(returns)), mean_length=float(np.mean(lengths)),
               mean_decisions=float(np.mean([-(-n // action_repeat) for n in lengths])), episodes=episodes)
    return out


# ---- a person at the keyboard ---------------------------------------------------------------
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


if __name__ == "__main__":
    play()
