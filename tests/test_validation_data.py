"""Physics tests of issue 4 on the bundled DEM dataset (dem_reference/data/NAME, made by
``python -m dem_reference.dataset run`` + ``pack``). They skip until a real (non-tiny)
dataset is bundled, and then run automatically."""

import pytest

from nonlocal_fem.validate import DATA_DIR, bundled_dataset

DATA = bundled_dataset()
pytestmark = pytest.mark.skipif(
    DATA is None, reason=f"no real DEM dataset bundled in {DATA_DIR} (hours of DEM: "
                         f"`python -m dem_reference.dataset run --out RUNS --resume`, then "
                         f"`python -m dem_reference.dataset pack --runs RUNS --out {DATA_DIR}/NAME "
                         f"--table full`)")


@pytest.fixture(scope="module")
def metrics(tmp_path_factory):
    from nonlocal_fem.validate import validate
    return validate(tmp_path_factory.mktemp("validation"), DATA, progress=lambda s: None)


def test_every_bundled_run_reached_its_steady_state():
    from nonlocal_fem.dem_calibration import steady_state_detected
    runs = sorted(p.parent for p in DATA.glob("*/metadata.json"))
    assert len(runs) >= 10
    assert all(steady_state_detected(r) for r in runs), [r.name for r in runs
                                                           if not steady_state_detected(r)]


def test_mu0_close_to_the_paper(metrics):
    assert abs(metrics["mu0"] - 0.266) < 0.03, metrics["mu0"]


def test_cluster_size_falls_with_I_and_its_exponent_is_reported(metrics):
    pts = sorted(metrics["cluster_points"].values(), key=lambda p: p["I"])
    ell = [p["ell_w_over_d"] for p in pts]
    assert all(a > b for a, b in zip(ell, ell[1:])), ell
    assert metrics["alpha"] is not None and metrics["alpha_err"] > 0
    # pin to what the data give once the dataset exists: replace the bounds below by
    # the bundled value +- 3 sigma (the exponent is a measured result, not a target)
    assert 0.0 < metrics["alpha"] < 1.5


def test_nonlocal_beats_local_on_every_width(metrics):
    for name, w in metrics["widths"].items():
        assert w["rms_local"] >= 3 * w["rms_nonlocal"], (name, w["rms_local"], w["rms_nonlocal"])


def test_nonlocal_predicts_creep_in_the_plug(metrics):
    for name, w in metrics["widths"].items():
        if w["plug_fraction"] > 0:
            assert w["plug_I_local"] == 0.0
            assert w["plug_I_nonlocal"] > 1e-4, (name, w)
