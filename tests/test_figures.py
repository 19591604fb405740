"""The dream's filmstrip (vmavc.views.figures.write_outputs): one row of frames per panel at
evenly spaced steps, each cell the frame's own pixels, over the p(done) strip; and the GIF."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest

from vmavc import VmavcError
from vmavc.views.figures import strip_steps, write_outputs

H, W = 12, 20
ROW_COLOURS = [(255, 0, 255), (0, 255, 255), (255, 255, 0)]  # real, VAE, dream: colours no plot line uses
SHOWN, HIDDEN = (0, 255, 0), (255, 128, 0)


def result(n: int, rows: int = 3) -> dict:
    """A compare-like result: each panel's frames filled with its row colour; at step 3 (a
    column of an 8-column strip of 20 steps) a block of SHOWN in the real frame, at step 1 (no
    column) a block of HIDDEN."""
    panels = [np.tile(np.array(c, np.uint8), (n, H, W, 1)) for c in ROW_COLOURS[-rows:]]
    panels[0][3, 2:6, 2:6] = SHOWN
    panels[0][1, 2:6, 2:6] = HIDDEN
    labels = ["real", "VAE", "dream"][-rows:]
    r = {"panels": panels, "p_done": list(np.linspace(0, 1, n)), "reward": [0.0] + [1.0] * (n - 1), "labels": labels,
         "title": "CartPole-v0 (cartpole): real test episode 7"}
    if rows == 3:
        r["terminated"] = True
    return r


def runs(line: np.ndarray, colours) -> list[tuple]:
    """The colours (of ``colours``) met along a line of pixels, one entry per unbroken run."""
    out, prev = [], None
    for px in map(tuple, line[:, :3].tolist()):
        c = px if px in colours else None
        if c is not None and c != prev:
            out.append(c)
        prev = c
    return out


def has(img: np.ndarray, colour) -> np.ndarray:
    return np.all(img[..., :3] == colour, axis=-1)


def test_filmstrip_rows_columns_and_frame_pixels(tmp_path):
    gif, png = write_outputs(result(20), tmp_path / "dream_compare.gif")
    assert png == tmp_path / "dream_compare.png" and len(iio.imread(gif, index=None)) == 20  # the GIF: every step
    img = iio.imread(png)
    steps = strip_steps(20, 8)
    assert steps.tolist() == [0, 3, 5, 8, 11, 14, 16, 19]
    first_col = np.flatnonzero(has(img, ROW_COLOURS[0]).any(0))[0] + 3
    assert runs(img[:, first_col], ROW_COLOURS) == ROW_COLOURS  # real over VAE over dream
    real_row = np.flatnonzero(has(img, ROW_COLOURS[0]).any(1))
    middle = img[(real_row[0] + real_row[-1]) // 2]
    assert len(runs(middle, ROW_COLOURS)) == 8  # a cell per column
    # the frame's own pixels, scaled up: step 3's block in the second column, step 1's nowhere
    ys, xs = np.nonzero(has(img, SHOWN))
    assert len(ys) >= 16 * 16 and real_row[0] <= ys.min() and ys.max() <= real_row[-1]
    assert runs(img[ys[0], : xs.min()], ROW_COLOURS) == [ROW_COLOURS[0]] * 2  # the second column
    assert not has(img, HIDDEN).any()


def test_filmstrip_grows_with_its_columns(tmp_path):
    widths = {}
    for cols in (3, 8):
        img = iio.imread(write_outputs(result(20), tmp_path / f"c{cols}.gif", columns=cols)[1])
        row = np.flatnonzero(has(img, ROW_COLOURS[0]).any(1))
        assert len(runs(img[row[len(row) // 2]], ROW_COLOURS)) == cols
        widths[cols] = img.shape[1]
    assert widths[8] > widths[3]
    short = iio.imread(write_outputs(result(4), tmp_path / "short.gif")[1])  # fewer steps than columns: one per step
    row = np.flatnonzero(has(short, ROW_COLOURS[0]).any(1))
    assert len(runs(short[row[len(row) // 2]], ROW_COLOURS)) == 4 and short.shape[1] < widths[8]


def test_free_mode_writes_the_dream_row_alone(tmp_path):
    three = iio.imread(write_outputs(result(20), tmp_path / "compare.gif")[1])
    r = result(20, rows=1)  # free's result: the dream's panel alone
    r["panels"][0][3, 2:6, 2:6] = SHOWN
    one = iio.imread(write_outputs(r, tmp_path / "free.gif")[1])
    col = np.flatnonzero(has(one, ROW_COLOURS[2]).any(0))[0] + 3
    assert runs(one[:, col], ROW_COLOURS) == [ROW_COLOURS[2]]
    assert not has(one, ROW_COLOURS[0]).any() and not has(one, ROW_COLOURS[1]).any()
    assert has(one, SHOWN).any() and one.shape[1] == three.shape[1] and one.shape[0] < three.shape[0]


def test_strip_steps():
    assert strip_steps(1).tolist() == [0]
    assert strip_steps(100, 5).tolist() == [0, 25, 50, 74, 99]
    with pytest.raises(VmavcError, match="needs frames"):
        strip_steps(0)
