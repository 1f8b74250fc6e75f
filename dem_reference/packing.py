"""Seeded polydisperse packings and rough-wall rows (plain NumPy, SI units).

Public, seeded generators of test systems: the same seed gives the same arrays.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["polydisperse_diameters", "loose_packing", "wall_row"]


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0 or a numpy Generator, got {seed!r}")
    return np.random.default_rng(int(seed))


def polydisperse_diameters(n: int, d: float, seed, polydispersity: float = 0.2) -> np.ndarray:
    """Diameters uniform in ``[(1 - p) d, (1 + p) d]``.

    Args:
        n: Number of grains, >= 1.
        d: Mean diameter [m].
        seed: Integer seed or ``numpy.random.Generator``.
        polydispersity: p in [0, 0.5).

    Returns:
        (n,) diameters [m].
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if not d > 0:
        raise ValueError(f"d must be > 0 [m], got {d!r}")
    if not 0 <= polydispersity < 0.5:
        raise ValueError(f"polydispersity must be in [0, 0.5), got {polydispersity!r}")
    return _rng(seed).uniform((1 - polydispersity) * d, (1 + polydispersity) * d, int(n))


def loose_packing(radii, lx: float, y_min: float, y_max: float, seed, *,
                  periodic_y: bool = False, gap: float = 0.02, max_iter: int = 2000) -> np.ndarray:
    """Random contact-free disk positions in ``[0, lx) x [y_min, y_max]``, x-periodic.

    Uniform random centres are pushed apart (harmonic overlap relaxation with
    neighbour lists from ``scipy.spatial.cKDTree``) until no two disks, inflated by
    ``1 + gap``, overlap. Without ``periodic_y`` every disk lies inside the band
    (``y_min + r <= y <= y_max - r``). Converges quickly below a solid fraction of
    about 0.7.

    Args:
        radii: (N,) radii [m].
        lx: Period along x [m].
        y_min, y_max: Band [m]; the period ``y_max - y_min`` when ``periodic_y``.
        seed: Integer seed or ``numpy.random.Generator``.
        periodic_y: Whether y is periodic too.
        gap: Relative clearance kept between disks [-].
        max_iter: Relaxation sweeps before giving up.

    Returns:
        (N, 2) centres [m], x in [0, lx), y in the band.

    Raises:
        ValueError: bad sizes, or the disks do not fit (solid fraction too high).
        RuntimeError: no contact-free state after ``max_iter`` sweeps.
    """
    r = np.asarray(radii, dtype=float)
    if r.ndim != 1 or len(r) < 1 or np.any(r <= 0):
        raise ValueError(f"radii must be a non-empty (N,) array of values > 0 [m], got shape {r.shape}")
    h = y_max - y_min
    if not (lx > 0 and h > 0):
        raise ValueError(f"need lx > 0 and y_max > y_min, got lx={lx!r}, y_min={y_min!r}, y_max={y_max!r}")
    phi = np.pi * np.sum(r**2) / (lx * h)
    if phi > 0.75:
        raise ValueError(f"solid fraction {phi:.3f} of the requested band is too high for a loose packing (> 0.75)")
    if not periodic_y and 2 * r.max() * (1 + gap) > h:
        raise ValueError(f"band height {h!r} m is smaller than the largest diameter {2 * r.max()!r} m")
    rng = _rng(seed)
    n = len(r)
    ri = r * (1 + gap)
    p = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, h, n)])
    lo = ri if not periodic_y else np.zeros(n)
    hi = h - ri if not periodic_y else np.full(n, h)
    box = np.array([lx, h if periodic_y else 1e6 * (h + lx)])
    cut = 2 * ri.max()
    for _ in range(max_iter):
        p[:, 0] %= lx
        if periodic_y:
            p[:, 1] %= h
        else:
            p[:, 1] = np.clip(p[:, 1], lo, hi)
        pairs = cKDTree(p, boxsize=box).query_pairs(cut, output_type="ndarray")
        if len(pairs) == 0:
            break
        i, j = pairs[:, 0], pairs[:, 1]
        dx = p[j] - p[i]
        dx[:, 0] -= lx * np.round(dx[:, 0] / lx)
        if periodic_y:
            dx[:, 1] -= h * np.round(dx[:, 1] / h)
        dist = np.hypot(dx[:, 0], dx[:, 1])
        over = ri[i] + ri[j] - dist
        hit = over > 0
        if not np.any(hit):
            break
        i, j, dx, dist, over = i[hit], j[hit], dx[hit], dist[hit], over[hit]
        u = dx / np.maximum(dist, 1e-12 * lx)[:, None]
        push = 0.5 * (over + 1e-3 * ri[i])[:, None] * u
        disp = np.zeros_like(p)
        np.add.at(disp, j, push)
        np.add.at(disp, i, -push)
        p += disp
    else:
        raise RuntimeError(f"loose_packing: overlaps remain after {max_iter} sweeps "
                           f"(solid fraction {phi:.3f}); lower it")
    p[:, 1] += y_min
    return p


def wall_row(lx: float, d_wall: float, seed, polydispersity: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """A periodic row of wall grains along x (a rough wall of glued grains).

    ``K = floor(lx / d_wall)`` diameters are drawn uniformly in ``[(1-p), (1+p)] d_wall``;
    the grains are laid side by side with equal gaps so the row has period lx (if the
    diameters do not fit they are shrunk by a common factor and touch).

    Args:
        lx: Period [m].
        d_wall: Mean wall-grain diameter [m].
        seed: Integer seed or ``numpy.random.Generator``.
        polydispersity: p in [0, 0.5).

    Returns:
        (x, radii): (K,) centres in [0, lx) [m] and (K,) radii [m].
    """
    if not (lx > 0 and d_wall > 0):
        raise ValueError(f"need lx > 0 and d_wall > 0 [m], got lx={lx!r}, d_wall={d_wall!r}")
    k = int(np.floor(lx / d_wall))
    if k < 3:
        raise ValueError(f"box width lx={lx!r} m holds fewer than 3 wall grains of {d_wall!r} m")
    dia = polydisperse_diameters(k, d_wall, seed, polydispersity)
    s = dia.sum()
    if s > lx:
        dia *= lx / s
        s = lx
    gap = (lx - s) / k
    right = np.cumsum(dia + gap)
    x = right - dia / 2 - gap / 2
    x = x - x[0] + dia[0] / 2
    return x % lx, dia / 2
