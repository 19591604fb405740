"""The penetration mission: fly an aircraft through an air-defence area to a target, from pixels.

The environment is :class:`PenetrationEnv` (gymnasium id ``vmavc/Penetration-v0``); its class
docstring is the specification. Modules by concern:

- :mod:`.dynamics`: constants, kinematics (:func:`advance`), shot probabilities, map generation,
  :func:`decision_hazard`;
- :mod:`.env`: :class:`PenetrationEnv`, its registration;
- :mod:`.render`: drawing (top-down frame, egocentric view, window);
- :mod:`.reference`: the hand-written :func:`scripted_policy` (reads the true state);
- :mod:`.play`: :func:`play` for a person with a keyboard (``python -m vmavc.envs.penetration``);
- :mod:`.plots`: :func:`routes_figure`.
"""

from __future__ import annotations

from vmavc.envs.penetration.dynamics import (
    MAP_SIZE,
    OUTCOMES,
    SPEED,
    TARGET_RADIUS,
    TURN_DEG,
    advance,
    decision_hazard,
    engagement_probability,
    shot_probability,
)
from vmavc.envs.penetration.env import ENV_ID, MAX_EPISODE_STEPS, PenetrationEnv, register_envs
from vmavc.envs.penetration.play import play
from vmavc.envs.penetration.plots import routes_figure
from vmavc.envs.penetration.reference import scripted_policy
from vmavc.envs.penetration.render import (
    COLOR_AIRCRAFT,
    COLOR_BACKGROUND,
    COLOR_ENGAGE,
    COLOR_FUEL,
    COLOR_FUEL_EMPTY,
    COLOR_OFF_MAP,
    COLOR_RADAR,
    COLOR_TAPE,
    COLOR_TARGET,
    world_to_pixel,
)

__all__ = [
    "COLOR_AIRCRAFT",
    "COLOR_BACKGROUND",
    "COLOR_ENGAGE",
    "COLOR_FUEL",
    "COLOR_FUEL_EMPTY",
    "COLOR_OFF_MAP",
    "COLOR_RADAR",
    "COLOR_TAPE",
    "COLOR_TARGET",
    "ENV_ID",
    "MAP_SIZE",
    "MAX_EPISODE_STEPS",
    "OUTCOMES",
    "PenetrationEnv",
    "SPEED",
    "TARGET_RADIUS",
    "TURN_DEG",
    "advance",
    "decision_hazard",
    "engagement_probability",
    "play",
    "register_envs",
    "routes_figure",
    "scripted_policy",
    "shot_probability",
    "world_to_pixel",
]
