"""Predictive validation: the closure fitted on some Poiseuille widths predicts the others.

:func:`leave_one_width_out` groups the Poiseuille runs by width (runs whose H agree within
10 % are one width) and, for each width, fits A on the runs of the *other* widths only and
predicts the held-out runs with it; the same with all runs (in-sample) for reference. The
local law (``v = slip + Int gdot_b``, no parameter) is the baseline. Each wall condition of
eq. 4 (:data:`~nonlocal_fem.calibration.fits.WALL_CONDITIONS`) is its own experiment: the
fit and the predictions use it. The plug (where the stress ratio is below the law's yield
ratio) gets its creep: the mean inertial number of DEM and model there.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

__all__ = ["width_groups", "leave_one_width_out", "local_velocity", "plug_mask", "rms"]


def rms(a) -> float:
    """Root mean square of an array."""
    return float(np.sqrt(np.mean(np.asarray(a, float) ** 2)))


def width_groups(profiles: Sequence, rtol: float = 0.1) -> list[list[int]]:
    """Indices of profiles grouped by width H (within ``rtol`` of the group's first), in
    increasing H."""
    H = np.array([p.flow.H for p in profiles], float)
    groups: list[list[int]] = []
    for i in np.argsort(H):
        if groups and H[i] <= (1 + rtol) * H[groups[-1][0]]:
            groups[-1].append(int(i))
        else:
            groups.append([int(i)])
    return groups


def local_velocity(profile, model, y) -> tuple[np.ndarray, np.ndarray]:
    """Velocity [m/s] and shear rate [1/s] of the local law at y: v = slip + Int sign gdot_b."""
    from nonlocal_fem.calibration.fits import local_rates, points
    from nonlocal_fem.reference.bvp import velocity
    flow = profile.flow
    yf = np.linspace(flow.y0, flow.y0 + flow.H, 2001)
    _, gb, _ = local_rates(profile, model, yf)
    vf = velocity(yf, gb, lambda yy: flow.shear_sign(points(yy), 1), profile.wall_velocity)
    return np.interp(y, yf, vf), np.interp(y, yf, gb)


def plug_mask(profile, model) -> np.ndarray:
    """Where the local law predicts no flow: stress ratio below the law's yield ratio."""
    from nonlocal_fem.calibration.fits import points
    mu, _ = profile.flow.stress(points(profile.y), 1)
    return np.asarray(mu, float) < model.law.yield_ratio


def _prediction(profile, run, model, walls: str) -> dict:
    """RMS and plug creep of one prediction (the model carries its fitted closure)."""
    from nonlocal_fem.calibration.fits import predict_velocity
    v, prof = predict_velocity(profile, model, return_profile=True, walls=walls)
    plug = plug_mask(profile, model)
    t0 = model.grain.inertial_time(run.P)
    gd = np.interp(profile.y, prof["y"], prof["shear_rate"])
    return {"rms": rms(v - profile.v), "velocity": v, "profile": prof, "plug": plug,
            "plug_I_model": float(np.mean(gd[plug] * t0)) if plug.any() else None}


def _fit_entry(fit) -> dict:
    name = next(iter(fit.params))
    return {"value": fit[name], "error": fit.errors[name], "chi2_red": fit.chi2_red,
            "runs": fit.info["runs"], "at_bound": bool(fit.info.get("at_bound"))}


def leave_one_width_out(profiles: Sequence, runs: Sequence, model, walls: str = "measured",
                        closure: str = "cluster", progress: Callable[[str], None] | None = None) -> dict:
    """Fit on the other widths, predict each held-out width (module docstring).

    Args:
        profiles: Velocity profiles (:func:`~nonlocal_fem.calibration.calibrate.velocity_profiles`).
        runs: The Poiseuille runs of the profiles, in the same order.
        model: Model with the local law (its closure is replaced by the fitted one).
        walls: Wall condition of eq. 4.
        closure: Closure kind (:data:`~nonlocal_fem.calibration.calibrate.CLOSURES`).

    Returns:
        ``{"walls", "closure", "in_sample": fit entry, "widths": {run name: {...}}}`` with, per
        run, ``heldout`` (True: it was not in the fit of its prediction), ``trained_on``,
        the fitted value and error, ``rms_nonlocal`` (held out), ``rms_nonlocal_in_sample``,
        ``rms_local`` and the plug creep (``plug_I_dem``, ``plug_I_nonlocal``).

    With a single width nothing can be held out: every entry is in sample (``heldout``
    False).

    Raises:
        ValueError: a fit that fails.
    """
    from nonlocal_fem.calibration.calibrate import closure_of, fit_A
    groups = width_groups(profiles)
    held_out = len(groups) > 1           # one width: nothing to hold out, in sample only
    full = fit_A(profiles, model, closure, walls)
    out = {"walls": walls, "closure": closure, "in_sample": _fit_entry(full), "widths": {}}
    for g in groups:
        train = [profiles[i] for i in range(len(profiles)) if i not in g or not held_out]
        if progress is not None:
            progress(f"  {walls} walls, {closure} closure: fit on {[p.label for p in train]}")
        fit = fit_A(train, model, closure, walls) if held_out else full
        held = fit[next(iter(fit.params))]
        for i in g:
            p, r = profiles[i], runs[i]
            pred = _prediction(p, r, replace(model, closure=closure_of(closure, held, p)), walls)
            v_loc, gb_loc = local_velocity(p, model, p.y)
            plug = pred["plug"]
            out["widths"][p.label] = {
                "H_over_d": p.flow.H / model.grain.d, "heldout": held_out, "trained_on": fit.info["runs"],
                "fitted": _fit_entry(fit), "rms_nonlocal": pred["rms"],
                "rms_nonlocal_in_sample": full.info["rms_by_profile"][p.label], "rms_local": rms(v_loc - p.v),
                "plug_fraction": float(np.mean(plug)),
                "plug_I_dem": float(np.nanmean(np.abs(r.I_profile[plug]))) if plug.any() else None,
                "plug_I_nonlocal": pred["plug_I_model"], "plug_I_local": 0.0 if plug.any() else None,
                "_curves": (pred["profile"], v_loc, gb_loc)}
    return out
