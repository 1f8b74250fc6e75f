"""The predictive validation's pieces: the wall conditions of eq. 4 and the held-out fit."""

from dataclasses import dataclass

import numpy as np
import pytest

from nonlocal_fem.calibration.fits import VelocityProfile, predict_velocity, wall_conditions
from nonlocal_fem.model.flows import Poiseuille
from nonlocal_fem.model.rheology import ClusterLength, ConstantLength, Grain, LinearLaw, NonlocalModel

GRAIN = Grain(1e-3, 2500.0)


@dataclass(frozen=True)
class ClampedPoiseuille:
    """A Poiseuille stress continued beyond its walls at the wall stress (a test flow)."""

    inner: Poiseuille
    radial = False

    def _clamp(self, x):
        x = np.array(x, float, copy=True)
        x[0] = np.clip(x[0], self.inner.y0, self.inner.y0 + self.inner.H)
        return x

    def stress(self, x, gdim):
        return self.inner.stress(self._clamp(x), gdim)

    def shear_sign(self, x, gdim):
        return self.inner.shear_sign(x, gdim)


def test_robin_wall_is_the_medium_continued_beyond_the_wall():
    """With a constant ell, eq. 4 on [0, H] with the transparent Robin wall equals eq. 4 on
    a domain extended by 6 ell each side at the wall stress (zero flux far away), to the
    extended solution's own decay error exp(-6 sqrt(24)) and the mesh error."""
    from nonlocal_fem.fem.mesh import interval
    from nonlocal_fem.fem.solve import Problem, solve
    ell, H = 5e-3, 30e-3
    model = NonlocalModel(GRAIN, LinearLaw(), ConstantLength(ell))
    flow = Poiseuille(H=H, P=1000.0, g=14.0, rho=2500.0, phi=0.8)
    y = np.linspace(0.5e-3, H - 0.5e-3, 30)
    prof = VelocityProfile(y, 0 * y, flow, (30.0, 30.0))
    bcs = wall_conditions(prof, model, "robin")
    assert [b.where for b in bcs] == ["bottom", "top"]
    assert bcs[0].alpha == pytest.approx(np.sqrt(24) / ell)
    robin = solve(Problem(interval(H, 600), model, flow, bcs)).profile()
    L = 6 * ell
    ext = solve(Problem(interval(H + 2 * L, 1080, y0=-L), model, ClampedPoiseuille(flow))).profile()
    g_ext = np.interp(robin["y"], ext["y"], ext["shear_rate"])
    err = np.max(np.abs(robin["shear_rate"] - g_ext)) / np.max(robin["shear_rate"])
    assert err < 2e-3, err
    # and it is not the zero-flux solution (the check can fail)
    flux = solve(Problem(interval(H, 600), model, flow)).profile()
    assert np.max(np.abs(flux["shear_rate"] - g_ext)) / np.max(robin["shear_rate"]) > 20 * err


def test_wall_conditions_refuse_an_unknown_kind():
    flow = Poiseuille(H=30e-3, P=1000.0, g=14.0, rho=2500.0, phi=0.8)
    prof = VelocityProfile(np.linspace(1e-3, 29e-3, 5), np.zeros(5), flow, (1.0, 1.0))
    with pytest.raises(ValueError, match="walls must be one of"):
        wall_conditions(prof, NonlocalModel(), "slip")
    assert wall_conditions(prof, NonlocalModel(), "zero_flux") == ()


def test_width_groups():
    from nonlocal_fem.calibration.heldout import width_groups
    flows = [Poiseuille(H=H, P=1e3, g=10.0, rho=2500.0, phi=0.8) for H in (40e-3, 20e-3, 41e-3, 60e-3)]
    profs = [VelocityProfile(np.linspace(1e-3, f.H - 1e-3, 4), np.zeros(4), f, (1.0, 1.0)) for f in flows]
    assert width_groups(profs) == [[1], [0, 2], [3]]


def test_held_out_widths_are_predicted_by_a_fit_on_the_others():
    """Profiles made by the model (A = 0.55) with noise: each width's A fitted on the other
    widths recovers 0.55 and predicts the width to the noise; the local law, blind to the
    width, misses it; a run is never in the fit that predicts it."""
    from types import SimpleNamespace
    from nonlocal_fem.calibration.heldout import leave_one_width_out
    rng = np.random.default_rng(5)
    true = NonlocalModel(GRAIN, LinearLaw(), ClusterLength(0.55))
    noise = 2e-3
    profiles, runs = [], []
    for H, g in ((30e-3, 14.0), (45e-3, 10.0), (60e-3, 8.0)):
        flow = Poiseuille(H=H, P=1000.0, g=g, rho=2500.0, phi=0.8)
        y = np.linspace(0.5e-3, H - 0.5e-3, 40)
        v = predict_velocity(VelocityProfile(y, 0 * y, flow, (30.0, 30.0)), true) + rng.normal(0, noise, y.size)
        profiles.append(VelocityProfile(y, v, flow, (30.0, 30.0), np.full_like(y, noise), label=f"H{H * 1e3:.0f}"))
        runs.append(SimpleNamespace(P=1000.0, I_profile=np.zeros_like(y)))
    out = leave_one_width_out(profiles, runs, NonlocalModel(GRAIN, LinearLaw(), ClusterLength(1.0)))
    assert set(out["widths"]) == {"H30", "H45", "H60"}
    for name, w in out["widths"].items():
        assert name not in w["trained_on"] and len(w["trained_on"]) == 2
        assert abs(w["fitted"]["value"] - 0.55) <= 3 * w["fitted"]["error"], w["fitted"]
        assert w["rms_nonlocal"] < 1.5 * noise, (name, w["rms_nonlocal"])
        assert w["rms_local"] > 2 * w["rms_nonlocal"], (name, w)
    one = leave_one_width_out(profiles[:1], runs[:1], true)["widths"]["H30"]   # nothing to hold out
    assert not one["heldout"] and one["rms_nonlocal"] == one["rms_nonlocal_in_sample"]
