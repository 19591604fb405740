"""Seeds: the one rule that turns a run's seed and an episode index into a reset seed."""

from __future__ import annotations

import numpy as np

from vmavc.errors import VmavcError

MAX_SEED = 2**31 - 1


def check_seed(seed: int, option: str = "--seed") -> int:
    """A clear error for a seed that is not an integer in [0, 2**31 - 1]."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) <= MAX_SEED:
        raise VmavcError(f"{option} must be an integer in [0, {MAX_SEED}], got {seed!r}")
    return int(seed)


def episode_seed(seed: int, index: int) -> int:
    """The reset seed of episode ``index`` of a run of real episodes seeded with ``seed``
    (collection, evaluation and every other real-episode loop use this rule)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])
