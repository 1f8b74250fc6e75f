"""Calibration recovers known parameters from synthetic data made by the model itself
(with noise), within the reported uncertainty."""

import numpy as np
import pytest

from nonlocal_fem.calibration.fits import (VelocityProfile, fit_closure, fit_jop_law, fit_linear_law,
                                           fit_power_law, predict_velocity)
from nonlocal_fem.model.flows import Poiseuille
from nonlocal_fem.model.rheology import ClusterLength, ConstantLength, Grain, JopLaw, LinearLaw, \
    NonlocalModel, ProfileLength

RNG = np.random.default_rng(20261213)


def within(fit, name, true, k=3.0):
    """|fitted - true| <= k sigma (k = 3: fails by chance with probability 0.3 %)."""
    return abs(fit.params[name] - true) <= k * fit.errors[name]


def test_linear_law_recovered_with_errors():
    I = np.geomspace(0.002, 0.3, 9)
    err = np.full_like(I, 0.004)
    mu = 0.266 + 1.54 * I + RNG.normal(0, 0.004, I.size)
    fit = fit_linear_law(I, mu, err)
    assert within(fit, "mu0", 0.266) and within(fit, "b", 1.54)
    assert 0.02 > fit.errors["mu0"] > 5e-4  # an honest, non-vacuous error bar
    assert fit.chi2_red < 4


def test_jop_law_recovered():
    law = JopLaw(0.26, 0.65, 0.28)
    I = np.geomspace(0.002, 1.0, 14)
    mu = law.mu(I) + RNG.normal(0, 0.002, I.size)
    fit = fit_jop_law(I, mu, np.full_like(I, 0.002))
    for k, v in (("mu_s", 0.26), ("mu_2", 0.65), ("I0", 0.28)):
        assert within(fit, k, v), (k, fit.params, fit.errors)


def test_dense_range_keeps_the_points_the_linear_law_fits():
    """Linear up to I = 0.04, then curving (a Jop law): the rule keeps the linear part."""
    from nonlocal_fem.calibration.fits import dense_range
    I = np.geomspace(0.002, 0.3, 10)
    law = JopLaw(0.263, 0.81, 0.33)
    err = np.full_like(I, 0.002)
    hits = []
    rng = np.random.default_rng(7)
    for _ in range(20):
        mu = np.where(I <= 0.04, 0.263 + 1.6 * I, law.mu(I) + (0.263 + 1.6 * 0.04 - law.mu(0.04)))
        keep, passed, p = dense_range(I, mu + rng.normal(0, 0.002, I.size), err)
        assert passed and p >= 0.01
        hits.append(I[keep].max())
    # the break lies between I = 0.036 and 0.063 (grid points); a curving point is dropped
    assert np.median(hits) < 0.07 and min(hits) >= 0.017, hits
    straight = 0.266 + 1.54 * I + rng.normal(0, 0.002, I.size)
    assert dense_range(I, straight, err)[0].all()          # a straight law keeps every point
    assert dense_range(I, straight)[0].all()               # no error bars: no test, all points


def test_the_law_of_the_predictions_covers_their_range_of_I():
    from types import SimpleNamespace
    from nonlocal_fem.calibration.calibrate import choose_law, model_of
    I = np.geomspace(0.002, 0.3, 9)
    err = np.full_like(I, 0.003)
    mu = JopLaw(0.27, 0.78, 0.33).mu(I)
    lin = fit_linear_law(I[:5], mu[:5], err[:5])
    lin.info["I_range"] = [float(I[0]), float(I[4])]
    jop = fit_jop_law(I, mu, err)
    jop.info["I_range"] = [float(I[0]), float(I[-1])]
    y = np.linspace(0, 40e-3, 41)

    def run(I_max):      # a Poiseuille run whose interior layers reach I_max
        return SimpleNamespace(y=y, d=1e-3, y_bottom=0.0, y_top=40e-3,
                               I_profile=I_max * np.abs(np.linspace(-1, 1, y.size)))
    # the layers >= 1 d inside the walls reach 0.95 I_max: 0.5 I[4] is inside the linear range
    assert choose_law(lin, jop, [run(0.5 * I[4] / 0.95)])[0] == "linear"
    assert choose_law(lin, jop, [run(3 * I[4])])[0] == "jop"
    assert choose_law(lin, None, [run(3 * I[4])])[0] == "linear"
    assert "extrapolated" in choose_law(lin, None, [run(3 * I[4])])[1]
    name, why = choose_law(lin, jop)         # no Poiseuille runs: said so, not a comparison with nan
    assert name == "linear" and "no Poiseuille runs" in why and "nan" not in why
    m = model_of({"diameter": 1e-3, "density": 2500.0}, jop)
    assert isinstance(m.law, JopLaw) and abs(m.law.mu_s - 0.27) < 0.02


def test_power_law_recovered_in_range():
    I = np.geomspace(1e-3, 0.3, 12)
    ell = 1.3 * I**-0.5 * np.exp(RNG.normal(0, 0.03, I.size))
    ell[I > 0.1] = 2.7  # a floor outside the fitted range must not matter
    fit = fit_power_law(I, ell, 0.03 * ell, I_range=(1e-3, 0.08))
    assert within(fit, "alpha", 0.5) and within(fit, "c", 1.3)
    assert fit.info["I_range"][1] <= 0.08


def test_bad_fit_input():
    with pytest.raises(ValueError, match="at least 3 points"):
        fit_linear_law([0.1, 0.2], [0.3, 0.4])
    with pytest.raises(ValueError, match="mu must have the shape"):
        fit_linear_law([0.1, 0.2, 0.3], [0.3, 0.4])
    with pytest.raises(ValueError, match="non-finite"):
        fit_linear_law([0.1, 0.2, np.nan], [0.3, 0.4, 0.5])
    with pytest.raises(ValueError, match="at least 3 points in I_range"):
        fit_power_law(np.geomspace(1e-3, 1, 6), np.ones(6), I_range=(0.5, 1.0))


GRAIN = Grain(1e-3, 2500.0)


def synthetic_profiles(model, noise=2e-3):
    out = []
    for H, g in ((30e-3, 14.0), (45e-3, 10.0), (60e-3, 8.0)):
        flow = Poiseuille(H=H, P=1000.0, g=g, rho=2500.0, phi=0.8)
        y = np.linspace(0.5e-3, H - 0.5e-3, 40)
        base = VelocityProfile(y, np.zeros_like(y), flow, (30.0, 30.0), label=f"H={H}")
        v = predict_velocity(base, model) + RNG.normal(0, noise, y.size)
        out.append(VelocityProfile(y, v, flow, (30.0, 30.0), np.full_like(y, noise), label=f"H={H}"))
    return out


def test_fit_A_of_the_cluster_closure():
    true = NonlocalModel(GRAIN, LinearLaw(), ClusterLength(0.55))
    profiles = synthetic_profiles(true)
    fit = fit_closure(profiles, true, lambda A, p: ClusterLength(A), x0=1.0)
    assert within(fit, "A", 0.55), (fit.params, fit.errors)
    assert fit.errors["A"] < 0.05 and 0.3 < fit.chi2_red < 3
    assert set(fit.info["rms_by_profile"]) == {"H=0.03", "H=0.045", "H=0.06"}


def test_fit_constant_ell_and_profile_closure():
    true = NonlocalModel(GRAIN, LinearLaw(), ConstantLength(4e-3))
    profiles = synthetic_profiles(true)
    fit = fit_closure(profiles, true, lambda ell, p: ConstantLength(ell), x0=1e-3, name="ell",
                      bounds=(1e-5, 1e-1))
    assert within(fit, "ell", 4e-3)
    # the paper's closure: ell = A ell_m(y) with a measured profile; here ell_m = 8 mm flat
    with_m = [VelocityProfile(p.y, p.v, p.flow, p.wall_rates, p.v_err, ell_m=np.full_like(p.y, 8e-3),
                              label=p.label) for p in profiles]
    fitA = fit_closure(with_m, true, lambda A, p: ProfileLength(p.y, A * p.ell_m), x0=1.0)
    assert within(fitA, "A", 0.5)


# --- the DEM chain (nonlocal_fem.calibration.calibrate) on synthetic runs with known parameters ---

def synthetic_runs(rng, model, alpha=0.5, c=1.3):
    """Plane-shear and Poiseuille 'runs' (the loader's data classes) made from known laws and
    the solver, with noise; a floor and a saturated point that the fitted range must drop."""
    from pathlib import Path

    from nonlocal_fem.calibration.dem_data import RECORDED, ClusterMeasure, PlaneShearData, \
        PoiseuilleData
    d = model.grain.d
    grain = {"diameter": d, "density": model.grain.rho, "friction": 0.5, "restitution": 0.5,
             "polydispersity": 0.2}
    plane = []
    for k, I in enumerate(np.geomspace(0.002, 0.3, 9)):
        ell = c * d * I**-alpha * np.exp(rng.normal(0, 0.03))
        big = 5000.0 if k == 0 else 300.0                 # lowest I: system-size saturated
        cluster = ClusterMeasure(RECORDED, "synthetic", ell, 0.03 * ell, 2.2 * d, 0.05 * d,
                                 3.1 * d, 0.02 * d, big, 20.0, big / 10000)
        plane.append(PlaneShearData(
            f"ps{k}", Path("."), grain, 10000, True, d, model.grain.rho,
            model.law.mu(I) + rng.normal(0, 0.001), 0.001, I, 0.01 * I, 1000.0, 5.0,
            {RECORDED: cluster}))
    pois = []
    for H, g in ((30e-3, 14.0), (45e-3, 10.0), (60e-3, 8.0)):
        flow = Poiseuille(H=H, P=1000.0, g=g, rho=2500.0, phi=0.8)
        y = np.linspace(0.5e-3, H - 0.5e-3, 40)
        v = predict_velocity(VelocityProfile(y, 0 * y, flow, (30.0, 30.0)), model) + rng.normal(0, 2e-3, y.size)
        nan = np.full_like(y, np.nan)
        pois.append(PoiseuilleData(f"pois_H{H * 1e3:.0f}", Path("."), grain, 1000, d, 2500.0, g, 0.0, H,
                                   y, v, np.full_like(y, 2e-3), nan, nan, nan, nan, np.full_like(y, 3 * d),
                                   np.array([30.0, 30.0]), np.array([1.0, 1.0]), np.zeros(2),
                                   np.zeros(2), 0.8, 1000.0, 1000.0, 2e-3))
    return plane, pois


def test_dem_chain_recovers_known_parameters():
    from nonlocal_fem.calibration.calibrate import calibrate_runs
    true = NonlocalModel(GRAIN, LinearLaw(0.266, 1.54), ClusterLength(0.55))
    plane, pois = synthetic_runs(np.random.default_rng(7), true)
    cal = calibrate_runs(plane + pois)
    assert within(cal.linear, "mu0", 0.266) and within(cal.linear, "b", 1.54)
    cl = cal.cluster
    # the rule drops the saturated point (I = 0.002) and those at the floor (I >= ~0.2)
    assert not cl["keep"][0] and "largest cluster" in cl["reasons"][0]
    assert not cl["keep"][-1] and "shuffled floor" in cl["reasons"][-1]
    assert cl["keep"][1:6].all()
    assert within(cl["fit"], "alpha", 0.5) and within(cl["fit"], "c", 1.3)
    assert within(cal.A, "A", 0.55), (cal.A.params, cal.A.errors)
    assert cal.A.errors["A"] < 0.05
    assert set(cal.A.info["rms_by_profile"]) == {"pois_H30", "pois_H45", "pois_H60"}
    assert cal.jop is not None


def test_cluster_fit_mask_rule():
    from nonlocal_fem.calibration.fits import cluster_fit_mask
    keep, why = cluster_fit_mask([10, 5, 4.4, 4], [3, 3, 3, np.nan], [0.9, 0.05, 0.02, 0.02])
    assert keep.tolist() == [False, True, False, True]     # saturated; kept; 4.4 < 1.5 x 3; no floor
    assert "largest cluster holds 0.9" in why[0] and "1.5x the shuffled floor" in why[2] and why[1] == ""
    with pytest.raises(ValueError, match="all arrays must have the shape"):
        cluster_fit_mask([1, 2], [1], [1, 2])


def test_local_exponents_follow_a_running_power_law():
    from nonlocal_fem.calibration.calibrate import local_exponents
    I = np.array([0.002, 0.00194, 0.008, 0.032])   # measured I of two sizes differ a little
    ell = np.array([5.0, 3.0, 2.5, 2.0])     # the second 0.002 point: a smaller system
    err = 0.01 * ell
    N = np.array([10000, 2500, 2500, 2500])
    le = local_exponents(I, ell, err, N)
    assert [x["I_low"] for x in le] == [0.002, 0.008]   # the larger system at 0.002
    assert len(le) == 2 and le[0]["alpha"] == pytest.approx(np.log(2.0) / np.log(4.0))
    assert le[1]["alpha"] == pytest.approx(np.log(1.25) / np.log(4.0))
    assert le[0]["alpha_err"] == pytest.approx(np.sqrt(2) * 0.01 / np.log(4.0))


@pytest.mark.parametrize("bad", [float("nan"), -2.0, float("inf")])
def test_a_wall_rate_that_is_no_boundary_data_is_refused_with_the_run_and_wall(bad):
    from types import SimpleNamespace
    from nonlocal_fem.calibration.calibrate import measured_wall_rates
    assert measured_wall_rates(SimpleNamespace(name="p", wall_rates=[3.0, 4.5])) == (3.0, 4.5)
    with pytest.raises(ValueError, match=r"run p: the measured top wall shear rate is .*>= 0"):
        measured_wall_rates(SimpleNamespace(name="p", wall_rates=[3.0, bad]))
