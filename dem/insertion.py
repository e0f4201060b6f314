"""Random non-overlapping insertion of spheres in a vertical cylindrical region (random sequential
addition on a cell grid, like LIGGGHTS `insert/pack ... overlapcheck yes all_in yes`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _insert(radii, region_r, z_lo, z_hi, max_tries, seed):
    np.random.seed(seed)
    n = radii.shape[0]
    r_max = radii.max()
    cell = 2.0 * r_max
    nx = max(1, int(2.0 * region_r / cell) + 1)
    nz = max(1, int((z_hi - z_lo) / cell) + 1)
    r_min = radii.min()
    per_cell = int((cell / (2.0 * r_min) + 1.0) ** 3) + 1
    cell_count = np.zeros(nx * nx * nz, dtype=np.int64)
    cell_items = np.empty((nx * nx * nz, per_cell), dtype=np.int64)
    pos = np.zeros((n, 3))
    placed = 0
    tries = 0
    while placed < n and tries < max_tries:
        tries += 1
        rad = radii[placed]
        rr = (region_r - rad) * math.sqrt(np.random.random())
        phi = 2.0 * math.pi * np.random.random()
        x = rr * math.cos(phi)
        y = rr * math.sin(phi)
        z = z_lo + rad + (z_hi - z_lo - 2.0 * rad) * np.random.random()
        cx = min(int((x + region_r) / cell), nx - 1)
        cy = min(int((y + region_r) / cell), nx - 1)
        cz = min(int((z - z_lo) / cell), nz - 1)
        free = True
        for gz in range(max(cz - 1, 0), min(cz + 2, nz)):
            for gy in range(max(cy - 1, 0), min(cy + 2, nx)):
                for gx in range(max(cx - 1, 0), min(cx + 2, nx)):
                    c = (gz * nx + gy) * nx + gx
                    for s in range(cell_count[c]):
                        j = cell_items[c, s]
                        gap = rad + radii[j]
                        if (x - pos[j, 0]) ** 2 + (y - pos[j, 1]) ** 2 + (z - pos[j, 2]) ** 2 < gap * gap:
                            free = False
                            break
                    if not free:
                        break
                if not free:
                    break
            if not free:
                break
        if not free:
            continue
        c = (cz * nx + cy) * nx + cx
        if cell_count[c] == per_cell:
            continue
        pos[placed, 0] = x
        pos[placed, 1] = y
        pos[placed, 2] = z
        cell_items[c, cell_count[c]] = placed
        cell_count[c] += 1
        placed += 1
    return pos, placed


def insert_spheres(radii_m, region_radius_m: float, z_min_m: float, z_max_m: float, seed: int,
                   tries_per_sphere: int = 2000, fix: str = "raise fill.z_max_m") -> np.ndarray:
    """Positions (N, 3) of non-overlapping spheres wholly inside r < region_radius_m, z_min_m..z_max_m.

    Raises ValueError if not every sphere fits (the region is too small for the count), ending with `fix`
    (the scenario's config key that makes room).
    """
    radii = np.ascontiguousarray(radii_m, dtype=np.float64)
    if radii.max() * 2 > min(2 * region_radius_m, z_max_m - z_min_m):
        raise ValueError("fill region is thinner than one particle diameter")
    pos, placed = _insert(radii, float(region_radius_m), float(z_min_m), float(z_max_m),
                          int(tries_per_sphere) * radii.shape[0], int(seed))
    if placed < radii.shape[0]:
        raise ValueError(
            f"only {placed} of {radii.shape[0]} particles fit the fill region without overlap "
            f"(r < {region_radius_m:.4g} m, {z_min_m:.4g} < z < {z_max_m:.4g} m): {fix}")
    return pos
