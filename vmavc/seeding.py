"""Seeds: the one rule that turns a run's seed and an episode index into a reset seed."""

from __future__ import annotations

import numpy as np

from vmavc.errors import VmavcError

MAX_SEED = 2**31 - 1
GENERATOR_MAX_SEED = 2**64 - 1
"""the largest seed a torch generator takes (the dream's: SB3 and the ES lab draw seeds above MAX_SEED)"""


def check_seed(seed: int, option: str = "--seed", hi: int = MAX_SEED) -> int:
    """A clear error for a seed that is not an integer in [0, hi] (a run's seed: [0, 2**31 - 1];
    a torch generator's, ``hi=GENERATOR_MAX_SEED``: [0, 2**64 - 1])."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) <= hi:
        rule = f"an integer in [0, {hi}]" if hi != GENERATOR_MAX_SEED else "a non-negative integer below 2**64"
        raise VmavcError(f"{option} must be {rule}, got {seed!r}")
    return int(seed)


def episode_seed(seed: int, index: int) -> int:
    """The reset seed of episode ``index`` of a run of real episodes seeded with ``seed``
    (collection, evaluation and every other real-episode loop use this rule)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])
