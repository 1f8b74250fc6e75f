"""Run directories: metadata, atomic files, resume = uninterrupted, bad input."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dem_reference import runs
from dem_reference.params import Numerics, PlaneShearSpec, PoiseuilleSpec, RunSpec, spec_from_dict


def small_spec(lees_edwards=False, **kw) -> RunSpec:
    flow = PlaneShearSpec(n_grains=150, inertial_number=0.1, strain=0.6, lees_edwards=lees_edwards, **kw)
    return RunSpec(flow=flow, numerics=Numerics(snapshot_strain=0.1, checkpoint_strain=0.2), seed=5)


def _files(d):
    out = {}
    for p in sorted(d.rglob("*")):
        if p.is_file() and p.suffix == ".npz":
            with np.load(p) as z:
                out[str(p.relative_to(d))] = {k: z[k] for k in z.files}
    return out


def _assert_same(a, b):
    assert sorted(a) == sorted(b)
    for f in a:
        assert sorted(a[f]) == sorted(b[f]), f
        for k in a[f]:
            assert np.array_equal(a[f][k], b[f][k]), (f, k)


@pytest.mark.parametrize("lees_edwards", [False, True])
def test_resumed_run_equals_uninterrupted_run(tmp_path, lees_edwards):
    spec = small_spec(lees_edwards)
    full = runs.run(spec, tmp_path / "full")
    part = runs.run(spec, tmp_path / "part", stop_after_checkpoints=2)
    assert runs.load_metadata(part)["status"] == "interrupted"
    n_before = len(runs.snapshot_paths(part))
    assert n_before < len(runs.snapshot_paths(full))
    runs.run(spec, part, resume=True)
    assert runs.load_metadata(part)["status"] == "completed"
    _assert_same(_files(full), _files(part))          # bit for bit


@pytest.mark.parametrize("lees_edwards", [False, True])
def test_extended_run_equals_the_longer_run(tmp_path, lees_edwards):
    """A completed run resumed with a larger strain continues from its last checkpoint:
    the same files, bit for bit, as a run made to that strain at once (the short run ends
    on a checkpoint of the long one's schedule); the extension is recorded. A shorter
    strain is refused."""
    spec = small_spec(lees_edwards)
    longer = dataclasses.replace(spec, flow=dataclasses.replace(spec.flow, strain=1.0))
    full = runs.run(longer, tmp_path / "full")
    part = runs.run(spec, tmp_path / "part")
    runs.run(longer, part, resume=True)
    meta = runs.load_metadata(part)
    assert meta["status"] == "completed" and runs.load_spec(part) == longer
    assert [(e["from_strain"], e["to_strain"]) for e in meta["extensions"]] == [(0.6, 1.0)]
    _assert_same(_files(full), _files(part))
    shorter = dataclasses.replace(spec, flow=dataclasses.replace(spec.flow, strain=0.4))
    with pytest.raises(runs.RunError, match="only a longer --strain than the run's 1.0"):
        runs.run(shorter, part, resume=True)


def test_metadata_and_files(tmp_path):
    spec = small_spec()
    out = runs.run(spec, tmp_path / "r")
    meta = runs.load_metadata(out)
    assert meta["schema_version"] == runs.SCHEMA_VERSION
    assert meta["seed"] == 5 and meta["engine"]["engine"] == "pymunk" and meta["engine"]["pymunk"]
    assert meta["units"]["flow.pressure"] == "N/m" and meta["units"]["flow.grain.diameter"] == "m"
    assert spec_from_dict(meta["parameters"]) == spec
    assert runs.load_spec(out) == spec
    ts = runs.load_timeseries(out)
    assert ts["strain"][-1] >= spec.flow.strain and np.all(np.diff(ts["time"]) > 0)
    snaps = runs.snapshot_paths(out)
    assert len(snaps) >= 6
    snap, strain = runs.load_snapshot(snaps[-1])
    assert snap.n_grains > spec.flow.n_grains          # walls included
    assert not list(out.rglob(".tmp-*"))               # no temporary file left


def test_output_directory_holding_another_run_is_refused(tmp_path):
    spec = small_spec()
    out = runs.run(spec, tmp_path / "r")
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    other = dataclasses.replace(spec, seed=6)
    with pytest.raises(runs.RunError, match="already holds a run"):
        runs.run(other, out)
    with pytest.raises(runs.RunError, match=r"other parameters: seed: run has 5, asked 6"):
        runs.run(other, out, resume=True)
    faster = dataclasses.replace(spec, flow=dataclasses.replace(spec.flow, inertial_number=0.2))
    with pytest.raises(runs.RunError, match="flow.inertial_number: run has 0.1, asked 0.2"):
        runs.run(faster, out, resume=True)
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before                             # nothing overwritten


def test_other_schema_and_non_run_directories_are_refused(tmp_path):
    spec = small_spec()
    out = runs.run(spec, tmp_path / "r")
    meta = runs.load_metadata(out)
    meta["schema_version"] = 999
    (out / runs.METADATA).write_text(json.dumps(meta))
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(runs.RunError, match="schema version 999"):
        runs.run(spec, out, resume=True)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("mine")
    with pytest.raises(runs.RunError, match="not empty and holds no run"):
        runs.run(spec, junk)
    assert (junk / "notes.txt").read_text() == "mine" and len(list(junk.iterdir())) == 1
    with pytest.raises(runs.RunError, match="nothing to resume"):
        runs.run(spec, tmp_path / "new", resume=True)


@pytest.mark.parametrize("make, match", [
    (lambda: PlaneShearSpec(n_grains=1), r"n_grains must be an integer >= 2, got 1"),
    (lambda: PlaneShearSpec(n_grains=2.5), r"n_grains must be an integer >= 2, got 2.5"),
    (lambda: PlaneShearSpec(inertial_number=-0.1), r"inertial_number must be a finite number > 0 \[-\], got -0.1"),
    (lambda: PlaneShearSpec(pressure=-5.0), r"pressure must be a finite number > 0 \[N/m\], got -5.0"),
    (lambda: PoiseuilleSpec(body_force=-1.0), r"body_force must be a finite number > 0 \[m/s\^2\], got -1.0"),
    (lambda: PoiseuilleSpec(pressure=0.0), r"pressure must be a finite number > 0 \[N/m\], got 0.0"),
    (lambda: PlaneShearSpec(n_grains=20), r"box too small for the walls.*n_grains=20.*lx=0.00446"),
    (lambda: PoiseuilleSpec(n_grains=60), r"box too small for the walls"),
    (lambda: PlaneShearSpec(n_grains=200, aspect_ratio=15.0), r"box too small"),
    (lambda: PlaneShearSpec(strain=0.0), r"strain must be a finite number > 0"),
    (lambda: Numerics(dt_t0=0.5), r"dt_t0 must be in \(0.0, 0.1\]"),
    (lambda: RunSpec(seed=-1), r"seed must be an integer >= 0, got -1"),
])
def test_bad_input_names_the_value(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_lees_edwards_box_without_walls_accepts_fewer_grains():
    # no walls: only the periodic images limit the size
    PlaneShearSpec(n_grains=60, lees_edwards=True)
    with pytest.raises(ValueError, match="box too small for the periodic images"):
        PlaneShearSpec(n_grains=10, lees_edwards=True)


def test_only_rank_zero_writes(tmp_path, monkeypatch):
    """Under MPI every rank runs the same loop (the engine's collective calls) and only
    rank 0 writes: a rank other than 0 leaves no file, even resuming."""
    spec = small_spec()
    monkeypatch.setattr(runs, "_rank", lambda engine: 1)
    runs.run(spec, tmp_path / "other")
    assert not (tmp_path / "other").exists()
    monkeypatch.undo()
    part = runs.run(spec, tmp_path / "part", stop_after_checkpoints=1)
    before = {p: p.read_bytes() for p in part.rglob("*") if p.is_file()}
    monkeypatch.setattr(runs, "_rank", lambda engine: 1)
    runs.run(spec, part, resume=True)
    assert {p: p.read_bytes() for p in part.rglob("*") if p.is_file()} == before
