"""Drawing the penetration mission with pygame (imported only when drawing): the top-down frame
(the env's observation and ``render()``), the aircraft's egocentric view with its bearing tape,
and the pygame window, as :class:`DrawingMixin`'s methods of :class:`PenetrationEnv`.
"""

from __future__ import annotations

import math
import os
import sys

import gymnasium as gym
import numpy as np

from vmavc.envs.penetration.dynamics import MAP_SIZE, TARGET_RADIUS, ego_offset, relative_bearing

COLOR_BACKGROUND = (24, 32, 48)
COLOR_RADAR = (40, 72, 112)
COLOR_ENGAGE = (200, 50, 50)
COLOR_TARGET = (60, 200, 80)
COLOR_AIRCRAFT = (255, 255, 255)
COLOR_FUEL = (240, 200, 40)
COLOR_FUEL_EMPTY = (72, 72, 72)
COLOR_OFF_MAP = (110, 110, 110)  # egocentric view only: outside the map
EGO_VIEW = 1200.0  # metres across the egocentric view
EGO_BEHIND = 0.2  # share of it behind the aircraft
EGO_PIP = 3  # pixels: side of the square marking the bearing of a target out of view
COLOR_TAPE = (0, 0, 0)  # egocentric view only: the bearing tape's strip
# aircraft triangle in metres around its position: nose ahead, two tail corners behind
AIRCRAFT_NOSE, AIRCRAFT_TAIL, AIRCRAFT_HALF_WIDTH = 70.0, 25.0, 26.0
FUEL_BAR_FRACTION = 1.0 / 32.0  # gauge height as a fraction of the frame height (>= 2 px)

_WE_SET_DUMMY_DRIVER = False


def _import_pygame(window: bool = False):
    """Import pygame for drawing (gymnasium's pattern: only when drawing).

    Off-screen drawing never opens a display, so ``SDL_VIDEODRIVER`` defaults to ``dummy``.
    For a window the dummy driver is removed again where this module set it and a display
    exists; on a Linux machine without ``DISPLAY``/``WAYLAND_DISPLAY`` it stays (a headless
    "window", as in tests).
    """
    global _WE_SET_DUMMY_DRIVER
    headless = sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )
    if "SDL_VIDEODRIVER" not in os.environ and (headless or not window):
        os.environ["SDL_VIDEODRIVER"] = "dummy"
        _WE_SET_DUMMY_DRIVER = True
    if window and not headless and _WE_SET_DUMMY_DRIVER:
        if os.environ.get("SDL_VIDEODRIVER") == "dummy":
            del os.environ["SDL_VIDEODRIVER"]
        _WE_SET_DUMMY_DRIVER = False
    try:
        import pygame
    except ImportError as e:  # pragma: no cover
        raise gym.error.DependencyNotInstalled(
            'pygame is not installed, run `pip install "gymnasium[classic-control]"`'
        ) from e
    return pygame


def world_to_pixel(x: float, y: float, size: tuple[int, int]) -> tuple[float, float]:
    """Map position (m) -> continuous pixel coordinates ``(col, row)`` in a frame of
    ``size = (H, W)``. North is up: row 0 is y = MAP_SIZE. The pixel holding the point is
    ``(int(row), int(col))`` (clip to the frame at the far edges)."""
    h, w = size
    return x * w / MAP_SIZE, (MAP_SIZE - y) * h / MAP_SIZE


class DrawingMixin:
    """The drawing methods of :class:`PenetrationEnv`. They read the env's true state
    (``x``, ``y``, ``heading``, ``fuel``, ``target``, ``sites``) and ``render_size``,
    ``metadata``; :meth:`_init_drawing` sets up the surface cache and the window's fields."""

    def _init_drawing(self) -> None:
        self._surfaces: dict = {}
        self.window = None
        self.clock = None

    # ---- the pygame window ("human" mode) -------------------------------------------------
    def _show_window(self) -> None:
        """Draw the top-down frame at ``render_size`` into the window (opened on first use)."""
        pygame = _import_pygame(window=True)
        h, w = self.render_size
        if self.window is None:
            pygame.display.init()  # display only: pygame.init() would also open audio
            pygame.display.set_caption("vmavc penetration mission")
            self.window = pygame.display.set_mode((w, h))
        if self.clock is None:
            self.clock = pygame.time.Clock()
        surf = self._draw_surface(self.render_size)
        self.window.blit(surf, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self.clock.tick(self.metadata["render_fps"])

    def _close_window(self) -> None:
        if self.window is not None:
            pygame = _import_pygame(window=True)
            pygame.display.quit()
            pygame.quit()
            self.window = None
            self.clock = None

    # ---- the top-down frame ---------------------------------------------------------------
    def _draw_surface(self, size: tuple[int, int]):
        """Draw the frame on a cached off-screen surface of ``size = (H, W)``; return it."""
        pygame = _import_pygame()
        w = size[1]
        surf = self._surface(size, size)
        sx = w / MAP_SIZE  # pixels per metre (circles use the width's scale)
        surf.fill(COLOR_BACKGROUND)
        for x, y, r_r, _ in self.sites:
            pygame.draw.circle(surf, COLOR_RADAR, world_to_pixel(x, y, size), r_r * sx)
        for x, y, _, r_e in self.sites:
            pygame.draw.circle(surf, COLOR_ENGAGE, world_to_pixel(x, y, size), r_e * sx)
        pygame.draw.circle(surf, COLOR_TARGET, world_to_pixel(*self.target, size), TARGET_RADIUS * sx)
        self._draw_fuel(surf, size)

        h_rad = math.radians(self.heading)
        fx, fy = math.cos(h_rad), math.sin(h_rad)  # forward, map frame
        lx, ly = -fy, fx  # left
        pts_m = [
            (self.x + AIRCRAFT_NOSE * fx, self.y + AIRCRAFT_NOSE * fy),
            (self.x - AIRCRAFT_TAIL * fx + AIRCRAFT_HALF_WIDTH * lx,
             self.y - AIRCRAFT_TAIL * fy + AIRCRAFT_HALF_WIDTH * ly),
            (self.x - AIRCRAFT_TAIL * fx - AIRCRAFT_HALF_WIDTH * lx,
             self.y - AIRCRAFT_TAIL * fy - AIRCRAFT_HALF_WIDTH * ly),
        ]
        pygame.draw.polygon(surf, COLOR_AIRCRAFT, [world_to_pixel(px, py, size) for px, py in pts_m])
        return surf

    def _surface(self, key, size: tuple[int, int]):
        """The cached off-screen surface ``key`` of ``size = (H, W)``."""
        surf = self._surfaces.get(key)
        if surf is None:
            pygame = _import_pygame()
            surf = self._surfaces[key] = pygame.Surface((size[1], size[0]))
        return surf

    def _draw_fuel(self, surf, size: tuple[int, int]) -> int:
        """The fuel gauge along the top rows; returns its height in pixels."""
        h, w = size
        bar_h = max(2, round(h * FUEL_BAR_FRACTION))
        surf.fill(COLOR_FUEL_EMPTY, (0, 0, w, bar_h))
        fuel_w = round(w * min(max(self.fuel, 0.0), 1.0))
        if fuel_w > 0:
            surf.fill(COLOR_FUEL, (0, 0, fuel_w, bar_h))
        return bar_h

    @staticmethod
    def _array(surf) -> np.ndarray:
        """A surface as a new uint8 array ``(H, W, 3)``."""
        pygame = _import_pygame()
        return np.ascontiguousarray(np.transpose(pygame.surfarray.array3d(surf), (1, 0, 2)))

    def _draw(self, size: tuple[int, int]) -> np.ndarray:
        """The frame as a new uint8 array ``(H, W, 3)``."""
        return self._array(self._draw_surface(size))

    # ---- the egocentric view --------------------------------------------------------------
    def draw_egocentric(self, size: tuple[int, int], view: float = EGO_VIEW, behind: float = EGO_BEHIND,
                        tape: int = 0) -> np.ndarray:
        """The aircraft's own view as a new uint8 array ``(H, W, 3)``: a ``view`` x ``view`` m
        window that moves and turns with the aircraft, heading up, the aircraft fixed at the
        horizontal centre and ``behind`` of the height from the bottom (default: 960 m ahead,
        240 m behind, 600 m to either side; 18.75 m per pixel at 64x64). Outside the map is
        grey (COLOR_OFF_MAP); sites, target and fuel gauge as in the top-down frame. A target
        out of view is marked on the frame's edge by an EGO_PIP-pixel green square where the
        line from the aircraft to it leaves the frame (a bearing pointer, as head-up displays
        have). ``tape > 0``: a bearing tape, ``tape`` rows high under the fuel gauge: a black
        strip on which a ``tape`` x ``tape`` green square sits at the target's bearing relative
        to the heading, 360 degrees across the frame's width (centre: dead ahead; left of
        centre: to the left; the edges: behind), whether or not the target is in view
        (:meth:`tape_column`).

        Not the env's observation (that is the top-down frame of the spec); an agent's sensor
        for observation presets (``vmavc.envs.pixels``, kind ``"ego"``). Pixel of a map
        position: :meth:`ego_pixel`.
        """
        pygame = _import_pygame()
        h, w = size
        surf = self._surface(("ego", h, w), size)
        scale = w / view
        surf.fill(COLOR_OFF_MAP)
        corners = [(0.0, 0.0), (MAP_SIZE, 0.0), (MAP_SIZE, MAP_SIZE), (0.0, MAP_SIZE)]
        pygame.draw.polygon(surf, COLOR_BACKGROUND, [self.ego_pixel(x, y, size, view, behind) for x, y in corners])
        for x, y, r_r, _ in self.sites:
            pygame.draw.circle(surf, COLOR_RADAR, self.ego_pixel(x, y, size, view, behind), r_r * scale)
        for x, y, _, r_e in self.sites:
            pygame.draw.circle(surf, COLOR_ENGAGE, self.ego_pixel(x, y, size, view, behind), r_e * scale)
        tc, tr = self.ego_pixel(*self.target, size, view, behind)
        pygame.draw.circle(surf, COLOR_TARGET, (tc, tr), TARGET_RADIUS * scale)
        bar_h = self._draw_fuel(surf, size)
        if tape > 0:
            surf.fill(COLOR_TAPE, (0, bar_h, w, tape))
            c = self.tape_column(w)
            for left in {c - tape / 2.0, c - tape / 2.0 + w if c < tape / 2.0 else c - tape / 2.0 - w}:  # wraps at the edges
                surf.fill(COLOR_TARGET, pygame.Rect(round(left), bar_h, tape, tape))
            bar_h += tape
        cx, cy = w / 2.0, h * (1.0 - behind)  # the aircraft's pixel
        lo_c, hi_c, lo_r, hi_r = 0.0, w - EGO_PIP, float(bar_h), h - EGO_PIP  # pip corner range
        r_t = TARGET_RADIUS * scale
        if not (-r_t < tc < w + r_t and bar_h - r_t < tr < h + r_t):  # no part of the disc is in view
            dc, dr = tc - cx, tr - cy
            f = min(
                ((lo_c + EGO_PIP / 2 - cx) / dc if dc < 0 else (hi_c + EGO_PIP / 2 - cx) / dc) if dc else math.inf,
                ((lo_r + EGO_PIP / 2 - cy) / dr if dr < 0 else (hi_r + EGO_PIP / 2 - cy) / dr) if dr else math.inf,
            )
            pc = min(max(cx + f * dc - EGO_PIP / 2, lo_c), hi_c)
            pr = min(max(cy + f * dr - EGO_PIP / 2, lo_r), hi_r)
            surf.fill(COLOR_TARGET, pygame.Rect(round(pc), round(pr), EGO_PIP, EGO_PIP))
        pygame.draw.polygon(surf, COLOR_AIRCRAFT, [
            (cx, cy - AIRCRAFT_NOSE * scale),
            (cx - AIRCRAFT_HALF_WIDTH * scale, cy + AIRCRAFT_TAIL * scale),
            (cx + AIRCRAFT_HALF_WIDTH * scale, cy + AIRCRAFT_TAIL * scale),
        ])
        return self._array(surf)

    def tape_column(self, width: int) -> float:
        """Continuous column of the target's bearing on :meth:`draw_egocentric`'s bearing tape:
        ``width / 2`` dead ahead, less to the left, 0 or ``width`` straight behind."""
        rel = relative_bearing(self.x, self.y, self.heading, *self.target)
        return width / 2.0 - rel / 360.0 * width

    def ego_pixel(self, x: float, y: float, size: tuple[int, int], view: float = EGO_VIEW,
                  behind: float = EGO_BEHIND) -> tuple[float, float]:
        """Map position (m) -> continuous ``(col, row)`` in :meth:`draw_egocentric`'s frame."""
        h, w = size
        ahead, left = ego_offset(self.x, self.y, self.heading, x, y)
        return w / 2.0 - left * w / view, h * (1.0 - behind) - ahead * h / view
