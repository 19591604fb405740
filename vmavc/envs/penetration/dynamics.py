"""The penetration mission's world without drawing: constants, the aircraft's kinematics
(:func:`advance`, the one copy every caller uses), the air defence's shot probabilities,
map generation, and :func:`decision_hazard` (the true shot-down probability of a held action).
"""

from __future__ import annotations

import math

import numpy as np

from vmavc.errors import VmavcError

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

OUTCOMES = (None, "success", "shot_down", "fuel_empty", "off_map")


def _wrap_deg(a: float) -> float:
    """Wrap an angle in degrees to (-180, 180]."""
    a = math.fmod(a, 360.0)
    if a <= -180.0:
        a += 360.0
    elif a > 180.0:
        a -= 360.0
    return a


def advance(x: float, y: float, heading_deg: float, action: int, wrap: bool = True) -> tuple[float, float, float]:
    """One step of the aircraft: turn by ``(1 - action) * TURN_DEG`` degrees (0: left, 1: keep,
    2: right), wrap the heading to (-180, 180], then move SPEED metres along the new heading.
    Returns the new ``(x, y, heading_deg)``.

    ``wrap=False`` leaves the heading unwrapped (it may leave (-180, 180]): the arithmetic the
    scripted policy's lookahead and :func:`decision_hazard` have always used, kept so their
    numbers stay bit for bit (cos/sin of ``h`` and ``h + 360`` can differ in the last bits).
    """
    heading_deg = heading_deg + (1 - int(action)) * TURN_DEG
    if wrap:
        heading_deg = _wrap_deg(heading_deg)
    r = math.radians(heading_deg)
    return x + SPEED * math.cos(r), y + SPEED * math.sin(r), heading_deg


def relative_bearing(x: float, y: float, heading_deg: float, px: float, py: float) -> float:
    """Bearing of the point ``(px, py)`` from the aircraft at ``(x, y)``, relative to its
    heading: degrees in (-180, 180], positive to the left (counter-clockwise)."""
    return _wrap_deg(math.degrees(math.atan2(py - y, px - x)) - heading_deg)


def ego_offset(x: float, y: float, heading_deg: float, px: float, py: float) -> tuple[float, float]:
    """The point ``(px, py)`` in the aircraft's own frame: metres ``(ahead, left)`` of it."""
    hd = math.radians(heading_deg)
    dx, dy = px - x, py - y
    return dx * math.cos(hd) + dy * math.sin(hd), -dx * math.sin(hd) + dy * math.cos(hd)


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
        x, y, heading = advance(x, y, heading, action, wrap=False)
        if math.hypot(x - tx, y - ty) > TARGET_RADIUS and 0.0 <= x <= MAP_SIZE and 0.0 <= y <= MAP_SIZE:
            survive *= 1.0 - shot_probability(x, y, before["sites"])
        if math.hypot(x - after["x"], y - after["y"]) < 1e-6:
            return 1.0 - survive
    raise VmavcError(f"decision_hazard: {repeat} steps of action {action} from ({before['x']:.1f}, {before['y']:.1f}) "
                     f"do not reach ({after['x']:.1f}, {after['y']:.1f})")


# ---- map generation ------------------------------------------------------------------------
def generate_map(rng: np.random.Generator):
    """A new map from ``rng``: ``(x, y, heading, target, sites)`` of the start state, the target
    centre and the air-defence sites ``[(x, y, r_radar, r_engage), ...]``; sites are redrawn
    until a corridor exists (:func:`_corridor_exists`)."""
    x = float(rng.uniform(*START_X))
    y = float(rng.uniform(*START_Y))
    heading = float(rng.uniform(-START_HEADING_DEG, START_HEADING_DEG))
    target = (float(rng.uniform(*TARGET_X)), float(rng.uniform(*TARGET_Y)))
    start = (x, y)
    for _ in range(MAX_MAP_TRIES):
        sites = draw_sites(rng, start, target)
        if sites is not None and _corridor_exists(start, target, sites):
            return x, y, heading, target, sites
    raise RuntimeError("could not place air-defence sites with a corridor")  # pragma: no cover


def draw_sites(rng: np.random.Generator, start, target):
    """One draw of the sites for ``start`` and ``target`` (site 0 on the line between them),
    or None when a site found no place clear of the start and the target in 100 tries."""
    n = int(rng.integers(N_SITES[0], N_SITES[1] + 1))
    tx, ty = target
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
