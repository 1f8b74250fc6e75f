"""The calibration/validation chain on small DEM runs made here (a pipeline check: a few
hundred grains and short strains, numbers are not physics), its CLI, and its bad input.

The physics tests of issue 4 on the bundled dataset are in tests/calibration/test_validation_data.py
(skipped until the dataset exists)."""

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dem_reference.params import Numerics, PlaneShearSpec, PoiseuilleSpec, RunSpec
from nonlocal_fem.calibration.dem_data import load_run, load_runs, plane_shear_arrays

NUM = Numerics(snapshot_strain=0.1, checkpoint_strain=10.0)
SPECS = {
    "ps_a": RunSpec(PlaneShearSpec(n_grains=200, inertial_number=0.02, strain=1.5, lees_edwards=True), NUM, 1),
    "ps_b": RunSpec(PlaneShearSpec(n_grains=200, inertial_number=0.08, strain=1.5, lees_edwards=True), NUM, 2),
    "ps_c": RunSpec(PlaneShearSpec(n_grains=200, inertial_number=0.25, strain=1.5, lees_edwards=True), NUM, 3),
    "pois": RunSpec(PoiseuilleSpec(n_grains=300, body_force=30.0, strain=1.5, max_time_t0=2000.0), NUM, 4),
}


@pytest.fixture(scope="session")
def dem_runs(tmp_path_factory):
    from dem_reference.analyze import analyze
    from dem_reference.runs import run
    from dem_reference.export import extract
    root = tmp_path_factory.mktemp("dem_runs")
    for name, spec in SPECS.items():        # as the dataset runner does
        run(spec, root / name)
        analyze(root / name, plots=False)
        extract(root / name)
    return root


def test_loader_agrees_with_the_summary(dem_runs):
    s = json.loads((dem_runs / "ps_b" / "summary.json").read_text())
    r = load_run(dem_runs / "ps_b")
    assert r.kind == "plane-shear" and r.name == "ps_b"
    assert r.mu == s["mu"]["mean"] and r.I == s["inertial_number"]["mean"]
    assert r.P == s["pressure"]["mean"] and r.mu_err == s["mu"]["stderr"]
    c = r.cluster
    assert np.isclose(c.ell_w, s["cluster_ell_weighted_over_d"]["mean"] * 1e-3)
    assert c.largest_n == s["largest_cluster_n"]["mean"]
    # number mean below the grain-weighted one; the shuffled floor above one triangle
    assert 0 < c.ell_n < c.ell_w and np.sqrt(3) * 1e-3 * 0.8 < c.floor_w
    assert np.isfinite(c.floor_w_err)


def test_poiseuille_arrays(dem_runs):
    from dem_reference.runs import load_snapshot, snapshot_paths
    from dem_reference.snapshot import FLOWING
    s = json.loads((dem_runs / "pois" / "summary.json").read_text())
    p = load_run(dem_runs / "pois")
    d = 1e-3
    y_all = np.array(s["profiles"]["y"])
    i = np.searchsorted(y_all, p.y)
    assert np.allclose(y_all[i], p.y) and np.allclose(np.array(s["profiles"]["v_x"])[i], p.v)
    assert p.y.min() >= p.y_bottom + 0.5 * d and p.y.max() <= p.y_top - 0.5 * d
    # the walls: rows of 2 d grains, surfaces about one wall radius (1 d) from the box ends
    snap, _ = load_snapshot(snapshot_paths(dem_runs / "pois")[-1])
    assert 0.5 * d < p.y_bottom < 1.6 * d
    # phi is the flowing area over lx H: consistent with the wall positions
    fl = snap.kind == FLOWING
    area = np.sum(np.pi * snap.radii[fl] ** 2)
    assert np.isclose(p.phi, area / (snap.box.lx * p.H), rtol=0.02)
    assert 0.6 < p.phi < 0.9
    # wall rates: positive, of the order of the first-layer profile slope
    g_prof = np.abs(np.diff(p.v[:2]) / np.diff(p.y[:2]))[0], np.abs(np.diff(p.v[-2:]) / np.diff(p.y[-2:]))[0]
    for w, gp in zip(p.wall_rates, g_prof):
        assert 0.3 * gp < w < 3 * gp
    assert np.all(p.v_err > 0) and np.all(np.isfinite(p.wall_rates_err))
    assert abs(p.P_measured / p.P - 1) < 0.3


def test_bad_input_names_the_runs(dem_runs, tmp_path, monkeypatch):
    from nonlocal_fem.calibration import calibrate as dc
    runs = load_runs(sorted(dem_runs.iterdir()))
    plane = [r for r in runs if r.kind == "plane-shear"]
    pois = [r for r in runs if r.kind == "poiseuille"]
    with pytest.raises(ValueError, match=r"plane-shear runs; got runs of another kind: \['pois \(poiseuille\)'\]"):
        dc.fit_local_laws(plane + pois)
    with pytest.raises(ValueError, match=r"at least 3 plane-shear runs, got 2: \['ps_a', 'ps_b'\]"):
        plane_shear_arrays(plane[:2])
    with pytest.raises(ValueError, match=r"Poiseuille runs; got runs of another kind: \['ps_a"):
        dc.velocity_profiles(plane[:1])
    other = dataclasses.replace(plane[2], grain={**plane[2].grain, "friction": 0.3})
    with pytest.raises(ValueError, match=r"different grain parameters.*'friction': 0.3.*\['ps_c'\]"):
        dc.calibrate_runs(plane[:2] + [other] + pois)
    with pytest.raises(ValueError, match=r"at least 1 Poiseuille run"):
        dc.calibrate_runs(plane)
    with pytest.raises(ValueError, match=r"run 'nothing'.*not a run directory"):
        load_run(tmp_path / "nothing")

    def no_convergence(*a, **k):
        raise ValueError("the fit of A did not converge: max evaluations")
    monkeypatch.setattr(dc, "fit_closure", no_convergence)
    with pytest.raises(ValueError, match=r"\(cluster closure, measured walls\) on runs \[.pois.\] did not converge"):
        dc.calibrate_runs(runs)


def test_cli_calibrate_and_validate_end_to_end(dem_runs, tmp_path):
    from nonlocal_fem.app.case import parse_case
    from nonlocal_fem.app.cli import main
    out = tmp_path / "params.toml"
    assert main(["calibrate", *map(str, sorted(dem_runs.iterdir())), "--out", str(out)]) == 0
    params = tomllib.loads(out.read_text())
    side = json.loads(out.with_suffix(".json").read_text())
    assert set(params) == {"material", "law", "closure"}
    assert params["law"]["mu0"] == side["linear_law"]["params"]["mu0"] > 0
    assert side["linear_law"]["errors"]["mu0"] > 0 and side["closure_A"]["errors"]["A"] > 0
    assert set(side["runs"]["poiseuille"]) == {"pois"} and side["run_metadata"]["ps_a"]["seed"] == 1
    case = parse_case({"mesh": {"kind": "interval", "H": 0.02, "n": 40}, **params,
                       "flow": {"kind": "poiseuille", "H": 0.02, "P": 1000.0, "g": 30.0, "rho": 2500.0},
                       "bc": [{"where": "bottom", "type": "shear_rate", "value": 50.0},
                              {"where": "top", "type": "shear_rate", "value": 50.0}]})
    assert case.model.law.mu0 == params["law"]["mu0"] and case.model.closure.A == params["closure"]["A"]
    # calibrate also writes a case per Poiseuille run: the calibration, its measured wall rates
    from nonlocal_fem.calibration.calibrate import cases_dir
    pois_case = cases_dir(out) / "pois.toml"
    data = tomllib.loads(pois_case.read_text())
    assert data["params"]["from"] == "../params.toml"
    rates = json.loads((dem_runs / "pois" / "calibration.json").read_text())["wall_rates"]
    assert [b["value"] for b in data["bc"]] == pytest.approx([max(r, 0.0) for r in rates], rel=1e-12)
    pc = parse_case(data, base=pois_case.parent)
    assert pc.model.closure.A == params["closure"]["A"] and pc.model.law.mu0 == params["law"]["mu0"]
    vdir = tmp_path / "val"
    assert main(["validate", "--out", str(vdir), "--data", str(dem_runs)]) == 0
    m = json.loads((vdir / "metrics.json").read_text())
    for k in ("mu0", "b", "linear_fit_range_I", "alpha", "alpha_err", "alpha_fit_range_I", "A_profile",
              "A", "cluster_variant", "widths", "heldout", "closures", "best_closure"):
        assert k in m
    assert m["cluster_variant"] == "vertex" and set(m["variants"]) == {"vertex", "edge"}
    w = m["widths"]["pois"]
    assert w["rms_nonlocal"] > 0 and w["rms_local"] > 0 and "rel_l2_velocity" in w["eq3_vs_eq4"]
    assert not w["heldout"] and w["walls"] == "measured"     # one width: nothing to hold out
    assert set(m["heldout"]) == {"measured", "zero_flux", "robin"}
    assert m["best_closure"] in ("constant", "profile", "cluster")
    for f in m["figures"]:
        assert (vdir / f).stat().st_size > 1000, f
    assert {"fig1b_cluster_size_vertex.png", "fig1b_cluster_size_edge.png", "fig3c_velocity.png",
            "heldout_rms.png"} <= set(m["figures"])
    assert main(["calibrate", str(dem_runs / "pois"), "--out", str(tmp_path / "x.toml")]) == 2


def test_dataset_pack_round_trip(dem_runs, tmp_path):
    from dem_reference.dataset import DATASET, TINY, pack
    with pytest.raises(ValueError, match="lacks completed runs of the 'full' table"):
        pack(dem_runs, tmp_path / "full", table="full")     # a bundle named after a table is that table
    bundle = pack(dem_runs, tmp_path / "bundle", n_snapshots=1)
    index = json.loads((bundle / "dataset.json").read_text())
    assert {r["name"] for r in index["runs"]} == set(SPECS) and "versions" in index
    assert len(list((bundle / "ps_a" / "snapshots").glob("*.npz"))) == 1
    a, b = load_run(dem_runs / "pois"), load_run(bundle / "pois")   # no snapshots needed
    assert np.array_equal(a.v, b.v) and a.H == b.H
    # the table of the dataset: what issue 4 asks for
    ps = [e.spec.flow for e in DATASET if e.spec.flow.kind == "plane-shear"]
    po = [e.spec for e in DATASET if e.spec.flow.kind == "poiseuille"]
    Is = sorted({f.inertial_number for f in ps})
    assert len(Is) >= 7 and Is[0] <= 0.0025 and Is[-1] >= 0.3 and all(f.lees_edwards for f in ps)
    low = [f.n_grains for f in ps if f.inertial_number == Is[0]]
    assert max(low) >= 10000 and len(set(low)) >= 2
    assert len({round(np.sqrt(s.flow.n_grains)) for s in po}) >= 3
    assert len({e.spec.seed for e in DATASET}) == len(DATASET) and len(TINY) == 5


def test_dataset_runner_progress_lines_are_throttled_and_estimate_the_time_left(monkeypatch):
    import dem_reference.dataset as ds
    clock = iter([0.0, 0.0, 10.0, 30.0, 70.0, 75.0, 140.0])
    monkeypatch.setattr(ds.time, "perf_counter", lambda: next(clock))
    lines = []
    cb = ds._every(60.0, "run", lines.append)     # reads the clock once at creation
    for strain in (0.0, 0.5, 1.0, 2.0, 2.1, 3.0):  # at t = 0, 10, 30, 70, 75, 140 s
        cb({"strain": strain, "target": 10.0, "grain_steps_per_s": 1e6})
    assert len(lines) == 3, lines                  # at t = 0, 70 and 140 s only
    # at t = 70 s: 2 strain in 70 s, 8 left -> 280 s ~ 5 min
    assert lines[1].startswith("run: strain 2.00/10.00") and "~5 min left" in lines[1], lines


def _tree(d):
    return {p: p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _copy(src, dst, **meta_change):
    import shutil
    shutil.copytree(src, dst)
    if meta_change:
        m = json.loads((dst / "metadata.json").read_text())
        for k, v in meta_change.items():
            if k == "lees_edwards":
                m["parameters"]["flow"]["lees_edwards"] = v
            else:
                m[k] = v
        (dst / "metadata.json").write_text(json.dumps(m))
    return dst


def test_calibrate_reads_the_runs_without_writing_into_them(dem_runs, tmp_path):
    """Runs without summary.json and calibration.json: computed in memory, the same
    numbers as from the files, and the run directories are left byte for byte."""
    from nonlocal_fem.app.cli import main
    bare = []
    for name in SPECS:
        d = _copy(dem_runs / name, tmp_path / "runs" / name)
        for f in ("summary.json", "calibration.json"):
            (d / f).unlink()
        bare.append(d)
    before = _tree(tmp_path / "runs")
    runs = load_runs(bare)
    assert _tree(tmp_path / "runs") == before
    ref = {r.name: r for r in load_runs(sorted(dem_runs.iterdir()))}
    for r in runs:
        if r.kind == "plane-shear":
            assert (r.mu, r.I, r.cluster) == (ref[r.name].mu, ref[r.name].I, ref[r.name].cluster)
        else:
            assert np.array_equal(r.v, ref[r.name].v) and r.wall_rates.tolist() == ref[r.name].wall_rates.tolist()
        assert r.steady == ref[r.name].steady
    out = tmp_path / "out" / "params.toml"
    out.parent.mkdir()
    assert main(["calibrate", *map(str, bare), "--out", str(out)]) == 0
    assert _tree(tmp_path / "runs") == before and out.is_file()


def test_duplicated_mixed_and_unfinished_run_sets_are_refused(dem_runs, tmp_path, capsys):
    from nonlocal_fem.calibration import calibrate as dc
    from nonlocal_fem.app.cli import main
    good = [dem_runs / n for n in SPECS]
    twin = _copy(dem_runs / "ps_a", tmp_path / "ps_a_again")
    with pytest.raises(ValueError, match=r"same run given under different names .*'ps_a' .* and 'ps_a_again'"):
        load_runs(good + [twin])
    assert main(["calibrate", *map(str, good + [twin]), "--out", str(tmp_path / "p.toml")]) == 2
    assert "ps_a_again" in capsys.readouterr().err and not (tmp_path / "p.toml").exists()
    walled = _copy(dem_runs / "ps_c", tmp_path / "ps_walls", lees_edwards=False, seed=99)
    with pytest.raises(ValueError, match=r"plane-shear runs with walls \['ps_walls'\] among Lees-Edwards runs "
                                         r"\['ps_a', 'ps_b', 'ps_c'\]"):
        load_runs(good + [walled])
    runs = load_runs(good)
    w = dataclasses.replace(runs[2], name="w", lees_edwards=False)
    with pytest.raises(ValueError, match=r"plane-shear runs with walls \['w'\] among Lees-Edwards"):
        dc.calibrate_runs(runs + [w])
    for status in ("interrupted", "running"):
        part = _copy(dem_runs / "ps_b", tmp_path / f"ps_b_{status}", status=status, seed=50)
        with pytest.raises(ValueError, match=rf"runs not completed .*: ps_b_{status} \(status '{status}'\)$"):
            load_runs([dem_runs / "ps_a", part, dem_runs / "ps_c", dem_runs / "pois"])
