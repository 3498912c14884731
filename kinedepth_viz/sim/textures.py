"""Procedural surface textures of the simulator: albedo as a function of the 3D hit point.

The renderer (``render.py``) asks each textured part for the linear albedo at the points its
pixels hit, so a texture is fixed to the surface (it moves with nothing and never swims) and needs
no UV maps. Every texture is deterministic: a hashed lattice of values, smoothly interpolated
(value noise) and summed over octaves (fractal noise).

- :func:`wood_albedo`: planks of flat-sawn boards. Each plank is cut from its own log at its own
  depth, so its growth rings are the level sets of the distance to a log axis running along the
  plank, warped by low-frequency noise (the cathedral arches and stripes of real boards), with
  dark late wood, fine fibres along the grain, a per-plank tint and thin dark joints.
- :func:`tile_albedo`: square tiles with grout lines, a per-tile tint and a fine speckle.
- :func:`paint_albedo`: painted plaster, a low-contrast roller texture (a few per cent) and a
  skirting board at the bottom of the wall.
- :func:`checker_albedo`: the checkerboard table, with 1 cm value noise inside each square.

Colours come in sRGB and are returned in linear RGB (gamma 2.2), as the renderer shades in linear.
"""

from __future__ import annotations

import numpy as np


def srgb_to_linear(color: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """(3,) float32 linear RGB of an sRGB colour in [0, 1] (gamma 2.2)."""
    return np.asarray(color, dtype=np.float32) ** 2.2


def hash01(ix: np.ndarray, iy: np.ndarray, seed: int = 0) -> np.ndarray:
    """Deterministic per-cell value in [0, 1) from integer cell coordinates (float32)."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663) ^ (seed * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float32) / 65536.0


def value_noise(x: np.ndarray, y: np.ndarray, seed: int = 0) -> np.ndarray:
    """Smooth noise in [0, 1): hashed lattice values blended with a smoothstep (1 lattice unit)."""
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    a, b = hash01(x0, y0, seed), hash01(x0 + 1, y0, seed)
    c, d = hash01(x0, y0 + 1, seed), hash01(x0 + 1, y0 + 1, seed)
    return (a + (b - a) * fx) * (1 - fy) + (c + (d - c) * fx) * fy


def fractal_noise(x: np.ndarray, y: np.ndarray, octaves: int = 3, seed: int = 0) -> np.ndarray:
    """Sum of ``octaves`` value noises, each twice the frequency and half the amplitude; in [0, 1)."""
    total = np.zeros(np.shape(x), dtype=np.float32)
    amp, norm = 1.0, 0.0
    for k in range(octaves):
        total += amp * value_noise(x * 2.0**k, y * 2.0**k, seed + 17 * k)
        norm += amp
        amp *= 0.5
    return total / norm


def wood_albedo(
    u: np.ndarray, v: np.ndarray, plank_m: float, light: np.ndarray, dark: np.ndarray, seed: int = 0
) -> np.ndarray:
    """(N, 3) linear albedo of planks laid along u, ``plank_m`` wide across v (coordinates in metres).

    Args:
        u: (N,) position along the planks, metres.
        v: (N,) position across the planks, metres.
        plank_m: plank width; ring spacing is ``plank_m / 10``, fibres ``plank_m / 90`` apart.
        light: (3,) linear colour of early wood.
        dark: (3,) linear colour of late wood.
        seed: varies the boards.
    """
    plank = np.floor(v / plank_m)
    across = (v / plank_m - plank).astype(np.float32)  # 0..1 across the plank
    # planks are offset along u by a random amount so joints do not line up
    length_m = 8.0 * plank_m
    u_p = u + hash01(plank, 0 * plank, seed + 1) * length_m
    board = np.floor(u_p / length_m)
    # each board: a log axis off to one side of the board, at some depth below its face
    axis_v = 0.5 + 1.6 * (hash01(plank, board, seed + 2) - 0.5)
    depth = 0.15 + 0.6 * hash01(plank, board, seed + 3)
    warp = fractal_noise(u_p / (1.5 * plank_m), across * 2.0 + 7 * plank, 3, seed + 4) - 0.5
    r = np.hypot(across - axis_v + 0.35 * warp, depth) * 10.0  # rings, in ring spacings
    ring = (r - np.floor(r)).astype(np.float32)
    late = np.clip((ring - 0.62) / 0.38, 0, 1) ** 1.5  # early wood light, late wood a dark band
    fibre = value_noise(u_p / (0.6 * plank_m), v / (plank_m / 90.0), seed + 5)  # streaks along u
    w = np.clip(0.8 * late + 0.35 * (fibre - 0.5), 0, 1)
    tint = 0.88 + 0.24 * hash01(plank, board, seed + 6)  # boards differ in colour
    albedo = (light[None] * (1 - w[:, None]) + dark[None] * w[:, None]) * tint[:, None]
    joint = (np.minimum(across, 1 - across) * plank_m < 0.0015) | (
        np.abs(u_p / length_m - np.round(u_p / length_m)) * length_m < 0.0015
    )
    albedo[joint] *= 0.55
    return albedo


def tile_albedo(
    u: np.ndarray, v: np.ndarray, tile_m: float, tile: np.ndarray, grout: np.ndarray, seed: int = 0
) -> np.ndarray:
    """(N, 3) linear albedo of square tiles of edge ``tile_m`` with 5 mm grout (coordinates in metres)."""
    iu, iv = np.floor(u / tile_m), np.floor(v / tile_m)
    fu, fv = u / tile_m - iu, v / tile_m - iv
    edge = np.minimum(np.minimum(fu, 1 - fu), np.minimum(fv, 1 - fv)) * tile_m
    tint = 0.9 + 0.2 * hash01(iu, iv, seed)
    cloud = 0.9 + 0.2 * fractal_noise(u / 0.08, v / 0.08, 3, seed + 1)  # marbled glaze
    speck = 0.94 + 0.12 * hash01(np.floor(u / 0.006), np.floor(v / 0.006), seed + 2)
    albedo = tile[None] * (tint * cloud * speck)[:, None]
    grout_px = edge < 0.0025
    albedo[grout_px] = grout[None] * speck[grout_px, None]
    return albedo


def paint_albedo(u: np.ndarray, v: np.ndarray, height_m: np.ndarray, paint: np.ndarray, seed: int = 0) -> np.ndarray:
    """(N, 3) linear albedo of a painted wall; ``height_m`` above the floor (< 0.08 m: skirting)."""
    roller = fractal_noise(u / 0.05, v / 0.05, 3, seed)  # a few per cent: plaster and roller marks
    stroke = value_noise(u / 0.25, v / 0.9, seed + 1)  # long vertical roller strokes
    albedo = paint[None] * (0.95 + 0.06 * roller + 0.03 * stroke)[:, None]
    skirting = height_m < 0.08
    albedo[skirting] = np.float32(0.92) * np.maximum(paint, 0.6)[None] * (0.97 + 0.03 * roller[skirting, None])
    return albedo


def checker_albedo(u: np.ndarray, v: np.ndarray, square_m: float, c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """(N, 3) linear albedo of a checkerboard with 1 cm value noise (trackable texture in each square)."""
    w = ((np.floor(u / square_m) + np.floor(v / square_m)) % 2).astype(np.float32)
    noise = hash01(np.floor(u / 0.01), np.floor(v / 0.01))
    return (c1[None] * (1 - w[:, None]) + c2[None] * w[:, None]) * (0.85 + 0.3 * noise[:, None])
