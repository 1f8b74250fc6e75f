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

Version 2 keeps every version-1 key with its meaning (the cluster ones by the default
protocol, :data:`dem_reference.clusters.PAPER_HOMOGENEOUS`) and adds, so that any cluster
protocol can be re-measured from a bundle with error bars:

* ``strains``: the strain of each steady snapshot used (S entries);
* ``cluster_variants``, every run kind: ``{key: entry}`` for the keys of
  :data:`VARIANTS` (``"vertex"``, ``"edge"``: threshold factor 1, system scope), each
  ``{"protocol": ClusterProtocol.to_dict(), "label", "per_snapshot": {field: [S]},
  "floor_per_snapshot": {field: [S]}, "mean": {field: [mean, stderr]}, "floor_mean":
  {...}}`` with the fields :data:`VARIANT_FIELDS` (lengths in m, sizes in grains, NaN as
  null); the floor is the same measurement on the shuffled velocity fluctuations
  (:func:`dem_reference.clusters.shuffle_fluctuations`, seed = the steady snapshot index
  k);
* ``cluster_profiles``, Poiseuille: ``{key: {"protocol", "label", "y", "ell_m_per_snapshot"
  [S x L], "ell_m", "ell_m_err", "floor_ell_m", "floor_ell_m_err"}}`` for the keys of
  :data:`PROFILE_VARIANTS` (threshold per layer of
  :func:`dem_reference.analyze.threshold_layers`, the paper's profile reading), binned in
  the summary's profile layers ``y``;
* ``variants_definition``: one sentence per key.

All protocols and both velocity fields of a snapshot share its triangulation
(:func:`dem_reference.clusters.snapshot_cluster_variants`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dem_reference.clusters import ClusterProtocol

__all__ = ["CALIBRATION_FILE", "FORMAT", "VERSION", "VARIANTS", "PROFILE_VARIANTS", "VARIANT_FIELDS",
           "VARIANTS_DEFINITION", "measure", "extract", "summary_of", "cluster_series"]

CALIBRATION_FILE = "calibration.json"
FORMAT = "nonlocal-fem calibration arrays"
VERSION = 2

VARIANTS = {"vertex": ClusterProtocol("vertex", 1.0, "system"),
            "edge": ClusterProtocol("edge", 1.0, "system")}
"""Whole-cell cluster protocols of ``cluster_variants`` (every run kind)."""
PROFILE_VARIANTS = {"vertex": ClusterProtocol("vertex", 1.0, "layer"),
                    "edge": ClusterProtocol("edge", 1.0, "layer")}
"""Profile protocols of ``cluster_profiles`` (Poiseuille)."""
VARIANT_FIELDS = ("n_clusters", "ell_mean", "ell_weighted", "n_weighted", "largest_n",
                  "largest_fraction", "jammed_fraction")
"""The :class:`~dem_reference.clusters.ClusterStats` fields kept per snapshot."""
VARIANTS_DEFINITION = {
    "vertex": "clusters of grains joined through jammed triangles sharing at least one grain, a "
              "triangle jammed when its three |dv| are below the mean |dv| of all edges of the "
              "system (the paper's literal reading)",
    "edge": "connected sets of jammed triangles sharing an edge, same jammed criterion (a "
            "stricter, rigidity-minded variant the paper does not use)",
    "floor_per_snapshot": "the same measurement on the velocity field whose fluctuations about "
                          "the mean profile are permuted among the grains of each layer of one d "
                          "(seed = steady snapshot index k): the size uncorrelated kinematics give",
    "cluster_profiles": "per key, ell_m(y) = the mean sqrt(n) d of the cluster each cluster grain "
                        "of a layer belongs to, with the jammed threshold the mean |dv| of each "
                        "horizontal layer (the paper's profile reading)",
}
"""``variants_definition`` of ``calibration.json``."""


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
    """(steady snapshots, their strains)."""
    from dem_reference.runs import load_snapshot, snapshot_paths
    start = summary["steady_state"]["start_strain"]
    out, strains = [], []
    for p in snapshot_paths(run_dir):
        snap, strain = load_snapshot(p)
        if strain >= start - 1e-12:
            out.append(snap)
            strains.append(float(strain))
    if len(out) < 2:
        raise ValueError(f"run {run_dir.name!r} ({run_dir!s}): {len(out)} steady snapshot(s); "
                         f"the calibration arrays need at least 2")
    return out, strains


def summary_of(run_dir: str | Path) -> dict:
    """A run's summary: its ``summary.json``, else :func:`dem_reference.analyze.analyze`
    computed in memory (nothing is written)."""
    run_dir = Path(run_dir)
    if (run_dir / "summary.json").is_file():
        return json.loads((run_dir / "summary.json").read_text())
    from dem_reference.analyze import analyze
    return analyze(run_dir, plots=False, write=False)


def measure(run_dir: str | Path, summary: dict | None = None, *, wall_window_d: float = 2.0,
            progress: Callable[[str], None] | None = None) -> dict:
    """The calibration arrays of a run (the content of ``calibration.json``); writes nothing.

    Args:
        run_dir: A run directory with its snapshots.
        summary: Its summary (default: :func:`summary_of`, i.e. its ``summary.json``,
            else :func:`dem_reference.analyze.analyze` computed in memory).
        wall_window_d: Poiseuille wall fits use the grains within this many d of a wall.
        progress: Optional callable given a line of text now and then (cluster measurement).

    Returns:
        JSON-able dict (non-finite numbers as None).
    """
    from dem_reference.analyze import THRESHOLD_LAYER_D, jsonable
    from dem_reference.runs import load_spec

    run_dir = Path(run_dir)
    spec = load_spec(run_dir)
    if summary is None:
        summary = summary_of(run_dir)
    snaps, strains = _steady_snapshots(run_dir, summary)
    flow = spec.flow
    d = flow.grain.diameter
    poiseuille = flow.kind != "plane-shear"
    edges = _profile_edges(summary) if poiseuille else None
    stats, prof = cluster_series(snaps, d, profile_edges=edges, progress=progress, name=run_dir.name)
    out = {"format": FORMAT, "version": VERSION, "run": run_dir.name, "kind": flow.kind,
           "n_snapshots": len(snaps), "units": "SI (m, m/s, 1/s, N/m)", "strains": strains,
           "cluster_variants": _variant_entries(stats), "variants_definition": VARIANTS_DEFINITION}
    if poiseuille:
        out.update(_extract_poiseuille(snaps, summary, d, wall_window_d * d))
        out["cluster_profiles"] = _profile_entries(prof, 0.5 * (edges[1:] + edges[:-1]))
        out["profile_threshold_layer_d"] = THRESHOLD_LAYER_D
    else:
        out.update(_extract_plane_shear(stats))
    return jsonable(out)


def extract(run_dir: str | Path, *, wall_window_d: float = 2.0,
            progress: Callable[[str], None] | None = None) -> dict:
    """Measure the calibration arrays of an analysed run and write them as the run's
    derived file ``calibration.json`` (the dataset runner's step after the analysis).

    Args:
        run_dir: A run directory with ``summary.json`` (runs :func:`dem_reference.analyze.analyze`
            first, writing it, if it has none) and its snapshots.
        wall_window_d: Poiseuille wall fits use the grains within this many d of a wall.
        progress: As :func:`measure`.

    Returns:
        The JSON-able content written.
    """
    from dem_reference.runs import atomic_write_json

    run_dir = Path(run_dir)
    summary = None                           # None: measure reads summary.json
    if not (run_dir / "summary.json").is_file():
        from dem_reference.analyze import analyze
        summary = analyze(run_dir, plots=False)
    out = measure(run_dir, summary, wall_window_d=wall_window_d, progress=progress)
    atomic_write_json(run_dir / CALIBRATION_FILE, out)
    return out


def cluster_series(snaps, d: float, *, profile_edges=None, progress=None, name: str = ""):
    """Per-snapshot cluster statistics of every variant, measured and on the random floor.

    Snapshot k's floor is :func:`~dem_reference.clusters.shuffle_fluctuations` with seed k.

    Args:
        snaps: The S steady snapshots.
        d: Mean grain diameter [m] (the threshold layers of the profile variants).
        profile_edges: (L + 1,) edges [m] of the profile layers: also measure the profile
            variants (:data:`PROFILE_VARIANTS`) binned in them; None: no profiles.
        progress: Optional callable given a line of text about every 20 s.
        name: Name in the progress lines.

    Returns:
        (stats, profiles): ``stats[(field, key)]`` with field ``"measured"`` or ``"floor"``
        and key of :data:`VARIANTS`: ``{name: [S values]}`` for :data:`VARIANT_FIELDS`;
        ``profiles[(field, key)]``: (S, L) ``ell_m`` [m] (empty without ``profile_edges``).
    """
    from dem_reference.analyze import threshold_layers
    from dem_reference.clusters import cluster_profile, cluster_stats, snapshot_cluster_variants

    keys = list(VARIANTS)
    protocols = [VARIANTS[k] for k in keys]
    if profile_edges is not None:
        protocols += [PROFILE_VARIANTS[k] for k in keys]
    stats = {(w, k): {f: [] for f in VARIANT_FIELDS} for w in ("measured", "floor") for k in keys}
    prof = {(w, k): [] for w in ("measured", "floor") for k in keys} if profile_edges is not None else {}
    t0 = last = time.perf_counter()
    for i, snap in enumerate(snaps):
        rows = snapshot_cluster_variants(
            snap, protocols=protocols, shuffle_seeds=(None, i),
            layer_edges=None if profile_edges is None else threshold_layers(snap, d))
        for w, row in zip(("measured", "floor"), rows):
            for j, key in enumerate(keys):
                st = cluster_stats(row[j])
                for f in VARIANT_FIELDS:
                    stats[w, key][f].append(getattr(st, f))
                if profile_edges is not None:
                    prof[w, key].append(cluster_profile(row[len(keys) + j], profile_edges).ell_m)
        now = time.perf_counter()
        if progress is not None and (now - last > 20 or i == len(snaps) - 1):
            last = now
            progress(f"{name}: clusters of snapshot {i + 1}/{len(snaps)}, {now - t0:.0f} s "
                     f"({(now - t0) / (i + 1):.2f} s per snapshot)")
    return stats, {k: np.array(v, float) for k, v in prof.items()}


def _variant_entries(stats) -> dict:
    out = {}
    for key, p in VARIANTS.items():
        m, f = stats["measured", key], stats["floor", key]
        out[key] = {"protocol": p.to_dict(), "label": p.label, "per_snapshot": m, "floor_per_snapshot": f,
                    "mean": {k: list(_stat(v)) for k, v in m.items()},
                    "floor_mean": {k: list(_stat(v)) for k, v in f.items()}}
    return out


def _profile_entries(prof, y) -> dict:
    out = {}
    with np.errstate(invalid="ignore", divide="ignore"):
        for key, p in PROFILE_VARIANTS.items():
            a, b = prof["measured", key], prof["floor", key]
            m, e = _stat_columns(a)
            fm, fe = _stat_columns(b)
            out[key] = {"protocol": p.to_dict(), "label": p.label, "y": y, "ell_m_per_snapshot": a,
                        "ell_m": m, "ell_m_err": e, "floor_ell_m": fm, "floor_ell_m_err": fe}
    return out


def _profile_edges(summary) -> np.ndarray:
    """Edges [m] of the summary's profile layers (from their centres)."""
    y_c = np.asarray(summary["profiles"]["y"], float)
    h = float(np.mean(np.diff(y_c)))
    return np.append(y_c - h / 2, y_c[-1] + h / 2)


def _extract_plane_shear(stats) -> dict:
    """The version-1 keys, by the default protocol (``VARIANTS["vertex"]``, the paper's)."""
    (a, ae) = _stat(stats["measured", "vertex"]["ell_mean"])
    (b, be) = _stat(stats["floor", "vertex"]["ell_weighted"])
    return {"ell_number_mean": a, "ell_number_mean_err": ae, "shuffled_floor_ell_weighted": b,
            "shuffled_floor_ell_weighted_err": be,
            "shuffled_floor": "grain-weighted ell with the velocity fluctuations about the mean "
                              "profile permuted among the grains of each layer "
                              "(np.random.default_rng(k), k the steady snapshot index)"}


def _extract_poiseuille(snaps, summary, d, window) -> dict:
    from dem_reference.snapshot import FLOWING, WALL
    y_c = np.asarray(summary["profiles"]["y"], float)
    edges = _profile_edges(summary)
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
