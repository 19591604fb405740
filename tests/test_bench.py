"""The benchmarks run and report what they promise, on tiny settings (their figures are
measured by running them, not here)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _tool(name: str):
    key = f"tools_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, REPO / "tools" / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[key] = mod
        spec.loader.exec_module(mod)
    return sys.modules[key]


def test_bench_dream_compares_the_full_step_with_the_bare_cell(tmp_path, capsys, monkeypatch):
    bench = _tool("bench_dream")
    monkeypatch.chdir(tmp_path)  # no checkpoints/cartpole here and none given: an untrained model of the default size
    out = bench.main(bench.Config(env="cartpole", batch=16, rounds=2, steps=2, batches=(4,),
                                  seconds=0.05, real_steps=5))
    for key in ("bare_LSTM_cell", "the_dreams_cell", "full_dream_step", "real", "dream_4"):
        assert out[key] > 0
    assert out["ratio"] == pytest.approx(out["full_dream_step"] / out["bare_LSTM_cell"])
    text = capsys.readouterr().out
    assert "full dream step / bare LSTM cell" in text and "target >= 0.90" in text


def test_interleaved_takes_medians_over_rounds():
    bench = _tool("bench_dream")
    calls = []
    sec = bench.interleaved({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, rounds=3, steps=2)
    assert set(sec) == {"a", "b"} and all(v >= 0 for v in sec.values())
    assert calls[6:] == ["a", "a", "b", "b"] * 3  # after the warm-up, a's and b's steps alternate by round


def test_bench_collect_measures_raw_and_every_worker_count(capsys):
    bench = _tool("bench_collect")
    out = bench.main(bench.BenchConfig(env="cartpole", episodes=3, raw_frames=30, workers=(1, 2), repeats=1))
    assert out["raw"] > 0 and out["workers_1"] > 0 and out["workers_2"] > 0
    assert len(out["workers_2_all"]) == 1
    assert "collect, 2 worker(s)" in capsys.readouterr().out


def test_sample_efficiency_draws_each_seed_through_its_rounds(tmp_path):
    import json

    from vmavc.errors import VmavcError

    tool = _tool("sample_efficiency")
    rows = [{"seed": 2, "mean_return": 150.0, "real_env_steps": 900,
             "rounds": [{"mean_return": 100.0, "real_env_steps": 700}, {"mean_return": 150.0, "real_env_steps": 900}]},
            {"seed": 1, "mean_return": 200.0, "real_env_steps": 5000, "rounds": []}]
    (tmp_path / "e.json").write_text(json.dumps({"env": "cartpole", "rows": rows}))
    assert tool.curves({"rows": rows}) == [(1, [5000], [200.0]), (2, [700, 900], [100.0, 150.0])]
    out = tool.main(tool.Config(experiments=(tmp_path / "e.json",), target=195, budget=1000, out=tmp_path / "f.png"))
    assert out.stat().st_size > 5000
    with pytest.raises(VmavcError, match="labels"):
        tool.main(tool.Config(experiments=(tmp_path / "e.json",), labels=("a", "b"), out=tmp_path / "g.png"))
    with pytest.raises(VmavcError, match="no experiment results"):
        tool.main(tool.Config(experiments=(tmp_path / "none.json",), out=tmp_path / "g.png"))
    rows[0]["rounds"][0]["real_env_steps"] = None
    with pytest.raises(VmavcError, match="without its real env steps"):
        tool.curves({"rows": rows})
