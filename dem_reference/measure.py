"""Engine-free DEM measurements: Love-Weber stress, layer profiles, steady state, error bars.

Everything takes :class:`~dem_reference.snapshot.Snapshot` objects (plain arrays) or
plain arrays; nothing here imports an engine. SI units throughout; in 2D a stress is a
force per length [N/m] and the grain density ``rho`` is a mass per area [kg/m^2], so
the inertial number ``I = gdot d sqrt(rho / P)`` is dimensionless.

Conventions fixed here once:

* **Stress** (compression positive): over a region of area ``A``,
  ``sigma_ij = (1/A) [ sum_c f_i r_j + sum_g m v'_i v'_j ]`` with ``f`` the force grain
  ``a`` exerts on grain ``b``, ``r`` the branch vector from ``a`` to ``b``. ``sigma_xy``
  (index ``[0, 1]``, ``f_x r_y``) is the shear traction on a horizontal plane.
* **Layers** are horizontal bands spanning the whole width. A grain is split between
  layers by the *area* of its disk in each layer; a contact is split by the fraction of
  its branch segment (from the centre of ``a`` to the centre of ``b``) in each layer; in
  a y-periodic box both wrap around, the part of a grain beyond the seam entering as
  its image (Lees-Edwards: moving ``shear_rate * ly`` faster along x for the image
  above). Layers that tile a region therefore add up to the region's stress exactly.
* **Walls.** Between rough walls (``Box.y0`` and ``y0 + ly`` are the walls' centre lines,
  where the wall grains' centres sit) every contact's branch segment lies between the
  centre lines, so a layer's contact stress is the mean over the layer of the traction
  on horizontal planes, which in a static packing equals the wall force per width on
  every plane, the planes through the wall grains included (no part of a branch
  is dropped and the wall grains' half of it counts). A layer is normalised by its area
  between the centre lines: the part beyond a wall's centre line (inside the rigid wall,
  where the contacts do not describe the stress, e.g. when fixed edges meet a top wall
  that moves between snapshots) is left out, and a layer wholly beyond it is NaN. The
  solid fraction keeps the whole layer area.
* **Mean flow** for the kinetic part: the mass-weighted mean velocity of each layer,
  placed at the layer's mass centroid and interpolated linearly (extrapolated at the
  ends) to each grain centre, so a linear shear profile is removed exactly and only
  true fluctuations remain.
* **Pressure** ``P = sigma_yy`` (normal stress on the shear plane), ``mu =
  |sigma_xy| / sigma_yy``, and the same ``P`` in ``I``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.stats import chi2

from dem_reference.snapshot import FLOWING, Snapshot

__all__ = [
    "layer_edges", "layer_stress", "love_weber_stress", "LayerProfiles", "layer_profiles",
    "SteadyState", "steady_state_start", "BlockAverage", "block_average", "mean_and_stderr",
]


def as_array(name: str, value, shape: tuple, *, dtype=float, positive: bool = False,
             finite: bool = True) -> np.ndarray:
    """Validated array (shared by the measurement modules; not part of ``__all__``).

    Args:
        name: Name used in error messages.
        value: Array-like.
        shape: Expected shape; ``None`` entries match any length.
        dtype: Target dtype.
        positive: Require all entries > 0.
        finite: Require all entries finite.

    Raises:
        ValueError: naming ``name``, the shape or the offending value.
    """
    a = np.asarray(value, dtype=dtype)
    if a.ndim != len(shape) or any(s is not None and s != g for s, g in zip(shape, a.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if finite and a.size and not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.ravel()[~np.isfinite(a.ravel())][0].item()!r}")
    if positive and a.size and not np.all(a > 0):
        raise ValueError(f"{name} must be > 0, got {a.ravel()[~(a.ravel() > 0)][0].item()!r}")
    return a


def _check_edges(edges, box=None) -> np.ndarray:
    e = as_array("edges", edges, (None,))
    if len(e) < 2 or np.any(np.diff(e) <= 0):
        raise ValueError(f"edges must be >= 2 strictly increasing values [m], got {e!r}")
    if box is not None and box.periodic_y and e[-1] - e[0] > box.ly * (1 + 1e-12):
        raise ValueError(f"edges must span at most one period ly={box.ly!r} m of the y-periodic box, "
                         f"got {float(e[0])!r} to {float(e[-1])!r}")
    return e


def layer_edges(y_min: float, y_max: float, width: float) -> np.ndarray:
    """Edges of equal horizontal layers of about ``width`` between ``y_min`` and ``y_max``.

    Args:
        y_min, y_max: Band limits [m], ``y_max > y_min``.
        width: Target layer height [m] (e.g. one mean diameter).

    Returns:
        (L + 1,) edges [m], ``L = max(1, round((y_max - y_min) / width))``.
    """
    if not width > 0:
        raise ValueError(f"width must be > 0 [m], got {width!r}")
    if not y_max > y_min:
        raise ValueError(f"need y_max > y_min, got y_min={y_min!r}, y_max={y_max!r}")
    return np.linspace(y_min, y_max, max(1, round((y_max - y_min) / width)) + 1)


def _stress_length(box, edges) -> np.ndarray:
    """(L,) height [m] of each layer where the contacts give the stress.

    y-periodic: the whole layer. Walls: the part between the walls' centre lines
    ``[box.y0, box.y0 + box.ly]`` (equal to ``np.diff(edges)`` for layers inside).
    """
    if box.periodic_y:
        return np.diff(edges)
    return np.clip(np.minimum(edges[1:], box.y0 + box.ly) - np.maximum(edges[:-1], box.y0), 0.0, None)


def _images(snap: Snapshot) -> tuple[int, ...]:
    """Periodic images k that can reach the cell: y + k ly, v_x + k shear_rate ly."""
    return (-1, 0, 1) if snap.box.periodic_y else (0,)


def _disk_fraction_below(t: np.ndarray) -> np.ndarray:
    """Area fraction of a unit disk below height ``t`` (in radii from the centre)."""
    u = np.clip(t, -1.0, 1.0)
    return 0.5 + (u * np.sqrt(1.0 - u * u) + np.arcsin(u)) / np.pi


def _grain_weights(y, r, edges, shifts) -> list[np.ndarray]:
    """Per shift, the (N, L) area fraction of each disk in each layer."""
    return [np.diff(_disk_fraction_below((edges[None, :] - (y + s)[:, None]) / r[:, None]), axis=1)
            for s in shifts]


def _contact_weights(ya, ry, edges, shifts) -> np.ndarray:
    """(M, L) fraction of each branch segment ``[ya, ya + ry]`` in each layer."""
    lo, hi = np.minimum(ya, ya + ry), np.maximum(ya, ya + ry)
    span = hi - lo
    flat = span <= 1e-12 * (np.abs(ya) + np.abs(ry) + 1e-300)
    w = np.zeros((len(ya), len(edges) - 1))
    for s in shifts:
        a, b = lo + s, hi + s
        ov = np.clip(np.minimum(b[:, None], edges[None, 1:]) - np.maximum(a[:, None], edges[None, :-1]), 0, None)
        w += np.where(flat[:, None], (edges[None, :-1] <= a[:, None]) & (a[:, None] < edges[None, 1:]),
                      ov / np.where(flat, 1.0, span)[:, None])
    return w


def _interp_linear(x, xp, fp) -> np.ndarray:
    """Piecewise-linear interpolation of fp (K, 2) at xp (K,), extrapolated linearly."""
    if len(xp) == 1:
        return np.repeat(fp, len(x), axis=0)
    k = np.clip(np.searchsorted(xp, x) - 1, 0, len(xp) - 2)
    t = (x - xp[k]) / (xp[k + 1] - xp[k])
    return fp[k] + t[:, None] * (fp[k + 1] - fp[k])


def _mean_flow(y, mass, ymass, momentum) -> np.ndarray:
    """(len(y), 2) layer-mean velocity [m/s], linear between the layers' mass centroids.

    Layers fed by the same grains share a centroid; they are merged first.
    """
    ok = np.flatnonzero(mass > 0)
    ok = ok[np.argsort(ymass[ok] / mass[ok], kind="stable")]
    yc = ymass[ok] / mass[ok]
    start = np.flatnonzero(np.r_[True, np.diff(yc) > 1e-9 * (np.ptp(yc) + np.abs(yc).max())])
    m, ym, mom = (np.add.reduceat(a[ok], start, axis=0) for a in (mass, ymass, momentum))
    return _interp_linear(y, ym / m, mom / m[:, None])


def _radii(snap: Snapshot) -> np.ndarray:
    r = np.asarray(snap.radii, float)
    if r.size and not np.all(r > 0):
        raise ValueError(f"Snapshot.radii must be > 0 [m], got min {float(np.min(r))!r}")
    return r


def _layer_sums(snap: Snapshot, edges: np.ndarray, mean_velocity, include_walls: bool) -> dict:
    """Per-layer extensive sums of one snapshot (not divided by the layer area).

    Returns a dict of: ``mass`` (L,) [kg], ``ymass`` (L,) [kg m], ``momentum`` (L, 2) [kg m/s], ``grain_area``
    (L,) [m^2], ``contact`` (L, 2, 2) and ``kinetic`` (L, 2, 2) [N m], ``stress_area`` (L,) [m^2]
    (``lx`` times :func:`_stress_length`: what the stress sums are divided by).
    """
    _radii(snap)
    box, ks = snap.box, _images(snap)
    sel = np.ones(snap.n_grains, bool) if include_walls else np.asarray(snap.kind) == FLOWING
    y, r, m = snap.positions[sel, 1].astype(float), snap.radii[sel], snap.masses[sel]
    v = np.array(snap.velocities, float)[sel]
    u = None if mean_velocity is None else as_array("mean_velocity", mean_velocity, (snap.n_grains, 2))[sel]
    if box.periodic_y:  # fold into the cell (Lees-Edwards: crossing the seam shifts v_x)
        k0 = np.floor((y - box.y0) / box.ly)
        y -= k0 * box.ly
        v[:, 0] -= k0 * box.shear_rate * box.ly
        if u is not None:
            u[:, 0] -= k0 * box.shear_rate * box.ly
    dvx = box.shear_rate * box.ly
    ws = _grain_weights(y, r, edges, [k * box.ly for k in ks])
    wm = [wi * m[:, None] for wi in ws]
    mass = sum(wm).sum(0)
    ymass = sum(wmi.T @ (y + k * box.ly) for wmi, k in zip(wm, ks))
    momentum = sum(wmi.T @ (v + [k * dvx, 0.0]) for wmi, k in zip(wm, ks))
    kinetic = np.zeros((len(edges) - 1, 2, 2))
    for wmi, k in zip(wm, ks):
        if not wmi.any():
            continue
        uk = (_mean_flow(y + k * box.ly, mass, ymass, momentum) if u is None else u + [k * dvx, 0.0])
        dv = v + [k * dvx, 0.0] - uk
        kinetic += np.einsum("il,ia,ib->lab", wmi, dv, dv)
    w = sum(ws)
    pairs = np.asarray(snap.contact_pairs, np.int64).reshape(-1, 2)
    f = np.asarray(snap.contact_forces, float).reshape(-1, 2)
    br = np.asarray(snap.contact_branches, float).reshape(-1, 2)
    ya = snap.positions[pairs[:, 0], 1]
    if box.periodic_y:
        ya = box.y0 + np.mod(ya - box.y0, box.ly)
    wc = _contact_weights(ya, br[:, 1], edges, [k * box.ly for k in ks])
    contact = np.einsum("cl,ca,cb->lab", wc, f, br)
    return dict(mass=mass, ymass=ymass, momentum=momentum, grain_area=w.T @ (np.pi * r * r),
                contact=contact, kinetic=kinetic, stress_area=box.lx * _stress_length(box, edges))


def layer_stress(snap: Snapshot, edges, *, mean_velocity=None, include_walls: bool = False) -> np.ndarray:
    """Love-Weber stress of each horizontal layer, with the kinetic part.

    Args:
        snap: The snapshot (contacts counted once per pair).
        edges: (L + 1,) increasing layer edges [m]; each layer spans the box width ``lx``.
        mean_velocity: Optional (N, 2) local mean flow [m/s] at each grain; default the
            layer-mean profile interpolated to the grain centres (module docstring).
        include_walls: Whether wall grains enter the kinetic part (contacts with wall
            grains always count: their forces are real). Leave it False for the stress
            of the momentum balance: the wall grains move with their rigid wall.

    Returns:
        (L, 2, 2) stress [N/m], compression positive, ``[.., i, j] = sum f_i r_j / A + ...``;
        between walls ``A`` is the layer's area between the walls' centre lines (module
        docstring) and a layer wholly beyond them is NaN.
    """
    e = _check_edges(edges, snap.box)
    s = _layer_sums(snap, e, mean_velocity, include_walls)
    if snap.box.periodic_y:
        return (s["contact"] + s["kinetic"]) / (snap.box.lx * np.diff(e))[:, None, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(s["stress_area"][:, None, None] > 0,
                        (s["contact"] + s["kinetic"]) / s["stress_area"][:, None, None], np.nan)


def love_weber_stress(snap: Snapshot, y_range: tuple[float, float] | None = None, *,
                      bin_width: float | None = None, mean_velocity=None,
                      include_walls: bool = False) -> np.ndarray:
    """Love-Weber stress of a band ``y_range`` (whole width), with the kinetic part.

    The band is tiled by layers of about ``bin_width`` (they define the mean flow for the
    fluctuations) and the result is their average, i.e. exactly the band's own stress
    (between walls: over the band's part between the walls' centre lines).

    Args:
        snap: The snapshot.
        y_range: (y_min, y_max) [m]; default the whole box ``[y0, y0 + ly]``.
        bin_width: Layer height [m] for the mean flow; default the mean grain diameter.
        mean_velocity: Optional (N, 2) mean flow [m/s] overriding the layer profile.
        include_walls: See :func:`layer_stress`.

    Returns:
        (2, 2) stress [N/m], compression positive.
    """
    box = snap.box
    lo, hi = (box.y0, box.y0 + box.ly) if y_range is None else y_range
    width = 2 * float(np.mean(_radii(snap))) if bin_width is None else bin_width
    e = layer_edges(lo, hi, width)
    sig = layer_stress(snap, e, mean_velocity=mean_velocity, include_walls=include_walls)
    h = _stress_length(box, e)
    if box.periodic_y or np.array_equal(h, np.diff(e)):
        return sig.mean(axis=0)
    if not np.any(h > 0):
        raise ValueError(f"y_range {float(lo)!r} to {float(hi)!r} m lies beyond the walls' centre lines "
                         f"{float(box.y0)!r} and {float(box.y0 + box.ly)!r} m")
    return np.average(sig[h > 0], axis=0, weights=h[h > 0])


@dataclass(frozen=True)
class LayerProfiles:
    """Time-averaged layer profiles (see :func:`layer_profiles`).

    Attributes:
        y: (L,) layer centres [m].
        edges: (L + 1,) layer edges [m].
        v_x: (L,) mean velocity along x at the layer centres [m/s]: the mass-weighted
            layer means, placed at the layers' mass centroids and interpolated linearly
            (so a linear profile is exact whatever the packing); NaN in empty layers.
        shear_rate: (L,) ``dv_x/dy`` [1/s] (``np.gradient`` over ``y``: central
            differences inside, one-sided at the ends).
        solid_fraction: (L,) grain area / layer area [-].
        sigma: (L, 2, 2) Love-Weber stress with kinetic part [N/m] (between walls over
            each snapshot's part of the layer between the walls' centre lines; NaN in a
            layer that no snapshot has between them).
        mu: (L,) ``|sigma_xy| / sigma_yy`` [-].
        pressure: (L,) ``P = sigma_yy`` [N/m].
        inertial_number: (L,) ``|gdot| d sqrt(rho / P)`` [-] (NaN where ``P <= 0``).
        d: Grain diameter used in ``I`` [m].
        rho: Grain density used in ``I`` [kg/m^2].
        n_snapshots: Number of snapshots averaged.
        errors: Standard errors of the time averages, keyed ``v_x``, ``shear_rate``,
            ``solid_fraction``, ``mu``, ``pressure``, ``inertial_number`` ((L,) each, same
            units): block averaging (:func:`block_average`, automatic) of each layer's
            series over the snapshots; for the ratios mu and I, of their linearisation in
            the snapshot's stresses and shear rate (delta method, covariances included).
            NaN with fewer than 4 snapshots or where a snapshot leaves the layer empty.
    """

    y: np.ndarray
    edges: np.ndarray
    v_x: np.ndarray
    shear_rate: np.ndarray
    solid_fraction: np.ndarray
    sigma: np.ndarray
    mu: np.ndarray
    pressure: np.ndarray
    inertial_number: np.ndarray
    d: float
    rho: float
    n_snapshots: int
    errors: dict


_PROFILE_KEYS = ("v_x", "shear_rate", "solid_fraction", "mu", "pressure", "inertial_number")


def _profile_quantities(sums: dict, y, cell_area, stress_area, d: float, rho: float) -> dict:
    """The profiles of :class:`LayerProfiles` from extensive layer sums (one snapshot's, or
    the sum over snapshots with the areas summed likewise)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        mass = sums["mass"]
        v_x = np.where(mass > 0, _mean_flow(y, mass, sums["ymass"], sums["momentum"])[:, 0], np.nan) \
            if np.any(mass > 0) else np.full(len(y), np.nan)
        gdot = np.gradient(v_x, y) if len(y) > 1 else np.full(1, np.nan)
        sigma = np.where(stress_area[:, None, None] > 0,
                         (sums["contact"] + sums["kinetic"]) / stress_area[:, None, None], np.nan)
        p = sigma[:, 1, 1]
        inertial = np.where(p > 0, np.abs(gdot) * d * np.sqrt(rho / np.where(p > 0, p, 1.0)), np.nan)
        mu = np.abs(sigma[:, 0, 1]) / p
    return {"v_x": v_x, "shear_rate": gdot, "solid_fraction": sums["grain_area"] / cell_area,
            "sigma": sigma, "mu": mu, "pressure": p, "inertial_number": inertial}


def _profile_errors(parts: list, mean: dict, y, cell_area, periodic_y: bool, d: float,
                    rho: float) -> dict:
    """Standard errors of the profiles (:class:`LayerProfiles` ``errors``)."""
    nan = np.full(len(y), np.nan)
    if len(parts) < 4:
        return {k: nan.copy() for k in _PROFILE_KEYS}
    per = [_profile_quantities(q, y, cell_area, cell_area if periodic_y else q["stress_area"], d, rho)
           for q in parts]
    series = {k: np.array([q[k] for q in per]) for k in ("v_x", "shear_rate", "solid_fraction", "pressure")}
    sxy = np.array([q["sigma"][:, 0, 1] for q in per])
    with np.errstate(invalid="ignore", divide="ignore"):
        p, g, mu, inertial = mean["pressure"], mean["shear_rate"], mean["mu"], mean["inertial_number"]
        # first-order change of mu = |s_xy|/s_yy and I = |gdot| d sqrt(rho/P) per snapshot
        series["mu"] = (np.sign(mean["sigma"][:, 0, 1]) * sxy - mu * series["pressure"]) / p
        series["inertial_number"] = inertial * (series["shear_rate"] / g - 0.5 * series["pressure"] / p)
    out = {}
    for k, z in series.items():
        ok = np.all(np.isfinite(z), axis=0)
        out[k] = np.array([block_average(z[:, i]).stderr if ok[i] else np.nan for i in range(len(y))])
    return out


def layer_profiles(snapshots: Sequence[Snapshot], edges, *, d: float | None = None,
                   rho: float | None = None, mean_velocity=None,
                   include_walls: bool = False) -> LayerProfiles:
    """Layer profiles averaged over snapshots (taken after steady state).

    Extensive sums (mass, momentum, grain area, stress sums) are added over snapshots and
    divided at the end, so ``v_x`` comes from the mass-weighted means over all snapshots
    and ``mu`` is the ratio of time-averaged stresses.

    Args:
        snapshots: Non-empty sequence of snapshots of the same box.
        edges: (L + 1,) increasing layer edges [m] (see :func:`layer_edges`).
        d: Diameter [m] in ``I``; default the mean diameter of the flowing grains.
        rho: Grain density [kg/m^2] in ``I``; default mean ``m / (pi r^2)`` of the
            flowing grains.
        mean_velocity: Optional callable ``snap -> (N, 2)`` mean flow [m/s] for the
            kinetic part; default the per-snapshot layer profile (module docstring).
        include_walls: Whether wall grains count in mass, velocity, solid fraction and
            kinetic stress (contacts always count).

    Returns:
        :class:`LayerProfiles`.
    """
    snaps = list(snapshots)
    if not snaps:
        raise ValueError("snapshots must be a non-empty sequence, got 0 snapshots")
    e = _check_edges(edges, snaps[0].box)
    parts = [_layer_sums(s, e, None if mean_velocity is None else mean_velocity(s), include_walls)
             for s in snaps]
    tot = {k: np.sum([q[k] for q in parts], axis=0) for k in parts[0]}
    s0 = snaps[0]
    flow = np.asarray(s0.kind) == FLOWING
    flow = flow if flow.any() else np.ones_like(flow)
    d = float(2 * np.mean(s0.radii[flow])) if d is None else d
    rho = float(np.mean(s0.masses[flow] / (np.pi * s0.radii[flow] ** 2))) if rho is None else rho
    for name, val in (("d", d), ("rho", rho)):
        if not val > 0:
            raise ValueError(f"{name} must be > 0, got {val!r}")
    cell = s0.box.lx * np.diff(e)
    area = len(snaps) * cell
    y = 0.5 * (e[1:] + e[:-1])
    if not np.any(tot["mass"] > 0):
        raise ValueError(f"no grain lies in the layers between {float(e[0])!r} and {float(e[-1])!r} m")
    q = _profile_quantities(tot, y, area, area if s0.box.periodic_y else tot["stress_area"], d, rho)
    errors = _profile_errors(parts, q, y, cell, s0.box.periodic_y, d, rho)
    return LayerProfiles(y=y, edges=e, d=d, rho=rho, n_snapshots=len(snaps), errors=errors, **q)


@dataclass(frozen=True)
class SteadyState:
    """Result of :func:`steady_state_start`.

    Attributes:
        start: Index of the first steady sample.
        reached: False when the optimal truncation hit the search limit
            (``max_fraction`` of the series): the transient may not be over.
        mser: (K,) MSER statistic for truncating 0, batch, 2 batch, ... samples
            [units of x squared].
    """

    start: int
    reached: bool
    mser: np.ndarray


def steady_state_start(x, *, batch: int = 5, max_fraction: float = 0.5) -> SteadyState:
    """End of the initial transient of a time series by the MSER-m rule.

    MSER (White 1997; White, Cobb & Spratt 2000; MSER-5 is the usual form) chooses the
    truncation ``k`` that minimises the squared standard error of the mean of the rest,
    ``MSER(k) = sum_{j >= k} (z_j - zbar_k)^2 / (K - k)^2`` over batch means ``z`` of
    ``batch`` samples. Cutting more of a transient lowers the variance of the rest
    faster than it loses samples; cutting steady data does not. It needs no threshold
    or time constant, and it is robust to correlated noise. The search stops at
    ``max_fraction`` of the series: a minimum at that limit means no steady state.

    Args:
        x: (n,) samples at equal spacing (e.g. central mu per snapshot), ``n >= 2 batch``.
        batch: Samples per batch mean (5 in MSER-5).
        max_fraction: Largest fraction of the series that may be cut, in (0, 1).

    Returns:
        :class:`SteadyState`.
    """
    x = as_array("x", x, (None,))
    if not (isinstance(batch, (int, np.integer)) and batch >= 1):
        raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
    if not 0 < max_fraction < 1:
        raise ValueError(f"max_fraction must be in (0, 1), got {max_fraction!r}")
    nb = len(x) // batch
    if nb < 2:
        raise ValueError(f"x needs at least 2 batches of {batch} samples, got {len(x)} samples")
    z = x[: nb * batch].reshape(nb, batch).mean(1)
    cnt = np.arange(nb, 0, -1, dtype=float)
    s1, s2 = np.cumsum(z[::-1])[::-1], np.cumsum((z * z)[::-1])[::-1]
    kmax = max(1, min(nb - 2, int(max_fraction * nb)))
    mser = ((s2 - s1 * s1 / cnt) / cnt**2)[: kmax + 1]
    k = int(np.argmin(mser))
    return SteadyState(start=k * batch, reached=k < kmax, mser=mser)


@dataclass(frozen=True)
class BlockAverage:
    """Result of :func:`block_average`.

    Attributes:
        mean: Mean of the samples used [units of x].
        stderr: Standard error of the mean [units of x].
        block_size: Samples per block at the chosen level.
        n_blocks: Number of blocks at the chosen level.
        reliable: False when no blocking level passed the decorrelation test (automatic
            mode) or fewer than 8 blocks were used: the error bar is a lower bound.
        stderr_by_level: (levels,) standard error at block sizes 1, 2, 4, ...
            (the Flyvbjerg-Petersen curve; its plateau is the answer).
    """

    mean: float
    stderr: float
    block_size: int
    n_blocks: int
    reliable: bool
    stderr_by_level: np.ndarray


def block_average(x, *, block_size: int | None = None) -> BlockAverage:
    """Mean and standard error of a correlated series by block averaging.

    Automatic (default): Flyvbjerg-Petersen blocking (J. Chem. Phys. 91, 461, 1989) on the
    last ``2^k`` samples: pairs of neighbours are averaged level after level, and the
    naive standard error of each level rises to a plateau once blocks are longer than
    the correlation time. The plateau is picked by Jonsson's test (Phys. Rev. E 98,
    043304, 2018): the first level ``k`` where ``M_k = sum_{j >= k} n_j (gamma_j / s_j^2)^2``
    (``gamma_j`` the lag-1 autocovariance of level ``j``, ``s_j^2`` its variance,
    ``n_j`` its length) is below the 99 % quantile of chi-squared with as many degrees
    of freedom as terms, i.e. the blocks are uncorrelated at the 1 % level. This needs
    no judgement by eye and uses the most blocks that are still independent.

    Fixed (``block_size`` given): the series (from the start, the remainder dropped) is
    cut into blocks of that size and ``stderr = std(block means, ddof=1) / sqrt(nb)``.

    Args:
        x: (n,) steady samples at equal spacing, ``n >= 4``.
        block_size: Samples per block, or None for the automatic choice.

    Returns:
        :class:`BlockAverage`.
    """
    x = as_array("x", x, (None,))
    if len(x) < 4:
        raise ValueError(f"x needs at least 4 samples, got {len(x)}")
    if block_size is not None:
        if not (isinstance(block_size, (int, np.integer)) and 1 <= block_size <= len(x) // 2):
            raise ValueError(f"block_size must be an integer in [1, {len(x) // 2}], got {block_size!r}")
        nb = len(x) // block_size
        z = x[: nb * block_size].reshape(nb, block_size).mean(1)
        se = float(np.std(z, ddof=1) / np.sqrt(nb))
        return BlockAverage(float(z.mean()), se, int(block_size), nb, bool(nb >= 8), np.array([se]))
    levels = int(np.log2(len(x)))
    z = x[len(x) - 2**levels:]
    mean = float(z.mean())
    var, gamma, n = np.empty(levels), np.empty(levels), np.empty(levels)
    for k in range(levels):
        n[k], var[k] = len(z), z.var()
        gamma[k] = np.mean((z[:-1] - mean) * (z[1:] - mean)) * (len(z) - 1) / len(z)
        z = 0.5 * (z[0::2] + z[1::2])
    se_level = np.sqrt(var / (n - 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        terms = np.nan_to_num(n * (gamma / var) ** 2)
    m = np.cumsum(terms[::-1])[::-1]
    passed = m < chi2.ppf(0.99, levels - np.arange(levels))
    k = int(np.argmax(passed)) if passed.any() else levels - 1
    return BlockAverage(mean, float(se_level[k]), 2**k, int(n[k]), bool(passed.any() and n[k] >= 8),
                        se_level)


def mean_and_stderr(x) -> tuple[float, float, int]:
    """Mean, one-sigma standard error and count of the finite samples of a steady series:
    the block average (:func:`block_average`) from 4 samples, the naive standard error
    ``std(ddof=1)/sqrt(n)`` for 2 or 3 (too few to block), NaN for one (and both NaN
    for none). The one rule of the run summaries (``analyze``) and the calibration
    arrays (``export``)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    n = int(len(x))
    if n == 0:
        return float("nan"), float("nan"), 0
    if n >= 4:
        b = block_average(x)
        return b.mean, b.stderr, n
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan"), n
