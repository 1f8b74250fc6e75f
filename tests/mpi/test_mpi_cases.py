"""Two-rank runs of the CLI never hang: every example case solves (exit 0, results
present), and every bad case, whether the error is found on all ranks or on one rank
only, ends with exit code 2 and one ``nonlocal-fem: error:`` line on stderr, without a
traceback, within a timeout. Launched as ``mpiexec -n 2 python -m mpi4py``, as
tests/mpi/test_mpi.py does."""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))
TIMEOUT = 240   # s; a hang fails the test (subprocess.TimeoutExpired)


def mpirun(*args, timeout=TIMEOUT):
    env = dict(os.environ, OMP_NUM_THREADS="1", NONLOCAL_FEM_MPI_TIMEOUT="5")
    cmd = [str(MPIEXEC), "-n", "2", sys.executable, "-m", "mpi4py", *map(str, args)]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def cli(*args):
    return mpirun("-m", "nonlocal_fem.app.cli", *args)


def assert_one_line_error(res, match: str, clean: bool = True):
    """Exit 2, one error line (printed once, by one rank) containing ``match``, no
    traceback. ``clean``: nothing else on stderr (the error was agreed on by all ranks,
    no MPI_Abort banner)."""
    assert res.returncode == 2, (res.returncode, res.stderr[-3000:])
    assert "Traceback" not in res.stderr, res.stderr[-3000:]
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("nonlocal-fem: error:")]
    assert len(errors) == 1 and match in errors[0], lines
    if clean:
        assert lines == errors, lines


@pytest.mark.mpi
@pytest.mark.parametrize("case", EXAMPLES, ids=[c.stem for c in EXAMPLES])
def test_every_example_case_on_two_ranks(case, tmp_path):
    out = tmp_path / "out"
    res = cli("solve", case, "--out", out)
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"]
    assert {p.name for p in out.iterdir()} == set(summary["files"]) | {"summary.json"}
    # progress and results printed once (rank 0), not once per rank
    assert res.stdout.count("results in") == 1, res.stdout
    assert not list(tmp_path.glob(".out.*")), "temporaries left behind"


def bad_case(tmp_path, example, replace: dict) -> Path:
    text = (ROOT / "examples" / f"{example}.toml").read_text()
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / f"bad_{example}.toml"
    path.write_text(text)
    return path


@pytest.mark.mpi
def test_unusable_out_on_two_ranks_before_any_work(tmp_path):
    case = ROOT / "examples" / "plane_shear.toml"
    afile = tmp_path / "afile"
    afile.write_text("x")
    res = cli("solve", case, "--out", afile)
    assert_one_line_error(res, "exists and is not a directory")
    assert "building the mesh" not in res.stdout and afile.read_text() == "x"
    assert_one_line_error(cli("solve", case, "--out", afile / "sub"), "cannot create its parent")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    assert_one_line_error(cli("solve", case, "--out", foreign), "holds no summary.json")
    assert (foreign / "notes.txt").read_text() == "keep"


@pytest.mark.mpi
def test_bad_case_files_on_two_ranks(tmp_path):
    bad = bad_case(tmp_path, "poiseuille", {"phi = 0.8": "phii = 0.8"})
    assert_one_line_error(cli("solve", bad, "--out", tmp_path / "o1"), "unknown key 'phii'")
    assert_one_line_error(cli("solve", tmp_path / "missing.toml", "--out", tmp_path / "o2"),
                          "missing.toml")
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


# The two errors that used to be found on the rank holding the inner wall only
# (and hung the job): now decided at the case boundary on every rank, so the exit is
# agreed (no MPI_Abort). A check left rank-local anywhere else still ends the job
# (test_an_exception_on_one_rank_ends_the_job, "stuck").
RANK_LOCAL = {
    "annular_inside": ("annular", {"y0 = 0.05 ": "y0 = 0.04 ", "n = 400": "n = 100"},
                       "R_in"),
    "jop_mu2_at_inner_wall": ("annular", {'kind = "linear"': 'kind = "jop"\nmu_s = 0.266\n'
                                          'mu_2 = 0.9\nI0 = 0.4', "mu_in = 0.4": "mu_in = 0.95",
                                          "n = 400": "n = 100"}, "mu_2"),
}


@pytest.mark.mpi
@pytest.mark.parametrize("name", sorted(RANK_LOCAL))
def test_rank_local_errors_on_two_ranks_do_not_hang(tmp_path, name):
    example, replace, match = RANK_LOCAL[name]
    out = tmp_path / "out"
    res = cli("solve", bad_case(tmp_path, example, replace), "--out", out)
    assert_one_line_error(res, match)
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


@pytest.mark.mpi
@pytest.mark.parametrize("mode,match,clean", [
    ("agreed", "x = 3 (allowed: x < 2) (rank 1)", True),
    ("internal", "internal error: KeyError: 'no such entry' (rank 1)", True),
    ("stuck", "x = 3 (allowed: x < 2) (rank 1; the other ranks did not reach", False),
])
def test_an_exception_on_one_rank_ends_the_job(mode, match, clean):
    """An error on rank 1 only: agreed at the next agreement point (exit 2 on both ranks,
    rank 0 prints rank 1's message), or, rank 0 being stuck in a collective, rank 1
    aborts the job after the timeout."""
    assert_one_line_error(mpirun(HERE / "mpi_agree.py", mode, timeout=120), match, clean)


def tree(path: Path) -> dict:
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.mark.mpi
def test_sigkill_of_rank_0_during_the_swap_on_two_ranks(tmp_path):
    """Rank 0 killed before the swap: the previous result intact; killed right after the
    exchange: the new result complete (summary.json naming it, exactly its files)."""
    out = tmp_path / "out"
    assert cli("solve", ROOT / "examples" / "plane_shear.toml", "--out", out).returncode == 0
    old = tree(out)
    new_case = tmp_path / "nofig.toml"
    new_case.write_text((ROOT / "examples" / "poiseuille.toml").read_text()
                        + "\n[output]\nfigure = false\n")
    for point, want in (("staged", "old"), ("exchanged", "new")):
        env = dict(os.environ, OMP_NUM_THREADS="1", NONLOCAL_FEM_TEST_KILL_AT=point)
        res = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, "-m", "mpi4py", "-m",
                              "nonlocal_fem.app.cli", "solve", str(new_case), "--out", str(out)],
                             env=env, capture_output=True, text=True, timeout=TIMEOUT)
        assert res.returncode != 0, point
        if want == "old":
            assert tree(out) == old, point
        else:
            summary = json.loads((out / "summary.json").read_text())
            assert summary["case"] == str(new_case)
            assert {p.name for p in out.iterdir()} == set(summary["files"]) | {"summary.json"}
    res = cli("solve", new_case, "--out", out)     # a clean run removes the orphans
    assert res.returncode == 0 and not list(tmp_path.glob(".out.*"))
