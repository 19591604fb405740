"""make play, headless: key events posted to the pygame loop move the dream with those
actions, switch to the real env, hand over to the controller and back; the recording holds
every frame shown."""

from __future__ import annotations

import os
import shutil

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from conftest import one_error_line, run_inproc

from vmavc import VmavcError
from vmavc.run import Run
from vmavc.views.play import DreamPlay, run


def _post(*names):
    import pygame

    for n in names:
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.key.key_code(n)))


def test_keys_drive_the_dream_switch_views_and_hand_over(smoke_run, tmp_path):
    import pygame

    assert os.environ["SDL_VIDEODRIVER"] == "dummy"
    s = DreamPlay(smoke_run / "checkpoints" / "cartpole", "cartpole", seed=3)
    assert s.keys == ("left", "right")
    pygame.display.init()
    _post("right", "right", "left")  # three steps by the person: actions 1, 1, 0
    run(s, max_frames=1)
    assert [(h.action, h.by) for h in s.history] == [(1, "person"), (1, "person"), (0, "person")]
    assert s.t == 3 and s.view == "dream" and 0.0 <= s.p_done <= 1.0
    for actions, same in (((1, 1, 0), True), ((0, 0, 0), False)):  # the dream moved with exactly those actions
        other = DreamPlay(smoke_run / "checkpoints" / "cartpole", "cartpole", seed=3)
        for a in actions:
            other.step(a)
        assert torch.equal(other.z_dream, s.z_dream) is same
    dream_frame = s.shown[-1]
    assert dream_frame.shape == ((48 + 6) * 4, 80 * 4, 3)  # the dream's decoding, scaled up, and the p(done) bar

    pygame.display.init()
    _post("tab")  # the real env at the same moment: its frame beside the VAE's view
    run(s, max_frames=1)
    assert s.view == "real" and s.shown[-1].shape == ((48 + 6) * 4, (2 * 80 + 2) * 4, 3)

    pygame.display.init()
    _post("c")  # the controller takes over: one step per frame
    run(s, max_frames=3)
    assert s.driver == "controller" and [h.by for h in s.history[3:]] == ["controller"] * 3
    pygame.display.init()
    _post("c", "+", "+", "-", "left")  # and hands back; the temperature moves in steps of 0.1
    run(s, max_frames=1)
    assert s.driver == "person" and s.temperature == pytest.approx(1.1)
    assert s.history[-1].by == "person" and s.history[-1].action == 0 and len(s.history) == 7

    pygame.display.init()
    _post("r", "q")
    out = tmp_path / "play.gif"
    run(s, max_frames=50, record=out)
    assert s.t == 0 and s.episode == 1  # a new episode
    gif = iio.imread(out, index=None)
    assert len(gif) == len(s.shown) == 1 + 1 + 3 + 1 + 1  # one frame per loop pass, all recorded
    first = gif[0][: dream_frame.shape[0], : dream_frame.shape[1], :3].astype(int)
    assert np.abs(first - dream_frame).mean() < 4  # the frame shown (up to the GIF's palette)
    assert np.abs(gif[1].astype(int)[..., :3] - gif[0].astype(int)[..., :3]).mean() > 4  # then the real view


def test_play_needs_a_world_model(tmp_path):
    with pytest.raises(VmavcError, match="no trained world model for cartpole"):
        DreamPlay(tmp_path, "cartpole")
    line = one_error_line(run_inproc("play.py", "--root", tmp_path))
    assert "no trained world model" in line and "make pipeline ENV=cartpole" in line


def test_handing_over_needs_a_controller(smoke_run, tmp_path):
    ck = tmp_path / "ck"
    shutil.copytree(smoke_run / "checkpoints" / "cartpole", ck)
    Run(ck).controller().unlink()
    s = DreamPlay(ck, "cartpole")
    with pytest.raises(VmavcError, match=f"no {Run(ck).controller().name}"):
        s.control("controller")
    with pytest.raises(VmavcError, match="outside"):
        s.step(2)
    with pytest.raises(VmavcError, match="nothing was shown"):
        s.write(tmp_path / "x.gif")
    s.show()
    with pytest.raises(VmavcError, match=r"\.gif or \.mp4"):
        s.write(tmp_path / "x.avi")
