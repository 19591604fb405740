"""The comparison's methods, a registry by name: each row of the table one class, registered with
``@register("name")``. A method carries its label, the file its training writes (asked of the
run, :class:`vmavc.run.Run`), how it trains, how it is evaluated, whether it is model-free and
the real env steps that the cost table counts behind it. The registry's order is the table's;
a new method is one class and its decorator::

    @register("vmc_cma")
    class CMAES(ESRow):
        label = "CMA-ES in the dream (World Models' VM-C)"
        strategy, variant, default = "cma", "cma", True

:mod:`vmavc.lab.compare` trains and evaluates the rows through :func:`get` and derives its
``METHODS`` (the labels, in order), ``DEFAULT_METHODS`` and ``MODEL_FREE`` from :data:`REGISTRY`.
"""

from __future__ import annotations

import abc
import dataclasses
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Callable, TypeVar

from vmavc.errors import VmavcError

if TYPE_CHECKING:
    from vmavc.lab.config import LabConfig
    from vmavc.run import Run

REGISTRY: dict[str, "Method"] = {}
"""every registered method by name, in registration order (the table's order of rows)"""

M = TypeVar("M", bound=type)


def register(name: str) -> Callable[[M], M]:
    """Class decorator: the method ``name``, one instance of the class, joins :data:`REGISTRY`."""

    def deco(cls: M) -> M:
        if name in REGISTRY:
            raise VmavcError(f"method {name!r} is registered twice")
        method = cls()
        method.name = name
        REGISTRY[name] = method
        return cls

    return deco


def get(name: str) -> "Method":
    """The method registered as ``name``; a clear error for any other name."""
    if name not in REGISTRY:
        raise VmavcError(f"unknown method {name!r}; choose from: {', '.join(REGISTRY)}")
    return REGISTRY[name]


def is_model_free(name: str) -> bool:
    """Whether ``name`` is a registered model-free row (its controller does not depend on a world model)."""
    return name in REGISTRY and REGISTRY[name].model_free


class Labels(Mapping):
    """The registry as ``{name: label}``, in its order (the comparison's ``METHODS``): a live
    view, so that a method registered later is in it too."""

    def __getitem__(self, name: str) -> str:
        return REGISTRY[name].label

    def __iter__(self) -> Iterator[str]:
        return iter(REGISTRY)

    def __len__(self) -> int:
        return len(REGISTRY)

    def __repr__(self) -> str:
        return repr(dict(self))


class Method(abc.ABC):
    """One row of the comparison. Subclasses set the attributes and override what differs."""

    name: str = ""
    """the method's name (set by :func:`register`)"""
    label: str = ""
    """its row's label in the tables"""
    default: bool = False
    """one of the comparison's rows by default (``tools/compare.py --methods``)"""
    model_free: bool = False
    """it learns without the world model (the real data fix only its budget): its cells carry
    over to a comparison on other world models"""
    critic: str | None = None
    """a PPO row in the dream: its critic (``avf``, ``mlp``), for Fig. 7's curves"""
    pgpe: bool = False
    """a PGPE row: the comparison measures PGPE's gradient variance where it is trained"""

    def artefact(self, run: "Run") -> Path | None:
        """The file its training writes (its controller or policy), whose hash identifies what
        was evaluated; None: nothing is trained."""
        return None

    def check(self, env: str) -> None:  # noqa: B027 - a hook: most methods run on every env
        """A clear error where the method cannot run on ``env``."""

    def train(self, cfg: "LabConfig", *, progress: bool = True) -> dict:
        """Train its controller in (or for) the run (skipped when complete); its training metrics."""
        raise VmavcError(f"{self.name} has no controller to train")

    @abc.abstractmethod
    def evaluate(self, cfg: "LabConfig", obs: str, *, progress: bool = True) -> dict:
        """Its summary on the run's evaluation episodes (``eval.split``; ``obs``: the data's
        observation preset): the real return (and the env's outcome rates) per episode. Every
        method defines it: a class without it cannot be registered (instantiated)."""

    def real_env_steps(self, train: dict, world: int | None) -> int | None:
        """The real env steps behind one seed's cell in the cost table (``train``: the cell's
        training record; ``world``: the real env steps of that seed's world model)."""
        return world


# ---- controllers trained in the run's dream --------------------------------------------------------
class DreamController(Method):
    """A controller of the run's world model, evaluated by :class:`vmavc.agents.agent.Agent`."""

    def policy(self, cfg: "LabConfig"):
        """What the agent acts with: a controller checkpoint, or an object with ``act(z, h, greedy)``."""
        return self.artefact(cfg.run)

    def evaluate(self, cfg: "LabConfig", obs: str, *, progress: bool = True) -> dict:
        from vmavc.agents.agent import Agent
        from vmavc.agents.evaluate import evaluate_real, returns_summary
        from vmavc.config import eval_base_seed
        from vmavc.envs.registry import get_spec

        agent = Agent(cfg.run.ckpt, batch=10, env=cfg.env, controller=self.policy(cfg))
        real = evaluate_real(agent, cfg.eval.episodes, seed=eval_base_seed(cfg), progress=progress, workers=cfg.eval.workers)
        return returns_summary(get_spec(cfg.env), real["returns"], real["lengths"], real["infos"])


def _common(cfg: "LabConfig", progress: bool) -> dict:
    return dict(seed=cfg.seed, env=cfg.env, progress=progress, threads=cfg.threads, device=cfg.device)


@register("vmavc")
class VMAVC(DreamController):
    """PPO in the dream with the AVF critic: the pipeline's own controller (stage 6), already trained."""

    label = "PPO in the dream, AVF critic (VMAV-C)"
    default, critic = True, "avf"

    def artefact(self, run: "Run") -> Path:
        return run.controller()

    def train(self, cfg: "LabConfig", *, progress: bool = True) -> dict:
        from vmavc.checkpoint import load_checkpoint

        path = self.artefact(cfg.run)
        if not path.exists():
            raise VmavcError(f"no {path.name} in {path.parent}: run the pipeline for seed {cfg.seed} first")
        return {"skipped": True, **load_checkpoint(path)["metrics"]}


@register("vmavc_mlp")
class VMAVCMLP(DreamController):
    """PPO in the dream with a plain MLP critic on [z, h] (the paper's ablation)."""

    label = "PPO in the dream, MLP critic"
    default, critic = True, "mlp"

    def artefact(self, run: "Run") -> Path:
        return run.controller("mlp")

    def train(self, cfg: "LabConfig", *, progress: bool = True) -> dict:
        from vmavc.agents.ppo import train_controller

        ppo = dataclasses.replace(cfg.ppo, critic="mlp")
        return train_controller(cfg.run.ckpt, ppo, cfg.dream, window=cfg.avf.window, total_steps=ppo.total_steps,
                                controllers=ppo.final_controllers, out_name=self.artefact(cfg.run).name,
                                **_common(cfg, progress))


class ESRow(DreamController):
    """An evolution strategy on the same controller's parameters (:func:`vmavc.lab.es.train_es`)."""

    strategy: str = "cma"
    """``cma`` or ``pgpe``"""
    variant: str = "cma"
    """its controller's variant name (``controller_<variant>.pt``)"""
    baseline: str | None = None
    """PGPE's baseline, replacing ``es.pgpe_baseline`` (None: the run's)"""

    def artefact(self, run: "Run") -> Path:
        return run.controller(self.variant)

    def train(self, cfg: "LabConfig", *, progress: bool = True) -> dict:
        from vmavc.lab.es import train_es

        es = cfg.es if self.baseline is None else dataclasses.replace(cfg.es, pgpe_baseline=self.baseline)
        return train_es(cfg.run.ckpt, self.strategy, es, cfg.dream, width=cfg.ppo.controller_width,
                        out=self.artefact(cfg.run), **_common(cfg, progress))


@register("vmc_cma")
class CMAES(ESRow):
    """World Models' VM-C: CMA-ES on the controller's parameters."""

    label = "CMA-ES in the dream (World Models' VM-C)"
    strategy, variant, default = "cma", "cma", True


@register("pgpe_vob")
class PGPEVector(ESRow):
    """PGPE with the optimal vector baseline."""

    label = "PGPE, optimal vector baseline"
    strategy, variant, baseline, default, pgpe = "pgpe", "pgpe", "vector", True, True


@register("pgpe_ob")
class PGPEScalar(ESRow):
    """PGPE with the optimal scalar baseline."""

    label = "PGPE, optimal scalar baseline"
    strategy, variant, baseline, pgpe = "pgpe", "pgpe_ob", "scalar", True


def exact_budget(cfg: "LabConfig") -> bool:
    """Whether the run's rounds use exactly its budget in steps (``--data.steps`` with
    ``--rounds.steps``: the last round ends at the budget, or less than one action repeat under
    it), so that the budget alone, without the world model's data, gives the real env steps a
    model-free row is trained on."""
    return cfg.rounds.rounds > 0 and cfg.data.steps is not None and cfg.rounds.steps is not None


def world_data(cfg: "LabConfig") -> tuple[int, str]:
    """The real env steps and the observation preset of the run's world model data: a model-free
    row's budget and frames. The run's episode file where the pipeline finished (its real
    evaluation), or where it has no rounds (the first collection is the whole of its data); else,
    where the rounds use exactly a budget in steps (:func:`exact_budget`), that budget and the
    config's preset, so such a row needs no world model; else an error."""
    from vmavc.data.store import EpisodeStore
    from vmavc.envs import get_spec

    run = cfg.run
    if run.episodes.exists() and (run.eval_json().exists() or cfg.rounds.rounds == 0):
        with EpisodeStore(run.episodes) as store:
            return store.n_env_steps or store.n_steps, str(store.attrs["obs_preset"])
    if exact_budget(cfg):
        return int(cfg.data.steps), get_spec(cfg.env).preset(cfg.data.obs, cfg.data.size).name
    raise VmavcError(f"{run.root}: the world model's real data are not complete (no finished pipeline), and its "
                     "rounds do not use exactly a budget in steps (--data.steps with --rounds.steps): the real env "
                     "steps a model-free row should train on are not known yet; run the pipeline first")


# ---- model-free SB3 agents from the same pixels ------------------------------------------------------
class PixelAgent(Method):
    """Model-free SB3 from the same pixels (:mod:`vmavc.lab.model_free`), trained on ``times`` x
    the real env steps the world model was trained on (the run's real data)."""

    algo: str = "ppo"
    times: int = 1
    model_free = True

    def artefact(self, run: "Run") -> Path:
        return run.agent_file(self.name)

    def train(self, cfg: "LabConfig", *, progress: bool = True) -> dict:
        from vmavc.lab import model_free
        from vmavc.train.common import setup_torch

        dev = setup_torch(cfg.threads, cfg.device, cfg.seed)
        steps, obs = world_data(cfg)
        return model_free.train(self.algo, cfg.env, obs, self.times * steps, self.artefact(cfg.run), seed=cfg.seed,
                                device=str(dev), progress=progress)

    def evaluate(self, cfg: "LabConfig", obs: str, *, progress: bool = True) -> dict:
        from vmavc.config import eval_base_seed
        from vmavc.lab import model_free

        return model_free.evaluate(self.algo, self.artefact(cfg.run), cfg.env, obs, cfg.eval.episodes, eval_base_seed(cfg))

    def real_env_steps(self, train: dict, world: int | None) -> int | None:
        return train.get("real_env_steps")  # its own


@register("sb3_ppo")
class SB3PPO(PixelAgent):
    label = "SB3 PPO from pixels, same real steps"
    algo, times, default = "ppo", 1, True


@register("sb3_dqn")
class SB3DQN(PixelAgent):
    label = "SB3 DQN from pixels, same real steps"
    algo, times, default = "dqn", 1, True


@register("sb3_ppo_10x")
class SB3PPO10x(PixelAgent):
    label = "SB3 PPO from pixels, 10x the real steps"
    algo, times = "ppo", 10


@register("sb3_dqn_10x")
class SB3DQN10x(PixelAgent):
    label = "SB3 DQN from pixels, 10x the real steps"
    algo, times = "dqn", 10


# ---- DreamerV3 (sheeprl) from the same pixels ---------------------------------------------------------
def _threads(cfg: "LabConfig") -> int:
    import os

    return cfg.threads if cfg.threads > 0 else (os.cpu_count() or 1)  # 0: one per core


# ---- SB3 in the dream ------------------------------------------------------------------------------
@register("sb3_dream")
class SB3Dream(DreamController):
    """SB3 PPO (``MlpPolicy`` on [z, h]) in the same dream, as many dream steps as ours
    (:func:`vmavc.envs.sb3.dream_sb3`), evaluated through the same agent loop."""

    label = "SB3 PPO in the dream, MLP on [z, h]"

    def artefact(self, run: "Run") -> Path:
        return run.agent_file("sb3_dream_ppo")

    def train(self, cfg: "LabConfig", *, progress: bool = True) -> dict:
        return train_sb3_in_dream(cfg, self.artefact(cfg.run), progress=progress)

    def policy(self, cfg: "LabConfig"):
        from stable_baselines3 import PPO

        from vmavc.envs.sb3 import SB3Controller

        return SB3Controller(PPO.load(self.artefact(cfg.run), device="cpu"))


def train_sb3_in_dream(cfg: "LabConfig", out: Path, *, progress: bool = True) -> dict:
    """SB3 PPO with its ``MlpPolicy`` trained in the run's dream through the SB3 adapter, for
    ``ppo.total_steps`` dream steps at our PPO's discount and entropy bonus -> ``out`` (+ ``.json``);
    skipped when complete for the same settings and M."""
    from stable_baselines3 import PPO

    from vmavc.envs.sb3 import dream_sb3
    from vmavc.io import file_sha256
    from vmavc.lab.model_free import save_model, silence, trained
    from vmavc.train.common import setup_torch

    kwargs = dict(n_steps=256, batch_size=1024, n_epochs=4, learning_rate=3e-4, gamma=cfg.ppo.gamma,
                  ent_coef=cfg.ppo.ent_coef)
    identity = {"mdnrnn_sha256": file_sha256(cfg.run.mdnrnn), "num_envs": 64, "kwargs": kwargs,
                "steps": cfg.ppo.total_steps, "seed": cfg.seed, "temperature": cfg.dream.temperature}
    if (done := trained(out, identity)) is not None:
        return {"skipped": True, **done}
    dev = setup_torch(cfg.threads, cfg.device, cfg.seed)
    env = dream_sb3(cfg.run.ckpt, num_envs=64, seed=cfg.seed, temperature=cfg.dream.temperature, device=str(dev))
    model = silence(PPO("MlpPolicy", env, seed=cfg.seed, device=str(dev), verbose=0, **kwargs))
    t0 = time.perf_counter()
    model.learn(cfg.ppo.total_steps)
    seconds = time.perf_counter() - t0
    return {"skipped": False, **save_model(model, out, {"identity": identity, "dream_steps": int(model.num_timesteps),
                                                        "seconds": seconds})}


# ---- the floor and the ceiling ---------------------------------------------------------------------
class Reference(Method):
    """One of the env's reference policies at the agent's decision rate
    (:func:`vmavc.agents.evaluate.evaluate_policy`): nothing trained, no real steps spent."""

    model_free = True

    def evaluate(self, cfg: "LabConfig", obs: str, *, progress: bool = True) -> dict:
        from vmavc.agents.evaluate import evaluate_policy
        from vmavc.config import eval_base_seed

        r = evaluate_policy(cfg.env, obs, self.name, cfg.eval.episodes, eval_base_seed(cfg))
        r.pop("outcomes", None)
        return r

    def real_env_steps(self, train: dict, world: int | None) -> int | None:
        return 0


@register("random")
class Random(Reference):
    """Uniform random actions (the floor)."""

    label = "random actions (floor)"
    default = True


@register("scripted")
class Scripted(Reference):
    """The env's scripted reference, where it has one (the ceiling)."""

    label = "the env's scripted reference (ceiling)"

    def check(self, env: str) -> None:
        from vmavc.envs.registry import get_spec

        if self.name not in get_spec(env).references:
            raise VmavcError(f"{env} has no scripted reference: drop '{self.name}' from --methods")


# ---- rows added after the tables were committed (at the end, so that the committed rows keep their order and colours)
@register("sb3_ddqn")
class SB3DDQN(PixelAgent):
    """Double DQN (:func:`vmavc.lab.model_free.double_q_target`): the DQN row's settings, pixels,
    budget and episodes; only its TD target differs."""

    label = "SB3 Double DQN from pixels, same real steps"
    algo, times = "ddqn", 1


@register("dreamerv3")
class DreamerV3(Method):
    """sheeprl's DreamerV3-XS (:mod:`vmavc.lab.dreamer`, in its own venv: ``make venv-dreamer``) on
    the same frames, action repeat and real env steps as the run's world model, its greedy policy
    evaluated on the same episodes through the real-env loop. Resumes from sheeprl's checkpoints."""

    label = "DreamerV3-XS (sheeprl) from pixels, same real steps"
    model_free = True  # it learns its own world model: the run's real data fix only its budget
    size = "XS"

    @property
    def replay_ratio(self) -> float:
        from vmavc.lab import dreamer

        return dreamer.REPLAY_RATIO

    def artefact(self, run: "Run") -> Path:
        return run.agent_file(self.name)

    def check(self, env: str) -> None:
        from vmavc.lab import dreamer

        dreamer.python()  # error: the dreamerv3 row needs sheeprl: make venv-dreamer

    def train(self, cfg: "LabConfig", *, progress: bool = True) -> dict:
        from vmavc.lab import dreamer

        steps, obs = world_data(cfg)
        return dreamer.train(cfg.env, obs, steps, self.artefact(cfg.run), dreamer.folder(cfg.run), seed=cfg.seed,
                             threads=_threads(cfg), size=self.size, replay_ratio=self.replay_ratio)

    def evaluate(self, cfg: "LabConfig", obs: str, *, progress: bool = True) -> dict:
        from vmavc.config import eval_base_seed
        from vmavc.lab import dreamer

        return dreamer.evaluate(self.artefact(cfg.run), cfg.env, obs, cfg.eval.episodes, eval_base_seed(cfg),
                                threads=_threads(cfg))

    def real_env_steps(self, train: dict, world: int | None) -> int | None:
        return train.get("real_env_steps")  # its own
