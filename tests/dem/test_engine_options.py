"""Engine options (``RunSpec.engine_options``, ``--engine-option KEY=VALUE``): parsing,
validation, round trip through the metadata, resume checks, and a tiny LAMMPS run that
shows a non-default option reaches LAMMPS.

Only the last tests need LAMMPS (skipped without it): four runs of 150 grains, 0.3 strain,
about a second in all.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from dem_reference import runs
from dem_reference.cli import build_parser, main, spec_from_args
from dem_reference.engines import (check_engine_options, create_engine,
                                   parse_engine_options, restore_engine)
from dem_reference.engines.lammps_engine import LammpsOptions
from dem_reference.flows import build_system
from dem_reference.params import Numerics, PlaneShearSpec, RunSpec, spec_from_dict, units_of

try:
    from dem_reference.engines.lammps_engine import load_lammps
    load_lammps()
    HAVE_LAMMPS = True
except ImportError:
    HAVE_LAMMPS = False

needs_lammps = pytest.mark.skipif(not HAVE_LAMMPS, reason="lammps is not installed (pip install lammps)")

KEYS = [f.name for f in dataclasses.fields(LammpsOptions)]


def tiny(engine="lammps", **opts) -> RunSpec:
    flow = PlaneShearSpec(n_grains=150, inertial_number=0.1, strain=0.3, lees_edwards=True)
    return RunSpec(flow=flow, numerics=Numerics(snapshot_strain=0.1, checkpoint_strain=0.1), seed=1,
                   engine=engine, engine_options=opts)


# ----------------------------------------------------------------------------- parsing
def test_cli_engine_options_reach_the_spec():
    a = build_parser().parse_args(["run", "plane-shear", "--engine", "lammps", "--out", "x",
                                   "--engine-option", "kappa=1e-4", "--engine-option", "barostat_steps=10"])
    spec = spec_from_args(a)
    assert spec.engine_options == {"barostat_steps": 10, "kappa": 1e-4}
    assert type(spec.engine_options["barostat_steps"]) is int and type(spec.engine_options["kappa"]) is float
    eff = spec.effective_engine_options()
    assert eff == dataclasses.asdict(LammpsOptions(kappa=1e-4, barostat_steps=10))
    # none given: no options, every value from LammpsOptions (the one source of defaults)
    spec = spec_from_args(build_parser().parse_args(["run", "plane-shear", "--engine", "lammps", "--out", "x"]))
    assert spec.engine_options == {} and spec.effective_engine_options() == dataclasses.asdict(LammpsOptions())


def test_help_lists_every_allowed_key(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--engine-option KEY=VALUE" in text
    for f in dataclasses.fields(LammpsOptions):
        assert f"{f.name} (default {f.default!r}" in text, f.name


@pytest.mark.parametrize("args, message", [
    (["--engine", "lammps", "--engine-option", "kapa=1e-3"],
     r"unknown lammps engine option 'kapa' \(did you mean 'kappa'\?\); allowed: kappa \(float, default 0.001"),
    (["--engine", "lammps", "--engine-option", "kappa"], r"must be KEY=VALUE, got 'kappa'"),
    (["--engine", "lammps", "--engine-option", "kappa="], r"must be KEY=VALUE, got 'kappa='"),
    (["--engine", "lammps", "--engine-option", "kappa=soft"], r"option kappa must be a number, got 'soft'"),
    (["--engine", "lammps", "--engine-option", "barostat_steps=2.5"],
     r"option barostat_steps must be an integer, got '2.5'"),
    (["--engine", "lammps", "--engine-option", "kappa=0.5"],
     r"out of range: LammpsOptions.kappa must be in \(0.0, 0.1\] \[-\], got 0.5"),
    (["--engine", "lammps", "--engine-option", "barostat_steps=0"], r"barostat_steps must be an integer >= 1, got 0"),
    (["--engine", "lammps", "--engine-option", "kappa=1e-3", "--engine-option", "kappa=2e-3"],
     r"engine option 'kappa' given twice"),
    (["--engine-option", "kappa=1e-3"], r"the pymunk engine has no engine options .*engines with options: lammps"),
    (["--engine", "pymunk", "--engine-option", "dt_tc=0.01"], r"the pymunk engine has no engine options"),
])
def test_cli_bad_engine_options_fail_before_any_work(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    assert main(["run", "plane-shear", "--out", str(out), "--no-progress", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dem-reference: error: --engine-option: ")
    assert __import__("re").search(message, err), err
    assert not out.exists()                               # nothing was started


@pytest.mark.parametrize("engine, opts, exc, message", [
    ("lammps", {"kapa": 1e-3}, ValueError, r"RunSpec.engine_options: unknown lammps engine option 'kapa'.*allowed: "
     + r".*".join(KEYS)),
    ("lammps", {"kappa": "1e-3"}, TypeError, r"option kappa must be a number, got '1e-3' \(str\)"),
    ("lammps", {"kappa": True}, TypeError, r"option kappa must be a number, got True \(bool\)"),
    ("lammps", {"barostat_steps": 20.0}, TypeError, r"barostat_steps must be an integer, got 20.0 \(float\)"),
    ("lammps", {"dt_tc": 0.5}, ValueError, r"LammpsOptions.dt_tc must be in \(0.0, 0.2\]"),
    ("lammps", {"kappa": float("nan")}, ValueError, r"LammpsOptions.kappa must be in"),
    ("lammps", {1: 2.0}, TypeError, r"option names must be strings"),
    ("lammps", [("kappa", 1e-3)], TypeError, r"must be a mapping of option name -> value, got list"),
    ("pymunk", {"kappa": 1e-3}, ValueError, r"the pymunk engine has no engine options"),
])
def test_runspec_rejects_bad_engine_options(engine, opts, exc, message):
    with pytest.raises(exc, match=message):
        RunSpec(engine=engine, engine_options=opts)


def test_engine_options_are_normalised_and_keep_the_spec_hashable():
    mine = {"top_margin": 1, "barostat_steps": np.int64(5)}
    spec = RunSpec(engine="lammps", engine_options=mine)
    assert spec.engine_options == {"barostat_steps": 5, "top_margin": 1.0}
    assert list(spec.engine_options) == ["barostat_steps", "top_margin"]          # sorted
    assert type(spec.engine_options["top_margin"]) is float and type(spec.engine_options["barostat_steps"]) is int
    mine["top_margin"] = 2.0                              # the spec holds its own copy
    assert spec.engine_options["top_margin"] == 1.0
    assert hash(spec) == hash(RunSpec(engine="lammps", engine_options={"top_margin": 1.0, "barostat_steps": 5}))
    assert spec != RunSpec(engine="lammps")
    # replace() revalidates: lammps options carried over to pymunk are refused
    with pytest.raises(ValueError, match="pymunk engine has no engine options"):
        dataclasses.replace(spec, engine="pymunk")
    assert check_engine_options("pymunk", None) == {} and check_engine_options("pymunk", {}) == {}
    assert parse_engine_options("lammps", ["dt_tc = 0.01"]) == {"dt_tc": 0.01}
    with pytest.raises(ValueError, match="pymunk engine has no engine options"):
        create_engine("pymunk", None, Numerics(), {"kappa": 1e-3})
    with pytest.raises(ValueError, match="pymunk engine has no engine options"):
        restore_engine("pymunk", {}, Numerics(), {"kappa": 1e-3})


# ----------------------------------------------------------------------------- metadata
# What RunSpec.to_dict() gave before engine_options existed (the background runs' metadata).
OLD_STYLE = {
    "flow": {"kind": "plane-shear", "n_grains": 150, "inertial_number": 0.1, "pressure": 1000.0, "strain": 0.3,
             "lees_edwards": True, "aspect_ratio": 1.0, "wall_diameter_ratio": 1.0,
             "grain": {"diameter": 0.001, "density": 2500.0, "friction": 0.5, "restitution": 0.5,
                       "polydispersity": 0.2}},
    "numerics": {"dt_t0": 0.01, "iterations": 20, "slop_d": 0.001, "overlap_correction": 0.1,
                 "initial_solid_fraction": 0.55, "sample_steps": 10, "snapshot_strain": 0.1,
                 "checkpoint_strain": 0.1, "barostat_strain": 0.5, "wall_mass_ratio": 1.0,
                 "wall_damping_t0": 10.0},
    "seed": 1, "engine": "pymunk"}


@pytest.mark.parametrize("engine", ["pymunk", "lammps"])
def test_old_style_metadata_without_engine_options_loads_and_compares_equal(engine):
    old = json.loads(json.dumps({**OLD_STYLE, "engine": engine}))
    spec = spec_from_dict(old)
    assert spec == tiny(engine) and spec.engine_options == {}
    assert spec.to_dict() == old                          # what a resume compares
    assert "engine_options" not in RunSpec().to_dict()
    assert not any(k.startswith("engine_options") for k in units_of(tiny("pymunk")))


def _fake_run(tmp_path, spec, name, checkpoint_options=None):
    """A run directory (metadata as runs.run writes it, a checkpoint holding only the saved
    engine options), enough for the checks a resume does before it touches an engine."""
    out = tmp_path / name
    out.mkdir()
    meta = runs._metadata(spec, build_system(spec), {"engine": spec.engine}, "interrupted", {})
    runs.atomic_write_json(out / runs.METADATA, meta)
    opts = {} if checkpoint_options is None else dataclasses.asdict(checkpoint_options)
    runs.atomic_savez(out / runs.CHECKPOINT, **{"opt_" + k: np.asarray(v) for k, v in opts.items()})
    return out


def test_engine_options_round_trip_through_the_metadata(tmp_path):
    spec = tiny(kappa=4e-3, barostat_steps=10)
    out = _fake_run(tmp_path, spec, "r", LammpsOptions(kappa=4e-3, barostat_steps=10))
    meta = runs.load_metadata(out)                        # through JSON
    assert meta["parameters"]["engine_options"] == {"barostat_steps": 10, "kappa": 4e-3}
    assert runs.load_spec(out) == spec
    assert meta["engine_options"] == dataclasses.asdict(LammpsOptions(kappa=4e-3, barostat_steps=10))
    units = meta["units"]
    assert {k: units["engine_options." + k] for k in KEYS} == {f.name: f.metadata["unit"]
                                                              for f in dataclasses.fields(LammpsOptions)}
    assert units["engine_options.dt_tc"] == "t_c" and units["engine_options.skin_d"] == "d"
    # pymunk: the metadata is as before (no options, no option units, derived dt = System.dt)
    p = runs.load_metadata(_fake_run(tmp_path, tiny("pymunk"), "p"))
    assert "engine_options" not in p and "engine_options" not in p["parameters"]
    assert not any(k.startswith("engine_options") for k in p["units"])
    assert p["derived"]["dt"] == build_system(tiny("pymunk")).dt


def test_resume_with_other_engine_options_is_refused(tmp_path):
    run_opts = LammpsOptions(kappa=4e-3)
    out = _fake_run(tmp_path, tiny(kappa=4e-3), "r", run_opts)
    with pytest.raises(runs.RunError, match=r"engine_options.kappa: run's metadata has 0.004, asked 0.001"):
        runs.run(tiny(), out, resume=True)
    with pytest.raises(runs.RunError, match=r"engine_options.dt_tc: run's metadata has 0.02, asked 0.01"):
        runs.run(tiny(kappa=4e-3, dt_tc=0.01), out, resume=True)
    assert runs._prepare(tiny(kappa=4e-3), out, resume=True)["status"] == "interrupted"   # same: accepted
    # values count, not spelling: an option given at its default equals one left out
    out = _fake_run(tmp_path, tiny(), "d", LammpsOptions())
    assert runs._prepare(tiny(dt_tc=0.02, kappa=1e-3), out, resume=True)
    # a checkpoint saved with other options than the metadata records is refused too
    out = _fake_run(tmp_path, tiny(), "c", LammpsOptions(skin_d=0.3))
    with pytest.raises(runs.RunError, match=r"engine_options.skin_d: run's checkpoint has 0.3, asked 0.2"):
        runs.run(tiny(), out, resume=True)


def test_resume_of_a_run_made_before_engine_options(tmp_path):
    # metadata without parameters.engine_options nor the engine_options record
    for engine, saved in (("pymunk", None), ("lammps", LammpsOptions())):
        out = _fake_run(tmp_path, tiny(engine), engine, saved)
        meta = runs.load_metadata(out)
        meta.pop("engine_options", None)
        meta["parameters"] = {**OLD_STYLE, "engine": engine}
        runs.atomic_write_json(out / runs.METADATA, meta)
        assert runs._prepare(tiny(engine), out, resume=True)
    assert runs._prepare(tiny("lammps", kappa=1e-3), out, resume=True)
    with pytest.raises(runs.RunError, match=r"engine_options.kappa: run's metadata has 0.001, asked 0.002"):
        runs._prepare(tiny("lammps", kappa=2e-3), out, resume=True)


# ----------------------------------------------------------------------------- LAMMPS
@pytest.fixture(scope="module")
def lammps_runs(tmp_path_factory):
    """The tiny run with the default kappa (Python API) and with kappa = 4e-3 (CLI)."""
    base = tmp_path_factory.mktemp("engine_options")
    default = runs.run(tiny(), base / "default")
    stiff = base / "soft"
    flow = tiny().flow
    assert main(["run", "plane-shear", "--lees-edwards", "--grains", str(flow.n_grains), "--inertial-number",
                 str(flow.inertial_number), "--strain", str(flow.strain), "--seed", "1", "--snapshot-strain",
                 "0.1", "--checkpoint-strain", "0.1", "--engine", "lammps", "--engine-option", "kappa=4e-3",
                 "--out", str(stiff), "--no-progress"]) == 0
    return base, default, stiff


def _mean_overlap(run_dir) -> float:
    snap, _ = runs.load_snapshot(runs.snapshot_paths(run_dir)[-1])
    a, b = snap.contact_pairs.T
    return float(np.mean(snap.radii[a] + snap.radii[b] - np.hypot(*snap.contact_branches.T)))


@needs_lammps
def test_a_non_default_kappa_reaches_lammps(lammps_runs):
    _, default, soft = lammps_runs
    m0, m1 = runs.load_metadata(default), runs.load_metadata(soft)
    assert m1["parameters"]["engine_options"] == {"kappa": 4e-3} and "engine_options" not in m0["parameters"]
    assert m0["engine_options"]["kappa"] == 1e-3 and m1["engine_options"]["kappa"] == 4e-3
    assert runs.load_spec(soft) == tiny(kappa=4e-3)
    # dt = dt_tc t_c, t_c ~ sqrt(m / k_n) ~ sqrt(kappa): four times kappa, twice the step
    assert m1["derived"]["dt"] / m0["derived"]["dt"] == pytest.approx(2.0, rel=1e-12)
    assert m0["derived"]["dt"] < 0.2 * m0["derived"]["t0"] * tiny().numerics.dt_t0   # not pymunk's System.dt
    # ... and it is the step LAMMPS integrates with, in the engine restored from the checkpoint
    spec = runs.load_spec(soft)
    with np.load(soft / runs.CHECKPOINT) as z:
        state = {k: z[k] for k in z.files if k != "runner" and not k.startswith("ts_")}
    eng = restore_engine("lammps", state, spec.numerics, spec.engine_options)
    try:
        assert eng.options == LammpsOptions(kappa=4e-3)
        assert eng._lmp.extract_global("dt") * spec.flow.t0 == pytest.approx(m1["derived"]["dt"], rel=1e-12)
        with pytest.raises(ValueError, match=r"other options: kappa: saved 0.004, asked 0.001"):
            restore_engine("lammps", state, spec.numerics, {})
    finally:
        eng.close()
    # the mean overlap grows with kappa: between sqrt(4) (collisions of the loose start,
    # overlap ~ v sqrt(m / k_n)) and 4 (enduring contacts under pressure, overlap ~ kappa d)
    ratio = _mean_overlap(soft) / _mean_overlap(default)
    assert 2.0 < ratio < 5.0, ratio


@needs_lammps
def test_lammps_resume_keeps_the_options(lammps_runs):
    base, _, soft = lammps_runs
    spec = tiny(kappa=4e-3)
    part = runs.run(spec, base / "part", stop_after_checkpoints=1)
    assert runs.load_metadata(part)["status"] == "interrupted"
    with pytest.raises(runs.RunError, match=r"engine_options.kappa: run's metadata has 0.004, asked 0.001"):
        runs.run(tiny(), part, resume=True)
    assert main(["run", "plane-shear", "--lees-edwards", "--grains", "150", "--inertial-number", "0.1",
                 "--strain", "0.3", "--seed", "1", "--snapshot-strain", "0.1", "--checkpoint-strain", "0.1",
                 "--engine", "lammps", "--out", str(part), "--resume", "--no-progress"]) == 2   # options left out
    runs.run(spec, part, resume=True)
    assert runs.load_metadata(part)["status"] == "completed"
    ts_full, ts_part = runs.load_timeseries(soft), runs.load_timeseries(part)
    assert sorted(ts_full) == sorted(ts_part)
    for k in ts_full:                                     # the resumed run went on with kappa = 4e-3
        assert np.array_equal(ts_full[k], ts_part[k]), k
    assert math.isclose(_mean_overlap(part), _mean_overlap(soft), rel_tol=0, abs_tol=0)
