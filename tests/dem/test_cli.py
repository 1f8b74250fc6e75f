"""The ``dem-reference`` CLI: run, resume, analyze, errors; cluster size against I."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dem_reference import runs
from dem_reference.cli import build_parser, main, spec_from_args
from dem_reference.clusters import cluster_stats, snapshot_clusters
from dem_reference.engines import create_engine
from dem_reference.flows import build_system
from dem_reference.params import Numerics, PlaneShearSpec, PoiseuilleSpec, RunSpec


def test_cli_defaults_come_from_the_dataclasses():
    a = build_parser().parse_args(["run", "plane-shear", "--out", "x"])
    spec = spec_from_args(a)
    assert spec == RunSpec()                      # nothing given: every default from params
    a = build_parser().parse_args(["run", "poiseuille", "--grains", "300", "--body-force", "12",
                                   "--strain", "2", "--seed", "4", "--out", "x", "--dt-t0", "0.02"])
    spec = spec_from_args(a)
    assert spec.flow == PoiseuilleSpec(n_grains=300, body_force=12.0, strain=2.0)
    assert spec.numerics == Numerics(dt_t0=0.02) and spec.seed == 4


def test_cli_run_resume_analyze(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", "plane-shear", "--grains", "200", "--inertial-number", "0.1", "--strain", "0.8",
            "--seed", "2", "--out", str(out), "--snapshot-strain", "0.1", "--no-progress"]
    assert main(args) == 0
    assert runs.load_metadata(out)["status"] == "completed"
    assert main(args + ["--resume"]) == 0                          # completed: nothing to do
    assert main(["analyze", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out.split("run written to")[-1].split("\n", 1)[1])
    assert 0.1 < s["mu"]["mean"] < 0.6 and s["inertial_number"]["mean"] > 0
    assert s["cluster_n_weighted_mean"]["mean"] >= s["cluster_n_number_mean"]["mean"]
    assert (out / "profiles.png").stat().st_size > 10_000 and (out / "snapshot.png").stat().st_size > 10_000
    assert (out / "summary.json").is_file()
    assert main(["analyze", str(out)]) == 0
    text = capsys.readouterr().out
    assert "mu" in text and "clusters" in text and "+-" in text


def test_cli_lees_edwards_and_poiseuille(tmp_path, capsys):
    le = tmp_path / "le"
    assert main(["run", "plane-shear", "--lees-edwards", "--grains", "150", "--inertial-number", "0.1",
                 "--strain", "0.5", "--out", str(le), "--no-progress"]) == 0
    snap, _ = runs.load_snapshot(runs.snapshot_paths(le)[-1])
    assert snap.box.periodic_y and snap.box.shear_rate > 0
    po = tmp_path / "po"
    assert main(["run", "poiseuille", "--grains", "200", "--body-force", "30", "--strain", "0.05",
                 "--out", str(po), "--no-progress"]) == 0
    assert runs.load_timeseries(po)["vx_mean"][-1] > 0


@pytest.mark.parametrize("argv, match", [
    (["run", "plane-shear", "--grains", "1", "--out", "{tmp}/a"], "n_grains must be an integer >= 2, got 1"),
    (["run", "plane-shear", "--inertial-number", "-0.2", "--out", "{tmp}/a"], "inertial_number must be .* got -0.2"),
    (["run", "poiseuille", "--body-force", "-3", "--out", "{tmp}/a"], "body_force must be .* got -3.0"),
    (["run", "plane-shear", "--pressure", "-1", "--out", "{tmp}/a"], "pressure must be .* got -1.0"),
    (["run", "plane-shear", "--grains", "20", "--out", "{tmp}/a"], "box too small"),
    (["run", "poiseuille", "--inertial-number", "0.1", "--out", "{tmp}/a"], "plane-shear options"),
    (["run", "plane-shear", "--out", "{tmp}/a", "--resume"], "nothing to resume"),
    (["analyze", "{tmp}"], "not a run directory"),
])
def test_cli_errors_name_the_value(tmp_path, capsys, argv, match):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "dem-reference: error:" in err
    import re
    assert re.search(match, err), err
    assert not (tmp_path / "a").exists()


def _cluster_size(I, strain, n=300, seed=1):
    spec = RunSpec(flow=PlaneShearSpec(n_grains=n, inertial_number=I, lees_edwards=True), seed=seed)
    e = create_engine("pymunk", build_system(spec), spec.numerics)
    steps = int(strain / spec.flow.shear_rate / (spec.numerics.dt_t0 * spec.flow.t0))
    e.step(steps // 2)
    nw = []
    for _ in range(12):
        e.step(steps // 24)
        nw.append(cluster_stats(snapshot_clusters(e.snapshot())).n_weighted)
    return float(np.mean(nw))


def test_mean_cluster_size_falls_as_I_rises():
    """Grain-weighted cluster size at I = 0.01 against I = 0.2, pooled over two seeds (300
    grains fluctuate: single-seed ratios 1.6-2.7 measured); I-independent clusters give ~1."""
    small_I = sum(_cluster_size(0.01, 3.0, seed=s) for s in (1, 2))
    large_I = sum(_cluster_size(0.2, 3.0, seed=s) for s in (1, 2))
    assert small_I > 1.4 * large_I, (small_I, large_I)


@pytest.mark.slow
def test_cluster_size_decreases_monotonically_over_a_decade_of_I():
    sizes = [_cluster_size(I, 5.0, n=1000) for I in (0.005, 0.02, 0.08)]
    assert sizes[0] > sizes[1] > sizes[2], sizes
    # roughly d / sqrt(I) for the grain-weighted n ~ ell^2 / d^2 ~ 1 / I: slope in [-1.5, -0.3]
    slope = np.polyfit(np.log([0.005, 0.02, 0.08]), np.log(sizes), 1)[0]
    assert -1.5 < slope < -0.3, slope


@pytest.mark.slow
def test_mu_with_walls_at_measured_I():
    """Walls: central mu at the measured central I agrees with homogeneous Lees-Edwards
    shear run at that I (the first layer slips, so the imposed I is not the one measured)."""
    from dem_reference.analyze import analyze
    import tempfile
    with tempfile.TemporaryDirectory() as t:
        spec = RunSpec(flow=PlaneShearSpec(n_grains=500, inertial_number=0.08, strain=8.0),
                       numerics=Numerics(snapshot_strain=0.2), seed=1)
        runs.run(spec, t + "/w")
        w = analyze(t + "/w", plots=False)
        I = w["inertial_number"]["mean"]
        le = RunSpec(flow=PlaneShearSpec(n_grains=500, inertial_number=I, strain=8.0, lees_edwards=True),
                     numerics=Numerics(snapshot_strain=0.2), seed=1)
        runs.run(le, t + "/le")
        h = analyze(t + "/le", plots=False)
    sigma = np.hypot(w["mu"]["stderr"], h["mu"]["stderr"])
    assert abs(w["mu"]["mean"] - h["mu"]["mean"]) < 3 * sigma + 0.01, (w["mu"], h["mu"], I)
