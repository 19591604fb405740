"""One resolved config per run: typed, nested, keyword-only settings for every component.

Resolution, in one place (:func:`resolve`): the defaults below, then the env's overlay (its
spec's ``config``, e.g. the penetration mission's world-model sizes), then the env's recipe of
the named preset (its spec's ``recipes``: ``default``, the sample-efficient recipe; ``paper``,
the paper's budgets, which is the env's overlay alone), then the preset's own part (``smoke``:
tiny settings that run in seconds), then the caller's overrides (the command line). Every
field is settable from the command line the same way, ``--section.field`` (``--vae.epochs 3``,
``--ppo.critic mlp``); ``--print-config`` shows the resolved config, and each stage writes it
to ``checkpoints/<env>/config.json``. Stages read it and never change it.

A subclass may add sections of its own (the lab's :class:`vmavc.lab.config.LabConfig`: ``es``)
with its part of each preset, its bounds and its checks (:meth:`RunConfig.presets`,
:meth:`RunConfig.bounds`, :meth:`RunConfig.check`). The env's overlay and a preset may name such
a section: a class that does not define it skips it; the command line and ``overrides`` may name
only the class's own sections.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from vmavc.envs.registry import get_spec
from vmavc.errors import VmavcError
from vmavc.run import Run
from vmavc.seeding import check_seed


@dataclass(frozen=True, kw_only=True)
class DataConfig:
    episodes: int | None = 1000
    """real episodes to collect (the data budget in episodes; or give --data.steps)"""
    steps: int | None = None
    """real env steps to collect (the data budget in steps, counted below any action repeat;
    with rounds, an upper bound on the file's env steps, rounds included)"""
    test_fraction: float = 0.2
    """share of episodes held out (the paper's train/test split, by episode)"""
    policy: str = "random"
    """collecting policy: random, sticky:K (random actions each held for a random number of
    steps, K on average: exploration that travels), scripted, mix:P (the env's reference with probability P per
    episode, else random) or controller:CHECKPOINT_DIR[:EPSILON]"""
    obs: str = ""
    """observation preset (the env's default when empty)"""
    size: tuple[int, int] | None = None
    """override the preset's observation size, H W"""
    workers: int = 2
    """collector worker processes (one per core is the sweet spot)"""


@dataclass(frozen=True, kw_only=True)
class VAEConfig:
    z_dim: int = 32
    """latent size"""
    channels: tuple[int, ...] = (16, 32, 64, 128)
    """conv channels, one stride-2 layer each (fewer if the frame is small)"""
    epochs: int = 5
    """passes over the training frames"""
    batch_size: int = 64
    """frames per gradient step"""
    lr: float = 1e-3
    """RMSProp learning rate"""
    kl_tolerance: float = 0.5
    """free bits: the KL term is floored at kl_tolerance * z_dim nats (0 = off)"""
    colour_weight: float = 0.0
    """weight each pixel's error by (frequency of its colour) ** -colour_weight, so small rare
    objects count (0 = the paper's plain sum)"""
    max_frames_per_epoch: int | None = None
    """cap on training frames per epoch (None = all)"""
    round_epochs: int = 0
    """epochs of an iterative round's fine-tuning of V on the grown file, going on from the
    previous round's weights and optimizer state (0: V is trained once, on the first
    collection, and sees no round's frames)"""
    val_frames: int = 4096
    """test-split frames used for validation each epoch"""
    buffer_frames: int = 65536
    """shuffle buffer: bounded memory for files larger than RAM"""
    precision: Literal["auto", "fp32", "bf16"] = "fp32"
    """``bf16``: mixed precision (the convolutions in bfloat16 under ``torch.autocast``; the
    weights, the last layer and the loss in float32); ``auto``: bf16 where the device multiplies
    bfloat16 natively (CUDA GPUs with bf16, CPUs with AMX). fp32 by default: on CartPole, bf16
    trained 1.25x faster but left a 47% higher held-out pixel error after 5 epochs"""


@dataclass(frozen=True, kw_only=True)
class MDNConfig:
    hidden: int = 256
    """LSTM hidden size"""
    n_gaussians: int = 5
    """mixture components"""
    done_members: int = 1
    """done heads on the shared LSTM: K > 1 adds K - 1 heads, each trained on its own bootstrap of
    the sequences (Poisson(1) weights), whose disagreement marks where the data is thin (the
    dream's --dream.pessimism reads them)"""
    seq_len: int = 32
    """steps per training window (the paper's mini-sequences)"""
    epochs: int = 40
    """passes over the training windows (a first training)"""
    round_epochs: int = 20
    """epochs of an iterative round's fine-tuning of the previous round's model"""
    batch_size: int = 64
    """windows per gradient step"""
    lr: float = 1e-3
    """Adam learning rate (the paper's CartPole 4.77e-5 barely learns in 40 epochs here)"""
    beta_gmm: float = 1.0
    """beta1: weight of the mixture NLL"""
    beta_done: float = 1.0
    """beta2: weight of the done BCE"""
    beta_reward: float = 1.0
    """weight of the reward MSE (models that predict reward)"""
    done_pos_weight: float = 10.0
    """weight of the rare done=1 class in the BCE"""
    danger_weight: float = 1.0
    """weight in the done BCE of the steps that end where a failure is at stake (the env's spec's
    ``danger``: the penetration mission's engagement circles), both classes; 1 = every step alike"""
    grad_clip: float = 1.0
    """gradient-norm clip"""
    predict_reward: bool = False
    """a reward head (envs whose reward varies); else the env's constant reward is paid"""
    reward: str = "env"
    """the reward M learns and the dream pays: ``env`` (the env's own) or one of the env's
    shaped rewards (its spec's ``shaped_rewards``, e.g. MountainCar's ``shaped``); evaluation in
    the real env always reports the env's own return"""
    terminal_reward: bool = False
    """a second reward head for episode-ending steps (rewards paid at the end)"""
    head_hidden: int = 0
    """width of an MLP for the done and reward heads (0 = linear heads)"""
    heads_see_next: bool = False
    """the done and reward heads read z_{t+1} as well as h_t"""
    max_batches_per_epoch: int | None = None
    """cap on gradient steps per epoch (None = all windows)"""
    precision: Literal["auto", "fp32", "bf16"] = "auto"
    """``bf16``: the LSTM in bfloat16 under ``torch.autocast`` (the heads, the loss and the
    weights in float32); ``fp32``; ``auto``: bf16 where the device multiplies bfloat16 natively
    (CUDA GPUs with bf16, CPUs with AMX), else fp32 (on CartPole: 1.7x faster, the same
    held-out NLL)"""


@dataclass(frozen=True, kw_only=True)
class AVFConfig:
    window: int = 16
    """hidden states the AVF attends over (pre-training and PPO's critic)"""
    n_step: int = 5
    """n of the n-step returns of pre-training"""
    epochs: int = 10
    """passes over the training windows"""
    min_steps: int = 0
    """a floor of gradient steps: more passes than ``epochs`` where the windows are too few to
    give this many (0 = ``epochs`` only; a small file gives few steps an epoch: 15,000 Acrobot
    steps tile into ~7 batches)"""
    batch_size: int = 64
    """windows per gradient step"""
    lr: float = 1e-3
    """Adam learning rate"""
    max_batches_per_epoch: int | None = None
    """cap on gradient steps per epoch (None = all windows)"""


@dataclass(frozen=True, kw_only=True)
class PPOConfig:
    critic: Literal["avf", "mlp"] = "avf"
    """'avf' (the paper's attention value function) or 'mlp' (a plain value network on [z, h])"""
    controller_width: int = 0
    """0: the paper's single linear layer on [z, h]; >0: one hidden tanh layer of that width"""
    num_envs: int = 512
    """dream environments stepped together"""
    num_steps: int = 32
    """dream steps per environment per update"""
    total_steps: int = 1_000_000
    """dream steps of a controller trained from scratch"""
    round_steps: int = 1_000_000
    """dream steps of an iterative round's controller, which goes on from the previous round's"""
    final_controllers: int = 1
    """controllers trained for the run's last controller stage: K > 1 is an ensemble acting by
    their averaged action probabilities (PPO seeds seed + 1000 j), each member evaluated alone"""
    gamma: float = 0.99
    """discount (Table 4; also the AVF pre-training's)"""
    gae_lambda: float = 0.95
    """GAE lambda (1: Monte Carlo, 0: one-step TD)"""
    clip: float = 0.1
    """PPO clip epsilon (Table 4)"""
    lr: float = 1e-3
    """Adam learning rate of actor and critic"""
    update_epochs: int = 4
    """passes over each batch"""
    minibatches: int = 4
    """minibatches per pass"""
    ent_coef: float = 0.01
    """entropy bonus"""
    vf_coef: float = 0.5
    """value loss weight"""
    max_grad_norm: float = 0.5
    """gradient-norm clip"""
    checkpoint_seconds: float = 30.0
    """write the resumable controller_last.pt at most this often (0 = after every update)"""


@dataclass(frozen=True, kw_only=True)
class DreamConfig:
    temperature: float = 1.0
    """tau of the dream (>1: noisier, harder to exploit)"""
    done_mode: Literal["sample", "threshold"] = "sample"
    """'sample' (Bernoulli) or 'threshold' (p > 0.5) dream dones"""
    failure_hazard: float = 1.0
    """k >= 1: a dream step's chance of a failure ending (negative terminal reward) becomes
    1 - (1 - p)^k (1 = as fitted)"""
    members: tuple[Path, ...] = ()
    """other MDN-RNN checkpoints (same latents) for an ensemble dream: each dream env draws its
    outcomes from one member, the controller always sees the main model's h"""
    failures: Literal["sampled", "expected"] = "sampled"
    """'sampled': a failure ending (negative terminal reward) is drawn like any other;
    'expected': it is never drawn, its chance weighs the step's reward and, as a continuation
    probability, the discount of what follows (PPO and ES in the dream read it)"""
    pessimism: Literal["none", "max", "mean_std"] = "none"
    """a failure's chance from M's done heads (--mdn.done-members > 1) that does not under-rate
    where they disagree: 'max' (the largest, never below any head's), 'mean_std' (their mean
    + --dream.pessimism-k x their standard deviation); 'none': the first head's. The dream, the
    shield and the evaluation's calibration read it"""
    pessimism_k: float = 1.0
    """k of 'mean_std'"""

    def identity(self) -> dict:
        """What a controller trained in this dream depends on (part of a run's identity); the
        defaults of ``failures`` and ``pessimism`` are left out, so runs from before the options
        keep their identity."""
        d = {**dataclasses.asdict(self), "members": [str(m) for m in self.members]}
        if d["failures"] == "sampled":
            del d["failures"]
        if d["pessimism"] == "none":
            del d["pessimism"], d["pessimism_k"]
        return d


@dataclass(frozen=True, kw_only=True)
class RoundsConfig:
    rounds: int = 0
    """iterative rounds after the first controller: collect real episodes with it, fine-tune
    M, retrain the AVF, train C on from the previous round's (World Models' section 5)"""
    episodes: int = 0
    """real episodes per round; the first collection is shortened so that the total stays the
    data budget (a budget in steps keeps rounds x episodes + 1 of the env's longest episodes
    back, so the file never holds more than --data.steps steps)"""
    steps: int | None = None
    """real env steps per round instead of --rounds.episodes (with a budget in --data.steps):
    the first collection gets what rounds x steps leave, round r collects until the file
    holds --data.steps - (rounds - r) x steps, and the last round ends exactly at the budget
    (its last episode cut there, as a time limit), so the whole budget is used and never passed"""
    epsilon: float = 0.2
    """share of uniform-random actions of a round's collecting controller"""
    final_from_scratch: bool = False
    """train the last round's controller from scratch (ppo.total_steps dream steps in the last
    world model) instead of going on from the previous round's (ppo.round_steps)"""
    shield: bool = False
    """a round's collecting controller acts through the evaluation's shield (--eval.shield-*), as
    it is evaluated: its data shows M the episodes of the agent it reports, not of the bare
    controller (the collector's ``shielded:DIR:EPSILON`` policy); slower to collect"""


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    episodes: int = 100
    """real evaluation episodes"""
    split: Literal["validation", "test"] = "test"
    """which range of reset seeds to evaluate on: ``validation`` (choose settings there) or
    ``test`` (held out: report there, never choose on it)"""
    seed_offset: int = 1000
    """validation episode i is reset with episode_seed(seed + seed_offset, i)"""
    test_seed_offset: int = 1_000_000
    """test (held-out) episode i is reset with episode_seed(seed + test_seed_offset, i)"""
    video_episodes: int = 3
    """real episodes recorded to eval_real.gif (real frame | the VAE's view)"""
    workers: int = 2
    """processes playing the real evaluation episodes (the same episodes whatever the number;
    one per core is the sweet spot, as for collection)"""
    dream_episodes: int = 256
    """dream episodes for dream_mean_return"""
    rollout_temperature: float = 1.0
    """the dream's temperature for the controller's own rollouts in the calibration
    (``eval.json``'s ``calibration.dream_rollouts``: its predicted outcome rates); where it is not
    the training dream's (``dream.temperature``), ``calibration.dream_rollouts_training`` gives the
    rates in that one beside them"""
    shield_horizon: int = 0
    """a look-ahead in M before each real decision (vmavc.agents.shield), this many decisions
    deep for each possible action, the controller choosing the later ones; 0: no shield. The
    real episodes of the evaluation and of the env's figure; the rounds collect with it only
    under --rounds.shield"""
    shield_draws: int = 16
    """dream branches per action of the shield's look-ahead"""
    shield_margin: float = 0.05
    """the shield overrides the controller's action when another action's look-ahead is better
    by more than this"""
    members: bool = False
    """where the controller is an ensemble (``ppo.final_controllers`` > 1), its members are also evaluated on
    the same real episodes, each alone (``eval.json``'s ``members``): one more real evaluation per
    member, a diagnostic that leaves the ensemble's own figures as they are"""


def shield_settings(cfg: "RunConfig | dict") -> dict | None:
    """The evaluation agent's shield (:class:`vmavc.agents.shield.Shield`'s settings), or None;
    of a resolved config or of its saved form (``config.json``'s ``config``)."""
    c = cfg if isinstance(cfg, dict) else to_dict(cfg)
    e = c["eval"]
    if e["shield_horizon"] == 0:
        return None
    return {"horizon": e["shield_horizon"], "draws": e["shield_draws"], "margin": e["shield_margin"], **dream_chance(c)}


def dream_chance(cfg: "RunConfig | dict") -> dict:
    """The dream's settings of a step's chance of ending (``MDNOutput.done_prob``'s keywords):
    its failure hazard and, where on, its pessimism; of a resolved config or of its saved form."""
    d = (cfg if isinstance(cfg, dict) else to_dict(cfg))["dream"]
    pess = d.get("pessimism", "none")  # a saved config from before the option: none
    return {"failure_hazard": d["failure_hazard"],
            **({"pessimism": pess, "pessimism_k": d["pessimism_k"]} if pess != "none" else {})}


def saved_shield_settings(ckpt_dir: str | Path) -> dict:
    """The shield the run whose checkpoints are in ``ckpt_dir`` evaluates with, read from the
    resolved config saved there (``config.json``); a clear error where there is none."""
    path = Run(ckpt_dir).config
    try:
        saved = json.loads(path.read_text())["config"]
        check_saved_shield(saved, path)
        settings = shield_settings(saved)
    except FileNotFoundError:
        raise VmavcError(f"{path} is missing: the shield of a shielded:DIR policy is the one DIR's run evaluates "
                         "with, read from the config saved beside its checkpoints") from None
    except KeyError as err:
        raise VmavcError(f"{path} is not a saved run config: it has no {err}") from None
    except (json.JSONDecodeError, TypeError) as err:
        raise VmavcError(f"{path} is not a saved run config ({err})") from None
    if settings is None:
        raise VmavcError(f"the run in {ckpt_dir} evaluates without a shield (its --eval.shield-horizon is 0): "
                         "use controller:DIR[:EPSILON]")
    return settings


_SHIELD_FIELDS = {"eval": ("shield_horizon", "shield_draws", "shield_margin"), "dream": ("failure_hazard",)}
"""the saved config's settings :func:`shield_settings` reads, by section"""


def check_saved_shield(c: dict, path: Path) -> None:
    """The sections of a saved config (``config.json``'s ``config``) that the shield is read
    from, checked as the command line's are: ``eval`` and ``dream`` hold only fields of this
    vmavc's :class:`EvalConfig` and :class:`DreamConfig` (every field they ever had is one of
    them; other sections, such as the ``es`` of older runs, are not read here), and the shield's
    settings are numbers within :data:`_BOUNDS`. A clear error naming ``path`` otherwise."""
    if not isinstance(c, dict):
        raise VmavcError(f"{path} is not a saved run config: its 'config' is not a mapping")
    classes = {"eval": EvalConfig, "dream": DreamConfig}
    bounds = RunConfig.bounds()
    for section, cls in classes.items():
        values = c.get(section)
        if values is None:
            continue  # a missing section or field: the KeyError of shield_settings says which
        if not isinstance(values, dict):
            raise VmavcError(f"{path} is not a saved run config: its {section!r} is not a mapping")
        unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise VmavcError(f"{path} is not a saved run config of this vmavc: unknown setting {section}.{unknown[0]}")
        for name in _SHIELD_FIELDS[section]:
            if name in values:
                try:
                    _check_number(f"--{section}.{name.replace('_', '-')}", values[name], *bounds[section][name])
                except VmavcError as err:
                    raise VmavcError(f"{path} is not a valid saved run config: {err}") from None


def eval_base_seed(cfg: "RunConfig", split: str | None = None) -> int:
    """The base seed of the run's evaluation episodes on ``split`` (default ``eval.split``):
    episode i is reset with ``episode_seed(base, i)``."""
    split = split or cfg.eval.split
    if split not in ("validation", "test"):
        raise VmavcError(f"--eval.split must be 'validation' or 'test', got {split!r}")
    return cfg.seed + (cfg.eval.seed_offset if split == "validation" else cfg.eval.test_seed_offset)


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    env: str = "cartpole"
    """environment (see vmavc.envs.env_names(): cartpole, mountaincar, acrobot, penetration)"""
    root: Path = Path(".")
    """folder holding this run's data/ and checkpoints/"""
    seed: int = 0
    """random seed of the run"""
    preset: Literal["default", "paper", "smoke"] = "default"
    """'default': the env's sample-efficient recipe (few real steps); 'paper': the paper's
    budgets; 'smoke': tiny settings that run in seconds (tests, quick looks)"""
    device: str = "auto"
    """auto, cpu or cuda"""
    threads: int = 0
    """torch threads (0 = one per core)"""
    data: DataConfig = field(default_factory=DataConfig)
    vae: VAEConfig = field(default_factory=VAEConfig)
    mdn: MDNConfig = field(default_factory=MDNConfig)
    avf: AVFConfig = field(default_factory=AVFConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    dream: DreamConfig = field(default_factory=DreamConfig)
    rounds: RoundsConfig = field(default_factory=RoundsConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    @property
    def run(self) -> Run:
        """The run's files (:class:`vmavc.run.Run`): ``<root>/data/<env>`` and ``<root>/checkpoints/<env>``."""
        return Run.of(self.root, self.env)

    # ---- what a subclass with sections of its own adds (the lab's LabConfig) ---------------------
    @classmethod
    def presets(cls) -> dict[str, dict[str, dict[str, Any]]]:
        """The named presets of this class (:data:`PRESETS`); a subclass with sections of its
        own adds its part of each."""
        return PRESETS

    @classmethod
    def bounds(cls) -> dict[str, dict[str, tuple]]:
        """The bounds :func:`validate` checks, by section (``""``: the top-level fields)."""
        return _BOUNDS

    def check(self) -> None:
        """A subclass's checks of its own sections, run last by :func:`validate` (the core has none)."""


SECTIONS = ("data", "vae", "mdn", "avf", "ppo", "dream", "rounds", "eval")

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "default": {},
    "paper": {},
    "smoke": {
        "data": {"episodes": 24, "steps": None},
        "vae": {"epochs": 1, "max_frames_per_epoch": 256, "val_frames": 64, "channels": (8, 16, 32)},
        "mdn": {"epochs": 2, "round_epochs": 2, "hidden": 32, "max_batches_per_epoch": 4},
        "avf": {"epochs": 1, "max_batches_per_epoch": 3},
        "ppo": {"num_envs": 32, "num_steps": 16, "total_steps": 1024, "round_steps": 1024},
        "rounds": {"episodes": 2},
        "eval": {"episodes": 3, "dream_episodes": 16},
    },
}


def overlay(cfg, changes: dict[str, Any], source: str, *, own_sections_only: bool = False):
    """``cfg`` with ``changes`` applied: ``{"section": {"field": v}}`` or ``{"field": v}`` for a
    top-level field; an unknown name is an error naming ``source``. ``own_sections_only``: a
    section (a dict) that ``cfg``'s class does not define is skipped instead (an env spec's
    overlay and a preset may set a subclass's sections, e.g. the lab's ``es``)."""
    names = {f.name for f in dataclasses.fields(cfg)}
    top: dict[str, Any] = {}
    for key, value in changes.items():
        if key not in names and own_sections_only and isinstance(value, dict):
            continue
        if key not in names:
            raise VmavcError(f"{source}: unknown setting {key!r}")
        current = getattr(cfg, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            sub = {f.name for f in dataclasses.fields(current)}
            bad = sorted(set(value) - sub)
            if bad:
                raise VmavcError(f"{source}: unknown setting {key}.{bad[0]}")
            top[key] = dataclasses.replace(current, **value)
        else:
            top[key] = value
    return dataclasses.replace(cfg, **top)


def resolve(env: str = "cartpole", preset: str = "default", overrides: dict[str, Any] | None = None,
            cls: type = RunConfig, **top: Any) -> RunConfig:
    """Defaults, then env ``env``'s overlay, then its recipe of ``preset`` and the preset, then
    ``overrides`` (nested dict; a data budget in one unit replaces the env's in the other);
    validated. ``cls`` may be a subclass of :class:`RunConfig` (a stage's extra options);
    ``top`` sets top-level fields (root, seed, ...)."""
    spec, presets = get_spec(env), cls.presets()
    if preset not in presets:
        raise VmavcError(f"unknown --preset {preset!r}; choose one of: {', '.join(presets)}")
    cfg = cls(env=env, preset=preset, **top)
    cfg = overlay(cfg, {"data": {"obs": spec.default_obs}}, f"env {env}")
    # the env's overlay and the preset may set sections of a subclass (the lab's): skipped here where cls has none
    cfg = overlay(cfg, spec.config, f"env {env}'s config overlay", own_sections_only=True)
    unknown = sorted(set(spec.recipes) - set(presets))
    if unknown:
        raise VmavcError(f"env {env}: recipe {unknown[0]!r} names no preset; the presets: {', '.join(presets)}")
    cfg = overlay(cfg, spec.recipes.get(preset, {}), f"env {env}'s {preset} recipe", own_sections_only=True)
    cfg = overlay(cfg, presets[preset], f"preset {preset}", own_sections_only=True)
    if overrides:
        cfg = overlay(cfg, overrides, "overrides")
        cfg = budgets_given(cfg, {f"{section}.{name}" for section, v in overrides.items() if isinstance(v, dict)
                                  for name in v})
    validate(cfg)
    return cfg


BUDGET_UNITS = {"data": (("episodes", None), ("steps", None)), "rounds": (("episodes", 0), ("steps", None))}
"""each budget's two units and the value that turns a unit off"""


def budgets_given(cfg, given: set[str]):
    """``cfg`` where a budget given in one unit (``given``: ``"section.field"`` names set by the
    caller) replaces the env's in the other: ``data.steps`` turns ``data.episodes`` off, and
    ``rounds.steps`` ``rounds.episodes``, and the reverse."""
    for section, ((a, a_off), (b, b_off)) in BUDGET_UNITS.items():
        has_a, has_b = f"{section}.{a}" in given, f"{section}.{b}" in given
        if has_a != has_b:
            off = {b: b_off} if has_a else {a: a_off}
            cfg = dataclasses.replace(cfg, **{section: dataclasses.replace(getattr(cfg, section), **off)})
    return cfg


# ---- collecting policies by spec string -----------------------------------------------------------
CONTROLLER_POLICIES = ("controller", "shielded")
"""the spec kinds that load a trained agent (DIR[:EPSILON])"""
POLICY_USAGE = ("use 'random', 'sticky:K' with K >= 1, 'scripted', 'mix:P' with P in [0, 1], "
                "'controller:DIR[:EPSILON]' or 'shielded:DIR[:EPSILON]' with EPSILON in [0, 1]")


def _probability(text: str, spec: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise VmavcError(f"bad policy {spec!r}: {text!r} is not a number; {POLICY_USAGE}") from None
    if not 0 <= p <= 1:
        raise VmavcError(f"bad policy {spec!r}: {p} is outside [0, 1]; {POLICY_USAGE}")
    return p


def parse_policy(spec: str, env: str) -> tuple[str, float | str | None, float]:
    """A collecting policy's spec string -> (kind, argument, epsilon): ``("random", None, 0)``,
    ``("sticky", K, 0)``,
    ``("scripted", None, 0)``, ``("mix", P, 0)``, ``("controller", DIR, EPSILON)`` or
    ``("shielded", DIR, EPSILON)``; a clear error for anything else, or for a reference the env
    has none of."""
    if spec == "random":
        return "random", None, 0.0
    if spec.startswith("sticky:"):
        try:
            hold = float(spec[len("sticky:"):])
        except ValueError:
            raise VmavcError(f"bad policy {spec!r}: {spec[len('sticky:'):]!r} is not a number; {POLICY_USAGE}") from None
        if not (math.isfinite(hold) and 1 <= hold <= 10**6):
            raise VmavcError(f"bad policy {spec!r}: the mean hold must be in [1, 1e6] steps; {POLICY_USAGE}")
        return "sticky", hold, 0.0
    if spec == "scripted" or spec.startswith("mix:"):
        if get_spec(env).reference is None:
            raise VmavcError(f"bad policy {spec!r}: {env} has no scripted reference policy; {POLICY_USAGE}")
        return ("scripted", None, 0.0) if spec == "scripted" else ("mix", _probability(spec[4:], spec), 0.0)
    kind, colon, rest = spec.partition(":")
    if kind in CONTROLLER_POLICIES and colon:
        folder, sep, eps = rest.rpartition(":")
        if not sep or not folder:  # no epsilon given
            folder, eps = rest, "0"
        if not folder:
            raise VmavcError(f"bad policy {spec!r}: no checkpoint folder; {POLICY_USAGE}")
        epsilon = _probability(eps, spec)
        if not Path(folder).is_dir():
            raise VmavcError(f"bad policy {spec!r}: {folder} is not a folder of checkpoints; {POLICY_USAGE}")
        return kind, folder, epsilon
    raise VmavcError(f"unknown policy {spec!r}: {POLICY_USAGE}")


# ---- validation: every number finite and within what can be run -------------------------------
_INT, _FLOAT = "int", "float"
_BOUNDS: dict[str, dict[str, tuple]] = {
    # name: (kind, low, high, low inclusive, high inclusive)
    "": {"threads": (_INT, 0, 1024, True, True)},
    "data": {"episodes": (_INT, 1, 10**8, True, True), "steps": (_INT, 1, 10**10, True, True),
             "test_fraction": (_FLOAT, 0, 1, True, False), "workers": (_INT, 1, 256, True, True)},
    "vae": {"z_dim": (_INT, 1, 4096, True, True), "epochs": (_INT, 1, 10**6, True, True),
            "batch_size": (_INT, 1, 65536, True, True), "lr": (_FLOAT, 0, 10, False, True),
            "kl_tolerance": (_FLOAT, 0, 1000, True, True), "colour_weight": (_FLOAT, 0, 1, True, True),
            "max_frames_per_epoch": (_INT, 1, 10**10, True, True), "round_epochs": (_INT, 0, 10**6, True, True),
            "val_frames": (_INT, 1, 10**7, True, True),
            "buffer_frames": (_INT, 1, 10**8, True, True)},
    "mdn": {"hidden": (_INT, 1, 16384, True, True), "n_gaussians": (_INT, 1, 256, True, True),
            "done_members": (_INT, 1, 64, True, True),
            "seq_len": (_INT, 1, 10**5, True, True), "epochs": (_INT, 1, 10**6, True, True),
            "round_epochs": (_INT, 1, 10**6, True, True), "batch_size": (_INT, 1, 65536, True, True),
            "lr": (_FLOAT, 0, 10, False, True), "beta_gmm": (_FLOAT, 0, 1e6, True, True),
            "beta_done": (_FLOAT, 0, 1e6, True, True), "beta_reward": (_FLOAT, 0, 1e6, True, True),
            "done_pos_weight": (_FLOAT, 0, 1e6, False, True),
            "danger_weight": (_FLOAT, 0, 1e6, False, True), "grad_clip": (_FLOAT, 0, 1e9, False, True),
            "head_hidden": (_INT, 0, 16384, True, True), "max_batches_per_epoch": (_INT, 1, 10**9, True, True)},
    "avf": {"window": (_INT, 1, 4096, True, True), "n_step": (_INT, 1, 4096, True, True),
            "epochs": (_INT, 1, 10**6, True, True), "batch_size": (_INT, 1, 65536, True, True),
            "lr": (_FLOAT, 0, 10, False, True), "max_batches_per_epoch": (_INT, 1, 10**9, True, True),
            "min_steps": (_INT, 0, 10**9, True, True)},
    "ppo": {"controller_width": (_INT, 0, 16384, True, True), "num_envs": (_INT, 1, 2**20, True, True),
            "num_steps": (_INT, 1, 2**16, True, True), "total_steps": (_INT, 1, 10**12, True, True),
            "round_steps": (_INT, 1, 10**12, True, True), "final_controllers": (_INT, 1, 256, True, True),
            "gamma": (_FLOAT, 0, 1, False, True), "gae_lambda": (_FLOAT, 0, 1, True, True),
            "clip": (_FLOAT, 0, 1, False, False), "lr": (_FLOAT, 0, 10, False, True),
            "update_epochs": (_INT, 1, 10**4, True, True), "minibatches": (_INT, 1, 2**20, True, True),
            "ent_coef": (_FLOAT, 0, 1e3, True, True), "vf_coef": (_FLOAT, 0, 1e3, True, True),
            "max_grad_norm": (_FLOAT, 0, 1e9, False, True), "checkpoint_seconds": (_FLOAT, 0, 1e7, True, True)},
    "dream": {"temperature": (_FLOAT, 0, 100, False, True), "failure_hazard": (_FLOAT, 1, 1e4, True, True),
              "pessimism_k": (_FLOAT, 0, 100, True, True)},
    "rounds": {"rounds": (_INT, 0, 10**4, True, True), "episodes": (_INT, 0, 10**7, True, True),
               "steps": (_INT, 1, 10**10, True, True),
               "epsilon": (_FLOAT, 0, 1, True, True)},
    "eval": {"episodes": (_INT, 1, 10**7, True, True), "seed_offset": (_INT, 0, 2**30, True, True),
             "test_seed_offset": (_INT, 0, 2**30, True, True),
             "video_episodes": (_INT, 0, 1000, True, True), "dream_episodes": (_INT, 1, 2**20, True, True),
             "rollout_temperature": (_FLOAT, 0, 100, False, True),
             "workers": (_INT, 1, 256, True, True), "shield_horizon": (_INT, 0, 10**4, True, True),
             "shield_draws": (_INT, 1, 2**16, True, True), "shield_margin": (_FLOAT, 0, 1, True, True)},
}


def _check_number(option: str, v: Any, kind: str, lo, hi, lo_in: bool, hi_in: bool) -> None:
    if v is None:
        return
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (kind == _INT and not isinstance(v, int)):
        raise VmavcError(f"{option} must be {'an integer' if kind == _INT else 'a number'}, got {v!r}")
    if not math.isfinite(v):
        raise VmavcError(f"{option} must be finite, got {v}")
    ok = (v >= lo if lo_in else v > lo) and (v <= hi if hi_in else v < hi)
    if not ok:
        interval = f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"
        raise VmavcError(f"{option} must be in {interval}, got {v}")


def validate(cfg: RunConfig) -> None:
    """A clear error for the first setting that cannot run (not finite, out of range,
    inconsistent); nothing is written before this passes."""
    spec = get_spec(cfg.env)
    check_seed(cfg.seed)
    for section, bounds in cfg.bounds().items():
        obj = cfg if section == "" else getattr(cfg, section)
        for name, b in bounds.items():
            _check_number(f"--{section + '.' if section else ''}{name.replace('_', '-')}", getattr(obj, name), *b)
    d = cfg.data
    if (d.episodes is None) == (d.steps is None):
        raise VmavcError("give the data budget as --data.episodes or --data.steps, exactly one of them "
                         f"(got episodes={d.episodes}, steps={d.steps})")
    preset = spec.preset(d.obs or None, d.size)
    parse_policy(d.policy, cfg.env)
    if any(not (isinstance(c, int) and 1 <= c <= 4096) for c in cfg.vae.channels) or not cfg.vae.channels:
        raise VmavcError(f"--vae.channels must be 1 to 8 integers in [1, 4096], got {cfg.vae.channels}")
    if cfg.mdn.reward != "env":
        if cfg.mdn.reward not in spec.shaped_rewards:
            names = ", ".join(["env", *spec.shaped_rewards])
            raise VmavcError(f"unknown --mdn.reward {cfg.mdn.reward!r} for {cfg.env}; choose one of: {names}")
        if not cfg.mdn.predict_reward:
            raise VmavcError(f"--mdn.reward {cfg.mdn.reward} needs a reward head (--mdn.predict-reward)")
    if cfg.mdn.danger_weight != 1 and spec.danger is None:
        raise VmavcError(f"--mdn.danger-weight weighs the steps {cfg.env}'s spec marks as dangerous, and it marks none: "
                         "leave it at 1")
    if cfg.mdn.terminal_reward and not cfg.mdn.predict_reward:
        raise VmavcError("--mdn.terminal-reward needs --mdn.predict-reward")
    if cfg.dream.failure_hazard != 1 and not cfg.mdn.terminal_reward:
        raise VmavcError("--dream.failure-hazard needs a world model with a terminal-reward head (--mdn.terminal-reward)")
    if cfg.dream.failures == "expected" and not cfg.mdn.terminal_reward:
        raise VmavcError("--dream.failures expected needs a world model with a terminal-reward head (--mdn.terminal-reward)")
    if cfg.dream.failures == "expected" and cfg.dream.done_mode != "sample":
        raise VmavcError("--dream.failures expected takes the expectation of sampled dones: it needs --dream.done-mode sample")
    if cfg.dream.pessimism != "none" and cfg.mdn.done_members < 2:
        raise VmavcError(f"--dream.pessimism {cfg.dream.pessimism} reads M's several done heads: it needs "
                         "--mdn.done-members 2 or more")
    if cfg.rounds.shield and not cfg.eval.shield_horizon:
        raise VmavcError("--rounds.shield collects with the evaluation's shield: it needs --eval.shield-horizon > 0")
    if cfg.rounds.shield and not cfg.rounds.rounds:
        raise VmavcError("--rounds.shield is the rounds' collecting policy: it needs --rounds.rounds > 0")
    if cfg.eval.shield_horizon and not cfg.mdn.terminal_reward:
        raise VmavcError("--eval.shield-horizon needs a world model with a terminal-reward head (--mdn.terminal-reward): "
                         "the shield tells failures from other endings by their reward")
    if cfg.ppo.minibatches > cfg.ppo.num_envs * cfg.ppo.num_steps:
        raise VmavcError(f"--ppo.minibatches {cfg.ppo.minibatches} is more than the {cfg.ppo.num_envs * cfg.ppo.num_steps} "
                         "dream steps of one update")
    r = cfg.rounds
    if r.steps is not None:
        if d.steps is None:
            raise VmavcError(f"--rounds.steps {r.steps} is a share of a budget in steps: give --data.steps "
                             "(and --data.episodes None)")
        if r.episodes:
            raise VmavcError(f"give a round's budget as --rounds.episodes or --rounds.steps, not both "
                             f"(--rounds.episodes {r.episodes}, --rounds.steps {r.steps}): --rounds.episodes 0")
        if not r.rounds:
            raise VmavcError(f"--rounds.steps {r.steps} needs --rounds.rounds > 0")
        if r.rounds * r.steps >= d.steps:
            raise VmavcError(f"{r.rounds} rounds of {r.steps} steps leave nothing of the {d.steps}-step budget "
                             "for the first collection")
    elif r.rounds > 0:
        if r.episodes < 1:
            raise VmavcError(f"--rounds.episodes must be positive with --rounds.rounds {r.rounds}, got {r.episodes}")
        first = first_collection_budget(cfg)
        if d.episodes is not None and first["episodes"] < 1:
            raise VmavcError(f"{r.rounds} rounds of {r.episodes} episodes leave nothing of the {d.episodes}-episode "
                             "budget for the first collection (--rounds.rounds 0: no rounds)")
        if d.steps is not None and first["steps"] < 1:
            raise VmavcError(f"{r.rounds} rounds of {r.episodes} episodes leave nothing of the {d.steps}-step budget "
                             f"for the first collection: {r.rounds * r.episodes + 1} episodes of up to "
                             f"{get_spec(cfg.env).max_episode_steps} steps are kept for the rounds; budget the rounds "
                             "in steps instead (--rounds.episodes 0 --rounds.steps N: each round N real env steps)")
    if cfg.eval.seed_offset == cfg.eval.test_seed_offset:
        raise VmavcError(f"--eval.seed-offset and --eval.test-seed-offset must differ (both {cfg.eval.seed_offset}): "
                         "the held-out range must not be the validation range")
    _check_split(cfg)
    if cfg.device not in ("auto", "cpu") and not cfg.device.startswith("cuda"):
        raise VmavcError(f"unknown --device {cfg.device!r}: use auto, cpu or cuda")
    if cfg.device.startswith("cuda"):
        _check_cuda(cfg.device)
    cfg.check()
    _check_memory(cfg, preset.size)


def held_out_episodes(n_episodes: int, test_fraction: float) -> int:
    """Held-out episodes of a file of ``n_episodes``: the count of
    :func:`vmavc.data.store.split_assignment` (``round(test_fraction * n)``, half to even)."""
    return int(round(test_fraction * n_episodes))


def _episodes(n: int) -> str:
    return f"{n} episode{'' if n == 1 else 's'}"


def _check_split(cfg: RunConfig) -> None:
    """The data budget must give a held-out split (V's state probe, M's validation) and a
    training split: the first collection (V and the probe are trained on it; later rounds only
    add episodes, and neither count ever shrinks as episodes are added) holds at least one
    episode of each. A budget in steps may give as few episodes as its steps over the env's
    longest episode (``max_episode_steps`` env steps, the time limit): those must do."""
    d = cfg.data
    tf = d.test_fraction
    if tf == 0:
        raise VmavcError("--data.test-fraction 0 holds out no episodes: V's state probe and M's validation need a "
                         "held-out split (give a fraction in (0, 1), e.g. 0.2)")
    first = first_collection_budget(cfg)
    rounds = " of the first collection" if cfg.rounds.rounds else ""
    if first["episodes"] is not None:
        n = first["episodes"]
        what = f"--data.episodes {d.episodes} gives {_episodes(n)}{rounds}"
    else:
        longest = get_spec(cfg.env).max_episode_steps
        n = -(-first["steps"] // longest)
        what = (f"--data.steps {d.steps} may give as few as {_episodes(n)}{rounds} "
                f"({first['steps']} steps of episodes of up to {longest})")
    k = held_out_episodes(n, tf)
    if k < 1 or n - k < 1:
        raise VmavcError(f"{what}, of which --data.test-fraction {tf:g} holds out {k} and leaves {n - k} to train on: "
                         "each split needs at least one episode (give a larger budget or another --data.test-fraction)")


def _check_cuda(device: str) -> None:
    import torch

    if not torch.cuda.is_available():
        raise VmavcError(f"--device {device}: torch finds no CUDA device on this machine (use --device auto or cpu)")


# ---- memory: what a config's models and buffers need, against this machine's memory ----------------
_GiB = 2**30


def machine_memory() -> int | None:
    """This machine's total memory in bytes (None where it cannot be read: nothing is checked)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, OSError, ValueError):
        pass
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def conv_sizes(height: int, width: int, max_layers: int, min_side: int = 3) -> list[tuple[int, int]]:
    """V's feature-map sizes (:func:`vmavc.models.vae.conv_plan`, here without torch)."""
    sizes = [(height, width)]
    while len(sizes) <= max_layers:
        h, w = sizes[-1]
        if min(h // 2, w // 2) < min_side:
            break
        sizes.append((h // 2, w // 2))
    return sizes


def vae_parameters(obs_shape: tuple[int, int, int], z_dim: int, channels: tuple[int, ...]) -> int:
    """Parameters of :class:`vmavc.models.vae.VAE` (counted, not built)."""
    h, w, c = obs_shape
    sizes = conv_sizes(h, w, len(channels))
    chans = [c, *channels[: len(sizes) - 1]]
    convs = sum(chans[i] * chans[i + 1] * 16 + chans[i + 1] for i in range(len(chans) - 1))
    deconvs = sum(chans[i] * chans[i - 1] * 16 + chans[i - 1] for i in range(len(chans) - 1, 0, -1))
    flat = chans[-1] * sizes[-1][0] * sizes[-1][1]
    return convs + deconvs + 2 * (flat * z_dim + z_dim) + z_dim * flat + flat


def mdn_parameters(z_dim: int, n_actions: int, hidden: int, n_gaussians: int, predict_reward: bool = False,
                   terminal_reward: bool = False, head_hidden: int = 0, heads_see_next: bool = False) -> dict[str, int]:
    """Parameters of :class:`vmavc.models.mdnrnn.MDNRNN` by part (``lstm``, ``head``, ``scalar_head``)."""
    n_scalar = 1 + int(predict_reward) + int(predict_reward and terminal_reward)
    lstm = 4 * hidden * (z_dim + n_actions + hidden) + 8 * hidden
    mixture = n_gaussians * (2 * z_dim + 1)
    if head_hidden or heads_see_next:
        d_in = hidden + (z_dim if heads_see_next else 0)
        scalar = (d_in * head_hidden + head_hidden + head_hidden * n_scalar + n_scalar if head_hidden
                  else d_in * n_scalar + n_scalar)
        return {"lstm": lstm, "head": hidden * mixture + mixture, "scalar_head": scalar}
    return {"lstm": lstm, "head": hidden * (mixture + n_scalar) + mixture + n_scalar, "scalar_head": 0}


def controller_parameters(z_dim: int, hidden: int, n_actions: int, width: int = 0) -> int:
    """Parameters of :class:`vmavc.models.controller.Controller`."""
    d = z_dim + hidden
    return d * width + width + width * n_actions + n_actions if width else d * n_actions + n_actions


def critic_parameters(kind: str, z_dim: int, hidden: int) -> int:
    """Parameters of PPO's critic (:class:`vmavc.models.avf.AVF` or ``MLPCritic``)."""
    d = z_dim + hidden
    return 2 * (d + 1) if kind == "avf" else d * 64 + 64 + 64 + 1


_TRAINED = 4 * 4
"""bytes per trained parameter: float32 weights, their gradients and Adam's (or RMSProp's) two moments"""
_ACTIONS = 16
"""actions assumed where the count enters an estimate (the env is not built to ask): more than any env's"""


def memory_estimates(cfg: RunConfig, size: tuple[int, int]) -> dict[str, list[tuple[str, int, str]]]:
    """What each training needs, roughly (bytes), by stage: ``[(what, bytes, the options that set
    it), ...]`` for V, M and the controller. Weights count 16 bytes per trained parameter (with
    gradients and the optimizer's moments); activations are those kept for one batch's backward
    pass (and the inference batches beside it); PPO's buffers are its rollout of
    ``num_envs x num_steps`` steps of [z, h] and more, with the AVF's window of hidden states."""
    v, m, p = cfg.vae, cfg.mdn, cfg.ppo
    h, w = size
    z, hid, k = v.z_dim, m.hidden, m.n_gaussians
    # V: its weights, then one training batch's feature maps (encoder and decoder, kept for the
    # backward pass and their gradients) beside the pixel-sized tensors of the loss; or the encode
    # stage's 512 frames, one layer's input and output at a time
    sizes = conv_sizes(h, w, len(v.channels))
    chans = [3, *v.channels[: len(sizes) - 1]]
    maps = [c * a * b for c, (a, b) in zip(chans, sizes)]
    train_floats = v.batch_size * (4 * sum(maps[1:]) + 10 * maps[0])
    encode_floats = 512 * (2 * max(maps) + 2 * maps[0])
    ch = ",".join(str(c) for c in v.channels)
    stage_v = [("V's weights and optimizer", _TRAINED * vae_parameters((h, w, 3), z, v.channels),
                f"--vae.channels {ch} with --vae.z-dim {z}"),
               ("V's activations of one batch", 4 * max(train_floats, encode_floats),
                f"--vae.batch-size {v.batch_size} with --vae.channels {ch}")]
    # M: its weights; one batch of windows through the LSTM (gates, cell and output kept per step)
    # and the mixture's (B, L, K, Z) tensors; validation's batches of 256 windows without gradients
    parts = mdn_parameters(z, _ACTIONS, hid, k, m.predict_reward, m.terminal_reward, m.head_hidden, m.heads_see_next)
    weights_by = {"lstm": f"--mdn.hidden {hid}", "head": f"--mdn.n-gaussians {k} with --vae.z-dim {z} and --mdn.hidden {hid}",
                  "scalar_head": f"--mdn.head-hidden {m.head_hidden}"}
    per_step = 10 * hid + 8 * k * z + 4 * z + 2 * m.head_hidden
    per_step_eval = 3 * hid + 8 * k * z + 4 * z + m.head_hidden
    stage_m = [("M's weights and optimizer", _TRAINED * sum(parts.values()), weights_by[max(parts, key=parts.get)]),
               ("M's activations of one batch",
                4 * m.seq_len * max(m.batch_size * per_step, 256 * per_step_eval),
                f"--mdn.batch-size {m.batch_size} x --mdn.seq-len {m.seq_len} with --mdn.hidden {hid}")]
    # C: PPO's rollout (T, N) of z, h, action, log-prob, reward, value, done, continuation,
    # advantage, return and the update's index vectors; the (window + T, N) hidden states the AVF's
    # windows are gathered from, and their features; the dream's N rows of M's state, gates and
    # mixture (one set per ensemble member); M's weights; the actor's and critic's trained weights
    n, t = p.num_envs, p.num_steps
    window = cfg.avf.window if p.critic == "avf" else 1
    feats = 2 if p.critic == "avf" else hid
    mdn_weights = 4 * sum(parts.values()) * (1 + len(cfg.dream.members))
    stage_c = [("PPO's rollout buffer", 4 * t * n * (z + hid + 15), f"--ppo.num-envs {n} x --ppo.num-steps {t}"),
               ("the AVF's window of hidden states", 4 * (window + t) * n * (hid + 2 * feats),
                f"--ppo.num-envs {n} x --ppo.num-steps {t}" if t >= window else f"--ppo.num-envs {n} x --avf.window {window}"),
               ("the dream's state", 4 * n * (8 * hid + 4 * k * z + 4 * z) * (1 + len(cfg.dream.members)),
                f"--ppo.num-envs {n} with --mdn.hidden {hid}"),
               ("M's weights", mdn_weights, weights_by[max(parts, key=parts.get)]),
               ("the controller's and critic's weights and optimizer",
                _TRAINED * (controller_parameters(z, hid, _ACTIONS, p.controller_width) + critic_parameters(p.critic, z, hid)),
                f"--ppo.controller-width {p.controller_width} with --mdn.hidden {hid}")]
    return {"vae": stage_v, "mdnrnn": stage_m, "controller": stage_c}


MEMORY_SHARE = 0.5
"""the share of the machine's memory an estimate may take: what it leaves out (the optimizer's
temporaries, the checkpoint's copy of the weights at each epoch's end, the data held in memory,
the interpreter and torch) about doubles it for a large model"""


def _gib(n: float, floor: bool = False) -> str:
    x = n / _GiB
    if x >= 10:
        return f"{math.floor(x) if floor else round(x):,} GiB"
    return f"{x:.1f} GiB" if x >= 0.1 else f"{x:.2f} GiB"


def _check_memory(cfg: RunConfig, size: tuple[int, int]) -> None:
    """Refuse a config whose V, M or controller training needs more than :data:`MEMORY_SHARE`
    of this machine's memory (:func:`memory_estimates`), naming the options of the largest part
    and the estimate."""
    total_memory = machine_memory()
    if not total_memory:
        return
    for parts in memory_estimates(cfg, size).values():
        need = sum(b for _, b, _ in parts)
        if need <= MEMORY_SHARE * total_memory:
            continue
        _, _, options = max(parts, key=lambda part: part[1])
        what = " and ".join(w for w, b, _ in parts if b >= need / 10)
        raise VmavcError(f"{options} needs about {_gib(need)} for {what}, more than this machine's "
                         f"{_gib(total_memory, floor=True)} of memory allows (an estimate may take half of it: "
                         "the rest is for what it leaves out)")


# ---- (de)serialisation ---------------------------------------------------------------------------
def _plain(v: Any) -> Any:
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def to_dict(cfg) -> dict[str, Any]:
    """The config as JSON-ready nested dicts (paths as strings, tuples as lists)."""
    return {f.name: (to_dict(getattr(cfg, f.name)) if dataclasses.is_dataclass(getattr(cfg, f.name))
                     else _plain(getattr(cfg, f.name))) for f in dataclasses.fields(cfg)}


def first_collection_budget(cfg: RunConfig) -> dict[str, int | None]:
    """The first collection's budget, ``{"episodes": E, "steps": None}`` or the reverse: the
    whole data budget without rounds, with rounds what they leave. An episode budget gives the
    rounds their episodes, ``--rounds.steps`` their steps. A budget in steps otherwise keeps
    ``rounds x episodes + 1`` of the env's longest episodes back: the rounds' episodes and the
    first collection's last one, which may run past its share, so that the file never holds
    more than ``--data.steps`` steps."""
    d, r = cfg.data, cfg.rounds
    if r.rounds == 0:
        return {"episodes": d.episodes, "steps": d.steps}
    if r.steps is not None:
        return {"episodes": None, "steps": d.steps - r.rounds * r.steps}
    if d.episodes is not None:
        return {"episodes": d.episodes - r.rounds * r.episodes, "steps": None}
    return {"episodes": None, "steps": d.steps - (r.rounds * r.episodes + 1) * get_spec(cfg.env).max_episode_steps}


def budget_cap(cfg: RunConfig) -> int | None:
    """The env steps no collection of the run passes: the whole budget where the rounds are
    budgeted in steps (``--rounds.steps``), else None."""
    return cfg.data.steps if cfg.rounds.steps is not None else None


def round_budget(cfg: RunConfig, r: int, first: int) -> dict[str, int | None]:
    """Round ``r``'s collection (``first``: the first collection's episodes in the file): the
    file's episodes or steps once the round has collected, and the hard cap in env steps
    (:func:`budget_cap`) the file never passes."""
    d, rc = cfg.data, cfg.rounds
    if rc.steps is not None:
        return {"episodes": None, "steps": d.steps - (rc.rounds - r) * rc.steps, "cap": budget_cap(cfg)}
    return {"episodes": first + r * rc.episodes, "steps": None, "cap": budget_cap(cfg)}


def first_collection_episodes(cfg: RunConfig, lengths) -> int:
    """Episodes of the file (``lengths``: its episode lengths, in order) that belong to the
    first collection: those up to the one that reached its budget."""
    first = first_collection_budget(cfg)
    if first["episodes"] is not None:
        return min(first["episodes"], len(lengths))
    totals = itertools.accumulate(int(n) for n in lengths)
    return next((i + 1 for i, total in enumerate(totals) if total >= first["steps"]), len(lengths))
