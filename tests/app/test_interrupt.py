"""Ctrl-C during a solve: one line, the last converged state written all-or-nothing with
``"interrupted": true``, exit code 130, no traceback; ``--quiet`` silences the progress
lines, not the errors."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nonlocal_fem.app.cli import main
from nonlocal_fem.errors import Interrupted

ROOT = Path(__file__).resolve().parents[2]
POIS = ROOT / "examples" / "poiseuille.toml"


def _interrupt_after_solving(monkeypatch, keep_state: bool):
    """fem.solve.solve solves, then raises Interrupted as a Ctrl-C in a later stage would."""
    from nonlocal_fem.fem import solve as fsolve
    real = fsolve.solve

    def interrupted(problem, options, progress=None):
        sol = real(problem, options)
        sol.info["stage"] = "nl_direct"
        raise Interrupted("stage 2 (nl_continuation, s 0.5)", sol if keep_state else None)
    monkeypatch.setattr(fsolve, "solve", interrupted)


def test_interrupt_writes_the_last_converged_state(tmp_path, monkeypatch, capsys):
    out = tmp_path / "pois"
    _interrupt_after_solving(monkeypatch, keep_state=True)
    with pytest.raises(SystemExit) as stop:
        main(["solve", str(POIS), "--out", str(out), "--set", "mesh.n=120"])
    assert stop.value.code == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"nonlocal-fem: interrupted at stage 2 (nl_continuation, s 0.5); last "
                   f"converged state written to {out}"]
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and s["converged"] is False and s["stage"] == "nl_direct"
    assert {"profile.csv", "fields.npz", "summary.json"} <= {p.name for p in out.iterdir()}
    assert not list(tmp_path.glob(".pois.*"))          # no staging directory left


def test_interrupt_before_anything_converged_keeps_the_previous_result(tmp_path, monkeypatch,
                                                                       capsys):
    out = tmp_path / "pois"
    assert main(["solve", str(POIS), "--out", str(out), "--quiet", "--set", "mesh.n=120"]) == 0
    before = (out / "summary.json").read_text()
    _interrupt_after_solving(monkeypatch, keep_state=False)
    with pytest.raises(SystemExit) as stop:
        main(["solve", str(POIS), "--out", str(out), "--set", "mesh.n=200"])
    assert stop.value.code == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("nonlocal-fem: interrupted at stage 2") \
        and "nothing converged yet" in err[0]
    assert (out / "summary.json").read_text() == before
    assert not list(tmp_path.glob(".pois.*"))


def test_quiet_prints_no_progress_but_errors(tmp_path, capsys):
    assert main(["solve", str(POIS), "--out", str(tmp_path / "a"), "--set", "mesh.n=120"]) == 0
    loud = capsys.readouterr().out
    assert "Newton" in loud and "results in" in loud          # the solver's progress lines
    assert main(["solve", str(POIS), "--out", str(tmp_path / "b"), "--quiet",
                 "--set", "mesh.n=120"]) == 0
    assert capsys.readouterr().out == ""
    assert main(["solve", str(POIS), "--out", str(tmp_path / "c"), "--quiet",
                 "--set", "flow.g=-1"]) == 2
    assert "g = -1" in capsys.readouterr().err


def test_sigint_to_a_running_solve(tmp_path):
    """A real Ctrl-C (SIGINT) to a coupled solve once it prints Newton iterations: exit
    130, one line on stderr, no traceback; what it wrote is a whole result or nothing."""
    out = tmp_path / "duct"
    exe = Path(sys.executable).parent / "nonlocal-fem"
    proc = subprocess.Popen([str(exe), "solve", str(ROOT / "examples" / "duct.toml"), "--out",
                             str(out), "--set", "mesh.size_factor=0.5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, MPLBACKEND="Agg"))
    lines = []
    deadline = time.monotonic() + 240
    for line in proc.stdout:
        lines.append(line)
        if "Newton 2" in line or time.monotonic() > deadline:
            break
    proc.send_signal(signal.SIGINT)
    rest, err = proc.communicate(timeout=240)
    assert proc.returncode == 130, (proc.returncode, err[-3000:])
    err_lines = err.strip().splitlines()
    assert len(err_lines) == 1 and err_lines[0].startswith("nonlocal-fem: interrupted"), err
    assert "Traceback" not in err
    if out.exists():
        s = json.loads((out / "summary.json").read_text())
        assert s["interrupted"] is True and f"written to {out}" in err_lines[0]
    else:
        assert "nothing converged yet" in err_lines[0] or err_lines[0] == "nonlocal-fem: interrupted"
    assert not list(tmp_path.glob(".duct.*"))
