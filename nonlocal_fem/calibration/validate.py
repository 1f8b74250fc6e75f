"""Validation of the solver against DEM (the paper's Fig. 1b and Fig. 3), predictive.

:func:`validate` runs the calibration chain (:mod:`nonlocal_fem.calibration.calibrate`) on a
dataset directory (run directories or a packed bundle, ``*/metadata.json``) and

* for every cluster variant the runs carry (``vertex``, ``edge``, or the one a v1 dataset
  recorded): the cluster law over its stated range (Fig. 1b, ``fig1b_cluster_size_<variant>.png``,
  both averages and the floor), the profile closure ``ell = A ell_m(y)`` fitted on the
  measured ell_m (``A_profile``), Fig. 3b/3d (``fig3bd_cluster_profiles_<variant>.png``);
* the product's closure ``ell = A d/sqrt(I)`` held out by width
  (:func:`nonlocal_fem.calibration.heldout.leave_one_width_out`) with each wall condition of
  eq. 4 (measured wall rates, zero flux, transparent Robin), against the local law
  (``heldout_rms.png``, Fig. 3c ``fig3c_velocity.png`` with the measured wall rates);
* the three closures fitted in sample (constant ell, A ell_m, A d/sqrt(I)) and eq. 3
  against eq. 4 per width; mu(I) with the fit ranges (``mu_of_I.png``);

and writes ``metrics.json``: the laws with their ranges and errors, the variants, and per
width the held-out RMS of the non-local model (``heldout`` true), the local law's and the
plug creep, for each wall condition (``heldout``; the measured-wall-rate one also under
``widths``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["validate", "bundled_dataset", "format_validation", "DATA_DIR"]

DATA_DIR = Path(resources.files("dem_reference") / "data")
"""The DEM datasets bundled with ``dem_reference`` (package data)."""

PAPER = {"mu0": 0.266, "b": 1.54, "alpha": 0.5, "A": 0.55}
"""The paper's values (Kharel & Rognon): references, not targets (A of ``A ell_m``)."""


def bundled_dataset() -> Path | None:
    """The bundled dataset directory (``dem_reference/data/*/dataset.json``, the newest
    version), or None."""
    import json
    found = sorted(p.parent for p in DATA_DIR.glob("*/dataset.json")
                   if json.loads(p.read_text()).get("table") != "tiny")
    return found[-1] if found else None


def _run_dirs(data: Path) -> list[Path]:
    dirs = sorted(p.parent for p in Path(data).glob("*/metadata.json"))
    if not dirs:
        raise ValueError(f"dataset {str(data)!r} holds no run directories (*/metadata.json)")
    return dirs


def validate(out: str | os.PathLike, data: str | os.PathLike | None = None, *,
             progress: Callable[[str], object] = print,
             walls: Sequence[str] | None = None) -> dict:
    """Run the chain on ``data`` and write figures and ``metrics.json`` into ``out``.

    Args:
        out: Output directory.
        data: Dataset directory; default the bundled one (:func:`bundled_dataset`).
        progress: Called with lines of text.
        walls: Wall conditions of the held-out validation (default all of
            :data:`~nonlocal_fem.calibration.fits.WALL_CONDITIONS`; the measured wall
            rates are always included).

    Returns:
        The metrics (also in ``out/metrics.json``).

    Raises:
        ValueError: no dataset, or the chain fails (messages name the runs).
    """
    from nonlocal_fem.calibration.calibrate import calibrate_runs, model_of, velocity_profiles, \
        write_params
    from nonlocal_fem.calibration.dem_data import common_variants, load_runs
    from nonlocal_fem.calibration.fits import WALL_CONDITIONS
    from nonlocal_fem.io import write_json
    from nonlocal_fem.model.rheology import ClusterLength

    data = _dataset(data)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    progress(f"calibrating on {data}")
    runs = load_runs(_run_dirs(data))
    cal = calibrate_runs(runs)
    write_params(cal, out / "params.toml")
    model = model_of(cal.grain, cal.local_law, ClusterLength(cal.A["A"]))
    variants = {}
    for key in common_variants(runs):
        progress(f"cluster variant {key}")
        variants[key] = _variant(runs, key, model, out)
    walls = ["measured"] + [w for w in (walls or WALL_CONDITIONS) if w != "measured"]
    profiles = velocity_profiles(cal.poiseuille)
    heldout = _heldout(cal, profiles, model, walls, progress)
    progress("closures in sample; eq. 3 vs eq. 4")
    closures = _closures(cal, profiles, model)
    metrics = _metrics(data, cal, profiles, model, variants, heldout, closures)
    progress("figures")
    _figures(cal, model, variants, heldout, metrics, out)
    write_json(out / "metrics.json", metrics)
    return metrics


def _dataset(data) -> Path:
    if data is None:
        data = bundled_dataset()
        if data is None:
            raise ValueError(f"no bundled dataset in {DATA_DIR!s} (generate it with "
                             f"`python -m dem_reference.dataset run/pack`) and no --data given")
    return Path(data)


def _variant(runs, key: str, model, out: Path) -> dict:
    """One cluster variant: the cluster law and the profile closure A ell_m(y)."""
    from nonlocal_fem.calibration.calibrate import fit_A, fit_cluster_law, select_variant, \
        velocity_profiles
    runs = select_variant(runs, key)
    cl = fit_cluster_law([r for r in runs if r.kind == "plane-shear"])
    pois = [r for r in runs if r.kind == "poiseuille"]
    try:
        prof = fit_A(velocity_profiles(pois), model, "profile")
    except ValueError as exc:
        prof = exc
    return {"cluster": cl, "profile_fit": prof, "poiseuille": pois}


def _heldout(cal, profiles, model, walls, progress) -> dict:
    """The held-out validation of the product's closure for each wall condition."""
    from nonlocal_fem.calibration.heldout import leave_one_width_out
    out = {}
    for w in walls:
        progress(f"held out by width: {w} walls")
        out[w] = leave_one_width_out(profiles, cal.poiseuille, model, w, "cluster", progress)
    return out


def _closures(cal, profiles, model) -> dict:
    """The three closures fitted in sample on all widths (measured wall rates), and the
    cluster closure with the linear law when another law was chosen; an entry is
    ``{"error": ...}`` where a fit failed."""
    from nonlocal_fem.calibration.calibrate import CLOSURES, fit_A, model_of
    closures = {}
    for kind in CLOSURES:
        try:
            closures[kind] = _closure_entry(cal.A if kind == "cluster" else fit_A(profiles, model, kind))
        except ValueError as exc:
            closures[kind] = {"error": str(exc)}
    if cal.law != "linear":
        try:
            closures["cluster_linear_law"] = _closure_entry(
                fit_A(profiles, model_of(cal.grain, cal.linear), "cluster"))
        except ValueError as exc:
            closures["cluster_linear_law"] = {"error": str(exc)}
    return closures


def _closure_entry(f) -> dict:
    return {"params": f.params, "errors": f.errors, "chi2_red": f.chi2_red, "rms": f.rms,
            "rms_by_width": f.info["rms_by_profile"], "walls": f.info.get("walls", "measured")}


def _eq3_vs_eq4(p, model) -> dict:
    """Relative L2 distances of eq. 3 from eq. 4 (shear rate, velocity) with the measured
    wall rates, or ``{"error": ...}``."""
    from nonlocal_fem.reference.bvp import WallCondition, problem_from_model
    from nonlocal_fem.reference.integral import compare_with_eq4
    try:
        prob = problem_from_model(model, p.flow, (p.flow.y0, p.flow.y0 + p.flow.H),
                                  WallCondition("rate", p.wall_rates[0]), WallCondition("rate", p.wall_rates[1]))
        cmp = compare_with_eq4(prob, np.linspace(p.flow.y0, p.flow.y0 + p.flow.H, 401))
        return {"rel_l2_gdot": cmp["rel_l2_gdot"], "rel_l2_velocity": cmp["rel_l2_velocity"]}
    except (ValueError, RuntimeError) as exc:
        return {"error": str(exc)}


@dataclass(frozen=True)
class _ClusterPoint:
    """One run's point of Fig. 1b in ``metrics.json``: I, the grain-weighted cluster size
    and the shuffled-velocity floor [d], the largest cluster [grains] and its share of
    the grains, and whether the fit kept it (else why not)."""

    I: float
    ell_w_over_d: float
    floor_over_d: float
    largest_n: float
    largest_fraction: float
    kept: bool
    excluded_because: str | None


def _cluster_points(cl: dict) -> dict[str, dict]:
    """``{run name: _ClusterPoint as a dict}`` from the calibration's cluster table."""
    return {name: asdict(_ClusterPoint(
        I=float(cl["I"][i]), ell_w_over_d=float(cl["ell_w_over_d"][i]),
        floor_over_d=float(cl["floor_over_d"][i]), largest_n=float(cl["largest_n"][i]),
        largest_fraction=float(cl["largest_fraction"][i]), kept=bool(cl["keep"][i]),
        excluded_because=cl["reasons"][i])) for i, name in enumerate(cl["names"])}


def _variant_metrics(v: dict) -> dict:
    cl, f, pf = v["cluster"], v["cluster"].get("fit"), v["profile_fit"]
    ok = not isinstance(pf, Exception)
    labels = sorted({r.ell_m_variants[r.variant][0] for r in v["poiseuille"]})
    return {"label": cl["variant_label"], "profile_label": "; ".join(labels),
            "alpha": None if f is None else f["alpha"],
            "alpha_err": None if f is None else f.errors["alpha"], "c": None if f is None else f["c"],
            "alpha_fit_range_I": None if f is None else f.info["I_range"],
            "alpha_note": cl.get("note"), "local_exponents": cl["local_exponents"],
            "points": _cluster_points(cl),
            "A_profile": pf["A"] if ok else None, "A_profile_err": pf.errors["A"] if ok else None,
            "A_profile_rms_by_width": pf.info["rms_by_profile"] if ok else None,
            "A_profile_error": None if ok else str(pf)}


def _width_entries(cal, profiles, model, heldout: dict) -> dict:
    """Per width (measured wall rates): run data, held-out and in-sample RMS, plug creep,
    eq. 3 vs eq. 4."""
    out = {}
    for p, r in zip(profiles, cal.poiseuille):
        h = {k: v for k, v in heldout["measured"]["widths"][p.label].items() if not k.startswith("_")}
        w = {"H_over_d": r.H / r.d, "g": r.g, "phi": r.phi, "P": r.P, "P_measured": r.P_measured,
             "mu_wall": p.flow.mu_wall, "wall_rates": r.wall_rates.tolist(),
             "wall_rates_err": r.wall_rates_err.tolist(), "slip": r.slip.tolist(),
             "v_max_dem": float(np.max(np.abs(p.v))), "walls": "measured", **h}
        w["rms_ratio_local_over_nonlocal"] = w["rms_local"] / max(w["rms_nonlocal"], 1e-300)
        w["eq3_vs_eq4"] = _eq3_vs_eq4(p, model)
        out[r.name] = w
    return out


def _heldout_metrics(heldout: dict) -> dict:
    out = {}
    for wall, h in heldout.items():
        widths = {n: {k: v for k, v in w.items() if not k.startswith("_")} for n, w in h["widths"].items()}
        out[wall] = {"closure": h["closure"], "in_sample": h["in_sample"], "widths": widths,
                     "mean_rms_nonlocal": float(np.mean([w["rms_nonlocal"] for w in widths.values()])),
                     "mean_rms_local": float(np.mean([w["rms_local"] for w in widths.values()])),
                     "widths_where_nonlocal_is_better": sorted(n for n, w in widths.items()
                                                               if w["rms_nonlocal"] < w["rms_local"])}
    return out


def _metrics(data: Path, cal, profiles, model, variants: dict, heldout: dict, closures: dict) -> dict:
    """The content of ``metrics.json``."""
    from nonlocal_fem.calibration.fits import FLOOR_RATIO, SATURATION_FRACTION
    from nonlocal_fem.io import versions
    vm = {k: _variant_metrics(v) for k, v in variants.items()}
    main = vm[cal.variant]
    ok = {k: v for k, v in closures.items() if "rms" in v and k != "cluster_linear_law"}
    lin = cal.linear
    return {
        "data": str(data), "mu0": lin["mu0"], "mu0_err": lin.errors["mu0"], "b": lin["b"],
        "b_err": lin.errors["b"], "linear_fit_range_I": lin.info["I_range"],
        "linear_runs": lin.info["runs"], "linear_rule": lin.info["rule"], "linear_chi2_red": lin.chi2_red,
        "jop": None if cal.jop is None else {"params": cal.jop.params, "errors": cal.jop.errors,
                                             "chi2_red": cal.jop.chi2_red, "fit_range_I": cal.jop.info["I_range"]},
        "local_law": cal.law, "cluster_variant": cal.variant, "cluster_variant_label": main["label"],
        "alpha": main["alpha"], "alpha_err": main["alpha_err"], "c": main["c"],
        "alpha_fit_range_I": main["alpha_fit_range_I"], "cluster_fit_range_I": main["alpha_fit_range_I"],
        "cluster_rule": {"floor_ratio": FLOOR_RATIO, "saturation_fraction": SATURATION_FRACTION},
        "cluster_points": main["points"], "cluster_local_exponents": main["local_exponents"],
        "A_profile": main["A_profile"], "A_profile_err": main["A_profile_err"],
        "A": cal.A["A"], "A_err": cal.A.errors["A"], "A_chi2_red": cal.A.chi2_red,
        "variants": vm, "widths": _width_entries(cal, profiles, model, heldout),
        "heldout": _heldout_metrics(heldout), "closures": closures,
        "best_closure": min(ok, key=lambda k: ok[k]["rms"]) if ok else None,
        "paper": PAPER, "notes": cal.notes, "versions": versions(),
        "poiseuille_local_rheology": {r.name: _layers_mu_I(p, r) for p, r in zip(profiles, cal.poiseuille)},
    }


def _layers_mu_I(p, r) -> dict:
    """Per layer of a Poiseuille run: distance to the nearer wall [d], the stress ratio of
    the momentum balance ``mu = rho phi g |y - y_c| / P`` (wall pressure P) and the
    inertial number of the measured shear rate at that P. (The Love-Weber layer stress is
    not used: with the bundled snapshot counts it is noisy near the walls, see the README.)"""
    y = np.asarray(p.y, float)
    mu = np.asarray(p.flow.stress(np.vstack([y, 0 * y, 0 * y]), 1)[0], float)
    I = np.abs(r.I_profile) * np.sqrt(np.abs(r.P_profile) / r.P)   # I ~ 1/sqrt(P) at a given rate
    wall = np.minimum(y - p.flow.y0, p.flow.y0 + p.flow.H - y) / r.d
    ok = np.isfinite(I) & np.isfinite(mu)
    return {"wall_distance_over_d": wall[ok].tolist(), "mu": mu[ok].tolist(), "I": I[ok].tolist()}


def _figures(cal, model, variants: dict, heldout: dict, metrics: dict, out: Path) -> None:
    from nonlocal_fem.calibration import figures as F
    labels = {n: F.run_label(w["H_over_d"], w["mu_wall"]) for n, w in metrics["widths"].items()}
    files = ["mu_of_I.png", "fig3c_velocity.png", "heldout_rms.png"]
    F.fig_mu_of_I(cal, metrics["poiseuille_local_rheology"], out / files[0])
    curves = [{"run": r, "label": labels[r.name], "curves": heldout["measured"]["widths"][r.name]["_curves"]}
              for r in cal.poiseuille]
    F.fig_velocity(curves, heldout["measured"]["in_sample"], out / files[1])
    F.fig_heldout(heldout, labels, out / files[2])
    for key, v in variants.items():
        files += [f"fig1b_cluster_size_{key}.png", f"fig3bd_cluster_profiles_{key}.png"]
        F.fig_cluster_size(v["cluster"], out / files[-2])
        F.fig_cluster_profiles([{"run": r, "label": labels[r.name]} for r in v["poiseuille"]],
                               v["cluster"], cal.grain["diameter"], out / files[-1])
    metrics["figures"] = files


def format_validation(m: dict) -> str:
    """The validation in a few lines (the CLI and the demo print it): each value beside
    the paper's, the variant, the ranges, the held-out RMS per width and wall condition."""
    paper = m["paper"]

    def pm(k):
        return "not determined" if m[k] is None else f"{m[k]:.3f} +- {m[k + '_err']:.3f}"
    rows = [f"mu0 = {pm('mu0')}, b = {pm('b')} over I in [{m['linear_fit_range_I'][0]:.3g}, "
            f"{m['linear_fit_range_I'][1]:.3g}] (paper {paper['mu0']}, {paper['b']}); local law of the "
            f"predictions: {m['local_law']}",
            f"cluster variant: {m['cluster_variant_label']}; profiles ell_m(y): "
            f"{m['variants'][m['cluster_variant']]['profile_label']}",
            f"alpha = {pm('alpha')}" + ("" if m["alpha_fit_range_I"] is None else
                                       f" over I in [{m['alpha_fit_range_I'][0]:.3g}, {m['alpha_fit_range_I'][1]:.3g}]")
            + f" (paper {paper['alpha']})",
            f"A_profile (ell = A ell_m) = {pm('A_profile')} (paper {paper['A']}); "
            f"A (ell = A d/sqrt(I)) = {pm('A')} in sample"]
    for wall, h in m["heldout"].items():
        rows.append(f"held out by width, {wall} walls: mean velocity RMS non-local "
                    f"{h['mean_rms_nonlocal']:.3g}, local {h['mean_rms_local']:.3g} m/s")
        for name, w in h["widths"].items():
            rows.append(f"  {name}: H = {w['H_over_d']:.0f} d, A = {w['fitted']['value']:.3g} from the "
                        f"other widths: RMS non-local {w['rms_nonlocal']:.3g}, local {w['rms_local']:.3g} m/s")
    return "\n".join(rows)
