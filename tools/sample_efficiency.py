"""Real return against the real env steps behind it, per seed, from experiment results.

Each ``experiment.json`` (``tools/experiment.py``) gives one line per seed through its rounds
(the evaluation after each round, at the real env steps the world model had then), or one
point per seed where there were no rounds; a label per file; the mean over seeds of each file's
final point is marked.
    python tools/sample_efficiency.py --experiments runs10k/cartpole/experiment.json runs/cartpole/experiment.json \\
        --labels "315 episodes, 1 round" "2,000 random episodes" --target 195 --budget 10000 --out docs/img/cartpole_steps.png
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vmavc.cli import run_tool
from vmavc.errors import VmavcError
from vmavc.io import atomic_path


@dataclass(frozen=True, kw_only=True)
class Config:
    experiments: tuple[Path, ...]
    """experiment.json files"""
    labels: tuple[str, ...] = ()
    """one label per file (default: the file's folder)"""
    target: float | None = None
    """a horizontal line at the solved threshold"""
    budget: float | None = None
    """a vertical line at a real-step budget"""
    out: Path = Path("sample_efficiency.png")
    """the figure"""


def curves(experiment: dict) -> list[tuple[int, list[int], list[float]]]:
    """(seed, real env steps, real returns) per seed: one point per round, else the final one."""
    out = []
    for r in sorted(experiment["rows"], key=lambda r: r["seed"]):
        rounds = r.get("rounds") or [{"real_env_steps": r["real_env_steps"], "mean_return": r["mean_return"]}]
        if any(x.get("real_env_steps") is None for x in rounds):
            raise VmavcError(f"seed {r['seed']}: an evaluation without its real env steps (an older episode file)")
        out.append((int(r["seed"]), [int(x["real_env_steps"]) for x in rounds], [float(x["mean_return"]) for x in rounds]))
    return out


def main(cfg: Config) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if cfg.labels and len(cfg.labels) != len(cfg.experiments):
        raise VmavcError(f"{len(cfg.labels)} labels for {len(cfg.experiments)} experiment files")
    fig, ax = plt.subplots(figsize=(8, 5))
    for k, path in enumerate(cfg.experiments):
        if not Path(path).is_file():
            raise VmavcError(f"no experiment results at {path}: run tools/experiment.py first")
        label = cfg.labels[k] if cfg.labels else Path(path).parent.name
        colour = f"C{k}"
        finals = []
        for seed, steps, returns in curves(json.loads(Path(path).read_text())):
            ax.plot(steps, returns, "o-", color=colour, alpha=0.6, lw=1, ms=4)
            ax.annotate(str(seed), (steps[-1], returns[-1]), fontsize=7, color=colour, xytext=(3, 2), textcoords="offset points")
            finals.append((steps[-1], returns[-1]))
        f = np.array(finals)
        ax.plot(f[:, 0].mean(), f[:, 1].mean(), "D", color=colour, ms=9, mec="black",
                label=f"{label}: mean {f[:, 1].mean():.1f} over {len(f)} seeds")
    if cfg.target is not None:
        ax.axhline(cfg.target, color="grey", ls="--", lw=1, label=f"solved at {cfg.target:g}")
    if cfg.budget is not None:
        ax.axvline(cfg.budget, color="grey", ls=":", lw=1, label=f"budget {cfg.budget:,.0f} steps")
    ax.set_xscale("log")
    ax.set_xlabel("real env steps behind the world model (log scale)")
    ax.set_ylabel("real mean return (100 held-out episodes)")
    ax.set_title("real return against real steps; lines: a seed's rounds")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    fig.tight_layout()
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(cfg.out) as tmp:
        fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight")
    plt.close(fig)
    print(f"sample efficiency: {cfg.out}")
    return cfg.out


if __name__ == "__main__":
    run_tool(main, Config)
