"""Reference policies for the penetration mission: :func:`scripted_policy`, a hand-written
planner reading the true state (a cost-to-go field plus a short lookahead). Its success
rate beside the random floor's is measured through the real-env loop
(:func:`vmavc.agents.evaluate.evaluate_policy`).
"""

from __future__ import annotations

import functools
import heapq
import math

import numpy as np

from vmavc.envs.penetration.dynamics import MAP_SIZE, SPEED, TARGET_RADIUS, advance

FIELD_CELL = 20.0  # metres, grid of the cost-to-go field
FIELD_DANGER = 40.0  # extra cost per metre inside an engagement circle
FIELD_MARGIN = 50.0  # danger ramps from 0 at r_engage + margin to full at r_engage
FIELD_EDGE = 40.0  # metres from the map edge where an edge penalty ramps in
LOOKAHEAD = 10  # steps simulated per candidate manoeuvre


def _cost_density(x: float, y: float, sites) -> float:
    """Cost per metre of flying through ``(x, y)`` for the scripted policy's planner."""
    c = 1.0
    for sx, sy, _, r_e in sites:
        d = math.hypot(x - sx, y - sy)
        if d < r_e + FIELD_MARGIN:
            c += FIELD_DANGER * min(1.0, (r_e + FIELD_MARGIN - d) / FIELD_MARGIN)
    edge = min(x, y, MAP_SIZE - x, MAP_SIZE - y)
    if edge < FIELD_EDGE:
        c += FIELD_DANGER * min(1.0, (FIELD_EDGE - edge) / FIELD_EDGE)
    return c


@functools.lru_cache(maxsize=16)
def _cost_to_go(target: tuple[float, float], sites: tuple) -> np.ndarray:
    """Dijkstra cost-to-go (weighted metres to the target circle) on a FIELD_CELL grid,
    ``(n, n)`` indexed ``[row = y cell, col = x cell]``."""
    n = int(MAP_SIZE / FIELD_CELL)
    centres = (np.arange(n) + 0.5) * FIELD_CELL
    dens = np.array([[_cost_density(cx, cy, sites) for cx in centres] for cy in centres])
    field = np.full((n, n), np.inf)
    heap = []
    for i in range(n):
        for j in range(n):
            if math.hypot(centres[j] - target[0], centres[i] - target[1]) <= TARGET_RADIUS - 10.0:
                field[i, j] = 0.0
                heap.append((0.0, i, j))
    heapq.heapify(heap)
    steps = [(di, dj, FIELD_CELL * math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
    while heap:
        f, i, j = heapq.heappop(heap)
        if f > field[i, j]:
            continue
        for di, dj, length in steps:
            a, b = i + di, j + dj
            if 0 <= a < n and 0 <= b < n:
                nf = f + length * 0.5 * (dens[i, j] + dens[a, b])
                if nf < field[a, b]:
                    field[a, b] = nf
                    heapq.heappush(heap, (nf, a, b))
    return field


def _field_at(field: np.ndarray, x: float, y: float) -> float:
    """Bilinear interpolation of the cost-to-go at ``(x, y)``."""
    n = field.shape[0]
    u = min(max(x / FIELD_CELL - 0.5, 0.0), n - 1.0)
    v = min(max(y / FIELD_CELL - 0.5, 0.0), n - 1.0)
    j0, i0 = min(int(u), n - 2), min(int(v), n - 2)
    fu, fv = u - j0, v - i0
    return float(
        (1 - fv) * ((1 - fu) * field[i0, j0] + fu * field[i0, j0 + 1])
        + fv * ((1 - fu) * field[i0 + 1, j0] + fu * field[i0 + 1, j0 + 1])
    )


def scripted_policy(info: dict) -> int:
    """Hand-written reference that reads the true state in ``info`` (never the pixels).

    Plans a cost-to-go field to the target once per map (Dijkstra on a 20 m grid where an
    engagement circle, plus a 50 m margin, costs up to 41x a free metre and the map edge is
    penalised), then every step simulates the manoeuvres "turn left/right for j = 1..8
    steps, then fly straight" and "straight" over 10 steps and picks the first action of
    the cheapest (path cost so far + cost-to-go at the end; leaving the map is infinite).
    """
    target = tuple(info["target"])
    sites = tuple(tuple(s) for s in info["sites"])
    field = _cost_to_go(target, sites)
    best_a, best_c = 1, math.inf
    for a, turns in [(1, 0)] + [(a, j) for a in (0, 2) for j in range(1, 9)]:
        x, y, hdg = info["x"], info["y"], info["heading"]
        cost = 0.0
        for k in range(LOOKAHEAD):
            x, y, hdg = advance(x, y, hdg, a if k < turns else 1, wrap=False)
            if not (0.0 <= x <= MAP_SIZE and 0.0 <= y <= MAP_SIZE):
                cost = math.inf
                break
            cost += SPEED * _cost_density(x, y, sites)
            if math.hypot(x - target[0], y - target[1]) <= TARGET_RADIUS:
                break
        else:
            cost += _field_at(field, x, y)
        if cost < best_c - 1e-9:
            best_a, best_c = a, cost
    return best_a
