"""A page to look at: one static HTML file, no server, no network.

Per env with a trained world model: one real test episode frame by frame, the VAE's view of
each frame and the dream run open-loop from the same start under the same actions
(:func:`vmavc.views.figures.compare`), with a slider and play/pause; under them the
dream's p(done) and reward at the slider's step (and over the whole episode), and the AVF's
attention weights over its window of hidden states at that step
(:func:`vmavc.views.figures.attention_weights`). Then the results tables (markdown pipe
tables, e.g. ``runs/report.md``). Frames are embedded as PNG data URIs; ``#frame=N`` in the
address opens the page at step N (every env's slider).
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np
from PIL import Image

from vmavc.envs.registry import env_names, get_spec
from vmavc.errors import VmavcError
from vmavc.io import atomic_write_text
from vmavc.run import Run
from vmavc.views.figures import attention_weights, compare


def _png(img: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img)).save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def episode_view(ckpt_dir: Path, episodes_path: Path, env: str, *, seed: int = 0, max_steps: int = 300) -> dict:
    """What the page shows of one env (JSON-ready): per step the three frames, the dream's
    p(done) and reward, the AVF's attention weights (where the run has an AVF)."""
    r = compare(Path(ckpt_dir), Path(episodes_path), None, 1.0, seed, env)
    n = min(min(len(p) for p in r["panels"]), max_steps + 1)
    view = {"env": env, "title": get_spec(env).gym_id, "episode": r["episode"], "steps": n,
            "labels": r["labels"], "frames": [[_png(p[t]) for t in range(n)] for p in r["panels"]],
            "p_done": [round(float(x), 4) for x in r["p_done"][:n]],
            "reward": [None if np.isnan(x) else round(float(x), 4) for x in r["reward"][:n]]}
    if Run(ckpt_dir).attention_critic.exists():  # the run has an AVF
        a = attention_weights(Path(ckpt_dir), Path(episodes_path), r["episode"], env)
        view["attention"] = [[round(float(x), 4) for x in row] for row in a["alpha"][:n].tolist()]
    return view


def trained_runs(roots) -> list[tuple[Path, Path, str]]:
    """(checkpoint folder, episode file, env) of every env with a trained world model under the
    run ``roots`` (each holding ``checkpoints/<env>/`` and ``data/<env>/``: :meth:`Run.of`)."""
    found = []
    for root in roots:
        for env in env_names():
            run = Run.of(root, env)
            if run.vae.exists() and run.mdnrnn.exists() and run.episodes.exists():
                found.append((run.ckpt, run.episodes, env))
    return found


def views_of(roots, seed: int = 0) -> list[dict]:
    """:func:`episode_view` of every trained env under ``roots``; an error where there is none."""
    found = trained_runs(roots)
    if not found:
        raise VmavcError(f"no trained world model under {', '.join(map(str, roots))} (no checkpoints/<env>/ with a "
                         "trained V and M beside data/<env>/ episodes): run `make pipeline` first")
    return [episode_view(ck, ep, env, seed=seed) for ck, ep, env in found]


def markdown_tables(md: str) -> str:
    """Markdown headings and pipe tables -> HTML (what a results file holds); other lines as paragraphs."""
    out, rows = [], []

    def flush():
        if rows:
            head, body = rows[0], [r for r in rows[1:] if not set("".join(r)) <= set("-: ")]
            out.append("<table><tr>" + "".join(f"<th>{c}</th>" for c in head) + "</tr>"
                       + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in body) + "</table>")
            rows.clear()

    for line in md.splitlines():
        s = line.strip()
        if s.startswith("|"):
            rows.append([html.escape(c.strip()).replace("&lt;br&gt;", "<br>") for c in s.strip("|").split("|")])
            continue
        flush()
        if s.startswith("#"):
            level = min(len(s) - len(s.lstrip("#")) + 1, 4)
            out.append(f"<h{level}>{html.escape(s.lstrip('#').strip())}</h{level}>")
        elif s:
            out.append(f"<p>{html.escape(s)}</p>")
    flush()
    return "\n".join(out)


_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; }
.env { margin-bottom: 2.5em; }
.frames { display: flex; gap: 12px; align-items: flex-start; }
.frames figure { margin: 0; text-align: center; }
.frames img { width: 320px; image-rendering: pixelated; border: 1px solid #999; }
.controls { margin: 8px 0; display: flex; gap: 10px; align-items: center; }
.controls input[type=range] { width: 420px; }
.readout { font-family: monospace; }
.attention { display: flex; align-items: flex-end; height: 60px; gap: 2px; margin-top: 6px; }
.attention div { width: 14px; background: #3b7dd8; }
table { border-collapse: collapse; margin: 0.6em 0; }
td, th { border: 1px solid #bbb; padding: 3px 6px; font-size: 13px; }
"""

_SCRIPT = """
const views = JSON.parse(document.getElementById('data').textContent);
function fmt(x) { return x === null ? 'n/a' : x.toFixed(3); }
function chart(svg, v, t) {
  const w = 420, h = 60, n = v.steps;
  const pts = v.p_done.map((p, i) => `${(i / Math.max(1, n - 1)) * w},${h - p * h}`).join(' ');
  svg.innerHTML = `<polyline fill="none" stroke="#d33" points="${pts}"/>` +
    `<line x1="${(t / Math.max(1, n - 1)) * w}" x2="${(t / Math.max(1, n - 1)) * w}" y1="0" y2="${h}" stroke="#333"/>`;
}
function show(i, t) {
  const v = views[i], root = document.getElementById('env' + i);
  t = Math.max(0, Math.min(v.steps - 1, t));
  root.querySelector('input[type=range]').value = t;
  root.querySelectorAll('.frames img').forEach((img, k) => { img.src = v.frames[k][t]; });
  root.querySelector('.readout').textContent =
    `t = ${t} / ${v.steps - 1} | dream p(done) ${fmt(v.p_done[t])} | dream reward ${fmt(v.reward[t])}`;
  const att = root.querySelector('.attention');
  if (v.attention) {
    const top = Math.max(...v.attention[t]);  // bars scaled to the step's largest weight
    att.innerHTML = v.attention[t].map(
      a => `<div title="${a.toFixed(3)}" style="height:${Math.max(1, a / top * 60)}px"></div>`).join('');
  }
  chart(root.querySelector('svg'), v, t);
  root.dataset.t = t;
}
const timers = {};
views.forEach((v, i) => {
  const root = document.getElementById('env' + i);
  root.querySelector('input[type=range]').addEventListener('input', e => show(i, +e.target.value));
  root.querySelector('button').addEventListener('click', e => {
    if (timers[i]) { clearInterval(timers[i]); timers[i] = null; e.target.textContent = 'play'; return; }
    e.target.textContent = 'pause';
    timers[i] = setInterval(() => show(i, (+root.dataset.t + 1) % v.steps), 66);
  });
  const m = location.hash.match(/frame=(\\d+)/);
  show(i, m ? +m[1] : 0);
});
"""


def write_page(views: list[dict], out: Path, tables_md: str | None = None, title: str = "vmavc") -> Path:
    """The page: every view, then the tables -> ``out`` (atomically)."""
    parts = []
    for i, v in enumerate(views):
        figures = "".join(f"<figure><img alt='{html.escape(lab)}'><figcaption>{html.escape(lab)}</figcaption></figure>"
                          for lab in v["labels"])
        att = ("<div>AVF attention over its window of hidden states (oldest left, h_t right; the largest weight full height):</div>"
               "<div class='attention'></div>") if "attention" in v else "<div>(no AVF in this run)</div>"
        parts.append(f"<section class='env' id='env{i}'><h2>{html.escape(v['title'])}: real test episode "
                     f"{v['episode']}, its VAE view and the dream from the same start and actions</h2>"
                     f"<div class='frames'>{figures}</div><div class='controls'><button>play</button>"
                     f"<input type='range' min='0' max='{v['steps'] - 1}' value='0'><span class='readout'></span></div>"
                     f"<div>dream p(done) over the episode:</div><svg width='420' height='60'></svg>{att}</section>")
    tables = f"<section><h2>Results</h2>{markdown_tables(tables_md)}</section>" if tables_md else ""
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{_STYLE}</style></head><body><h1>{html.escape(title)}</h1>{''.join(parts)}{tables}"
            f"<script id='data' type='application/json'>{json.dumps(views)}</script><script>{_SCRIPT}</script>"
            "</body></html>")
    return atomic_write_text(out, page)
