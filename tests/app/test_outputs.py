"""Result directories are written all-or-nothing (nonlocal_fem.io.ResultDir): the
previous result stays intact until the new one is complete, stale files are never mixed
in, ``--out`` is checked before any work, files get the user's umask, and a SIGKILL at
any point of a solve leaves the previous result or the new one, whole."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nonlocal_fem.errors import OutputError
from nonlocal_fem.io import ResultDir, atomic_write

ROOT = Path(__file__).resolve().parents[2]


def tree(path: Path) -> dict:
    """{relative path: sha256} of every file under path."""
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


def leftovers(out: Path) -> list:
    return sorted(p.name for p in out.parent.glob(f".{out.name}.*"))


def dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def write_result(out, files: dict, **kw):
    with ResultDir(out, **kw) as res:
        for name, text in files.items():
            (res.path / name).write_text(text)
    return out


def test_new_then_replaced_whole_with_no_stale_file(tmp_path):
    out = tmp_path / "a" / "res"
    write_result(out, {"summary.json": "{}", "old.png": "x"})
    assert sorted(os.listdir(out)) == ["old.png", "summary.json"]
    write_result(out, {"summary.json": '{"v": 2}'})
    assert sorted(os.listdir(out)) == ["summary.json"], "a stale file of the previous result"
    assert (out / "summary.json").read_text() == '{"v": 2}'
    assert leftovers(out) == []


def test_a_failure_keeps_the_previous_result(tmp_path):
    out = write_result(tmp_path / "res", {"summary.json": "old", "profile.csv": "old"})
    before = tree(out)
    with pytest.raises(RuntimeError, match="boom"):
        with ResultDir(out) as res:
            (res.path / "summary.json").write_text("new")
            raise RuntimeError("boom")
    assert tree(out) == before and leftovers(out) == []


@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_files_get_the_users_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        out = write_result(tmp_path / "res", {"summary.json": "{}"})
        f = atomic_write(tmp_path / "single.toml", "x = 1\n")
        with ResultDir(tmp_path / "res2") as res:
            atomic_write(res.path / "summary.json", "{}")
    finally:
        os.umask(old)
    want = 0o666 & ~mask
    assert (out / "summary.json").stat().st_mode & 0o777 == want
    assert f.stat().st_mode & 0o777 == want
    assert (tmp_path / "res2" / "summary.json").stat().st_mode & 0o777 == want
    assert out.stat().st_mode & 0o777 == 0o777 & ~mask


def test_unusable_out_is_refused_before_any_work(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(OutputError, match="exists and is not a directory"):
        ResultDir(tmp_path / "afile").__enter__()
    with pytest.raises(OutputError, match="cannot create its parent"):
        ResultDir(tmp_path / "afile" / "sub").__enter__()
    foreign = tmp_path / "home"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    with pytest.raises(OutputError, match="holds no summary.json"):
        ResultDir(foreign).__enter__()
    assert (foreign / "thesis.tex").read_text() == "precious"
    assert leftovers(tmp_path / "afile") == [] and leftovers(foreign) == []


def test_orphans_of_dead_runs_are_removed_and_a_half_swap_restored(tmp_path, monkeypatch):
    out = write_result(tmp_path / "res", {"summary.json": "old"})
    pid = dead_pid()
    (tmp_path / f".res.tmp-{pid}").mkdir()
    (tmp_path / f".res.tmp-{pid}" / "summary.json").write_text("half")
    # a kill between the two renames of the plain swap: out absent, the previous aside
    os.rename(out, tmp_path / f".res.old-{pid}")
    with pytest.raises(RuntimeError):
        with ResultDir(out):
            raise RuntimeError("stop")
    assert (out / "summary.json").read_text() == "old" and leftovers(out) == []
    monkeypatch.setenv("NONLOCAL_FEM_TEST_RENAME", "plain")
    write_result(out, {"summary.json": "new"})
    assert (out / "summary.json").read_text() == "new" and leftovers(out) == []


# -- SIGKILL during a solve into a directory holding a previous result -----------------

def case_file(tmp_path: Path, example: str, n: int, extra: str = "") -> Path:
    text = (ROOT / "examples" / f"{example}.toml").read_text()
    lines = [f"n = {n}" if ln.startswith("n = ") else ln for ln in text.splitlines()]
    path = tmp_path / f"{example}.toml"
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def solve_cmd(case, out):
    return [sys.executable, "-m", "nonlocal_fem.app.cli", "solve", str(case), "--out", str(out)]


def check_whole(out: Path, old: dict, new_case: Path) -> str:
    """'old' when out is the previous result bit for bit, 'new' when it is the new one
    complete (summary.json naming it and listing exactly the files present)."""
    assert out.is_dir(), "no result at all"
    now = tree(out)
    if now == old:
        return "old"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["case"] == str(new_case), summary["case"]
    present = {p.split("/")[0] for p in now}
    assert present == set(summary["files"]) | {"summary.json"}, (present, summary["files"])
    return "new"


@pytest.mark.parametrize("mode", ["exchange", "plain"])
def test_sigkill_at_every_write_point_leaves_old_or_new(tmp_path, mode):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if mode == "plain":
        env["NONLOCAL_FEM_TEST_RENAME"] = "plain"
    out = tmp_path / "out"
    old_case = case_file(tmp_path, "plane_shear", 100)             # with profile.png
    new_case = case_file(tmp_path, "poiseuille", 60, "\n[output]\nfigure = false\n")
    res = subprocess.run(solve_cmd(old_case, out), env=env, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    old = tree(out)
    assert "profile.png" in old
    points = ["open", "staged"] + (["exchanged"] if mode == "exchange" else ["aside", "renamed"])
    outcomes = {}
    for point in points:
        k = subprocess.run(solve_cmd(new_case, out), capture_output=True, text=True,
                           env=dict(env, NONLOCAL_FEM_TEST_KILL_AT=point), timeout=300)
        assert k.returncode == -signal.SIGKILL, (point, k.returncode, k.stderr[-2000:])
        if point == "aside":     # the one window of the plain swap: the previous result
            assert not out.exists()  # aside, restored by the next writer
            with pytest.raises(RuntimeError):
                with ResultDir(out):
                    raise RuntimeError("restore only")
        outcomes[point] = check_whole(out, old, new_case)
        if outcomes[point] == "new":   # back to the previous result for the next point
            subprocess.run(solve_cmd(old_case, out), env=env, capture_output=True, timeout=300,
                           check=True)
            old = tree(out)
    want = {"open": "old", "staged": "old", "exchanged": "new", "aside": "old", "renamed": "new"}
    assert outcomes == {p: want[p] for p in points}
    # a clean run afterwards: the new result, no orphan left by the killed runs
    subprocess.run(solve_cmd(new_case, out), env=env, capture_output=True, timeout=300, check=True)
    assert check_whole(out, old, new_case) == "new" and leftovers(out) == []


def test_sigkill_at_random_times_leaves_old_or_new(tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = tmp_path / "out"
    old_case = case_file(tmp_path, "plane_shear", 100)
    new_case = case_file(tmp_path, "poiseuille", 60, "\n[output]\nfigure = false\n")
    subprocess.run(solve_cmd(old_case, out), env=env, capture_output=True, timeout=300, check=True)
    t0 = time.monotonic()              # the new case's duration, warm
    subprocess.run(solve_cmd(new_case, tmp_path / "timing"), env=env, capture_output=True,
                   timeout=300, check=True)
    full = time.monotonic() - t0
    seen, killed = [], 0
    for frac in (0.6, 0.85, 0.95, 1.0):
        old = tree(out)
        p = subprocess.Popen(solve_cmd(new_case, out), env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        try:
            p.wait(timeout=frac * full)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGKILL)
            p.wait()
            killed += 1
        seen.append(check_whole(out, old, new_case))
        if seen[-1] == "new":
            subprocess.run(solve_cmd(old_case, out), env=env, capture_output=True, timeout=300,
                           check=True)
    assert killed >= 1 and set(seen) <= {"old", "new"}


@pytest.mark.parametrize("before, expected", [("", "agg"), ("matplotlib.use('svg'); import matplotlib.pyplot; ", "svg")])
def test_library_figures_keep_a_session_backend(before, expected):
    """A script gets Agg; a session that imported pyplot (a notebook's inline backend) keeps
    its backend, so the figures it shows after a library figure still appear."""
    code = (f"import matplotlib; {before}from nonlocal_fem.plot import pyplot; "
            "plt = pyplot(); print(matplotlib.get_backend().lower())")
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split()[-1] == expected
