"""The calibration chain from DEM runs (``docs/theory.md``, "The calibration chain").

:func:`calibrate` takes run directories (:mod:`nonlocal_fem.calibration.dem_data`), sorts them by
kind and fits, with the plain-array fits of :mod:`nonlocal_fem.calibration.fits`:

1. plane shear -> ``mu = mu0 + b I`` (and the Jop law with >= 4 runs);
2. plane shear -> the cluster law ``ell_w = c d I^-alpha`` on the **grain-weighted**
   mean cluster size (the cluster a random grain belongs to; the number mean is
   dominated by lone triangles and hardly moves), over the points kept by
   :func:`~nonlocal_fem.calibration.fits.cluster_fit_mask` (not system-size saturated, clear
   of the shuffled-velocity floor). If fewer than 3 points are kept the law is
   reported as not determined (with the reasons), not forced;
3. Poiseuille -> A of ``ell = A d/sqrt(I)`` by least squares of the solver's velocity
   against the DEM profiles of all widths at once, with the measured wall shear rates
   as Dirichlet data and the measured bottom-wall slip as the velocity reference.

:func:`write_params` writes ``params.toml`` (``[material]``, ``[law]``, ``[closure]``
tables usable in a case file; uncertainties, Jop law, cluster law and provenance in
comments) and the sidecar ``params.json`` with everything.
"""

from __future__ import annotations

import datetime as _dt
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from nonlocal_fem.calibration.dem_data import check_run_set, check_same_grains, common_variants, \
    load_runs, plane_shear_arrays
from nonlocal_fem.calibration.fits import (FLOOR_RATIO, LINEAR_P_VALUE, SATURATION_FRACTION, Fit,
                                           VelocityProfile, cluster_fit_mask, dense_range,
                                           fit_closure, fit_jop_law, fit_linear_law, fit_power_law)

__all__ = ["Calibration", "calibrate", "calibrate_runs", "fit_local_laws", "fit_cluster_law",
           "velocity_profiles", "fit_A", "closure_of", "CLOSURES", "model_of", "law_of", "nominal_groups",
           "local_exponents", "write_params", "write_cases", "cases_dir", "run_case_text", "choose_law",
           "select_variant"]


@dataclass
class Calibration:
    """Result of :func:`calibrate`.

    Attributes:
        linear: Fit of mu0, b.
        jop: Fit of mu_s, mu_2, I0 (None with < 4 plane-shear runs or no convergence;
            see ``notes``).
        cluster: dict with ``fit`` (Fit of c [d], alpha, or None), ``keep``, ``reasons``,
            ``average``, the arrays used.
        A: Fit of A (errors scaled by sqrt(chi2_red) when > 1; ``info["rms_by_profile"]``
            gives the RMS misfit per width [m/s]), with the local law ``law``.
        grain: Grain parameters of the runs (dict).
        runs: Names and paths by kind.
        notes: Human-readable notes (what was not fitted and why).
        plane, poiseuille: The loaded runs (with the cluster fields of ``variant``).
        law: The local law of the Poiseuille predictions (``"linear"`` or ``"jop"``).
        variant: The cluster variant of the cluster law and of ell_m.
    """

    linear: Fit
    jop: Fit | None
    cluster: dict
    A: Fit
    grain: dict
    runs: dict
    notes: list = field(default_factory=list)
    plane: list = field(default_factory=list)
    poiseuille: list = field(default_factory=list)
    law: str = "linear"
    variant: str = ""

    @property
    def local_law(self) -> Fit:
        """The fit of the local law the chain uses (``law``: "linear" or "jop")."""
        return self.jop if self.law == "jop" else self.linear


def fit_local_laws(runs: Sequence) -> tuple[Fit, Fit | None, list]:
    """The local laws from plane-shear runs; (linear, jop, notes).

    The linear law ``mu0 + b I`` over its dense range (:func:`~nonlocal_fem.calibration.fits.dense_range`:
    the widest range of the lowest-I points it fits), the Jop law over all points (>= 4
    runs). Each fit's ``info`` gives ``I_range`` and the ``runs`` it used.
    """
    a = plane_shear_arrays(runs, 3, "the mu(I) fit")
    err = a["mu_err"] if np.all(np.isfinite(a["mu_err"]) & (a["mu_err"] > 0)) else None
    names = np.array(a["names"])
    try:
        keep, passed, p = dense_range(a["I"], a["mu"], err)
        lin = fit_linear_law(a["I"][keep], a["mu"][keep], None if err is None else err[keep])
    except ValueError as exc:
        raise ValueError(f"the mu(I) fit of runs {a['names']} failed: {exc}") from exc
    lin.info.update(_range_info(a["I"], keep, names),
                    rule=f"dense range: the most lowest-I points with chi^2 probability >= {LINEAR_P_VALUE:g}",
                    chi2_probability=p)
    notes, jop = [], None
    if not passed:
        notes.append(f"the linear law fits no range of >= 3 plane-shear points (chi^2 probability "
                     f"< {LINEAR_P_VALUE:g}); fitted on the 3 lowest I")
    if len(runs) >= 4:
        try:
            jop = fit_jop_law(a["I"], a["mu"], err)
            jop.info.update(_range_info(a["I"], np.ones(len(keep), bool), names), rule="all points")
        except ValueError as exc:
            notes.append(f"Jop law not fitted on runs {a['names']}: {exc}")
    else:
        notes.append(f"Jop law not fitted: it needs >= 4 plane-shear runs, got {len(runs)}")
    return lin, jop, notes


def _range_info(I, keep, names) -> dict:
    return {"I_range": [float(I[keep].min()), float(I[keep].max())], "runs": names[keep].tolist(),
            "excluded_runs": names[~keep].tolist()}


def fit_cluster_law(runs: Sequence) -> dict:
    """The cluster law on the grain-weighted mean size over the range of
    :func:`~nonlocal_fem.calibration.fits.cluster_fit_mask` (see the module docstring), for
    the cluster variant the runs carry (``run.variant``)."""
    a = plane_shear_arrays(runs, 3, "the cluster-law fit")
    d = runs[0].d
    keep, reasons = cluster_fit_mask(a["ell_w"], a["floor_w"], a["largest_fraction"])
    variant = {r.variant for r in runs}
    label = {r.cluster.label for r in runs}
    out = {"average": "grain-weighted: ell_w = sum_c n_c sqrt(n_c) d / sum_c n_c",
           "variant": ", ".join(sorted(variant)), "variant_label": "; ".join(sorted(label)),
           "names": a["names"], "I": a["I"], "ell_w_over_d": a["ell_w"] / d,
           "ell_w_err_over_d": a["ell_w_err"] / d, "ell_n_over_d": a["ell_n"] / d,
           "ell_n_err_over_d": a["ell_n_err"] / d, "floor_over_d": a["floor_w"] / d,
           "floor_err_over_d": a["floor_w_err"] / d, "largest_n": a["largest_n"],
           "largest_fraction": a["largest_fraction"],
           "n_grains": a["n_grains"], "keep": keep, "reasons": reasons, "fit": None,
           "number_mean_fit": None}
    err = a["ell_w_err"] if np.all(np.isfinite(a["ell_w_err"]) & (a["ell_w_err"] > 0)) else None
    if keep.sum() >= 3:
        try:
            out["fit"] = fit_power_law(a["I"][keep], a["ell_w"][keep] / d,
                                       None if err is None else err[keep] / d)
        except ValueError as exc:
            out["note"] = f"cluster law not fitted on runs {np.array(a['names'])[keep].tolist()}: {exc}"
    else:
        excl = {n: r for n, r, k in zip(a["names"], reasons, keep) if not k}
        out["note"] = (f"cluster law ({out['variant']}) not determined: {int(keep.sum())} of {len(keep)} "
                       f"points in the fitted range (needs 3); excluded: {excl}")
    try:                                     # the number mean over all points, for the record
        out["number_mean_fit"] = fit_power_law(a["I"], a["ell_n"] / d)
    except ValueError:
        pass
    out["local_exponents"] = local_exponents(a["I"], a["ell_w"], a["ell_w_err"], a["n_grains"])
    return out


def nominal_groups(I, rtol: float = 0.1) -> list[list[int]]:
    """Indices of runs grouped by nominal inertial number, in increasing I: a run whose
    measured I is within ``rtol`` of the group's first joins it (runs of several system
    sizes at one I measure slightly different I)."""
    I = np.asarray(I, float)
    groups: list[list[int]] = []
    for i in np.argsort(I):
        if groups and I[i] < (1 + rtol) * I[groups[-1][0]]:
            groups[-1].append(int(i))
        else:
            groups.append([int(i)])
    return groups


def local_exponents(I, ell, ell_err, n_grains) -> list[dict]:
    """``alpha = -d ln(ell)/d ln(I)`` between neighbouring inertial numbers (at an I run
    with several sizes, :func:`nominal_groups`, the largest system),
    with one-sigma errors from the two points:
    how the exponent runs with I, whatever range a power-law fit takes."""
    I, ell, ee, N = (np.asarray(x, float) for x in (I, ell, ell_err, n_grains))
    idx = [max(g, key=lambda i: N[i]) for g in nominal_groups(I)]
    out = []
    for i, j in zip(idx, idx[1:]):
        span = np.log(I[j] / I[i])
        rel = np.sqrt((np.nan_to_num(ee[i]) / ell[i]) ** 2 + (np.nan_to_num(ee[j]) / ell[j]) ** 2)
        out.append({"I_low": float(I[i]), "I_high": float(I[j]),
                    "alpha": float(-np.log(ell[j] / ell[i]) / span), "alpha_err": float(rel / span)})
    return out


def law_of(fit: Fit):
    """The local law of a fit: Jop (mu_s, mu_2, I0) or linear (mu0, b)."""
    from nonlocal_fem.model.rheology import JopLaw, LinearLaw
    return (JopLaw(fit["mu_s"], fit["mu_2"], fit["I0"]) if "mu_s" in fit.params
            else LinearLaw(fit["mu0"], fit["b"]))


def model_of(grain: dict, law: Fit, closure=None):
    """The :class:`~nonlocal_fem.model.rheology.NonlocalModel` of fitted parameters (``law``: a
    fit of the linear law, mu0 and b, or of the Jop law, mu_s, mu_2 and I0)."""
    from nonlocal_fem.model.rheology import ClusterLength, Grain, NonlocalModel
    return NonlocalModel(Grain(grain["diameter"], grain["density"]), law_of(law),
                         ClusterLength(0.55) if closure is None else closure)


def steady_state_detected(run_dir) -> bool:
    """Whether the analysis of a run (``summary.json``) detected its steady state."""
    import json
    p = Path(run_dir) / "summary.json"
    return p.is_file() and bool(json.loads(p.read_text()).get("steady_state", {}).get("detected"))


def choose_law(linear: Fit, jop: Fit | None, poiseuille: Sequence = ()) -> tuple[str, str]:
    """The local law of the Poiseuille predictions: the one whose fit range covers their
    range of I. The linear law when the largest measured I of the Poiseuille layers at
    least one d inside the walls lies within its fitted range (``linear.info["I_range"]``),
    else the Jop law (fitted over all plane-shear points), else the linear law with a
    note that it is extrapolated; without Poiseuille runs the linear law, saying so;
    (name, why)."""
    hi = linear.info.get("I_range", [0.0, np.inf])[1]
    if not poiseuille:
        return "linear", "no Poiseuille runs given: the range of their layers is not known"
    I_max = max(_max_interior_I(r) for r in poiseuille)
    if not np.isfinite(I_max) or I_max <= hi:
        return "linear", (f"the Poiseuille layers reach I = {I_max:.3g}, inside the linear law's "
                          f"range (I <= {hi:.3g})")
    if jop is None:
        return "linear", (f"the Poiseuille layers reach I = {I_max:.3g}, beyond the linear law's range "
                          f"(I <= {hi:.3g}), and the Jop law was not fitted: extrapolated")
    return "jop", (f"the Poiseuille layers reach I = {I_max:.3g}, beyond the linear law's range "
                   f"(I <= {hi:.3g}); the Jop law covers all plane-shear points "
                   f"(I <= {jop.info['I_range'][1]:.3g})")


def _max_interior_I(run) -> float:
    y, d = np.asarray(run.y, float), run.d
    inner = (y >= run.y_bottom + d) & (y <= run.y_top - d)
    I = np.abs(np.asarray(run.I_profile, float)[inner])
    return float(np.nanmax(I)) if np.isfinite(I).any() else float("nan")


def velocity_profiles(runs: Sequence, min_runs: int = 1) -> list[VelocityProfile]:
    """:class:`~nonlocal_fem.calibration.fits.VelocityProfile` of Poiseuille runs.

    The domain is between the wall surfaces (``y0 = y_bottom``, ``H``), the stress
    ``rho phi g |y - y0 - H/2|`` with the measured phi and the wall pressure, the
    boundary data the measured wall shear rates (negative noise clipped to 0), the
    velocity reference the measured bottom slip; ``ell_m`` gaps are interpolated.
    Errors are used when every profile has finite positive ones.
    """
    from nonlocal_fem.model.flows import Poiseuille
    wrong = [f"{r.name} ({r.kind})" for r in runs if r.kind != "poiseuille"]
    if wrong:
        raise ValueError(f"the fit of A needs Poiseuille runs; got runs of another kind: {wrong}")
    if len(runs) < min_runs:
        raise ValueError(f"the fit of A needs at least {min_runs} Poiseuille run(s), got {len(runs)}")
    check_same_grains(runs)
    weighted = all(np.all(np.isfinite(r.v_err) & (r.v_err > 0)) for r in runs)
    out = []
    for r in runs:
        flow = Poiseuille(H=r.H, P=r.P, g=r.g, rho=r.rho, phi=r.phi, y0=r.y_bottom)
        ell = np.asarray(r.ell_m, float)
        ok = np.isfinite(ell) & (ell > 0)
        ell = np.interp(r.y, r.y[ok], ell[ok]) if ok.sum() >= 1 else np.full_like(r.y, r.d)
        rates = measured_wall_rates(r)
        out.append(VelocityProfile(r.y, r.v, flow, rates, r.v_err if weighted else None,
                                   float(r.slip[0]), ell, label=r.name))
    return out


def measured_wall_rates(run) -> tuple[float, float]:
    """A Poiseuille run's measured wall shear rates [1/s] (bottom, top), the boundary data
    of eq. 4; ``ValueError`` naming the run and the wall when one is not a finite number
    >= 0 (the measurement found no wall layer to fit)."""
    rates = tuple(float(w) for w in run.wall_rates)
    for where, w in zip(("bottom", "top"), rates):
        if not (np.isfinite(w) and w >= 0.0):
            raise ValueError(f"run {run.name}: the measured {where} wall shear rate is {w!r}; "
                             f"eq. 4 needs a finite rate >= 0 [1/s] (re-extract the run: "
                             f"python -m dem_reference.dataset extract RUNS --only {run.name})")
    return rates


CLOSURES = ("cluster", "profile", "constant")
"""Closure kinds :func:`fit_A` fits: A of ``A d/sqrt(I)``, A of ``A ell_m(y)``, a constant ell."""


def closure_of(kind: str, value: float, profile):
    """The closure of kind ``kind`` (:data:`CLOSURES`) with parameter ``value`` for one
    profile (``"profile"`` scales its measured ``ell_m``)."""
    from nonlocal_fem.model.rheology import ClusterLength, ConstantLength, ProfileLength
    if kind == "cluster":
        return ClusterLength(value)
    if kind == "profile":
        return ProfileLength(profile.y, value * profile.ell_m)
    if kind == "constant":
        return ConstantLength(value)
    raise ValueError(f"closure must be one of {CLOSURES}, got {kind!r}")


def fit_A(profiles, model, closure: str = "cluster", walls: str = "measured") -> Fit:
    """Fit the closure parameter: ``"cluster"`` (A of A d/sqrt(I)), ``"profile"`` (A of
    A ell_m(y)) or ``"constant"`` (ell [m]), with the wall condition ``walls``
    (:func:`~nonlocal_fem.calibration.fits.wall_conditions`). Errors scaled by
    sqrt(chi2_red) when > 1.

    Raises:
        ValueError: no convergence (of the fit or of a solve), naming the runs.
    """
    d = model.grain.d
    kinds = {"cluster": (0.55, "A", (1e-2, 1e2)), "profile": (0.55, "A", (1e-3, 1e2)),
             "constant": (3 * d, "ell", (1e-2 * d, 1e3 * d))}
    if closure not in kinds:
        raise ValueError(f"closure must be one of {CLOSURES}, got {closure!r}")
    x0, name, bounds = kinds[closure]
    names = [p.label for p in profiles]
    try:
        fit = fit_closure(profiles, model, lambda v, p: closure_of(closure, v, p), x0=x0, name=name,
                          bounds=bounds, walls=walls)
    except (ValueError, RuntimeError) as exc:
        raise ValueError(f"the fit of {name} ({closure} closure, {walls} walls) on runs {names} did "
                         f"not converge: {exc}") from exc
    scale = float(np.sqrt(max(fit.chi2_red, 1.0))) if fit.info.get("weighted") else 1.0
    info = dict(fit.info, error_scaled_by=scale, closure=closure, runs=names)
    if fit.info.get("at_bound"):
        info["warning"] = f"{name} hit the bound {bounds} on runs {names} ({walls} walls): not determined"
    return Fit(fit.params, {k: v * scale for k, v in fit.errors.items()}, fit.cov * scale**2,
               fit.chi2_red, fit.rms, fit.n, info)


def calibrate_runs(runs: Sequence, *, variant: str | None = None) -> Calibration:
    """The chain on loaded runs (:func:`nonlocal_fem.calibration.dem_data.load_runs`).

    Args:
        runs: Loaded runs.
        variant: Cluster variant of the cluster law and of ell_m (``"vertex"``,
            ``"edge"``, ...); default the first of
            :func:`~nonlocal_fem.calibration.dem_data.common_variants` (vertex when every
            run has it).

    Raises:
        ValueError: runs that cannot be calibrated together
            (:func:`~nonlocal_fem.calibration.dem_data.check_run_set`), too few of a kind,
            or a variant not every run has.
    """
    check_run_set(runs)
    runs = select_variant(runs, variant)
    plane = [r for r in runs if r.kind == "plane-shear"]
    pois = [r for r in runs if r.kind == "poiseuille"]
    if len(plane) < 3:
        raise ValueError(f"calibrate needs at least 3 plane-shear runs (mu(I), cluster law), got "
                         f"{len(plane)}: {[r.name for r in plane]}; the other runs are "
                         f"{[f'{r.name} ({r.kind})' for r in pois]}")
    if not pois:
        raise ValueError(f"calibrate needs at least 1 Poiseuille run (A), got none among "
                         f"{[r.name for r in runs]}")
    lin, jop, notes = fit_local_laws(plane)
    unsteady = [r.name for r in runs
                if not (r.steady if getattr(r, "steady", None) is not None else steady_state_detected(r.path))]
    if unsteady:
        notes.append(f"no steady state detected in runs {unsteady}: their averages are over the "
                     f"second half of the run and may carry the transient (run them longer)")
    cl = fit_cluster_law(plane)
    if cl.get("note"):
        notes.append(cl["note"])
    law, why = choose_law(lin, jop, pois)
    notes.append(f"local law used for A: {law} ({why})")
    profiles = velocity_profiles(pois)
    A = fit_A(profiles, model_of(plane[0].grain, jop if law == "jop" else lin), "cluster")
    if A.info.get("warning"):
        notes.append(A.info["warning"])
    return Calibration(lin, jop, cl, A, dict(plane[0].grain),
                       {"plane-shear": {r.name: str(r.path) for r in plane},
                        "poiseuille": {r.name: str(r.path) for r in pois}}, notes, plane, pois, law,
                       plane[0].variant)


def select_variant(runs: Sequence, variant: str | None = None) -> list:
    """The runs with the cluster fields of ``variant`` (default: the first common one).

    Raises:
        ValueError: a variant not every run has, naming the variants they share.
    """
    common = common_variants(runs)
    if variant is None:
        variant = common[0] if common else None
    if variant is None or variant not in common:
        raise ValueError(f"cluster variant {variant!r} is not measured in every run; the runs share "
                         f"{common}")
    return [r.with_variant(variant) for r in runs]


def calibrate(paths: Sequence[str | os.PathLike], *, variant: str | None = None) -> Calibration:
    """Load run directories and run the chain (module docstring) with the cluster variant
    ``variant`` (:func:`calibrate_runs`). The run directories are only read
    (:func:`nonlocal_fem.calibration.dem_data.load_runs`, which also refuses duplicated,
    unfinished and mixed run sets)."""
    return calibrate_runs(load_runs(paths), variant=variant)


def _fit_dict(fit: Fit | None):
    if fit is None:
        return None
    return {"params": fit.params, "errors": fit.errors, "chi2_red": fit.chi2_red, "rms": fit.rms,
            "n": fit.n, "info": fit.info}


def as_dict(cal: Calibration) -> dict:
    """JSON-able content of a calibration (the ``params.json`` sidecar)."""
    from nonlocal_fem.io import versions
    cl = {k: v for k, v in cal.cluster.items() if k not in ("fit", "number_mean_fit")}
    cl["fit"] = _fit_dict(cal.cluster.get("fit"))
    cl["number_mean_fit"] = _fit_dict(cal.cluster.get("number_mean_fit"))
    cl["rule"] = {"saturation_fraction": SATURATION_FRACTION, "floor_ratio": FLOOR_RATIO}
    meta = {}
    for kind in ("plane-shear", "poiseuille"):
        for name, path in cal.runs[kind].items():
            try:
                import json
                m = json.loads((Path(path) / "metadata.json").read_text())
                meta[name] = {"seed": m.get("seed"), "engine": m.get("engine"),
                              "git_commit": m.get("git_commit"), "status": m.get("status")}
            except (OSError, ValueError):
                meta[name] = {}
    return {"format": "nonlocal-fem calibration", "created": _dt.datetime.now(_dt.timezone.utc).isoformat(),
            "grain": cal.grain, "linear_law": _fit_dict(cal.linear), "jop_law": _fit_dict(cal.jop),
            "local_law_used": cal.law, "cluster_law": cl, "closure_A": _fit_dict(cal.A),
            "runs": cal.runs, "run_metadata": meta,
            "notes": cal.notes, "versions": versions()}


def _pm(fit, k, fmt="{:.4g}"):
    return f"{fmt.format(fit.params[k])} +- {fmt.format(fit.errors[k])}"


def write_params(cal: Calibration, out: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``out`` (TOML: [material], [law], [closure]), ``out`` with ``.json``, and one
    case per Poiseuille run in :func:`cases_dir` (:func:`write_cases`)."""
    from nonlocal_fem.io import atomic_write, write_json
    out = Path(out)
    side = out.with_suffix(".json")
    lin, A = cal.linear, cal.A
    lines = ["# Calibrated from DEM by `nonlocal-fem calibrate` (nonlocal_fem.calibration.calibrate).",
             f"# Uncertainties, fits and provenance in {side.name}. One-sigma errors:",
             f"#   mu0 = {_pm(lin, 'mu0')}, b = {_pm(lin, 'b')} (chi2_red {lin.chi2_red:.3g}, "
             f"{lin.n} plane-shear runs)",
             f"#   A = {_pm(A, 'A')} (chi2_red {A.chi2_red:.3g}); RMS velocity misfit per run [m/s]: "
             + ", ".join(f"{k} {v:.3g}" for k, v in A.info["rms_by_profile"].items())]
    if cal.jop is not None:
        lines.append("#   Jop law: " + ", ".join(_pm(cal.jop, k) for k in ("mu_s", "mu_2", "I0")))
    f = cal.cluster.get("fit")
    if f is not None:
        lines.append(f"#   cluster law ({cal.cluster['average'].split(':')[0]}): ell = c d I^-alpha, "
                     f"c = {_pm(f, 'c')}, alpha = {_pm(f, 'alpha')}, I in "
                     f"[{f.info['I_range'][0]:.3g}, {f.info['I_range'][1]:.3g}]")
    for n in cal.notes:
        lines.append("#   note: " + n.replace("\n", " "))
    lines.append("#   runs: " + ", ".join(list(cal.runs["plane-shear"]) + list(cal.runs["poiseuille"])))
    lines += ["", "[material]", f"d = {cal.grain['diameter']!r}", f"rho = {cal.grain['density']!r}",
              "", "[law]", f'kind = "{cal.law}"',
              *[f"{k} = {v!r}" for k, v in cal.local_law.params.items()],
              "", "[closure]", 'kind = "cluster"', f"A = {A['A']!r}", ""]
    atomic_write(out, "\n".join(lines))
    write_json(side, as_dict(cal))
    write_cases(cal, out)
    return out, side


def cases_dir(params_path) -> Path:
    """Where :func:`write_params` puts the cases of the Poiseuille runs: ``<stem>_cases/``
    beside ``params.toml``."""
    params_path = Path(params_path)
    return params_path.with_name(params_path.stem + "_cases")


def write_cases(cal: Calibration, params_path) -> list[Path]:
    """One case file per Poiseuille run (:func:`run_case_text`) in :func:`cases_dir`."""
    from nonlocal_fem.io import atomic_write
    d = cases_dir(params_path)
    d.mkdir(parents=True, exist_ok=True)
    out = []
    for r in cal.poiseuille:
        out.append(d / f"{r.name}.toml")
        atomic_write(out[-1], run_case_text(cal, r, f"../{Path(params_path).name}"))
    return out


def run_case_text(cal: Calibration, run, params_from: str) -> str:
    """A case file that predicts a Poiseuille run: the calibration (``[params] from``), the
    run's domain between its wall surfaces, its pressure, body force and solid fraction,
    its measured wall shear rates as ``[[bc]]`` and its measured bottom slip."""
    from nonlocal_fem.calibration.fits import _cells
    from nonlocal_fem.model.rheology import ClusterLength
    prof = velocity_profiles([run])[0]
    n = _cells(prof, model_of(cal.grain, cal.local_law, ClusterLength(cal.A["A"])), 4.0)
    e = run.wall_rates_err
    return "\n".join([
        f"# Predicts the DEM run {run.name} ({run.path}) with the calibration {params_from}:",
        f"# H = {run.H / run.d:.1f} d between the wall surfaces, mu_w = {prof.flow.mu_wall:.3f};",
        "# the wall shear rates and the bottom slip are the run's measured ones (calibration.json).",
        "[params]", f'from = "{params_from}"', "",
        "[mesh]", 'kind = "interval"', f"H = {run.H!r}", f"y0 = {run.y_bottom!r}", f"n = {n}", "",
        "[flow]", 'kind = "poiseuille"', f"H = {run.H!r}", f"y0 = {run.y_bottom!r}",
        f"P = {run.P!r}", f"g = {run.g!r}", f"rho = {run.rho!r}", f"phi = {run.phi!r}",
        f"wall_velocity = {float(run.slip[0])!r}       # measured slip at the bottom wall [m/s]", "",
        *[line for i, w in enumerate(("bottom", "top")) for line in (
            "[[bc]]", f'where = "{w}"', 'type = "shear_rate"',
            f"value = {prof.wall_rates[i]!r}   # measured, +- {float(e[i]):.3g} 1/s", "")],
    ])


def format_calibration(cal: Calibration) -> str:
    """Human-readable summary (the CLI prints it)."""
    lin, A = cal.linear, cal.A
    s = [f"mu(I) = mu0 + b I     mu0 = {_pm(lin, 'mu0')}, b = {_pm(lin, 'b')}  ({lin.n} runs)"]
    if cal.jop is not None:
        s.append("Jop law               " + ", ".join(_pm(cal.jop, k) for k in ("mu_s", "mu_2", "I0")))
    f = cal.cluster.get("fit")
    s.append("cluster law (grain-weighted) " + (f"c = {_pm(f, 'c')}, alpha = {_pm(f, 'alpha')}"
                                                if f is not None else "not determined"))
    s.append(f"A (ell = A d/sqrt(I)) A = {_pm(A, 'A')}, chi2_red {A.chi2_red:.3g} "
             f"(local law: {cal.law})")
    for k, v in A.info["rms_by_profile"].items():
        s.append(f"  RMS misfit {k}: {v:.3g} m/s")
    s += [f"note: {n}" for n in cal.notes]
    return "\n".join(s)
