"""Physics tests on the newest bundled DEM dataset (dem_reference/data/NAME, made by
``python -m dem_reference.dataset run`` + ``extract`` + ``pack``): what the validation
(``nonlocal-fem validate``) gives on it, pinned per dataset."""

import pytest

from nonlocal_fem.calibration.validate import DATA_DIR, bundled_dataset

DATA = bundled_dataset()
pytestmark = pytest.mark.skipif(
    DATA is None, reason=f"no real DEM dataset bundled in {DATA_DIR} (hours of DEM: "
                         f"`python -m dem_reference.dataset run --out RUNS --resume`, then "
                         f"`python -m dem_reference.dataset pack --runs RUNS --out {DATA_DIR}/NAME "
                         f"--table full`)")


@pytest.fixture(scope="module")
def metrics(tmp_path_factory):
    from nonlocal_fem.calibration.validate import validate
    # the Robin walls behave as the zero-flux ones (``nonlocal-fem validate`` runs all three)
    return validate(tmp_path_factory.mktemp("validation"), DATA, progress=lambda s: None,
                    walls=("measured", "zero_flux"))


def test_every_bundled_run_reached_its_steady_state():
    from nonlocal_fem.calibration.calibrate import steady_state_detected
    runs = sorted(p.parent for p in DATA.glob("*/metadata.json"))
    assert len(runs) >= 10
    assert all(steady_state_detected(r) for r in runs), [r.name for r in runs
                                                           if not steady_state_detected(r)]


def test_mu0_close_to_the_paper(metrics):
    assert abs(metrics["mu0"] - 0.266) < 0.03, metrics["mu0"]


MEASURED = {
    # what the bundled data gave (nonlocal-fem validate), with the stated rules: the linear
    # law over its dense range (chi^2 probability >= 0.01), the cluster law where the size
    # is > 1.5x the floor and the largest cluster < 10 % of the grains
    "v1": {"mu0": (0.263, 0.0016), "b": (1.635, 0.091), "linear_I_max": 0.035, "alpha": None,
           "A_profile": None},
    "v2": {"mu0": (0.266, 0.0012), "b": (1.505, 0.061), "linear_I_max": 0.077, "alpha": None,
           "A_profile": (1.479, 0.015)},
}
"""Per bundled dataset: (value, one-sigma error) of each fit, pinned to within 3 sigma."""


def test_the_laws_are_what_the_bundled_data_give(metrics):
    exp = MEASURED[DATA.name]
    for k in ("mu0", "b"):
        v, e = exp[k]
        assert abs(metrics[k] - v) < 3 * e and metrics[f"{k}_err"] < 2 * e, (k, metrics[k], metrics[f"{k}_err"])
    assert metrics["linear_fit_range_I"][1] == pytest.approx(exp["linear_I_max"], rel=0.1)
    assert metrics["local_law"] == "jop"     # the Poiseuille layers reach beyond the dense range
    if exp["A_profile"] is not None:   # the vertex profiles' closure A ell_m(y)
        v, e = exp["A_profile"]
        assert abs(metrics["A_profile"] - v) < 3 * e, (metrics["A_profile"], metrics["A_profile_err"])
    if exp["alpha"] is None:
        assert metrics["alpha"] is None and sum(p["kept"] for p in metrics["cluster_points"].values()) < 3
    else:
        v, e = exp["alpha"]
        assert abs(metrics["alpha"] - v) < 3 * e, (metrics["alpha"], metrics["alpha_err"])


FAR_FROM_FLOOR = 1.5
"""'Well above the shuffled floor': at least 50 % above it (the probe of issue 4 called
8-19 % above the floor 'near' it)."""


def test_cluster_size_falls_with_I_where_it_is_well_above_the_floor(metrics):
    pts = sorted(metrics["cluster_points"].values(), key=lambda p: p["I"])
    far = [p for p in pts if p["ell_w_over_d"] > FAR_FROM_FLOOR * p["floor_over_d"]]
    from nonlocal_fem.calibration.calibrate import nominal_groups
    groups = [[far[i] for i in g] for g in nominal_groups([p["I"] for p in far])]  # two sizes: one I
    ell = [max(q["ell_w_over_d"] for q in g) for g in groups]   # the larger system
    if len(groups) < 3:     # v2 so far: the vertex sizes lie within 1.5x their floor at every I
        pytest.skip(f"{len(groups)} inertial number(s) with a cluster size > {FAR_FROM_FLOOR}x the floor "
                    f"in {DATA.name} ({metrics['cluster_variant']}): the trend needs 3")
    assert all(a > b for a, b in zip(ell, ell[1:])), groups


def test_cluster_points_are_excluded_by_the_stated_rules_only(metrics):
    for n, p in metrics["cluster_points"].items():
        saturated = p["largest_fraction"] > metrics["cluster_rule"]["saturation_fraction"]
        at_floor = not p["ell_w_over_d"] > metrics["cluster_rule"]["floor_ratio"] * p["floor_over_d"]
        assert p["kept"] == (not (saturated or at_floor)), (n, p)


def test_nonlocal_predicts_held_out_widths_better_than_the_local_law(metrics):
    """A fitted on the other widths, the measured wall rates as eq. 4's wall data."""
    for name, w in metrics["widths"].items():
        assert w["heldout"] and w["walls"] == "measured" and name not in w["trained_on"]
        assert w["rms_nonlocal"] < w["rms_local"], (name, w["rms_local"], w["rms_nonlocal"])


def test_the_measured_wall_rates_carry_most_of_the_advantage(metrics):
    """The finding: with zero-flux walls the held-out prediction is worse than with the
    measured wall rates (mean RMS ratio 0.53 on v1, 0.60 on v2: at most 0.75 here)."""
    h = metrics["heldout"]
    assert h["measured"]["mean_rms_nonlocal"] < 0.75 * h["zero_flux"]["mean_rms_nonlocal"], h
    assert h["measured"]["mean_rms_nonlocal"] < 0.75 * h["measured"]["mean_rms_local"], h


@pytest.mark.xfail(strict=True, reason=(
    "measured on the bundled data: the non-local model (cluster closure, fitted A) beats the "
    "local law by 1.8-3.0x on v2 and 1.4-2.8x on v1 (RMS ratio per width), not 3x on every "
    "width: within ~3 d of the rough walls the DEM is stronger than the plane-shear law "
    "(mu_of_I.png), which neither model contains (docs/validation.md)"))
def test_nonlocal_beats_local_threefold_on_every_width(metrics):
    for name, w in metrics["widths"].items():
        assert w["rms_local"] >= 3 * w["rms_nonlocal"], (name, w["rms_local"], w["rms_nonlocal"])


def test_nonlocal_predicts_creep_in_the_plug(metrics):
    for name, w in metrics["widths"].items():
        if w["plug_fraction"] > 0:
            assert w["plug_I_local"] == 0.0
            assert w["plug_I_nonlocal"] > 1e-4, (name, w)
            # and the DEM creeps there too, at a rate of the same order
            assert 0.1 < w["plug_I_nonlocal"] / w["plug_I_dem"] < 10, (name, w)
