"""The command line: `nonlocal-fem solve CASE --out DIR` and the main job."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nonlocal_fem.io import read_csv

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))


def cli(*args):
    return subprocess.run([sys.executable, "-m", "nonlocal_fem.app.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("case", EXAMPLES, ids=[c.stem for c in EXAMPLES])
def test_every_example_case_solves(case, tmp_path):
    res = cli("solve", case, "--out", tmp_path)
    assert res.returncode == 0, res.stderr
    prof = read_csv(tmp_path / "profile.csv")
    assert {"y", "shear_rate", "velocity"} <= set(prof)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["converged"] and summary["newton_iterations"] >= 1
    assert summary["parameters"]["model"]["grain"]["d"] == pytest.approx(1e-3)
    assert "dolfinx-solver-real" in summary["versions"]
    assert (tmp_path / "fields.bp").is_dir() and (tmp_path / "profile.png").stat().st_size > 1e4
    # the written profile is the physical one: non-negative, and the velocity integrates
    # sign * shear rate (checked at the far wall for the symmetric Poiseuille case)
    assert prof["shear_rate"].min() >= 0
    if case.stem == "poiseuille":
        assert abs(prof["velocity"][-1]) < 1e-3 * prof["velocity"].max()
    assert not list(tmp_path.parent.glob(f".{tmp_path.name}.*")), "temporaries left behind"


def test_bad_case_gives_a_clear_error_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    text = (ROOT / "examples" / "poiseuille.toml").read_text().replace("phi = 0.8", "phii = 0.8")
    bad.write_text(text)
    res = cli("solve", bad, "--out", tmp_path / "out")
    assert res.returncode == 2
    assert "[flow]: unknown key 'phii' = 0.8; allowed keys:" in res.stderr
    assert not (tmp_path / "out").exists()
    res = cli("solve", tmp_path / "missing.toml", "--out", tmp_path / "out")
    assert res.returncode == 2 and "does not exist" in res.stderr


def test_main_job_passes_its_checks(tmp_path):
    from nonlocal_fem.app.demo import run_demo

    assert run_demo(tmp_path, progress=lambda m: None)
    val = json.loads((tmp_path / "validation.json").read_text())
    assert val["passed"] and all(c["passed"] for c in val["checks"].values())
    # the non-local model creeps on the centre line, where the local law predicts none
    assert val["poiseuille"]["centre_shear_rate_eq4"] > 0.05
    assert (tmp_path / "poiseuille_validation.png").stat().st_size > 2e4


def test_errors_are_one_line_and_debug_shows_the_traceback(tmp_path, monkeypatch, capsys):
    from nonlocal_fem.app import cli as cli_mod

    def boom(args):
        raise TypeError("unsupported operand\nsecond line")
    monkeypatch.setattr(cli_mod, "_command", boom)
    assert cli_mod.main(["solve", "x.toml", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == ("nonlocal-fem: error: internal error: TypeError: unsupported operand second "
                   "line (run with --debug for the traceback)\n")
    for argv in (["--debug", "solve", "x.toml", "--out", "o"],
                 ["solve", "x.toml", "--out", "o", "--debug"]):
        assert cli_mod.main(argv) == 2
        err = capsys.readouterr().err
        assert "Traceback (most recent call last)" in err and 'raise TypeError' in err
        assert err.rstrip().splitlines()[-1].startswith("nonlocal-fem: error: internal error")


def test_out_is_checked_before_the_mesh_is_built(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("keep")
    res = cli("solve", ROOT / "examples" / "plane_shear.toml", "--out", afile)
    assert res.returncode == 2 and "building the mesh" not in res.stdout
    assert res.stderr.splitlines() == [f"nonlocal-fem: error: output directory {afile} exists "
                                       "and is not a directory; give a new directory or a "
                                       "previous result directory"]
    assert afile.read_text() == "keep"


def test_a_second_solve_replaces_the_first_result_whole(tmp_path):
    """No stale file of the previous case: the 1D case's profile.png is gone after a case
    without figure was solved into the same --out."""
    out = tmp_path / "out"
    assert cli("solve", ROOT / "examples" / "plane_shear.toml", "--out", out).returncode == 0
    assert (out / "profile.png").exists()
    case = tmp_path / "nofig.toml"
    case.write_text((ROOT / "examples" / "poiseuille.toml").read_text()
                    + "\n[output]\nfigure = false\nvtx = false\nnpz = false\n")
    res = cli("solve", case, "--out", out)
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["profile.csv", "summary.json"]
    assert json.loads((out / "summary.json").read_text())["case"] == str(case)
    assert oct((out / "profile.csv").stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m
