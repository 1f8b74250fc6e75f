"""A DEM run -> plain arrays for the calibration (``calibration.json``, SI units).

:func:`measure` reads a run's snapshots once (after the steady state of its summary,
:func:`dem_reference.analyze.analyze`) and returns the arrays below; :func:`extract`
writes them as ``calibration.json``, a derived file of the run made by the dataset
runner (:mod:`dem_reference.dataset`) next to ``summary.json``. The calibration
(``nonlocal_fem.calibration.dem_data``) reads these files; this module imports nothing
of ``nonlocal_fem``.

Measurements (all over the steady snapshots; one-sigma errors by
:func:`dem_reference.measure.mean_and_stderr`: block averages, the naive standard error
with 2 or 3 snapshots):

* plane shear: the number mean cluster size ``ell_n`` (each cluster once) and the
  **shuffled-velocity floor**: the grain-weighted size ``ell_w = sum n sqrt(n) d / sum n``
  with the velocities randomly permuted among the grains
  (``find_clusters(shuffle_seed=k)`` for snapshot k), i.e. the size that kinematic
  noise alone gives (band ``mu``, ``I``, ``P`` and ``ell_w`` are in ``summary.json``);
* Poiseuille, walls: each wall is the row of its glued grains; its **surface** is the
  row's mean centre height plus (bottom) or minus (top) the mean wall-grain radius, per
  snapshot, averaged. The solver's domain is between the two surfaces:
  ``y0 = y_bottom``, ``H = y_top - y_bottom``;
* Poiseuille, **wall shear rate** and **slip**: per snapshot, the mass-weighted
  least-squares line ``v_x(y)`` of the flowing grains whose centres lie within
  ``wall_window`` (default 2 d) of a wall surface; the rate is ``|slope|``, the slip
  velocity the line's value at the surface;
* Poiseuille, **solid fraction** ``phi = (area of the flowing grains)/(lx H)``: the
  mean over the gap; the per-layer error of ``v_x`` (from the per-snapshot layer means).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["CALIBRATION_FILE", "FORMAT", "VERSION", "measure", "extract", "summary_of"]

CALIBRATION_FILE = "calibration.json"
FORMAT = "nonlocal-fem calibration arrays"
VERSION = 1


# ----------------------------------------------------------------------------- statistics
def _stat(x) -> tuple[float, float]:
    """Mean and standard error (:func:`dem_reference.measure.mean_and_stderr`)."""
    from dem_reference.measure import mean_and_stderr
    mean, stderr, _ = mean_and_stderr(x)
    return mean, stderr


def _stat_columns(a) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, float)
    out = [_stat(a[:, j]) for j in range(a.shape[1])]
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def _line(y, v, m, y_at):
    """Mass-weighted least-squares line: (slope, value at y_at)."""
    if len(y) < 3:
        return float("nan"), float("nan")
    yb, vb = np.average(y, weights=m), np.average(v, weights=m)
    den = np.sum(m * (y - yb) ** 2)
    s = float(np.sum(m * (y - yb) * (v - vb)) / den) if den > 0 else float("nan")
    return s, float(vb + s * (y_at - yb))


# ----------------------------------------------------------------------------- extraction
def _steady_snapshots(run_dir: Path, summary: dict):
    from dem_reference.runs import load_snapshot, snapshot_paths
    start = summary["steady_state"]["start_strain"]
    out = []
    for p in snapshot_paths(run_dir):
        snap, strain = load_snapshot(p)
        if strain >= start - 1e-12:
            out.append(snap)
    if len(out) < 2:
        raise ValueError(f"run {run_dir.name!r} ({run_dir!s}): {len(out)} steady snapshot(s); "
                         f"the calibration arrays need at least 2")
    return out


def summary_of(run_dir) -> dict:
    """A run's summary: its ``summary.json``, else :func:`dem_reference.analyze.analyze`
    computed in memory (nothing is written)."""
    run_dir = Path(run_dir)
    if (run_dir / "summary.json").is_file():
        return json.loads((run_dir / "summary.json").read_text())
    from dem_reference.analyze import analyze
    return analyze(run_dir, plots=False, write=False)


def measure(run_dir, summary: dict | None = None, *, wall_window_d: float = 2.0) -> dict:
    """The calibration arrays of a run (the content of ``calibration.json``); writes nothing.

    Args:
        run_dir: A run directory with its snapshots.
        summary: Its summary (default: :func:`summary_of`, i.e. its ``summary.json``,
            else :func:`dem_reference.analyze.analyze` computed in memory).
        wall_window_d: Poiseuille wall fits use the grains within this many d of a wall.
    """
    from dem_reference.runs import load_spec

    run_dir = Path(run_dir)
    spec = load_spec(run_dir)
    if summary is None:
        summary = summary_of(run_dir)
    snaps = _steady_snapshots(run_dir, summary)
    flow = spec.flow
    d = flow.grain.diameter
    if flow.kind == "plane-shear":
        out = _extract_plane_shear(snaps, d)
    else:
        out = _extract_poiseuille(snaps, summary, d, wall_window_d * d)
    return {"format": FORMAT, "version": VERSION, "run": run_dir.name, "kind": flow.kind,
            "n_snapshots": len(snaps), "units": "SI (m, m/s, 1/s, N/m)", **out}


def extract(run_dir, *, wall_window_d: float = 2.0) -> dict:
    """Measure the calibration arrays of an analysed run and write them as the run's
    derived file ``calibration.json`` (the dataset runner's step after the analysis).

    Args:
        run_dir: A run directory with ``summary.json`` (runs :func:`dem_reference.analyze.analyze`
            first, writing it, if it has none) and its snapshots.
        wall_window_d: Poiseuille wall fits use the grains within this many d of a wall.

    Returns:
        The JSON-able content written.
    """
    from dem_reference.runs import atomic_write_json

    run_dir = Path(run_dir)
    summary = None                           # None: measure reads summary.json
    if not (run_dir / "summary.json").is_file():
        from dem_reference.analyze import analyze
        summary = analyze(run_dir, plots=False)
    out = measure(run_dir, summary, wall_window_d=wall_window_d)
    atomic_write_json(run_dir / CALIBRATION_FILE, out)
    return out


def _extract_plane_shear(snaps, d) -> dict:
    from dem_reference.clusters import cluster_stats, snapshot_clusters
    ell_n, floor = [], []
    for k, s in enumerate(snaps):
        ell_n.append(cluster_stats(snapshot_clusters(s)).ell_mean)
        floor.append(cluster_stats(snapshot_clusters(s, shuffle_seed=k)).ell_weighted)
    (a, ae), (b, be) = _stat(ell_n), _stat(floor)
    return {"ell_number_mean": a, "ell_number_mean_err": ae, "shuffled_floor_ell_weighted": b,
            "shuffled_floor_ell_weighted_err": be,
            "shuffled_floor": "grain-weighted ell with velocities permuted among the grains "
                              "(np.random.default_rng(k), k the steady snapshot index)"}


def _extract_poiseuille(snaps, summary, d, window) -> dict:
    from dem_reference.snapshot import FLOWING, WALL
    y_c = np.asarray(summary["profiles"]["y"], float)
    h = float(np.mean(np.diff(y_c)))
    edges = np.append(y_c - h / 2, y_c[-1] + h / 2)
    yb, yt, phi, rates, slips, vlay = [], [], [], [], [], []
    for s in snaps:
        y, r = s.positions[:, 1], s.radii
        wall = s.kind == WALL
        mid = s.box.y0 + 0.5 * s.box.ly
        bot, top = wall & (y < mid), wall & (y >= mid)
        if not bot.any() or not top.any():
            raise ValueError("a Poiseuille snapshot without two walls of wall grains")
        b = float(np.mean(y[bot]) + np.mean(r[bot]))
        t = float(np.mean(y[top]) - np.mean(r[top]))
        fl = s.kind == FLOWING
        yf, vf, mf = y[fl], s.velocities[fl, 0], s.masses[fl]
        yb.append(b)
        yt.append(t)
        phi.append(np.sum(np.pi * r[fl] ** 2) / (s.box.lx * (t - b)))
        nb, nt = yf < b + window, yf > t - window
        sb, vb = _line(yf[nb], vf[nb], mf[nb], b)
        st, vt = _line(yf[nt], vf[nt], mf[nt], t)
        rates.append([sb, -st])
        slips.append([vb, vt])
        lay = np.searchsorted(edges, yf) - 1
        ok = (lay >= 0) & (lay < len(y_c))
        mass = np.bincount(lay[ok], mf[ok], len(y_c))
        mom = np.bincount(lay[ok], mf[ok] * vf[ok], len(y_c))
        with np.errstate(invalid="ignore", divide="ignore"):
            vlay.append(mom / mass)
    rates, slips = np.array(rates), np.array(slips)
    rm, re = _stat_columns(rates)
    sm, se = _stat_columns(slips)
    _, verr = _stat_columns(np.array(vlay))
    return {"y_bottom": float(np.mean(yb)), "y_top": float(np.mean(yt)),
            "y_bottom_std": float(np.std(yb)), "y_top_std": float(np.std(yt)),
            "phi": float(np.mean(phi)), "wall_rates": rm.tolist(), "wall_rates_err": re.tolist(),
            "slip": sm.tolist(), "slip_err": se.tolist(), "v_x_err": verr.tolist(),
            "wall_window": window,
            "wall_definition": "surface = mean wall-grain centre height +- mean wall-grain radius",
            "wall_rate_definition": f"|slope| of the mass-weighted LSQ line v_x(y) of the flowing "
                                    f"grains within {window:.4g} m of the surface, per snapshot"}
