"""Validation of the solver against DEM (the paper's Fig. 1b and Fig. 3).

:func:`validate` runs the calibration chain (:mod:`nonlocal_fem.calibration.calibrate`) on a
dataset directory (run directories or a packed bundle, ``*/metadata.json``), then

* Fig. 1b (``fig1b_cluster_size.png``): the grain-weighted and the number-mean cluster
  size against I (log-log) with the shuffled-velocity floor, the fitted law over its
  range and a line of slope -1/2;
* Fig. 3b-d (``fig3_poiseuille.png``): per width, ell_m(y); v_x(y) from DEM, the
  non-local model (cluster closure, fitted A, measured wall rates) and the local law
  (v = slip + Int gdot_b), linear and semi-log; ell_m against the local I(y);
* the three closures fitted on the same profiles: constant ell, A ell_m(y) (the
  paper's), A d/sqrt(I) (the product's);
* eq. 3 (:func:`nonlocal_fem.reference.integral.compare_with_eq4`) against eq. 4 for each width
  with the fitted model and the measured wall rates;

and writes ``metrics.json`` (mu0, b, alpha, A with errors; per width the RMS velocity
error of the non-local model and of the local law, the creep in the plug, the closure
comparison and the eq. 3 / eq. 4 distances).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["validate", "bundled_dataset", "local_velocity", "DATA_DIR"]

DATA_DIR = Path(resources.files("dem_reference") / "data")
"""The DEM datasets bundled with ``dem_reference`` (package data)."""


def bundled_dataset() -> Path | None:
    """The bundled dataset directory (``dem_reference/data/*/dataset.json``), or None."""
    import json
    found = sorted(p.parent for p in DATA_DIR.glob("*/dataset.json")
                   if json.loads(p.read_text()).get("table") != "tiny")
    return found[0] if found else None


def _run_dirs(data: Path) -> list[Path]:
    dirs = sorted(p.parent for p in Path(data).glob("*/metadata.json"))
    if not dirs:
        raise ValueError(f"dataset {str(data)!r} holds no run directories (*/metadata.json)")
    return dirs


def local_velocity(profile, model, y) -> tuple[np.ndarray, np.ndarray]:
    """Velocity [m/s] and shear rate [1/s] of the local law at y: v = slip + Int sign gdot_b."""
    from nonlocal_fem.reference.bvp import velocity
    from nonlocal_fem.model.rheology import local_shear_rate
    flow = profile.flow

    def pts(yy):
        x = np.zeros((3, len(yy)))
        x[0] = yy
        return x

    yf = np.linspace(flow.y0, flow.y0 + flow.H, 2001)
    mu, P = flow.stress(pts(yf), 1)
    gb = np.asarray(local_shear_rate(model.law, model.grain, mu, P), float)
    vf = velocity(yf, gb, lambda yy: flow.shear_sign(pts(yy), 1), profile.wall_velocity)
    return np.interp(y, yf, vf), np.interp(y, yf, gb)


def _rms(a):
    return float(np.sqrt(np.mean(np.asarray(a) ** 2)))


def validate(out, data=None, progress=print) -> dict:
    """Run the chain on ``data`` and write figures and ``metrics.json`` into ``out``.

    Args:
        out: Output directory.
        data: Dataset directory; default the bundled one (:func:`bundled_dataset`).
        progress: Called with lines of text.

    Returns:
        The metrics (also in ``out/metrics.json``).

    Raises:
        ValueError: no dataset, or the chain fails (messages name the runs).
    """
    from nonlocal_fem.calibration.calibrate import calibrate, model_of, velocity_profiles, \
        write_params
    from nonlocal_fem.io import write_json
    from nonlocal_fem.model.rheology import ClusterLength

    if data is None:
        data = bundled_dataset()
        if data is None:
            raise ValueError(f"no bundled dataset in {DATA_DIR!s} (generate it with "
                             f"`python -m dem_reference.dataset run/pack`) and no --data given")
    data, out = Path(data), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    progress(f"calibrating on {data}")
    cal = calibrate(_run_dirs(data))
    write_params(cal, out / "params.toml")
    model = model_of(cal.grain, cal.local_law, ClusterLength(cal.A["A"]))
    profiles = velocity_profiles(cal.poiseuille)
    progress("comparing the closures")
    closures = _closures(cal, profiles, model)
    progress("widths: non-local vs local, eq. 3 vs eq. 4")
    widths, curves = {}, {}
    for p, r in zip(profiles, cal.poiseuille):
        widths[r.name], curves[r.name] = _width(p, r, model, cal.grain["diameter"])
    metrics = _metrics(data, cal, widths, closures, curves)
    progress("figures")
    _fig_mu_I(cal, metrics["poiseuille_local_rheology"], out / "mu_of_I.png")
    _fig1b(cal.cluster, out / "fig1b_cluster_size.png")
    _fig3(curves, cal, model, out / "fig3_poiseuille.png")
    write_json(out / "metrics.json", metrics)
    return metrics


def _closures(cal, profiles, model) -> dict:
    """The three closures (constant, profile, cluster) fitted on the same profiles, and
    the cluster closure with the linear law when another law was chosen; an entry is
    ``{"error": ...}`` where a fit failed."""
    from nonlocal_fem.calibration.calibrate import fit_A, model_of
    closures = {}
    for kind in ("constant", "profile", "cluster"):
        try:
            closures[kind] = _closure_entry(cal.A if kind == "cluster" else fit_A(profiles, model, kind))
        except ValueError as exc:
            closures[kind] = {"error": str(exc)}
    if cal.law != "linear":
        # the paper's chain (linear law) for comparison with the chosen law
        try:
            closures["cluster_linear_law"] = _closure_entry(
                fit_A(profiles, model_of(cal.grain, cal.linear), "cluster"))
        except ValueError as exc:
            closures["cluster_linear_law"] = {"error": str(exc)}
    return closures


def _width(p, r, model, d: float) -> tuple[dict, tuple]:
    """One width's metrics: the run's data, the RMS velocity error of the non-local model
    and of the local law, the creep in the plug (where the local law predicts no flow)
    and the eq. 3 / eq. 4 distances; and its curves (profile, run, non-local profile,
    local velocity) for Fig. 3."""
    from nonlocal_fem.calibration.fits import predict_velocity
    v_nl, prof = predict_velocity(p, model, return_profile=True)
    v_loc, gb = local_velocity(p, model, p.y)
    plug = gb == 0
    t0 = model.grain.inertial_time(r.P)
    gd_nl = np.interp(p.y, prof["y"], prof["shear_rate"])
    w = {"H_over_d": r.H / d, "g": r.g, "phi": r.phi, "P": r.P, "P_measured": r.P_measured,
         "mu_wall": p.flow.mu_wall, "wall_rates": r.wall_rates.tolist(),
         "wall_rates_err": r.wall_rates_err.tolist(), "slip": r.slip.tolist(),
         "rms_nonlocal": _rms(v_nl - p.v), "rms_local": _rms(v_loc - p.v),
         "v_max_dem": float(np.max(np.abs(p.v))),
         "plug_fraction": float(np.mean(plug)),
         "plug_I_dem": float(np.nanmean(np.abs(r.I_profile[plug]))) if plug.any() else None,
         "plug_I_nonlocal": float(np.mean(gd_nl[plug] * t0)) if plug.any() else None,
         "plug_I_local": 0.0 if plug.any() else None}
    w["rms_ratio_local_over_nonlocal"] = w["rms_local"] / max(w["rms_nonlocal"], 1e-300)
    w["eq3_vs_eq4"] = _eq3_vs_eq4(p, model)
    return w, (p, r, prof, v_loc)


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
    and the shuffled-velocity floor [d], the largest cluster [grains], and whether the
    fit kept it (else why not)."""

    I: float
    ell_w_over_d: float
    floor_over_d: float
    largest_n: float
    kept: bool
    excluded_because: str | None


def _cluster_points(cl: dict) -> dict[str, dict]:
    """``{run name: _ClusterPoint as a dict}`` from the calibration's cluster table (one
    list per quantity, in the order of ``cl["names"]``)."""
    points = {}
    for i, name in enumerate(cl["names"]):
        points[name] = asdict(_ClusterPoint(
            I=float(cl["I"][i]), ell_w_over_d=float(cl["ell_w_over_d"][i]),
            floor_over_d=float(cl["floor_over_d"][i]), largest_n=float(cl["largest_n"][i]),
            kept=bool(cl["keep"][i]), excluded_because=cl["reasons"][i]))
    return points


def _metrics(data: Path, cal, widths: dict, closures: dict, curves: dict) -> dict:
    """The content of ``metrics.json``."""
    from nonlocal_fem.io import versions
    cl = cal.cluster
    f = cl.get("fit")
    ok = {k: v for k, v in closures.items() if "rms" in v and k != "cluster_linear_law"}
    best = min(ok, key=lambda k: ok[k]["rms"]) if ok else None
    return {
        "data": str(data), "mu0": cal.linear["mu0"], "mu0_err": cal.linear.errors["mu0"],
        "b": cal.linear["b"], "b_err": cal.linear.errors["b"],
        "alpha": None if f is None else f["alpha"], "alpha_err": None if f is None else f.errors["alpha"],
        "c": None if f is None else f["c"], "cluster_fit_range_I": None if f is None else f.info["I_range"],
        "cluster_average": cl["average"], "cluster_local_exponents": cl["local_exponents"],
        "cluster_points": _cluster_points(cl),
        "A": cal.A["A"], "A_err": cal.A.errors["A"], "A_chi2_red": cal.A.chi2_red,
        "jop": None if cal.jop is None else {"params": cal.jop.params, "errors": cal.jop.errors,
                                             "chi2_red": cal.jop.chi2_red},
        "linear_chi2_red": cal.linear.chi2_red, "local_law": cal.law,
        "widths": widths, "closures": closures, "best_closure": best,
        "paper": {"mu0": 0.266, "b": 1.54, "alpha": 0.5, "A": 0.55},
        "notes": cal.notes, "versions": versions(),
        "figures": ["fig1b_cluster_size.png", "fig3_poiseuille.png", "mu_of_I.png"],
        "poiseuille_local_rheology": {name: _layers_mu_I(p, r) for name, (p, r, _, _) in curves.items()},
    }


def _closure_entry(f) -> dict:
    return {"params": f.params, "errors": f.errors, "chi2_red": f.chi2_red, "rms": f.rms,
            "rms_by_width": f.info["rms_by_profile"]}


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


def _fig_mu_I(cal, layers, path):
    from nonlocal_fem.plot import pyplot, save_figure
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.6))
    a = cal.plane
    I = np.array([r.I for r in a])
    mu = np.array([r.mu for r in a])
    err = np.array([r.mu_err for r in a])
    Ig = np.geomspace(min(1e-3, I.min()), 0.5, 100)
    for name, L in layers.items():
        sc = ax.scatter(L["I"], L["mu"], c=L["wall_distance_over_d"], s=12, cmap="viridis",
                        vmin=0, vmax=15, marker="s", alpha=0.8)
    ax.errorbar(I, mu, np.nan_to_num(err), fmt="o", color="C3", ms=6, label="plane shear (Lees-Edwards)")
    from nonlocal_fem.calibration.calibrate import law_of
    ax.plot(Ig, law_of(cal.linear).mu(Ig), "k--", lw=1, label=f"linear law (chi2_red {cal.linear.chi2_red:.2g})")
    if cal.jop is not None:
        ax.plot(Ig, law_of(cal.jop).mu(Ig), "k-", lw=1, label=f"Jop law (chi2_red {cal.jop.chi2_red:.2g})")
    if layers:
        fig.colorbar(sc, ax=ax, label="Poiseuille layers: distance to the wall / d")
    ax.set_xscale("log")
    ax.set_xlim(1e-3, 0.6)
    ax.set_ylim(0.0, 0.7)
    ax.set_xlabel("I")
    ax.set_ylabel(r"$\mu$")
    ax.set_title(r"local rheology: plane shear vs Poiseuille layers ($\mu$ from the momentum balance)",
                 fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    save_figure(fig, ax, path)


def _fig1b(cl, path):
    from nonlocal_fem.plot import pyplot
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    I, keep = np.asarray(cl["I"]), np.asarray(cl["keep"])
    e, ee = np.asarray(cl["ell_w_over_d"]), np.nan_to_num(cl["ell_w_err_over_d"])
    ax.errorbar(I[keep], e[keep], ee[keep], fmt="o", color="C0", label="grain-weighted (fitted)")
    ax.errorbar(I[~keep], e[~keep], ee[~keep], fmt="o", mfc="none", color="C0",
                label="grain-weighted (excluded)")
    ax.errorbar(I, cl["ell_n_over_d"], np.nan_to_num(cl["ell_n_err_over_d"]), fmt="s", ms=4,
                color="C2", label="number mean")
    ax.plot(I, cl["floor_over_d"], "x--", color="grey", label="shuffled velocities (floor)")
    Ig = np.geomspace(I.min() / 1.5, I.max() * 1.5, 50)
    f = cl.get("fit")
    ref = (e[keep] if keep.any() else e)
    Iref = (I[keep] if keep.any() else I)
    c_half = np.exp(np.mean(np.log(ref) + 0.5 * np.log(Iref)))
    ax.plot(Ig, c_half * Ig**-0.5, "k:", label=r"slope $-1/2$")
    if f is not None:
        lo, hi = f.info["I_range"]
        Ir = np.geomspace(lo, hi, 20)
        ax.plot(Ir, f["c"] * Ir ** -f["alpha"], "C1-",
                label=fr"fit: $\alpha$ = {f['alpha']:.2f} $\pm$ {f.errors['alpha']:.2f}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("I")
    ax.set_ylabel(r"mean cluster size $\ell/d$")
    ax.set_title("Fig. 1b: cluster size vs I (plane shear)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fig3(curves, cal, model, path):
    from nonlocal_fem.plot import pyplot
    plt = pyplot()
    d = cal.grain["diameter"]
    fig, ax = plt.subplots(1, 4, figsize=(17, 4.2))
    for i, (name, (p, r, prof, v_loc)) in enumerate(curves.items()):
        col = f"C{i}"
        yh = (p.y - p.flow.y0) / p.flow.H
        ax[0].plot(yh, r.ell_m / d, "o-", ms=3, color=col, label=f"{name} (H = {r.H / d:.0f} d)")
        ys = (prof["y"] - p.flow.y0) / p.flow.H
        for a in (ax[1], ax[2]):
            a.errorbar(yh, p.v, None if p.v_err is None else p.v_err, fmt="o", ms=3, color=col,
                       label=f"DEM {name}")
            a.plot(ys, prof["velocity"], "-", color=col, label="non-local" if i == 0 else None)
            a.plot(yh, v_loc, "--", color=col, label="local law" if i == 0 else None)
        ax[3].loglog(np.abs(r.I_profile), r.ell_m / d, "o", ms=3, color=col, label=name)
    ax[0].set_xlabel("y/H")
    ax[0].set_ylabel(r"$\ell_m/d$")
    ax[0].set_title("Fig. 3b: cluster size profiles")
    for a in (ax[1], ax[2]):
        a.set_xlabel("y/H")
        a.set_ylabel(r"$v_x$ [m/s]")
    ax[1].set_title(f"Fig. 3c: velocity (A = {cal.A['A']:.3g})")
    ax[2].set_yscale("log")
    ax[2].set_title("velocity, semi-log")
    f = cal.cluster.get("fit")
    Ig = np.geomspace(1e-4, 1.0, 30)
    if f is not None:
        ax[3].loglog(Ig, f["c"] * Ig ** -f["alpha"], "k-", label="plane-shear law")
    ax[3].loglog(Ig, Ig**-0.5, "k:", label=r"$I^{-1/2}$")
    ax[3].set_xlabel("local I(y)")
    ax[3].set_ylabel(r"$\ell_m/d$")
    ax[3].set_title("Fig. 3d: cluster size vs local I")
    for a in ax:
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
