"""The static page: its data from a smoke run, its tables, and, in a real headless Chromium,
the slider moving the frames and the readout."""

from __future__ import annotations

import json
import re
import shutil

import pytest

from vmavc.views.viewer import episode_view, markdown_tables, write_page

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def test_markdown_tables_to_html():
    md = "# Results\n\nsome words\n\n| method | CartPole-v0 |\n|---|---|\n| VMAV-C | 200.0 [200.0, 200.0]<br>IQM 200.0 |\n"
    out = markdown_tables(md)
    assert "<h2>Results</h2>" in out and "<p>some words</p>" in out
    assert "<tr><th>method</th><th>CartPole-v0</th></tr>" in out
    assert "<td>200.0 [200.0, 200.0]<br>IQM 200.0</td>" in out and "---" not in out


@pytest.fixture(scope="module")
def page(smoke_run, tmp_path_factory):
    ck, ep = smoke_run / "checkpoints" / "cartpole", smoke_run / "data" / "cartpole" / "episodes.h5"
    view = episode_view(ck, ep, "cartpole")
    out = write_page([view], tmp_path_factory.mktemp("page") / "page.html", "| a | b |\n|---|---|\n| 1 | 2 |\n")
    return view, out


def test_page_holds_every_step(page):
    view, out = page
    assert view["labels"] == ["real", "VAE", "dream"] and view["steps"] >= 5
    assert all(len(f) == view["steps"] for f in view["frames"]) and len(view["p_done"]) == view["steps"]
    assert len(view["attention"]) == view["steps"] and all(abs(sum(a) - 1) < 1e-3 for a in view["attention"])
    text = out.read_text()
    data = json.loads(re.search(r"<script id='data' type='application/json'>(.*?)</script>", text, re.S).group(1))
    assert data[0]["frames"][2][1].startswith("data:image/png;base64,")
    assert "<td>1</td><td>2</td>" in text and "http" not in text.split("<script>")[0]  # no network needed


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed: apt-get install chromium (CI installs it)")
def test_slider_moves_frames_and_readout_in_chromium(page, tmp_path):
    playwright = pytest.importorskip("playwright.sync_api", reason="playwright is not installed: pip install playwright")
    view, out = page
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            tab = browser.new_page()
            errors = []
            tab.on("pageerror", lambda e: errors.append(str(e)))
            tab.goto(out.as_uri())
            readout = tab.locator("#env0 .readout")
            dream = tab.locator("#env0 .frames img").nth(2)
            assert readout.text_content().startswith(f"t = 0 / {view['steps'] - 1}")
            before = dream.get_attribute("src")
            assert before == view["frames"][2][0]
            t = view["steps"] - 1
            tab.locator("#env0 input[type=range]").fill(str(t))
            assert readout.text_content().startswith(f"t = {t} / {t} | dream p(done) {view['p_done'][t]:.3f}")
            assert dream.get_attribute("src") == view["frames"][2][t] != before
            bars = tab.locator("#env0 .attention div")
            assert bars.count() == len(view["attention"][t])
            tab.screenshot(path=str(tmp_path / "viewer.png"))
            assert (tmp_path / "viewer.png").stat().st_size > 5000
            assert errors == []
        finally:
            browser.close()
