"""``analyze`` on broken and unfinished run directories, and where it writes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from dem_reference import runs
from dem_reference.analyze import analyze
from dem_reference.cli import main
from dem_reference.params import Numerics, PlaneShearSpec, RunSpec

SPEC = RunSpec(flow=PlaneShearSpec(n_grains=150, inertial_number=0.1, strain=0.5),
               numerics=Numerics(snapshot_strain=0.1, checkpoint_strain=0.2), seed=7)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    return runs.run(SPEC, tmp_path_factory.mktemp("good") / "run")


def _meta(d, **change):
    m = json.loads((d / runs.METADATA).read_text())
    m.update(change)
    (d / runs.METADATA).write_text(json.dumps(m))


def _snap(d, i):
    return d / runs.SNAPDIR / f"snap_{i:05d}.npz"


def _truncate(p, n=400):
    p.write_bytes(p.read_bytes()[:-n])


def _drop_key(p, key):
    with np.load(p) as z:
        a = {k: z[k] for k in z.files if k != key}
    np.savez(p, **a)


def _bad_params(d):
    m = json.loads((d / runs.METADATA).read_text())
    m["parameters"]["flow"]["n_grains"] = -3
    (d / runs.METADATA).write_text(json.dumps(m))


def _no_params(d):
    m = json.loads((d / runs.METADATA).read_text())
    del m["parameters"]
    (d / runs.METADATA).write_text(json.dumps(m))


def _only_one_snapshot(d):
    for p in runs.snapshot_paths(d)[1:]:
        p.unlink()
    (d / runs.CHECKSUMS).unlink()


BROKEN = {
    "no metadata": (lambda d: (d / runs.METADATA).unlink(), r"not a run directory \(no metadata.json\)"),
    "truncated metadata": (lambda d: _truncate(d / runs.METADATA, 50), r"metadata.json is unreadable \(JSONDecodeError"),
    "metadata without parameters": (_no_params, r"metadata.json is damaged \(no 'parameters'"),
    "invalid parameters": (_bad_params, r"parameters of metadata.json are damaged or invalid.*n_grains"),
    "other schema": (lambda d: _meta(d, schema_version=99), r"schema version 99"),
    "no snapshots": (lambda d: (shutil.rmtree(d / runs.SNAPDIR), (d / runs.CHECKSUMS).unlink()),
                     r"has 0 snapshot\(s\)"),
    "one snapshot": (_only_one_snapshot, r"has 1 snapshot\(s\)"),
    "middle snapshot missing": (lambda d: _snap(d, 2).unlink(), r"snapshots missing in the middle: snap_00002.npz"),
    "middle snapshot missing, no checksums": (lambda d: (_snap(d, 3).unlink(), (d / runs.CHECKSUMS).unlink()),
                                              r"snapshots missing in the middle: snap_00003.npz"),
    "last snapshot missing": (lambda d: runs.snapshot_paths(d)[-1].unlink(), r"snapshots snap_00005.npz \(missing\)"),
    "truncated snapshot": (lambda d: _truncate(_snap(d, 1)), r"snapshots snap_00001.npz \(sha256 mismatch"),
    "truncated snapshot, no checksums": (lambda d: (_truncate(_snap(d, 4)), (d / runs.CHECKSUMS).unlink()),
                                         r"snap_00004.npz is unreadable \(BadZipFile"),
    "snapshot without positions, no checksums": (lambda d: (_drop_key(_snap(d, 0), "positions"),
                                                            (d / runs.CHECKSUMS).unlink()),
                                                 r"snap_00000.npz is unreadable \(KeyError"),
    "empty snapshot file, no checksums": (lambda d: (_snap(d, 5).write_bytes(b""), (d / runs.CHECKSUMS).unlink()),
                                          r"snap_00005.npz is unreadable"),
    "no time series": (lambda d: (d / runs.TIMESERIES).unlink(), r"has no timeseries.npz"),
    "truncated time series": (lambda d: _truncate(d / runs.TIMESERIES), r"timeseries.npz is unreadable"),
    "time series without strain": (lambda d: _drop_key(d / runs.TIMESERIES, "strain"),
                                   r"timeseries.npz has no strain samples"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_runs_are_refused_naming_the_run(good, tmp_path, capsys, case):
    damage, match = BROKEN[case]
    d = tmp_path / "broken"
    shutil.copytree(good, d)
    damage(d)
    before = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    with pytest.raises(runs.RunError, match=match) as exc:
        analyze(d, plots=False)
    assert str(d) in str(exc.value)
    assert main(["analyze", str(d), "--no-plots"]) == 2           # the CLI: one line, exit 2
    err = capsys.readouterr().err
    assert err.startswith("dem-reference: error:") and str(d) in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == before   # nothing written


@pytest.mark.parametrize("status", ["running", "interrupted"])
def test_unfinished_runs_are_analysed_with_a_warning(good, tmp_path, capsys, status):
    d = tmp_path / "unfinished"
    shutil.copytree(good, d)
    _meta(d, status=status)
    with pytest.warns(runs.RunWarning, match=rf"run {d}.* is not completed \(status '{status}'\)"):
        s = analyze(d, plots=False, write=False)
    assert s["status"] == status and s["warnings"] and not (d / "summary.json").exists()
    assert main(["analyze", str(d), "--no-plots", "--json"]) == 0
    cap = capsys.readouterr()
    assert f"dem-reference: warning: run {d}" in cap.err and "not completed" in cap.err
    assert json.loads(cap.out)["status"] == status


def test_outputs_go_to_the_run_or_to_out(good, tmp_path, capsys):
    d = tmp_path / "run"
    shutil.copytree(good, d)
    before = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    out = tmp_path / "analysis"
    assert main(["analyze", str(d), "--out", str(out)]) == 0
    assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == before    # RUN only read
    assert sorted(p.name for p in out.iterdir()) == ["profiles.png", "snapshot.png", "summary.json"]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["warnings"] == [] and s["run"] == str(d)
    assert main(["analyze", str(d), "--no-plots"]) == 0                        # default: RUN's own
    assert json.loads((d / "summary.json").read_text())["mu"] == s["mu"]
    (tmp_path / "file").write_text("x")
    assert main(["analyze", str(d), "--out", str(tmp_path / "file")]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err
