"""DreamerV3 beside VMAV-C: sheeprl's DreamerV3 (its own entry point and its published configs) on
the same pixels, the same action repeat and the same real env steps as the run's world model,
evaluated greedy on the same held-out episodes through vmavc's real-env loop.

sheeprl lives in its own virtual environment (``make venv-dreamer`` -> ``.venv-dreamer``, or
``pip install -e ".[dreamer]"`` into any venv): its pins (lightning, hydra, moviepy's pillow<12)
do not change this project's ``.venv``. The comparison's process never imports sheeprl: the
row's training and evaluation run this module in that venv as a subprocess::

    .venv-dreamer/bin/python -m vmavc.lab.dreamer train --env cartpole --obs strip --steps 20000 \\
        --folder checkpoints/cartpole/dreamerv3 --out checkpoints/cartpole/dreamerv3.zip --seed 0
    .venv-dreamer/bin/python -m vmavc.lab.dreamer evaluate --agent checkpoints/cartpole/dreamerv3.zip \\
        --env cartpole --obs strip --episodes 100 --base-seed 12345 --json out.json
    python -m vmavc.lab.dreamer cell --agent checkpoints/cartpole/dreamerv3.zip --eval out.json \\
        --cells docs/results/cartpole/dreamerv3_cells.json   # a point of the curve, seed by seed

The env (:class:`DreamerPixels`): :func:`vmavc.envs.registry.make_pixel_env`'s frames of the
run's observation preset (the frames V sees, with the preset's action repeat inside), resized
to the 64x64 RGB image DreamerV3 expects (area average), as the observation ``rgb``. sheeprl's
own action repeat stays 1 (the preset's repeat is the env's), so one sheeprl policy step is one
decision; its ``total_steps`` is the env step budget over the action repeat (rounded up; with a
repeat of 1, as CartPole's, exactly the budget).

The config (:func:`overrides`): ``exp=dreamer_v3`` with ``algo=dreamer_v3_XS`` (or ``_S``), every
published setting unchanged except the ones listed in :data:`CHANGES` (the budget's, the CPU's,
the env's), which the training record carries. A run is resumable: sheeprl checkpoints every
``checkpoint_every`` policy steps (with its replay buffer) under ``--folder``, and the same
command run again resumes from the newest readable one (sheeprl's ``checkpoint.resume_from``),
losing at most one checkpoint interval. The finished agent (the world model's and actor's
weights and the run's config) is exported to ``--out`` (a zip), the file the comparison hashes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import time
import zipfile
from contextlib import contextmanager
from pathlib import Path

import gymnasium as gym
import numpy as np

from vmavc.errors import VmavcError
from vmavc.lab.model_free import trained  # the record beside a saved agent, complete for its identity

INSTALL = "make venv-dreamer"
MISSING = f"the dreamerv3 row needs sheeprl: {INSTALL}"
SCREEN = 64  # DreamerV3's image side
VENV = Path(__file__).resolve().parents[2] / ".venv-dreamer"
"""the venv ``make venv-dreamer`` makes (``VMAVC_DREAMER_PYTHON`` names another interpreter)"""
SIZES = ("XS", "S")
REPLAY_RATIO = 1 / 32
"""gradient steps per policy step: a 10,000-step cell in about 1.5 hours on one core (:data:`CHANGES`)"""
CHANGES = {
    "algo": "dreamer_v3_XS: the smallest published model, for the CPU (exp=dreamer_v3 names S)",
    "algo.total_steps": "the world model's real env steps over the action repeat (the budget)",
    "algo.replay_ratio": "1/32 gradient steps per policy step, not 1: the CPU's. One gradient step of XS (16 sequences "
                         "of 64) takes about 18 s on one core of a 2-core AMD EPYC, so a 10,000-step cell fits in about "
                         "1.5 hours (sheeprl's ratio of 1 would take about 45)",
    "algo.learning_starts": "1024 random policy steps, at most half the budget",
    "algo.run_test": "False: the greedy policy is evaluated on the held-out episodes by vmavc's loop instead",
    "buffer.size": "the budget and a row per episode end (every step played is kept), not 1,000,000",
    "checkpoint.every": "the resume interval in policy steps",
    "checkpoint.keep_last": "2 of sheeprl's checkpoints kept",
    "env": "gym with vmavc's pixel env (DreamerPixels: the preset's frames at 64x64, its action repeat inside)",
    "env.num_envs": "1 env, not 4",
    "env.sync_env": "True: the env in the training process, no subprocess (the CPU's)",
    "env.action_repeat": "1: the preset's action repeat is the env's own",
    "env.capture_video": "False",
    "model_manager.disabled": "True (no MLflow)",
    "num_threads": "the comparison's torch threads",
}
"""every setting that differs from sheeprl's published ``exp=dreamer_v3`` + ``algo=dreamer_v3_XS``, and why"""
TINY = ["algo.per_rank_batch_size=2", "algo.per_rank_sequence_length=8", "algo.horizon=4", "algo.dense_units=16",
        "algo.mlp_layers=1", "algo.world_model.encoder.cnn_channels_multiplier=2",
        "algo.world_model.recurrent_model.recurrent_state_size=16", "algo.world_model.transition_model.hidden_size=16",
        "algo.world_model.representation_model.hidden_size=16", "algo.world_model.discrete_size=4",
        "algo.world_model.stochastic_size=4", "algo.world_model.reward_model.bins=15", "algo.critic.bins=15",
        "metric.log_level=0"]
"""a smoke test's model (``--tiny``): a few units everywhere, short sequences"""


# ---- where it runs ---------------------------------------------------------------------------------
def python() -> str:
    """The interpreter that has sheeprl: ``VMAVC_DREAMER_PYTHON``, else ``.venv-dreamer``'s, else
    this one where it has sheeprl (``pip install -e ".[dreamer]"``); a one-line error naming the
    install command where none has."""
    import importlib.util

    named = os.environ.get("VMAVC_DREAMER_PYTHON")
    if named:
        return named
    py = VENV / "bin" / "python"
    if py.exists() and any(VENV.glob("lib/python3*/site-packages/sheeprl/__init__.py")):
        return str(py)
    if importlib.util.find_spec("sheeprl") is not None:
        return sys.executable
    raise VmavcError(MISSING)


def available() -> bool:
    try:
        python()
        return True
    except VmavcError:
        return False


def _call(args: list[str], log: Path, threads: int) -> None:
    """``python -m vmavc.lab.dreamer ARGS`` in the dreamer venv, its output -> ``log``; a
    failure's last lines in the error."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[2]),
                                                       os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    if threads > 0:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "ab") as f:
        rc = subprocess.call([python(), "-m", "vmavc.lab.dreamer", *args], stdout=f, stderr=subprocess.STDOUT, env=env)
    if rc != 0:
        tail = log.read_text(errors="replace").strip().splitlines()[-15:]
        raise VmavcError(f"dreamerv3 {args[0]} failed (exit {rc}; log {log}): " + " | ".join(tail))


# ---- the comparison's side (no sheeprl import) -------------------------------------------------------
def folder(run) -> Path:
    """The folder of a run's DreamerV3 training: sheeprl's logs, checkpoints and replay buffer."""
    return run.folder("dreamerv3")


def identity(env: str, obs: str, steps: int, seed: int, size: str, replay_ratio: float, tiny: bool) -> dict:
    from vmavc.envs.registry import get_spec

    repeat = get_spec(env).preset(obs).action_repeat
    return {"algo": "dreamer_v3", "sheeprl": "0.8.4", "env": env, "obs": obs, "steps": int(steps), "seed": int(seed),
            "size": size, "replay_ratio": float(replay_ratio), "action_repeat": repeat,
            "policy_steps": math.ceil(int(steps) / repeat), "tiny": bool(tiny)}


def train(env: str, obs: str, steps: int, out: Path, work: Path, *, seed: int = 0, threads: int = 1, size: str = "XS",
          replay_ratio: float = REPLAY_RATIO, checkpoint_every: int | None = None, tiny: bool = False) -> dict:
    """DreamerV3 on ``steps`` real env steps of ``env``'s ``obs`` pixels -> ``out`` (the agent, a
    zip) and ``out.json`` (the record: settings, changes from the published config, steps,
    time); skipped when complete for the same settings, resumed from sheeprl's newest checkpoint
    in ``work`` otherwise (the module's docstring)."""
    ident = identity(env, obs, steps, seed, size, replay_ratio, tiny)
    if (done := trained(out, ident)) is not None:
        return {"skipped": True, **done}
    python()  # the one-line error before anything is written
    every = checkpoint_every or max(64, ident["policy_steps"] // 20)
    args = ["train", "--env", env, "--obs", obs, "--steps", str(int(steps)), "--out", str(out), "--folder", str(work),
            "--seed", str(seed), "--threads", str(threads), "--size", size, "--replay-ratio", str(replay_ratio),
            "--checkpoint-every", str(every)] + (["--tiny"] if tiny else [])
    print(f"dreamerv3: {env} {obs}, {int(steps)} real env steps ({ident['policy_steps']} policy steps), seed {seed}, "
          f"{threads} threads: sheeprl's log in {work / 'train.log'}", flush=True)
    _call(args, work / "train.log", threads)
    rec = trained(out, ident)
    if rec is None:
        raise VmavcError(f"dreamerv3 training left no agent for these settings at {out}")
    return {"skipped": False, **rec}


def evaluate(agent: Path, env: str, obs: str, episodes: int, base_seed: int, *, batch: int = 10, threads: int = 1) -> dict:
    """The trained agent greedy on episodes ``episode_seed(base_seed, i)`` through vmavc's real-env
    loop (in the dreamer venv): :func:`vmavc.agents.evaluate.returns_summary`'s dict."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="vmavc-dreamer-") as tmp:
        res = Path(tmp) / "eval.json"
        _call(["evaluate", "--agent", str(agent), "--env", env, "--obs", obs, "--episodes", str(episodes),
               "--base-seed", str(base_seed), "--batch", str(batch), "--json", str(res), "--threads", str(threads)],
              Path(agent).with_suffix(".eval.log"), threads)
        return json.loads(res.read_text())


# ---- the env DreamerV3 plays (both sides) --------------------------------------------------------------
class DreamerPixels(gym.ObservationWrapper):
    """vmavc's pixel env of ``name`` / ``obs`` (the preset's frames, its action repeat inside),
    each frame resized to 64x64 RGB by area average; ``info`` as the pixel env's (``env_steps``)."""

    def __init__(self, name: str, obs: str | None = None, screen: int = SCREEN):
        from vmavc.envs.registry import make_pixel_env

        super().__init__(make_pixel_env(name, obs))
        self.screen = int(screen)
        self.observation_space = gym.spaces.Box(0, 255, (self.screen, self.screen, 3), np.uint8)

    def observation(self, frame: np.ndarray) -> np.ndarray:
        from vmavc.envs.pixels import shrink

        frame = np.asarray(frame)
        if frame.ndim == 2:
            frame = frame[..., None]
        if frame.shape[-1] == 1:
            frame = np.repeat(frame, 3, axis=-1)
        return shrink(frame, (self.screen, self.screen))


def make_env(name: str, obs: str | None = None, **_ignored) -> gym.Env:
    """sheeprl's ``env.wrapper._target_`` (its other keys, gym's ``id`` and ``render_mode``, ignored)."""
    return DreamerPixels(name, obs)


# ---- the dreamer venv's side (sheeprl imported) ----------------------------------------------------------
def overrides(ident: dict, work: Path, threads: int, every: int, resume: str | None) -> list[str]:
    """sheeprl's command line: ``exp=dreamer_v3``, the published XS (or S) model, and the changes
    of :data:`CHANGES` (the smoke's :data:`TINY` on top)."""
    steps, env, obs = ident["policy_steps"], ident["env"], ident["obs"]
    o = ["exp=dreamer_v3", f"algo=dreamer_v3_{ident['size']}", "env=gym", f"env.id=vmavc_{env}_{obs}",
         "env.wrapper._target_=vmavc.lab.dreamer.make_env", f"+env.wrapper.name={env}", f"+env.wrapper.obs={obs}",
         "env.num_envs=1", "env.sync_env=True", "env.action_repeat=1", f"env.screen_size={SCREEN}", "env.grayscale=False",
         "env.capture_video=False", "algo.cnn_keys.encoder=[rgb]", "algo.mlp_keys.encoder=[]",
         f"algo.total_steps={steps}", f"algo.replay_ratio={ident['replay_ratio']}",
         f"algo.learning_starts={min(1024, steps // 2)}", "algo.run_test=False", f"buffer.size={steps + steps // 4 + 64}",
         "buffer.checkpoint=True", f"checkpoint.every={every}", "checkpoint.keep_last=2", "checkpoint.save_last=True",
         "model_manager.disabled=True", f"num_threads={max(threads, 1)}", f"seed={ident['seed']}", "fabric.accelerator=cpu",
         f"log_root={work}", "root_dir=sheeprl", f"run_name=seed{ident['seed']}", f"hydra.run.dir={work}/hydra",
         "metric.log_every=1000"]
    if ident["tiny"]:
        o += TINY
    if resume:
        o.append(f"checkpoint.resume_from={resume}")
    return o


def _checkpoints(work: Path) -> list[tuple[int, Path]]:
    """(policy step, path) of every sheeprl checkpoint of the run in ``work``, the newest last."""
    out = []
    for p in work.glob("sheeprl/*/version_*/checkpoint/ckpt_*_0.ckpt"):
        try:
            out.append((int(p.name.split("_")[1]), p))
        except ValueError:
            continue
    return sorted(out, key=lambda x: (x[0], int(x[1].parents[1].name.split("_")[1])))


def _readable(path: Path) -> bool:
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
        return "world_model" in state and "actor" in state
    except Exception:  # noqa: BLE001 - a checkpoint cut short by a kill
        return False


def _train_here(a) -> None:
    import torch

    work = Path(a.folder)
    ident = identity(a.env, a.obs, a.steps, a.seed, a.size, a.replay_ratio, a.tiny)
    key = hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:12]
    work = work / key  # one folder per settings: a run with other settings never resumes this one
    work.mkdir(parents=True, exist_ok=True)
    (work / "identity.json").write_text(json.dumps(ident, indent=2))
    torch.set_num_threads(max(a.threads, 1))
    ckpts = [(s, p) for s, p in _checkpoints(work)]
    resume = None
    while ckpts:
        step, path = ckpts.pop()
        if _readable(path):
            resume = (step, path)
            break
        print(f"dreamerv3: checkpoint {path} cannot be read (a kill while it was written): skipped", flush=True)
    clock = TrainClock(work / "progress.json")
    if resume is None or resume[0] < ident["policy_steps"]:
        if resume is not None:
            print(f"dreamerv3: resuming from {resume[1]} ({resume[0]} of {ident['policy_steps']} policy steps)", flush=True)
        o = overrides(ident, work, a.threads, a.checkpoint_every, None if resume is None else str(resume[1]))
        print("sheeprl", " ".join(o), flush=True)
        from sheeprl.cli import run as sheeprl_run

        argv = sys.argv
        sys.argv = ["sheeprl", *o]
        try:
            with clock.running(resumed=resume is not None):
                sheeprl_run()
        finally:
            sys.argv = argv
    before = clock.read()
    final = _checkpoints(work)[-1] if _checkpoints(work) else None
    if final is None or final[0] < ident["policy_steps"]:
        raise SystemExit(f"dreamerv3: no final checkpoint in {work}")
    step, path = final
    state = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    config = (path.parents[1] / "config.yaml").read_text()
    import io

    buf = io.BytesIO()
    torch.save({"world_model": state["world_model"], "actor": state["actor"]}, buf)
    out = Path(a.out)
    tmp = out.with_name(out.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as z:
        z.writestr("agent.pt", buf.getvalue())
        z.writestr("config.yaml", config)
    repeat = ident["action_repeat"]
    rec = {"identity": ident, "config": "exp=dreamer_v3 algo=dreamer_v3_" + ident["size"],
           "changes": {**CHANGES, **({"tiny": " ".join(TINY)} if ident["tiny"] else {})},
           "overrides": overrides(ident, work, a.threads, a.checkpoint_every, None),
           "policy_steps": int(step), "decisions": int(step),
           "real_env_steps": int(min(ident["steps"], step * repeat)),  # exact with a repeat of 1; a bound above it
           "real_env_steps_exact": repeat == 1, "gradient_steps": int(state.get("per_rank_gradient_steps", 0)),
           "seconds": before["seconds"], "resumes": before["resumes"], "checkpoint": str(path)}
    os.replace(tmp, out)
    meta = out.with_suffix(".json")
    meta.with_name(meta.name + ".tmp").write_text(json.dumps(rec, indent=2))
    os.replace(meta.with_name(meta.name + ".tmp"), meta)
    print(f"dreamerv3: {out} after {step} policy steps, {rec['gradient_steps']} gradient steps, {rec['seconds']:.0f} s")


class DreamerPolicy:
    """sheeprl's DreamerV3 player as a policy of vmavc's real-env loop: each slot its own recurrent
    state, reset at its episode's start; greedy actions (the mode of the actor)."""

    def __init__(self, player, batch: int, device):
        import torch

        self.player, self.device, self.torch = player, device, torch
        player.num_envs = batch
        with torch.inference_mode():  # the player's states are updated in place under inference mode (act)
            player.init_states()

    def begin(self, slot: int, seed: int) -> None:
        with self.torch.inference_mode():
            self.player.init_states([slot])

    def act(self, obs: np.ndarray, infos: list[dict]) -> np.ndarray:
        torch = self.torch
        b = obs.shape[0]
        x = torch.from_numpy(np.ascontiguousarray(obs.transpose(0, 3, 1, 2))).to(self.device).float()
        x = x.view(1, b, 3, SCREEN, SCREEN) / 255 - 0.5
        with torch.inference_mode():
            actions = self.player.get_actions({"rgb": x}, greedy=True)
        return torch.stack([a.argmax(dim=-1) for a in actions], dim=-1).reshape(b, -1)[:, 0].cpu().numpy()


def _evaluate_here(a) -> None:
    import io

    import torch
    from lightning import Fabric
    from omegaconf import OmegaConf
    from sheeprl.algos.dreamer_v3.agent import build_agent
    from sheeprl.utils.utils import dotdict

    from vmavc.agents.evaluate import returns_summary
    from vmavc.envs.episodes import run_episodes
    from vmavc.envs.registry import get_spec
    from vmavc.seeding import episode_seed

    torch.set_num_threads(max(a.threads, 1))
    with zipfile.ZipFile(a.agent) as z:
        state = torch.load(io.BytesIO(z.read("agent.pt")), map_location="cpu", weights_only=False)
        cfg = dotdict(OmegaConf.to_container(OmegaConf.create(z.read("config.yaml").decode()), resolve=True))
    fabric = Fabric(accelerator="cpu", devices=1)
    envs = [DreamerPixels(a.env, a.obs) for _ in range(min(a.batch, a.episodes))]
    space = gym.spaces.Dict({"rgb": gym.spaces.Box(0, 255, (3, SCREEN, SCREEN), np.uint8)})
    act = envs[0].action_space
    if not isinstance(act, gym.spaces.Discrete):
        raise SystemExit(f"dreamerv3 evaluation: {a.env} has {act}, not discrete actions")
    _, _, _, _, player = build_agent(fabric, (int(act.n),), False, cfg, space, state["world_model"], state["actor"])
    policy = DreamerPolicy(player, len(envs), fabric.device)
    recs = sorted(run_episodes(envs, policy, [episode_seed(a.base_seed, i) for i in range(a.episodes)]), key=lambda r: r.index)
    for e in envs:
        e.close()
    out = returns_summary(get_spec(a.env), [r.ret for r in recs], [r.length for r in recs], [r.final_info for r in recs])
    out["reset_seeds"] = {"base_seed": a.base_seed, "rule": "episode_seed(base_seed, i)"}
    Path(a.json).write_text(json.dumps(out, indent=2))
    print(f"dreamerv3: mean return {out['mean_return']:.2f} over {out['episodes']} episodes")


class TrainClock:
    """A cell's training seconds and resumes over every run of its command, kept in ``path``
    (``{"seconds", "resumes"}``, written atomically): counted when a run starts and every
    ``every`` seconds while it trains, so that a run killed between sheeprl's checkpoints still
    adds its time (to within ``every``), the work it loses after its last checkpoint included."""

    def __init__(self, path: Path, every: float = 30.0):
        self.path, self.every = Path(path), every

    def read(self) -> dict:
        return json.loads(self.path.read_text()) if self.path.exists() else {"seconds": 0.0, "resumes": 0}

    @contextmanager
    def running(self, *, resumed: bool):
        import threading

        from vmavc.io import atomic_write_json

        before = self.read()
        before["resumes"] += int(resumed)
        t0, stop = time.perf_counter(), threading.Event()

        def write() -> None:
            atomic_write_json(self.path, {**before, "seconds": before["seconds"] + time.perf_counter() - t0})

        def tick() -> None:
            while not stop.wait(self.every):
                write()

        write()
        ticker = threading.Thread(target=tick, daemon=True)
        ticker.start()
        try:
            yield
        finally:
            stop.set()
            ticker.join()
            write()


# ---- a results file of cells run apart ---------------------------------------------------------------
CELL_SAME = ("algo", "sheeprl", "env", "obs", "steps", "size", "replay_ratio", "action_repeat", "tiny")
"""what every cell of one cells file shares (the file is one point of the curve: one budget, one recipe)"""


def cell(agent: Path, evaluation: Path, cells: Path, *, base_seed: int | None = None, machine: str | None = None,
         note: str | None = None) -> dict:
    """Add one trained and evaluated agent to a cells file (``{"env", "method", "cells"}``, a point
    of :mod:`vmavc.lab.curve`), replacing the cell of the same seed; written atomically. Refused: an
    agent without its training record, an evaluation that does not name its reset seeds (or
    names others than ``base_seed``), a cell whose recipe (:data:`CELL_SAME`) differs from the
    file's. Each cell names the machine that trained it (``machine``, default this one's: its
    training time holds there only); the file's ``machine`` is its first cells'."""
    from vmavc.io import atomic_write_json
    from vmavc.version import machine as this_machine

    record = Path(agent).with_suffix(".json")
    if not record.exists():
        raise VmavcError(f"{agent}: no training record {record.name} beside it")
    rec, ev = json.loads(record.read_text()), json.loads(Path(evaluation).read_text())
    ident = rec["identity"]
    named = (ev.get("reset_seeds") or {}).get("base_seed")
    if named is None and base_seed is None:
        raise VmavcError(f"{evaluation} does not name its reset seeds: give --base-seed")
    if named is not None and base_seed is not None and named != base_seed:
        raise VmavcError(f"{evaluation} was flown on base seed {named}, not {base_seed}")
    base = named if named is not None else base_seed
    summary = {k: v for k, v in ev.items() if k != "reset_seeds"}
    new = {"seed": ident["seed"], "real_env_steps": rec["real_env_steps"], **summary,
           "reset_seeds": f"episode_seed({base}, i)", "gradient_steps": rec["gradient_steps"],
           "train_seconds": rec["seconds"], "resumes": rec["resumes"], "identity": ident, "changes": rec["changes"],
           "overrides": rec["overrides"], "machine": machine or this_machine()}
    data = json.loads(Path(cells).read_text()) if Path(cells).exists() else {
        "env": ident["env"], "method": "dreamerv3", "note": note or "", "machine": machine or this_machine(), "cells": []}
    if data.get("env") != ident["env"] or data.get("method") != "dreamerv3":
        raise VmavcError(f"{cells} holds {data.get('method')} cells of {data.get('env')!r}, not dreamerv3 of {ident['env']!r}")
    for old in data["cells"]:
        differ = [k for k in CELL_SAME if old["identity"].get(k) != ident.get(k)]
        if differ:
            raise VmavcError(f"{cells}: seed {ident['seed']}'s {', '.join(f'{k}={ident.get(k)!r}' for k in differ)} differ "
                             f"from seed {old['seed']}'s (one cells file is one budget and recipe)")
    data["cells"] = sorted([c for c in data["cells"] if c["seed"] != ident["seed"]] + [new], key=lambda c: c["seed"])
    if note:
        data["note"] = note
    atomic_write_json(cells, data)
    return new


CELL_RECORD = ("seed", "real_env_steps", "reset_seeds", "gradient_steps", "train_seconds", "resumes", "identity",
               "changes", "overrides", "machine")
"""a cell's training record: the rest of a cell is its evaluation's summary"""


def comparison_reports(cells: dict, comparison: dict, source: str = "the cells file") -> list[dict]:
    """The DreamerV3 cells of a cells file (:func:`cell`) as the per-seed reports that
    :func:`vmavc.lab.compare.merge_cells` takes: its ``dreamerv3`` row of a comparison, each cell
    on a seed the comparison holds. Refused: cells of another env, a seed the comparison lacks, a
    cell flown on other episodes (its reset seeds' base or their number), and a cell whose budget
    is not that seed's world model's real env steps (the row's meaning: the same real steps)."""
    from vmavc.lab.compare import episodes_of, world_steps_of

    if cells.get("method") != "dreamerv3" or cells.get("env") != comparison["env"]:
        raise VmavcError(f"{source} holds {cells.get('method')} cells of {cells.get('env')!r}, "
                         f"not dreamerv3 of {comparison['env']!r}")
    world, out = world_steps_of(comparison), []
    for c in cells["cells"]:
        seed = c["seed"]
        if seed not in comparison["seeds"]:
            raise VmavcError(f"{source}: seed {seed} is not one of the comparison's seeds {comparison['seeds']}")
        where = episodes_of(comparison, seed)
        if c["reset_seeds"] != f"episode_seed({where['base_seed']}, i)" or c.get("episodes") != where["episodes"]:
            raise VmavcError(f"{source}: seed {seed} was flown on {c.get('episodes')} episodes {c['reset_seeds']}, not "
                             f"the comparison's {where['episodes']} episode_seed({where['base_seed']}, i)")
        if world.get(seed) is None:
            raise VmavcError(f"{source}: the comparison has no model-based row on seed {seed}, so no world model's "
                             "real env steps to hold the cell's budget against")
        if c["identity"]["steps"] != world[seed]:
            raise VmavcError(f"{source}: seed {seed}'s budget is {c['identity']['steps']} real env steps, not its world "
                             f"model's {world[seed]}")
        summary = {k: v for k, v in c.items() if k not in CELL_RECORD}
        train = {"identity": c["identity"], "real_env_steps": c["real_env_steps"], "gradient_steps": c["gradient_steps"],
                 "seconds": c["train_seconds"], "resumes": c["resumes"], "machine": c["machine"]}
        out.append({"seed": seed, "env": comparison["env"], "evaluation": where,
                    "methods": {"dreamerv3": {**summary, "train": train}}})
    return out


def _cell_here(a) -> None:
    new = cell(Path(a.agent), Path(a.eval), Path(a.cells), base_seed=a.base_seed, machine=a.machine, note=a.note)
    print(f"dreamerv3 cell: seed {new['seed']}, {new['real_env_steps']} real env steps, mean return "
          f"{new['mean_return']:.2f} -> {a.cells}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m vmavc.lab.dreamer", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train (or resume) DreamerV3 on a pixel env's budget")
    t.add_argument("--env", required=True)
    t.add_argument("--obs", required=True)
    t.add_argument("--steps", type=int, required=True, help="real env steps (the world model's)")
    t.add_argument("--out", required=True, help="the agent's zip (its record beside it as .json)")
    t.add_argument("--folder", required=True, help="sheeprl's logs, checkpoints and replay buffer")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=1)
    t.add_argument("--size", choices=SIZES, default="XS")
    t.add_argument("--replay-ratio", type=float, default=REPLAY_RATIO)
    t.add_argument("--checkpoint-every", type=int, default=1000, help="policy steps between checkpoints")
    t.add_argument("--tiny", action="store_true", help="a smoke test's tiny model (TINY)")
    e = sub.add_parser("evaluate", help="the agent greedy on held-out episodes through vmavc's loop")
    e.add_argument("--agent", required=True)
    e.add_argument("--env", required=True)
    e.add_argument("--obs", required=True)
    e.add_argument("--episodes", type=int, required=True)
    e.add_argument("--base-seed", type=int, required=True)
    e.add_argument("--batch", type=int, default=10)
    e.add_argument("--threads", type=int, default=1)
    e.add_argument("--json", required=True)
    c = sub.add_parser("cell", help="add a trained and evaluated agent to a cells file (a point of the curve)")
    c.add_argument("--agent", required=True, help="the agent's zip (its training record beside it)")
    c.add_argument("--eval", required=True, help="its evaluation (evaluate --json)")
    c.add_argument("--cells", required=True, help="the cells file, created where absent")
    c.add_argument("--base-seed", type=int, default=None, help="the reset seeds' base, where the evaluation names none")
    c.add_argument("--machine", default=None, help="the machine in words (default: this one's)")
    c.add_argument("--note", default=None, help="how the cells were trained and evaluated")
    a = p.parse_args(argv)
    {"train": _train_here, "evaluate": _evaluate_here, "cell": _cell_here}[a.cmd](a)


if __name__ == "__main__":
    main()
