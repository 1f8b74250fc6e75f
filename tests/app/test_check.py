"""``nonlocal-fem check CASE``: the checks of a solve (case, mesh, problem) without the solve."""

from pathlib import Path

import pytest

from nonlocal_fem.app.cli import main

EXAMPLES = sorted((Path(__file__).parents[2] / "examples").glob("*.toml"))


@pytest.mark.parametrize("case", EXAMPLES, ids=lambda p: p.stem)
def test_every_example_checks(case, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["check", str(case)]) == 0
    out = capsys.readouterr().out.strip().splitlines()[-1]
    assert out.startswith(f"{case}: ok (") and "cells" in out
    assert not list(tmp_path.iterdir())        # nothing written (results/, caches ...)


@pytest.mark.parametrize("edit, named", [
    (("d = 1e-3", "d = 1.0"), "d = 1 m is not much smaller than the domain"),
    (("H = 0.06", "H = nan"), "H"),
    (("n = 600", "n = 10000000000"), "n"),
])
def test_bad_cases_are_refused_in_one_line(edit, named, capsys, tmp_path):
    src = (Path(__file__).parents[2] / "examples" / "poiseuille.toml").read_text()
    assert edit[0] in src
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace(edit[0], edit[1], 1))
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("nonlocal-fem: error: ") and named in err[0]


def test_calibrate_help_says_which_runs_each_fit_needs(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["calibrate", "--help"])
    assert stop.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for needed in ("plane-shear runs, 3 or more", "at least one Poiseuille run",
                   "measured wall shear rates", "dataset list --table tiny"):
        assert needed in text, needed
