"""The lab's run config: :class:`LabConfig` is the core's :class:`vmavc.config.RunConfig` with the
sections only the lab reads (``es``: the evolution strategies of the comparison's VM-C and PGPE
rows). The comparison's and the temperature sweep's tools extend it, so their ``--help`` and
saved ``config.json`` carry ``es.*`` and the pipeline's stages do not.

Resolution is the core's (:func:`vmavc.config.resolve` with ``cls=LabConfig``): an env spec's
overlay and a preset may name the lab's sections (the core's classes skip them, this one applies
them), while the command line and ``overrides`` must name sections the class defines. The lab's
part of each preset (:data:`PRESETS`) is added at the same point of resolution as the core's
(:meth:`LabConfig.presets`), and its bounds and checks run inside :func:`vmavc.config.validate`
(:meth:`LabConfig.bounds`, :meth:`LabConfig.check`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from vmavc.config import _FLOAT, _INT, RunConfig
from vmavc.errors import VmavcError


@dataclass(frozen=True, kw_only=True)
class ESConfig:
    """Evolution strategies in the dream (the comparison's VM-C and PGPE rows): the same
    controller as PPO's (``ppo.controller_width``), its parameters searched directly."""

    popsize: int = 64
    """candidates per generation (World Models: 64)"""
    rollouts: int = 4
    """dream episodes per candidate; its fitness is their mean greedy return (World Models used
    16; 4 keeps a CartPole generation near one second on one core)"""
    generations: int = 100
    """generations of the search (at most, where ``dream_steps`` ends it first)"""
    dream_steps: int = 0
    """stop the search at the end of the generation that brings its dream steps (centre checks
    included) to this many (0: ``generations`` alone): a budget in the dream's own unit, as
    PPO's ``total_steps``, where failing candidates' episodes are short"""
    sigma0: float = 0.1
    """initial search standard deviation around the zero controller"""
    eval_every: int = 10
    """score the search distribution's centre every this many generations (and at the end);
    the best-scored centre is the controller kept"""
    eval_rollouts: int = 256
    """dream episodes of each centre check"""
    cma_diagonal: bool = False
    """CMA-ES: adapt a diagonal covariance (sep-CMA-ES, Ros & Hansen 2008; pycma's
    ``CMA_diagonal``) instead of the full one, whose cost grows with the square of the dimension
    (a 20,739-parameter controller: 3.4 GB and about 30 s of pycma per generation on one core,
    against 0.1 s diagonal)"""
    pgpe_sampling: Literal["symmetric", "plain"] = "symmetric"
    """PGPE: pairs mu +- eps (symmetric) or single samples mu + eps (plain)"""
    pgpe_baseline: Literal["vector", "scalar", "none"] = "vector"
    """PGPE: the optimal vector baseline (one per dimension), the optimal scalar one, or none"""
    lr_mu: float = 0.02
    """PGPE: Adam learning rate of the mean"""
    lr_sigma: float = 0.01
    """PGPE: Adam learning rate of the standard deviations"""
    sigma_min: float = 1e-3
    """PGPE: floor of every standard deviation"""


PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "default": {},
    "smoke": {"es": {"popsize": 8, "rollouts": 2, "generations": 3, "eval_every": 2, "eval_rollouts": 8}},
}
"""the lab's part of each of the core's presets (:data:`vmavc.config.PRESETS`)"""

BOUNDS: dict[str, dict[str, tuple]] = {
    # name: (kind, low, high, low inclusive, high inclusive), as the core's
    "es": {"popsize": (_INT, 2, 2**16, True, True), "rollouts": (_INT, 1, 2**16, True, True),
           "generations": (_INT, 1, 10**7, True, True), "dream_steps": (_INT, 0, 10**13, True, True),
           "sigma0": (_FLOAT, 0, 100, False, True),
           "eval_every": (_INT, 1, 10**7, True, True), "eval_rollouts": (_INT, 1, 2**20, True, True),
           "lr_mu": (_FLOAT, 0, 10, False, True), "lr_sigma": (_FLOAT, 0, 10, True, True),
           "sigma_min": (_FLOAT, 0, 100, False, True)},
}


@dataclass(frozen=True, kw_only=True)
class LabConfig(RunConfig):
    """A run config with the lab's sections (importable where Ray runs a comparison's task)."""

    es: ESConfig = field(default_factory=ESConfig)

    @classmethod
    def presets(cls) -> dict[str, dict[str, dict[str, Any]]]:
        """The core's presets, each with the lab's part of it."""
        core = super().presets()
        if set(PRESETS) - set(core):
            raise VmavcError(f"the lab's presets {sorted(set(PRESETS) - set(core))} are not the core's")
        return {name: {**sections, **PRESETS.get(name, {})} for name, sections in core.items()}

    @classmethod
    def bounds(cls) -> dict[str, dict[str, tuple]]:
        return {**super().bounds(), **BOUNDS}

    def check(self) -> None:
        super().check()
        es = self.es
        if es.pgpe_sampling == "symmetric" and es.popsize % 2:
            raise VmavcError(f"--es.pgpe-sampling symmetric samples pairs: --es.popsize must be even, got {es.popsize}")
        if es.popsize * es.rollouts > 2**20:
            raise VmavcError(f"--es.popsize x --es.rollouts is {es.popsize * es.rollouts} dream environments; "
                             f"at most {2**20}")
