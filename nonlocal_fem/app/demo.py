"""The main job (``make demo``): verified solves of the canonical flows, with figures.

1. Every example case in ``examples/`` is solved through the same path as
   ``nonlocal-fem solve`` (profile.csv, summary.json, VTX, figure per case).
2. Verification on the paper-like Poiseuille flow (H = 60 d, non-linear closure):
   the FEM solution against scipy's ``solve_bvp`` (an independent solver of eq. 4),
   the distance between eq. 4 and the integral form eq. 3, and the local law;
   plane shear against the closed form.
3. Validation against the bundled DEM dataset (``dem_reference/data``, when present):
   calibration of mu0, b, the cluster law and A, then the Poiseuille velocity profiles of
   the DEM against the non-local model and the local law (:func:`nonlocal_fem.calibration.validate.validate`,
   figures in ``dem_validation/``).
4. ``validation.json`` (errors, tolerances, pass/fail) and ``poiseuille_validation.png``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nonlocal_fem.app.tables import EXAMPLES

__all__ = ["run_demo"]


def _poiseuille_check(out: Path) -> dict:
    from nonlocal_fem.reference import analytic
    from nonlocal_fem.model.flows import Poiseuille
    from nonlocal_fem.fem.forms import ShearRate
    from nonlocal_fem.reference.integral import compare_with_eq4
    from nonlocal_fem.fem.mesh import interval
    from nonlocal_fem.plot import pyplot
    from nonlocal_fem.fem.post import velocity_profile
    from nonlocal_fem.reference.bvp import WallCondition, problem_from_model
    from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel
    from nonlocal_fem.fem.solve import Problem, SolverOptions, solve

    grain, law = Grain(1e-3, 2500.0), LinearLaw()
    H, gw = 60e-3, 40.0
    flow = Poiseuille(H=H, P=1000.0, g=8.0, rho=grain.rho, phi=0.8)
    model = NonlocalModel(grain, law, ClusterLength(0.55))
    sol = solve(Problem(interval(H, 1200), model, flow, (ShearRate("bottom", gw), ShearRate("top", gw))),
                SolverOptions(degree=2))
    p = sol.profile()
    k, yc = analytic.poiseuille_bulk(flow, law, grain)
    prob1d = problem_from_model(model, flow, (0.0, H), WallCondition("rate", gw), WallCondition("rate", gw))
    grid = np.union1d(np.linspace(0.0, H, 1201), [H / 2 - yc, H / 2 + yc])
    cmp = compare_with_eq4(prob1d, grid)
    ref = cmp["eq4"].diagnostics["gdot_at"]
    err_bvp = float(np.abs(p["shear_rate"] - ref(p["y"])).max() / p["shear_rate"].max())
    sign = lambda yy: flow.shear_sign(np.vstack([yy, 0 * yy, 0 * yy]), 1)  # noqa: E731
    v_local = velocity_profile(p["y"], p["local_shear_rate"], sign)
    g3 = np.interp(p["y"], cmp["eq3"].y, cmp["eq3"].gdot)
    v3 = velocity_profile(p["y"], g3, sign)

    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    yd = p["y"] / grain.d
    ax[0].plot(p["velocity"], yd, "C0", lw=2.5, label="eq. 4, FEM (P2)")
    ax[0].plot(v3, yd, "C1--", lw=1.5, label="eq. 3 (integral form)")
    ax[0].plot(v_local, yd, "k:", lw=1.5, label=r"local law $\mu(I)$")
    ax[0].set(xlabel="velocity $v$ [m/s]", ylabel="$y$ / d", title="Poiseuille, $H$ = 60 d")
    ax[0].legend(fontsize=8)
    ax[1].semilogx(np.maximum(p["shear_rate"], 1e-9), yd, "C0", lw=2.5, label="eq. 4, FEM")
    # the independent solver as open markers over the FEM line (visible, in the legend too)
    ax[1].semilogx(ref(p["y"]), yd, ls="none", marker="o", ms=4, mfc="none", mec="k", mew=0.8,
                   markevery=40, label="eq. 4, scipy solve_bvp")
    ax[1].semilogx(np.maximum(g3, 1e-9), yd, "C1--", lw=1.5, label="eq. 3")
    ax[1].semilogx(np.maximum(p["local_shear_rate"], 1e-9), yd, "k:", label=r"local law $\mu(I)$")
    ax[1].set(xlabel=r"shear rate $\dot\gamma$ [1/s]", xlim=(1e-2, 200), title="creep in the plug")
    ax[1].legend(fontsize=8)
    ax[2].plot(p["cluster_size"] / grain.d, yd, "C2", lw=2)
    ax[2].set(xlabel=r"cluster size $\ell$ / d  ($\ell = A\,d/\sqrt{I}$)")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    from nonlocal_fem.parallel import on_rank0
    if on_rank0():
        fig.savefig(out / "poiseuille_validation.png", dpi=120)
    plt.close(fig)
    centre = float(np.interp(H / 2, p["y"], p["shear_rate"]))
    return {"fem_vs_solve_bvp_max_rel": err_bvp,
            "eq3_vs_eq4_rel_l2_shear_rate": cmp["rel_l2_gdot"],
            "eq3_vs_eq4_rel_l2_velocity": cmp["rel_l2_velocity"],
            "centre_shear_rate_eq4": centre,
            "centre_shear_rate_eq3": float(np.interp(H / 2, cmp["eq3"].y, cmp["eq3"].gdot)),
            "flow_rate_eq4": float(np.trapezoid(p["velocity"], p["y"])),
            "flow_rate_local": float(np.trapezoid(v_local, p["y"])),
            "newton_iterations": sol.info["newton_iterations"]}


def _dem_validation(out: Path, progress) -> dict | None:
    """Calibrate on the bundled DEM dataset and validate the Poiseuille profiles (None
    when no dataset is bundled)."""
    from nonlocal_fem.calibration.validate import bundled_dataset, format_validation, validate

    data = bundled_dataset()
    if data is None:
        progress("[dem] no DEM dataset bundled: skipping the validation against DEM")
        return None
    progress(f"[dem] calibration and validation on {data.name}")
    m = validate(out / "dem_validation", data, progress=lambda s: progress("    " + s))
    keep = ("mu0", "mu0_err", "b", "b_err", "linear_fit_range_I", "alpha", "alpha_err",
            "alpha_fit_range_I", "A_profile", "A_profile_err", "A", "A_err", "A_chi2_red",
            "cluster_variant", "cluster_variant_label", "best_closure", "paper", "widths", "heldout")
    return {"data": data.name, "summary": format_validation(m), **{k: m[k] for k in keep}}


def _dem_lines(dem: dict) -> str:
    """The validation's summary lines (each value beside the paper's, the variant, the
    ranges, the held-out RMS per width and wall condition), indented."""
    return "\n".join([f"  DEM calibration and validation ({dem['data']}):"]
                     + ["    " + line for line in dem["summary"].splitlines()])


def _plane_shear_check() -> float:
    from nonlocal_fem.reference import analytic
    from nonlocal_fem.model.flows import PlaneShear
    from nonlocal_fem.fem.forms import ShearRate
    from nonlocal_fem.fem.mesh import interval
    from nonlocal_fem.reference.bvp import WallCondition
    from nonlocal_fem.model.rheology import ConstantLength, Grain, LinearLaw, NonlocalModel, local_shear_rate
    from nonlocal_fem.fem.solve import Problem, solve

    grain, law, H, ell = Grain(1e-3, 2500.0), LinearLaw(), 30e-3, 3e-3
    gb = local_shear_rate(law, grain, 0.32, 1000.0)
    sol = solve(Problem(interval(H, 600), NonlocalModel(grain, law, ConstantLength(ell)),
                        PlaneShear(0.32, 1000.0), (ShearRate("bottom", 1.0), ShearRate("top", 10.0))))
    p = sol.profile()
    ex = analytic.plane_shear(p["y"], H, gb, ell, WallCondition("rate", 1.0), WallCondition("rate", 10.0))
    return float(np.abs(p["shear_rate"] - ex).max() / ex.max())


def run_demo(out: Path, progress=print) -> bool:
    """Run the main job into ``out``; returns True when every check passes.

    ``out`` is written all-or-nothing (:class:`nonlocal_fem.io.ResultDir`, marker
    ``validation.json``): a failure or a kill keeps the previous demo's results whole."""
    from nonlocal_fem.io import ResultDir

    out = Path(out)
    with ResultDir(out, marker="validation.json") as res:
        ok = _run_demo(res.path, progress)
    progress(f"\nfigures and results in {out}/ ({'all checks passed' if ok else 'CHECKS FAILED'})")
    return ok


def _run_demo(out: Path, progress) -> bool:
    from nonlocal_fem.app.case import load_case
    from nonlocal_fem.app.run import run_case
    from nonlocal_fem.io import SCHEMA_VERSION, versions, write_json
    from nonlocal_fem.parallel import on_rank0

    cases = {}
    for path in sorted(EXAMPLES.glob("*.toml")):
        progress(f"[case] {path.name}")
        summary = run_case(load_case(path), out / path.stem, progress=lambda m: progress("    " + m))
        cases[path.stem] = {"newton_iterations": summary["newton_iterations"],
                            "seconds": summary["info"]["solve_seconds"]}
    progress("[verify] plane shear against the closed form (constant ell)")
    plane = _plane_shear_check()
    progress("[verify] Poiseuille: FEM vs solve_bvp, eq. 4 vs eq. 3, local law")
    pois = _poiseuille_check(out)
    checks = {
        "plane_shear_vs_closed_form": (plane, 1e-3),
        "poiseuille_fem_vs_solve_bvp": (pois["fem_vs_solve_bvp_max_rel"], 1e-3),
    }
    dem = _dem_validation(out, progress)
    if dem is not None:
        # the non-local model, A fitted on the other widths, must beat the local law on every
        # held-out DEM width (velocity RMS, measured wall rates); by how much is reported
        checks["dem_poiseuille_rms_nonlocal_over_local"] = (
            max(w["rms_nonlocal"] / w["rms_local"] for w in dem["widths"].values()), 1.0)
    ok = all(v <= tol for v, tol in checks.values())
    result = {"schema_version": SCHEMA_VERSION, "passed": ok, "dem": dem,
              "checks": {k: {"value": v, "tolerance": t, "passed": v <= t} for k, (v, t) in checks.items()},
              "poiseuille": pois, "cases": cases, "versions": versions()}
    if on_rank0():
        write_json(out / "validation.json", result)
    progress("")
    for name, (v, tol) in checks.items():
        progress(f"  {name:<34} {v:.2e}  (tolerance {tol:.0e})  {'ok' if v <= tol else 'FAILED'}")
    progress(f"  eq. 3 vs eq. 4 on Poiseuille: rel. L2 {pois['eq3_vs_eq4_rel_l2_shear_rate']:.2%} "
             f"(shear rate), {pois['eq3_vs_eq4_rel_l2_velocity']:.2%} (velocity); centre-line rate "
             f"{pois['centre_shear_rate_eq4']:.3g} (eq. 4) vs {pois['centre_shear_rate_eq3']:.3g} 1/s (eq. 3)")
    progress(f"  flow rate per unit width: non-local {pois['flow_rate_eq4']:.4g}, local law "
             f"{pois['flow_rate_local']:.4g} m^2/s")
    if dem is not None:
        progress(_dem_lines(dem))
    return ok
