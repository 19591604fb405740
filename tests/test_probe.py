"""The state probe: R^2 by hand on a tiny problem with a known answer, and on a real run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vmavc.train.probe import in_range_probe, linear_probe, mlp_probe


def test_linear_probe_known_answers():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((400, 3))
    exact = 2.0 * x[:, 0] - x[:, 2] + 5.0  # a linear read-out of x: R^2 = 1
    noise = rng.standard_normal(400)  # independent of x: R^2 about 0 (at most slightly below or above)
    half = 0.5 * x[:, 1] + 0.5 * rng.standard_normal(400)  # signal variance 0.25 of 0.5: R^2 = 0.5
    y = np.stack([exact, noise, half], axis=1)
    r2 = linear_probe(x[:300], y[:300], x[300:], y[300:])
    assert r2[0] == pytest.approx(1.0, abs=1e-9)
    assert abs(r2[1]) < 0.05
    assert r2[2] == pytest.approx(0.5, abs=0.12)


def test_mlp_probe_reads_what_a_line_cannot():
    # an angle wrapped onto a circle: x = (cos t, sin t); y = cos 2t is no linear function of x
    # (linear R^2 about 0) but a smooth one (the MLP reads it); independent noise stays near 0
    rng = np.random.default_rng(1)
    t = rng.uniform(-np.pi, np.pi, 3000)
    x = np.stack([np.cos(t), np.sin(t)], axis=1)
    y = np.stack([np.cos(2 * t), rng.standard_normal(3000)], axis=1)
    lin = linear_probe(x[:2400], y[:2400], x[2400:], y[2400:])
    mlp = mlp_probe(x[:2400], y[:2400], x[2400:], y[2400:], epochs=40)
    assert abs(lin[0]) < 0.05 and mlp[0] > 0.95
    assert mlp[1] < 0.05


def test_linear_probe_by_hand():
    # one latent, y = x on the train rows -> the fit is y_hat = x; test y = (1, 3), x = (2, 2):
    # SSE = (1-2)^2 + (3-2)^2 = 2; SST against the train mean 1.5: 0.25 + 2.25 = 2.5 -> R^2 = 1 - 2/2.5 = 0.2
    r2 = linear_probe(np.array([[1.0], [2.0]]), np.array([[1.0], [2.0]]), np.array([[2.0], [2.0]]),
                      np.array([[1.0], [3.0]]))
    assert r2[0] == pytest.approx(0.2)


def test_in_range_probe_by_hand():
    # train x = y = (0, 1, 2): the fit is y_hat = x. Test x = (1, 1.5, 9), y = (1, 1.5, 3): the third
    # row lies outside the training range [0, 2] and is mispredicted by 6.
    xtr = ytr = np.array([[0.0], [1.0], [2.0]])
    xte, yte = np.array([[1.0], [1.5], [9.0]]), np.array([[1.0], [1.5], [3.0]])
    # all rows: SSE 36, SST against the train mean 1: 0 + 0.25 + 4 -> 1 - 36 / 4.25
    assert linear_probe(xtr, ytr, xte, yte)[0] == pytest.approx(1 - 36 / 4.25)
    r2, outside = in_range_probe(xtr, ytr, xte, yte)
    assert r2[0] == pytest.approx(1.0) and outside[0] == pytest.approx(1 / 3)  # the two rows inside: exact
    r2, outside = in_range_probe(xtr, ytr, np.array([[9.0]]), np.array([[3.0]]))
    assert np.isnan(r2[0]) and outside[0] == 1.0  # nothing inside the range: no figure, not a 0 or a 1


def test_probe_on_a_run(smoke_run):
    report = json.loads((smoke_run / "checkpoints" / "cartpole" / "probe.json").read_text())
    assert list(report["r2"]) == ["x", "x_dot", "cos_theta", "sin_theta", "theta_dot"]
    assert report["position_like"] == ["x", "cos_theta", "sin_theta"] and set(report["position_like_met"]) == {
        "x", "cos_theta", "sin_theta"}
    assert all(np.isfinite(v) and v <= 1.0 for v in report["r2"].values())
    assert set(report["r2_in_train_range"]) == set(report["test_outside_train_range"]) == set(report["r2"])
    assert all(0.0 <= v <= 1.0 for v in report["test_outside_train_range"].values())
    assert 0 < report["recon_mse_per_pixel"] and 0 < report["mean_frame_mse_per_pixel"]
    assert report["train_frames"] + report["test_frames"] > 600
    assert (smoke_run / "checkpoints" / "cartpole" / "probe.png").stat().st_size > 3000
