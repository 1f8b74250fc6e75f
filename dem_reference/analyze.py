"""Analysis of a run directory: steady state, mu, I, P, cluster sizes, profiles, figures.

Engine-free: reads the run's snapshots and calls :mod:`dem_reference.measure` (stress,
profiles, steady state, block averages) and :mod:`dem_reference.clusters`.

Definitions used in the summary:

* the **band**: the central half of the gap between the walls (plane shear with walls,
  Poiseuille) or the whole cell (Lees-Edwards);
* ``mu = |sigma_xy| / sigma_yy`` and ``P = sigma_yy`` of the band (Love-Weber with the
  kinetic part, :func:`~dem_reference.measure.love_weber_stress`), per snapshot;
* the shear rate: the mass-weighted least-squares slope of ``v_x(y)`` of the band's
  flowing grains, per snapshot; ``I = gdot d sqrt(rho / P)`` (measured, since the first
  layer slips on the walls);
* clusters, every flow: the whole-cell statistics (number mean and grain-weighted mean
  ``sum n^2 / sum n`` of the cluster size n [grains], ``ell = sqrt(n) d``, the largest
  cluster) by :data:`SUMMARY_PROTOCOL` (the paper's homogeneous reading: vertex
  connectivity, threshold the mean ``|dv|`` of the whole system); the profile ``ell_m(y)``
  by :data:`PROFILE_PROTOCOL` (the paper's profile reading: the same with the mean
  ``|dv|`` of each horizontal layer, layers of :data:`THRESHOLD_LAYER_D` d spanning the
  cell, :func:`threshold_layers`); ``summary["cluster_protocol"]`` records the first and
  ``summary["profiles"]["ell_m_protocol"]`` the second (``{"protocol":
  ClusterProtocol.to_dict(), "label", "keys"}``, the keys it produced);
* the steady state starts where MSER-5 (:func:`~dem_reference.measure.steady_state_start`)
  cuts the per-snapshot series of the quantity that develops: mu in plane shear, the
  mean flowing-grain velocity in Poiseuille flow (whose central mu is ~0 in the plug
  from the start while the plug accelerates over hundreds of t0); means and standard errors are block averages over
  the snapshots after it (:func:`~dem_reference.measure.block_average`).

Broken runs (:func:`check_run`) are refused with a :class:`~dem_reference.runs.RunError`
(a ``ValueError``) naming the run directory and the problem: damaged metadata, missing,
damaged or unreadable snapshots, snapshots missing in the middle or listed in
``checksums.json`` but absent, a missing or unreadable time series. A run that is not
completed (``"running"``: killed or still going; ``"interrupted"``) is analysed with a
:class:`~dem_reference.runs.RunWarning`, and its ``status`` is in the summary.

Outputs: ``summary.json`` and, with plots, ``profiles.png`` and ``snapshot.png``. By
default they are the run's own derived files, written into the run directory (the
dataset runner, :mod:`dem_reference.dataset`, keeps them there, next to
``calibration.json``); with ``out`` they go to that directory instead and the run
directory is only read.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from dem_reference.clusters import (PAPER_HOMOGENEOUS, PAPER_PROFILE, cluster_profile, cluster_stats,
                                    snapshot_cluster_variants)
from dem_reference.measure import (layer_edges, layer_profiles, love_weber_stress, mean_and_stderr,
                                   steady_state_start)
from dem_reference.params import PlaneShearSpec, PoiseuilleSpec
from dem_reference.runs import (CHECKPOINT, SNAPDIR, TIMESERIES, RunError, RunWarning,
                                atomic_write_json, load_checksums, load_metadata, load_snapshot,
                                load_spec, load_timeseries, snapshot_index, snapshot_paths,
                                verify_snapshot)
from dem_reference.snapshot import FLOWING

__all__ = ["analyze", "check_run", "format_summary", "band_of", "shear_rate_of", "snapshot_measures",
           "steady_start", "threshold_layers", "jsonable", "protocol_record", "SUMMARY_PROTOCOL",
           "PROFILE_PROTOCOL", "THRESHOLD_LAYER_D"]

SUMMARY_PROTOCOL = PAPER_HOMOGENEOUS
"""Protocol of the summary's whole-cell cluster statistics (``cluster_*``, ``largest_cluster_n``,
``jammed_fraction``)."""
PROFILE_PROTOCOL = PAPER_PROFILE
"""Protocol of the summary's ``profiles.ell_m`` (threshold per layer, :func:`threshold_layers`)."""
THRESHOLD_LAYER_D = 1.0
"""Height of the threshold layers of :data:`PROFILE_PROTOCOL` [d] (that of the profile layers)."""


def threshold_layers(snap, d: float) -> np.ndarray:
    """Edges [m] of the layers in which the profile protocol averages ``|dv|``: equal layers of
    about :data:`THRESHOLD_LAYER_D` ``d`` spanning the snapshot's cell."""
    b = snap.box
    return layer_edges(b.y0, b.y0 + b.ly, THRESHOLD_LAYER_D * d)


def protocol_record(profile: bool = False) -> dict:
    """``summary["cluster_protocol"]`` (whole-cell statistics) or, with ``profile``,
    ``summary["profiles"]["ell_m_protocol"]``: the protocol, its label and the keys it made."""
    if profile:
        return {"protocol": PROFILE_PROTOCOL.to_dict(), "label": PROFILE_PROTOCOL.label,
                "keys": ["profiles.ell_m"], "threshold_layer_d": THRESHOLD_LAYER_D}
    return {"protocol": SUMMARY_PROTOCOL.to_dict(), "label": SUMMARY_PROTOCOL.label,
            "keys": ["cluster_n_number_mean", "cluster_n_weighted_mean", "cluster_ell_weighted_over_d",
                     "largest_cluster_n", "largest_cluster_fraction", "jammed_fraction"]}


def band_of(snap, lees_edwards: bool) -> tuple[float, float]:
    """(y_min, y_max) [m] of the measurement band of a snapshot."""
    b = snap.box
    if lees_edwards:
        return b.y0, b.y0 + b.ly
    return b.y0 + 0.25 * b.ly, b.y0 + 0.75 * b.ly


def shear_rate_of(snap, band) -> float:
    """Mass-weighted least-squares slope dv_x/dy [1/s] of the flowing grains in ``band``."""
    fl = (snap.kind == FLOWING) & (snap.positions[:, 1] >= band[0]) & (snap.positions[:, 1] < band[1])
    y, v, m = snap.positions[fl, 1], snap.velocities[fl, 0], snap.masses[fl]
    if len(y) < 3:
        return float("nan")
    yb, vb = np.average(y, weights=m), np.average(v, weights=m)
    return float(np.sum(m * (y - yb) * (v - vb)) / np.sum(m * (y - yb) ** 2))


def _stat(x) -> dict:
    """``{"mean", "stderr", "n"}`` of a steady series (:func:`~dem_reference.measure.mean_and_stderr`)."""
    mean, stderr, n = mean_and_stderr(x)
    return {"mean": mean, "stderr": stderr, "n": n}


def snapshot_measures(snap, flow) -> dict:
    """What ``analyze`` measures on one snapshot of a run of ``flow``: the band's
    Love-Weber ``mu`` and ``pressure`` [N/m], its ``shear_rate`` [1/s], the flowing
    grains' mean ``v_x`` [m/s], the jammed ``clusters`` by :data:`SUMMARY_PROTOCOL` and their
    ``cluster_stats``, and the ``profile_clusters`` by :data:`PROFILE_PROTOCOL` (threshold per
    layer of :func:`threshold_layers`; same triangulation)."""
    le = isinstance(flow, PlaneShearSpec) and flow.lees_edwards
    d = flow.grain.diameter
    band = band_of(snap, le)
    sig = love_weber_stress(snap, band, bin_width=d)
    (c, c_prof), = snapshot_cluster_variants(snap, protocols=(SUMMARY_PROTOCOL, PROFILE_PROTOCOL),
                                             layer_edges=threshold_layers(snap, d))
    return {"mu": abs(sig[0, 1]) / sig[1, 1], "pressure": sig[1, 1],
            "shear_rate": shear_rate_of(snap, band),
            "v_x": float(np.mean(snap.velocities[snap.kind == FLOWING, 0])),
            "clusters": c, "cluster_stats": cluster_stats(c), "profile_clusters": c_prof}


def steady_start(signal) -> tuple[int, bool]:
    """(first steady sample, detected) of a per-snapshot signal by MSER-5. Leading
    non-finite samples (a snapshot before any contact carries stress, e.g. a soft-contact
    engine's first one: mu = 0/0) are skipped, not a reason to give up; a signal that is
    too short or non-finite later falls back to its second half (not detected)."""
    x = np.asarray(signal, float)
    finite = np.isfinite(x)
    lead = int(np.argmax(finite)) if finite.any() else len(x)
    try:
        ss = steady_state_start(x[lead:])
    except ValueError:
        return len(x) // 2, False
    return lead + ss.start, bool(ss.reached)


def check_run(run_dir: str | Path) -> tuple[object, dict, list, dict, list[str]]:
    """Check a run directory before its analysis: (spec, metadata, snapshot paths, time
    series, warnings).

    Raises:
        RunError: the run cannot be analysed (the message names the run directory and
            what is wrong).
    """
    run_dir = Path(run_dir)
    spec = load_spec(run_dir)
    meta = load_metadata(run_dir)
    paths = snapshot_paths(run_dir)
    have = {snapshot_index(p): p for p in paths}
    gaps = sorted(set(range(max(have) + 1)) - set(have)) if have else []
    if gaps:
        raise RunError(f"run {run_dir!s} is damaged: snapshots missing in the middle: "
                       + ", ".join(f"snap_{i:05d}.npz" for i in gaps[:10])
                       + (f" and {len(gaps) - 10} more" if len(gaps) > 10 else "")
                       + f" (it has {len(paths)} in {run_dir / SNAPDIR})")
    sums = (load_checksums(run_dir) or {}).get("snapshots") or {}
    bad = []
    for name, sha in sorted(sums.items()):
        what = verify_snapshot(run_dir / SNAPDIR / name, sha)
        if what is not None:
            bad.append(f"{name} ({what})")
    if bad:
        raise RunError(f"run {run_dir!s} is damaged: snapshots " + ", ".join(bad))
    if len(paths) < 2:
        raise RunError(f"run {run_dir!s} has {len(paths)} snapshot(s); the analysis needs at least 2")
    ts = load_timeseries(run_dir)
    if "strain" not in ts or not len(ts["strain"]):
        raise RunError(f"run {run_dir!s} is damaged: {TIMESERIES} has no strain samples")
    warn = []
    status = meta.get("status")
    if status != "completed":
        warn.append(f"run {run_dir!s} is not completed (status {status!r}"
                    + ("" if (run_dir / CHECKPOINT).is_file() or status != "running" else ", no checkpoint")
                    + f"): the summary covers its strain up to {float(ts['strain'][-1]):.4g} of "
                    f"{spec.flow.strain:g}")
    return spec, meta, paths, ts, warn


def analyze(run_dir: str | Path, *, plots: bool = True, out: str | Path | None = None,
            write: bool = True) -> dict:
    """Summarise a run directory and (optionally) write its figures.

    Writes ``summary.json`` and, with ``plots``, ``profiles.png`` and ``snapshot.png``:
    by default into the run directory, as the run's own derived files; into ``out``
    when given (created; the run directory is then only read); nowhere with
    ``write=False``.

    Args:
        run_dir: The run directory.
        plots: Write the figures.
        out: Directory of the outputs (default: the run directory).
        write: Write the outputs at all (``False``: only return the summary).

    Returns:
        The summary (JSON-able dict; SI units, listed under ``units``; ``status`` the
        run's, ``warnings`` what was found wrong but not fatal).

    Raises:
        RunError: a broken run (:func:`check_run`), or ``out`` is not a directory.
    """
    run_dir = Path(run_dir)
    spec, meta, paths, ts, warn = check_run(run_dir)
    dest = None
    if write:
        dest = run_dir if out is None else Path(out)
        if dest.exists() and not dest.is_dir():
            raise RunError(f"--out {dest!s} exists and is not a directory")
        dest.mkdir(parents=True, exist_ok=True)
    for w in warn:
        warnings.warn(w, RunWarning, stacklevel=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        return _analyze(run_dir, spec, meta, paths, ts, plots and dest is not None, dest, warn)


def _analyze(run_dir, spec, meta, paths, ts, plots, dest, warn) -> dict:
    flow = spec.flow
    le = isinstance(flow, PlaneShearSpec) and flow.lees_edwards
    poiseuille = isinstance(flow, PoiseuilleSpec)
    d, rho = flow.grain.diameter, flow.grain.density
    snaps, strains, mu, P, gdot, vx, stats, clus, pclus = [], [], [], [], [], [], [], [], []
    for p in paths:
        snap, strain = load_snapshot(p)
        m = snapshot_measures(snap, flow)
        snaps.append(snap)
        strains.append(strain)
        for lst, key in ((mu, "mu"), (vx, "v_x"), (P, "pressure"), (gdot, "shear_rate"),
                         (stats, "cluster_stats"), (clus, "clusters"), (pclus, "profile_clusters")):
            lst.append(m[key])
    mu, P, gdot, strains, vx = map(np.asarray, (mu, P, gdot, strains, vx))
    start, detected = steady_start(vx if poiseuille else mu)
    start = min(start, len(mu) - 2)
    sel = slice(start, None)
    inertial = np.abs(gdot) * d * np.sqrt(rho / P)
    n_num = np.array([s.n_mean for s in stats])
    n_w = np.array([s.n_weighted for s in stats])
    ell_w = np.array([s.ell_weighted for s in stats]) / d
    summary = {
        "run": str(run_dir), "flow": flow.kind, "lees_edwards": bool(le), "n_grains": flow.n_grains,
        "seed": spec.seed, "status": meta.get("status"), "warnings": list(warn),
        "n_snapshots": len(paths), "n_snapshots_used": len(mu) - start,
        "steady_state": {"start_strain": float(strains[start]), "detected": detected,
                         "signal": "mean flowing-grain v_x" if poiseuille else "mu"},
        "band": "whole cell" if le else "central half of the gap",
        "mu": _stat(mu[sel]), "inertial_number": _stat(inertial[sel]), "pressure": _stat(P[sel]),
        "shear_rate": _stat(np.abs(gdot[sel])),
        "cluster_n_number_mean": _stat(n_num[sel]),
        "cluster_n_weighted_mean": _stat(n_w[sel]),
        "cluster_ell_weighted_over_d": _stat(ell_w[sel]),
        "largest_cluster_n": _stat([s.largest_n for s in stats[start:]]),
        "largest_cluster_fraction": _stat([s.largest_fraction for s in stats[start:]]),
        "jammed_fraction": _stat([s.jammed_fraction for s in stats[start:]]),
        "cluster_protocol": protocol_record(),
        "units": {"pressure": "N/m", "shear_rate": "1/s", "mu": "-", "inertial_number": "-",
                  "cluster_n_number_mean": "grains", "cluster_n_weighted_mean": "grains",
                  "cluster_ell_weighted_over_d": "d", "largest_cluster_n": "grains", "largest_cluster_fraction": "-"},
    }
    if isinstance(flow, PlaneShearSpec) and not le:
        summary["imposed_inertial_number"] = flow.inertial_number
    keep = ts["strain"] >= strains[start]
    if "top_fy" in ts and keep.sum() >= 4:
        summary["wall_mu"] = _stat(np.abs(ts["top_fx"][keep]) / ts["top_fy"][keep])
        summary["top_wall_force_over_P_lx"] = _stat(ts["top_fy_mean"][keep] / (flow.pressure * meta["derived"]["lx"]))
    steady = snaps[start:]
    prof, ell_m, summary["profiles"] = _profiles(steady, pclus[start:], d, rho, le)
    if plots:
        from dem_reference.plot import plot_profiles, plot_snapshot
        label = (f"{flow.kind}{' (Lees-Edwards)' if le else ''}, N = {flow.n_grains}, "
                 + (f"I = {summary['inertial_number']['mean']:.3g}, mu = {summary['mu']['mean']:.3g}"
                    if not poiseuille else f"g = {flow.body_force} m/s^2"))
        band = None if le else band_of(steady[-1], le)
        plot_profiles(prof, ell_m, dest / "profiles.png", title=f"{label}\nell_m: {PROFILE_PROTOCOL.label}",
                      d=d, band=band)
        plot_snapshot(snaps[-1], clus[-1], dest / "snapshot.png",
                      title=f"{label}\nclusters: {SUMMARY_PROTOCOL.label}")
        summary["figures"] = ["profiles.png", "snapshot.png"]
    if dest is not None:
        atomic_write_json(dest / "summary.json", jsonable(summary))
    return jsonable(summary)


def _profiles(steady, pclus, d: float, rho: float, le: bool):
    """(layer profiles, ell_m, the summary's ``profiles``) of the steady snapshots and their
    profile clusters: layers of one d spanning the mean cell (the smallest when y-periodic)."""
    y0 = float(np.mean([s.box.y0 for s in steady]))
    # y-periodic: the layers may span at most the smallest period of the snapshots
    y1 = float((np.min if le else np.mean)([s.box.y0 + s.box.ly for s in steady]))
    edges = layer_edges(y0, y1, d)
    prof = layer_profiles(steady, edges, d=d, rho=rho)
    ell = [cluster_profile(c, edges).ell_m for c in pclus]
    with warnings.catch_warnings():       # layers without any cluster grain: NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        ell_m = np.nanmean(np.array(ell), axis=0) if ell else None
    out = {"y": prof.y.tolist(), "v_x": prof.v_x.tolist(), "shear_rate": prof.shear_rate.tolist(),
           "solid_fraction": prof.solid_fraction.tolist(), "mu": prof.mu.tolist(),
           "pressure": prof.pressure.tolist(), "inertial_number": prof.inertial_number.tolist(),
           "ell_m": None if ell_m is None else ell_m.tolist(), "ell_m_protocol": protocol_record(True),
           "errors": {k: v.tolist() for k, v in prof.errors.items()},
           "errors_definition": "standard errors of the time averages (block "
                                "averaging per layer; mu, I: delta method)"}
    return prof, ell_m, out


def jsonable(o):
    """``o`` with NumPy scalars as Python numbers and non-finite floats as None (JSON null)."""
    if isinstance(o, dict):
        return {k: jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple, np.ndarray)):
        return [jsonable(v) for v in o]
    if isinstance(o, (float, np.floating)):
        return None if not math.isfinite(float(o)) else float(o)
    if isinstance(o, np.integer):
        return int(o)
    return o


def format_summary(s: dict) -> str:
    """Human-readable summary (the CLI's default output)."""
    def pm(key, fmt="{:.4g}"):
        v = s.get(key)
        if not v or v.get("mean") is None:
            return "n/a"
        err = v.get("stderr")
        return fmt.format(v["mean"]) + ("" if err is None else " +- " + fmt.format(err))
    lines = [f"run            {s['run']}  ({s['flow']}{', Lees-Edwards' if s['lees_edwards'] else ''}, "
             f"{s['n_grains']} grains, seed {s['seed']}, {s['status']})",
             f"steady state   from strain {s['steady_state']['start_strain']:.3g}"
             f" ({'detected' if s['steady_state']['detected'] else 'NOT detected: second half used'}),"
             f" {s['n_snapshots_used']} of {s['n_snapshots']} snapshots",
             f"band           {s['band']}",
             f"mu             {pm('mu')}",
             f"I              {pm('inertial_number')}"
             + (f"   (imposed {s['imposed_inertial_number']})" if "imposed_inertial_number" in s else ""),
             f"P              {pm('pressure')} N/m",
             f"shear rate     {pm('shear_rate')} 1/s",
             f"clusters       n (number mean) {pm('cluster_n_number_mean')}, "
             f"n (grain-weighted) {pm('cluster_n_weighted_mean')} grains, "
             f"ell_w/d {pm('cluster_ell_weighted_over_d')}, largest {pm('largest_cluster_n', '{:.0f}')}"
             + (f" ({pm('largest_cluster_fraction', '{:.3f}')} of the grains)"
                if "largest_cluster_fraction" in s else "")]
    cp, pp = s.get("cluster_protocol"), (s.get("profiles") or {}).get("ell_m_protocol")
    if cp:
        lines.append(f"protocol       clusters: {cp['label']}"
                     + (f"; ell_m(y): {pp['label']}" if pp else ""))
    if "wall_mu" in s:
        lines.append(f"walls          mu_wall {pm('wall_mu')}, F_top/(P lx) {pm('top_wall_force_over_P_lx')}")
    if s.get("figures"):
        lines.append("figures        " + ", ".join(s["figures"]))
    for w in s.get("warnings") or []:
        lines.append("warning        " + w)
    return "\n".join(lines)
