"""Procedural facade textures from ``Building.appearance``, evaluated vectorised.

A facade point is ``(building_index, u_m, h_m)``: ``u_m`` metres along the facade from its start
point, ``h_m`` metres above the ground. Patterns (all share a door row at ground level, a dark
plinth and a roof trim in ``band_rgb``):

- ``grid``:    a window grid (``window_spacing_m`` x ``floor_height_m`` bays).
- ``columns``: the grid with full-height pilasters in ``band_rgb`` between window columns.
- ``bands``:   continuous ribbon windows with ``band_rgb`` spandrel lines at each floor.
- ``plain``:   a bare wall with faint panel seams, doors only.

Every periodic feature is box-filtered over the pixel footprint (``footprint_u_m``,
``footprint_h_m``) analytically, so distant window grids blur to a mean colour instead of aliasing.
"""

from __future__ import annotations

import numpy as np

from world.city_map import Appearance, CityMap

DOOR_PERIOD_BAYS = 4  # one door every this many bays, in bay 1, 5, 9, ...
DOOR_HEIGHT_M = 2.3
DOOR_WIDTH_FRAC = 0.7  # door width / window spacing
PLINTH_HEIGHT_M = 0.5
ROOF_TRIM_HEIGHT_M = 0.8
PILASTER_WIDTH_FRAC = 0.22  # pilaster width / window spacing ("columns")
SPANDREL_LINE_M = 0.35  # band line thickness at each floor ("bands")
MIN_FOOTPRINT_M = 1e-3


def _pulse_integral(
    x: np.ndarray, period: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """Integral from 0 to x of the indicator of [lo, hi) repeated with ``period``."""
    n_periods = np.floor(x / period)
    rest = x - n_periods * period
    return n_periods * (hi - lo) + np.clip(rest - lo, 0.0, hi - lo)


def box_filtered_pulse(
    x: np.ndarray, period: np.ndarray, lo: np.ndarray, hi: np.ndarray, width: np.ndarray
) -> np.ndarray:
    """Fraction of [x - width/2, x + width/2] inside the periodic interval [lo, hi) mod period."""
    w = np.maximum(width, MIN_FOOTPRINT_M)
    upper = _pulse_integral(x + 0.5 * w, period, lo, hi)
    lower = _pulse_integral(x - 0.5 * w, period, lo, hi)
    return np.clip((upper - lower) / w, 0.0, 1.0)


def box_filtered_step(x: np.ndarray, edge: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Fraction of [x - width/2, x + width/2] above ``edge``."""
    w = np.maximum(width, MIN_FOOTPRINT_M)
    return np.clip((x - edge) / w + 0.5, 0.0, 1.0)


def hash01(*keys: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer key tuple (no rng: part of the
    scene)."""
    h = np.zeros(np.broadcast(*keys).shape, dtype=np.uint64)
    for i, key in enumerate(keys):
        h = h ^ (
            np.asarray(key).astype(np.int64).astype(np.uint64)
            * np.uint64(0x9E3779B97F4A7C15 + 2 * i + 1)
        )
        h = (h ^ (h >> np.uint64(29))) * np.uint64(0xBF58476D1CE4E5B9)
    h = h ^ (h >> np.uint64(32))
    return (h & np.uint64(0xFFFFFF)).astype(np.float64) / float(0x1000000)


class FacadeTextures:
    """Texture lookup for every building of a map: ``textures(b, u_m, h_m) -> (N, 3)`` RGB float."""

    def __init__(self, city: CityMap) -> None:
        looks: list[Appearance] = [b.appearance for b in city.buildings]
        for b in city.buildings:
            if b.appearance.pattern not in Appearance.PATTERNS:
                raise ValueError(
                    f"building {b.name!r}: unknown facade pattern {b.appearance.pattern!r}"
                )
        self.base_rgb = np.array([a.base_rgb for a in looks], dtype=float).reshape(-1, 3)
        self.window_rgb = np.array([a.window_rgb for a in looks], dtype=float).reshape(-1, 3)
        self.door_rgb = np.array([a.door_rgb for a in looks], dtype=float).reshape(-1, 3)
        self.band_rgb = np.array([a.band_rgb for a in looks], dtype=float).reshape(-1, 3)
        self.spacing_m = np.array([max(a.window_spacing_m, 0.5) for a in looks], dtype=float)
        self.floor_m = np.array([max(a.floor_height_m, 1.0) for a in looks], dtype=float)
        self.window_w = np.clip([a.window_width_frac for a in looks], 0.0, 1.0).astype(float)
        self.window_h = np.clip([a.window_height_frac for a in looks], 0.0, 1.0).astype(float)
        self.pattern = np.array(
            [Appearance.PATTERNS.index(a.pattern) for a in looks], dtype=np.int64
        )
        self.height_m = np.array([b.height_m for b in city.buildings], dtype=float)

    def __call__(
        self,
        building_index: np.ndarray,
        u_m: np.ndarray,
        h_m: np.ndarray,
        footprint_u_m: np.ndarray | float = MIN_FOOTPRINT_M,
        footprint_h_m: np.ndarray | float = MIN_FOOTPRINT_M,
    ) -> np.ndarray:
        """RGB (N, 3) float in 0..255 of the facade points; inputs broadcast to (N,)."""
        b = np.asarray(building_index, dtype=np.int64).reshape(-1)
        u = np.broadcast_to(np.asarray(u_m, dtype=float).reshape(-1), b.shape)
        h = np.broadcast_to(np.asarray(h_m, dtype=float).reshape(-1), b.shape)
        fu = np.broadcast_to(np.asarray(footprint_u_m, dtype=float).reshape(-1), b.shape)
        fh = np.broadcast_to(np.asarray(footprint_h_m, dtype=float).reshape(-1), b.shape)
        sp, fl = self.spacing_m[b], self.floor_m[b]
        pattern = self.pattern[b]
        grid, bands, plain, columns = (
            pattern == Appearance.PATTERNS.index(k) for k in ("grid", "bands", "plain", "columns")
        )

        bay = np.floor(u / sp)
        storey = np.floor(h / fl)
        # Window rectangle inside each bay / storey, centred.
        win_lo_u, win_hi_u = 0.5 * (1 - self.window_w[b]) * sp, 0.5 * (1 + self.window_w[b]) * sp
        win_lo_h, win_hi_h = 0.5 * (1 - self.window_h[b]) * fl, 0.5 * (1 + self.window_h[b]) * fl
        cover_u = box_filtered_pulse(u, sp, win_lo_u, win_hi_u, fu)
        cover_h = box_filtered_pulse(h, fl, win_lo_h, win_hi_h, fh)
        ribbon_u = 1.0 - box_filtered_pulse(u, sp, 0.0, 0.08 * sp, fu)  # thin mullions
        window = np.where(bands, ribbon_u, cover_u) * cover_h
        window = np.where(plain, 0.0, window)

        # Doors: one bay in DOOR_PERIOD_BAYS, at ground level; no ground-floor window in that bay.
        door_period = DOOR_PERIOD_BAYS * sp
        door_w = np.minimum(DOOR_WIDTH_FRAC * sp, 2.4)
        door_lo = sp + 0.5 * (sp - door_w)
        door_u = box_filtered_pulse(u, door_period, door_lo, door_lo + door_w, fu)
        door_h_m = np.minimum(DOOR_HEIGHT_M, 0.85 * fl)
        door = door_u * (1.0 - box_filtered_step(h, door_h_m, fh))
        door_bay = box_filtered_pulse(u, door_period, sp, 2 * sp, fu)
        ground_floor = 1.0 - box_filtered_step(h, fl, fh)
        window = window * (1.0 - door_bay * ground_floor)

        # Per-window glass variation (some reflect the sky, some are dark), fixed per building.
        glass_gain = 0.7 + 0.5 * hash01(b, bay, storey)
        wall = self.base_rgb[b] * (0.93 + 0.07 * np.clip(h / 6.0, 0.0, 1.0))[:, None]
        seams = box_filtered_pulse(h, fl, 0.0, 0.12, fh) * plain
        wall = wall * (1.0 - 0.12 * seams)[:, None]

        rgb = wall + window[:, None] * (self.window_rgb[b] * glass_gain[:, None] - wall)
        # Pattern decorations in band colour.
        pilaster = box_filtered_pulse(
            u + 0.5 * PILASTER_WIDTH_FRAC * sp, sp, 0.0, PILASTER_WIDTH_FRAC * sp, fu
        )
        spandrel = box_filtered_pulse(h, fl, 0.0, SPANDREL_LINE_M, fh)
        decoration = np.where(columns, pilaster, 0.0) + np.where(bands, spandrel, 0.0) * (
            1 - window
        )
        decoration = np.clip(decoration, 0.0, 1.0) * (~grid)
        rgb = rgb + decoration[:, None] * (self.band_rgb[b] - rgb)
        rgb = rgb + door[:, None] * (self.door_rgb[b] - rgb)
        # Plinth (darker base) and roof trim.
        plinth = 1.0 - box_filtered_step(h, PLINTH_HEIGHT_M, fh)
        rgb = rgb * (1.0 - 0.25 * plinth * (1.0 - door))[:, None]
        trim_m = np.clip(0.06 * self.height_m[b], 0.4, ROOF_TRIM_HEIGHT_M * 1.5)
        trim = box_filtered_step(h, self.height_m[b] - trim_m, fh)
        rgb = rgb + trim[:, None] * (self.band_rgb[b] * 0.9 - rgb)
        return np.clip(rgb, 0.0, 255.0)


# ---- look-alike facades for non-landmark buildings --------------------------------------------
# A real city's ordinary buildings look much alike; the classifier should learn them as one class,
# "none". Their appearance is a small jitter around a few plain palettes (no random patterns).
OCCLUDER_PALETTE = ((196, 188, 172), (178, 176, 170), (206, 196, 178), (168, 160, 150))
OCCLUDER_WINDOW_RGB = (92, 100, 108)
OCCLUDER_DOOR_RGB = (80, 70, 60)
OCCLUDER_JITTER = 8  # +- per colour channel


def occluder_appearance(key: str) -> Appearance:
    """Plain, look-alike facade for a non-landmark building, deterministic in ``key`` (its feature
    id)."""
    import hashlib

    digest = hashlib.sha256(f"swarm-occluder:{key}".encode()).digest()  # no Generator: 10k+ calls
    base = np.asarray(OCCLUDER_PALETTE[digest[0] % len(OCCLUDER_PALETTE)])
    jitter = (
        np.frombuffer(digest[1:4], dtype=np.uint8).astype(int) % (2 * OCCLUDER_JITTER + 1)
        - OCCLUDER_JITTER
    )
    base = np.clip(base + jitter, 0, 255)
    return Appearance(
        base_rgb=tuple(int(c) for c in base),
        window_rgb=OCCLUDER_WINDOW_RGB,
        door_rgb=OCCLUDER_DOOR_RGB,
        window_spacing_m=3.0,
        floor_height_m=3.0,
        window_width_frac=0.45,
        window_height_frac=0.45,
        pattern="grid",
        band_rgb=tuple(int(c) for c in np.clip(base - 40, 0, 255)),
    )
