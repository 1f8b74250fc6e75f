"""Kill-and-resume of a run directory at every write point, damaged checkpoints and
snapshots, orphan temporaries, SIGTERM, and the run directories of older code.

Each killed run is a forked child of the test process (no import cost) that signals
itself at its k-th write point (``DEM_REFERENCE_KILL_AT_WRITE``, :mod:`dem_reference.runs`);
the parent then resumes it in-process and compares every array of every ``.npz`` file
with an uninterrupted run of the same spec. fsync and the git lookup of the metadata
are switched off here for speed: a SIGKILL loses no data already written to the page
cache, so they change nothing a kill can show.
"""

from __future__ import annotations

import importlib.util
import os
import re
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from dem_reference import runs
from dem_reference.params import Numerics, PlaneShearSpec, RunSpec

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")

SPEC = RunSpec(flow=PlaneShearSpec(n_grains=80, inertial_number=0.1, strain=0.2, lees_edwards=True),
               numerics=Numerics(snapshot_strain=0.07, checkpoint_strain=0.1), seed=3)
CLI_ARGS = ["run", "plane-shear", "--lees-edwards", "--grains", "80", "--inertial-number", "0.1",
            "--strain", "0.2", "--snapshot-strain", "0.07", "--checkpoint-strain", "0.1",
            "--seed", "3", "--no-progress"]
BASE_COMMIT = "8a34c01"     # the run-directory code before checksums and two checkpoints


def _arrays(d: Path) -> dict:
    out = {}
    for p in sorted(d.rglob("*.npz")):
        with np.load(p) as z:
            out[str(p.relative_to(d))] = {k: z[k] for k in z.files}
    return out


def assert_same_run(ref: Path, got: Path) -> None:
    """Bit-for-bit the same npz files, a completed run, no temporaries, checksums that match."""
    a, b = _arrays(ref), _arrays(got)
    assert sorted(a) == sorted(b)
    for f in a:
        assert sorted(a[f]) == sorted(b[f]), f
        for k in a[f]:
            assert np.array_equal(a[f][k], b[f][k]), (f, k)
    assert runs.load_metadata(got)["status"] == "completed"
    assert not [p for p in got.rglob(".tmp-*")]
    sums = runs.load_checksums(got)
    for name, e in sums["checkpoints"].items():
        assert runs._sha256_file(got / name) == e["sha256"], name
    for name, sha in sums["snapshots"].items():
        assert runs._sha256_file(got / runs.SNAPDIR / name) == sha, name
    assert sorted(sums["snapshots"]) == [p.name for p in runs.snapshot_paths(got)]


def _child(target, *args) -> int:
    """Run ``target(*args)`` in a forked child; its wait status."""
    pid = os.fork()
    if pid == 0:                                          # pragma: no cover (child)
        code = 0
        try:
            runs._write_count = 0
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                r = target(*args)
            code = r if isinstance(r, int) else 0
        except runs.RunTerminated:
            code = 99
        except BaseException:
            code = 3
        os._exit(code)
    return os.waitpid(pid, 0)[1]


def killed_at(out: Path, k: int, how: str = "", resume: bool = False) -> int:
    """Start (or resume) SPEC into ``out`` in a child that signals itself at write point k."""
    def go():
        os.environ[runs.KILL_ENV] = f"{k}{how}"
        runs.run(SPEC, out, resume=resume)
    return _child(go)


@pytest.fixture(scope="module", autouse=True)
def _fast():
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runs, "_fsync", lambda fd: None)
        mp.setattr(runs, "_git_commit", lambda: None)
        yield


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """(an uninterrupted run of SPEC, its number of write points)."""
    d = tmp_path_factory.mktemp("ref") / "run"
    n0 = runs._write_count
    runs.run(SPEC, d)
    return d, runs._write_count - n0


def test_sigkill_at_every_write_point_resumes_bit_identically(reference, tmp_path):
    ref, n_points = reference
    assert n_points >= 28                  # metadata, time series, snapshots, checkpoints, checksums
    outcomes = {}
    for k in range(1, n_points + 1):
        out = tmp_path / f"k{k:02d}"
        status = killed_at(out, k)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, (k, status)
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            runs.run(SPEC, out, resume=True)
        assert_same_run(ref, out)
        outcomes[k] = [str(x.message) for x in w if issubclass(x.category, runs.RunWarning)]
    # kills before the first checkpoint restart from the start, others resume
    restarts = [k for k, w in outcomes.items() if any("restarting the run" in m for m in w)]
    assert restarts and max(restarts) < n_points // 2, outcomes
    # a kill after a new checkpoint's rename but before its checksums: the previous one is used
    assert any("resuming from checkpoint.prev.npz" in m for w in outcomes.values() for m in w), outcomes


def test_kill_during_a_resume_and_an_interrupted_start(reference, tmp_path):
    ref, n_points = reference
    out = tmp_path / "r"
    assert os.WIFSIGNALED(killed_at(out, n_points // 2))
    assert os.WIFSIGNALED(killed_at(out, 6, resume=True))       # killed again, resuming
    runs.run(SPEC, out, resume=True)
    assert_same_run(ref, out)
    early = tmp_path / "early"                                  # killed after metadata.json only
    assert os.WIFSIGNALED(killed_at(early, 2))
    assert not (early / runs.CHECKPOINT).exists()
    with pytest.raises(runs.RunError, match=r"already holds a run \(status 'running'\) \(interrupted "
                                            r"before its first checkpoint: --resume restarts it"):
        runs.run(SPEC, early)
    with pytest.warns(runs.RunWarning, match="no checkpoint .*restarting the run from the start"):
        runs.run(SPEC, early, resume=True)
    assert_same_run(ref, early)


def _interrupted(tmp_path, name="part", checkpoints=1) -> Path:
    out = runs.run(SPEC, tmp_path / name, stop_after_checkpoints=checkpoints)
    assert runs.load_metadata(out)["status"] == "interrupted"
    return out


def test_damaged_newest_checkpoint_falls_back_to_the_previous_one(reference, tmp_path):
    ref, _ = reference
    out = _interrupted(tmp_path)
    cur = out / runs.CHECKPOINT
    cur.write_bytes(cur.read_bytes()[:5000])                    # truncated
    with pytest.warns(runs.RunWarning, match=r"checkpoint.npz does not match its sha256 in checksums.json.*"
                                             r"resuming from checkpoint.prev.npz \(checkpoint 0, strain 0\)"):
        runs.run(SPEC, out, resume=True)
    assert_same_run(ref, out)
    # both damaged: refused, naming both, nothing changed
    out = _interrupted(tmp_path, "both")
    for name in (runs.CHECKPOINT, runs.CHECKPOINT_PREV):
        p = out / name
        p.write_bytes(b"\0" * 100 + p.read_bytes()[100:])
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(runs.RunError, match=r"cannot resume .*checkpoint.npz does not match.*"
                                            r"checkpoint.prev.npz does not match.*no usable checkpoint"):
        runs.run(SPEC, out, resume=True)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_snapshots_are_verified_and_later_ones_rewritten(reference, tmp_path):
    ref, _ = reference
    out = _interrupted(tmp_path)
    n_snap = runs.load_checksums(out)["checkpoints"][runs.CHECKPOINT]["n_snap"]
    # snapshots numbered from the checkpoint's count on are stale: deleted (and rewritten)
    for i in (n_snap, 40):
        (out / runs.SNAPDIR / f"snap_{i:05d}.npz").write_bytes(b"junk")
    runs.run(SPEC, out, resume=True)
    assert_same_run(ref, out)
    # a damaged or missing snapshot before the checkpoint: refused with its name
    out = _interrupted(tmp_path, "bad")
    snap = out / runs.SNAPDIR / "snap_00001.npz"
    snap.write_bytes(snap.read_bytes()[:-300])
    with pytest.raises(runs.RunError, match=r"snapshots written before it are damaged: snap_00001.npz "
                                            r"\(sha256 mismatch"):
        runs.run(SPEC, out, resume=True)
    snap.unlink()
    with pytest.raises(runs.RunError, match=r"snap_00001.npz \(missing\)"):
        runs.run(SPEC, out, resume=True)


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_orphan_temporaries_of_dead_processes_are_removed(reference, tmp_path):
    ref, _ = reference
    out = _interrupted(tmp_path)
    dead, alive = _dead_pid(), os.getppid()
    orphans = [out / f".tmp-{dead}-checkpoint.npz.npz", out / runs.SNAPDIR / f".tmp-{dead}-snap_00009.npz.npz",
               out / f".tmp-{os.getpid()}-metadata.json"]
    live = out / f".tmp-{alive}-timeseries.npz.npz"
    for p in orphans + [live]:
        p.write_bytes(b"partial")
    runs.run(SPEC, out, resume=True)
    assert not any(p.exists() for p in orphans) and live.exists()   # another live process's: kept
    live.unlink()
    assert_same_run(ref, out)
    # a directory holding only a dead process's temporary (killed writing the first file) is empty
    new = tmp_path / "new"
    (new / runs.SNAPDIR).mkdir(parents=True)
    (new / f".tmp-{dead}-metadata.json").write_text("{")
    runs.run(SPEC, new)
    assert_same_run(ref, new)


def test_sigterm_marks_the_run_interrupted_and_resumes(reference, tmp_path):
    from dem_reference.cli import main
    ref, n_points = reference
    out = tmp_path / "term"
    status = _child(lambda: (os.environ.__setitem__(runs.KILL_ENV, f"{n_points // 2}:TERM"),
                             main(CLI_ARGS + ["--out", str(out)]))[1])
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 143, status      # the CLI's exit code
    assert runs.load_metadata(out)["status"] == "interrupted"
    assert not list(out.rglob(".tmp-*"))                          # the write in progress: removed
    runs._select_checkpoint(out)                                  # checkpoints intact (raises otherwise)
    runs.run(SPEC, out, resume=True)
    assert_same_run(ref, out)


def test_run_without_checksums_resumes_bit_identically(reference, tmp_path):
    """The layout before checksums: one checkpoint.npz, no checksums.json."""
    ref, _ = reference
    out = _interrupted(tmp_path)
    (out / runs.CHECKSUMS).unlink()
    (out / runs.CHECKPOINT_PREV).unlink()
    runs.run(SPEC, out, resume=True)
    assert_same_run(ref, out)
    out = _interrupted(tmp_path, "trunc")
    (out / runs.CHECKSUMS).unlink()
    (out / runs.CHECKPOINT_PREV).unlink()
    (out / runs.CHECKPOINT).write_bytes((out / runs.CHECKPOINT).read_bytes()[:3000])
    with pytest.raises(runs.RunError, match=r"checkpoint.npz is unreadable \(BadZipFile"):
        runs.run(SPEC, out, resume=True)


def _renamed_specs(src: str) -> str:
    """Old code run against today's dem_reference.params, whose run-specification classes
    are GrainSpec, PlaneShearSpec and PoiseuilleSpec: imported under the old names."""
    return re.sub(r"^(from dem_reference\.params import )(.*)$", lambda m: m.group(1) + re.sub(
        r"\b(Grain|PlaneShear|Poiseuille)\b", r"\1Spec as \1", m.group(2)), src, flags=re.M)


def test_run_written_by_the_previous_code_resumes_bit_identically(reference, tmp_path):
    """A run interrupted by the run-directory code of BASE_COMMIT (as a long campaign
    started before the checksums) resumes with this code to the same files."""
    ref, _ = reference
    root = Path(runs.__file__).resolve().parents[1]
    try:
        src = subprocess.run(["git", "show", f"{BASE_COMMIT}:dem_reference/runs.py"], cwd=root,
                             capture_output=True, text=True, timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip(f"git history with {BASE_COMMIT} not available")
    src = _renamed_specs(src)
    (tmp_path / "old_runs.py").write_text(src)
    spec = importlib.util.spec_from_file_location("old_runs", tmp_path / "old_runs.py")
    old = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(old)
    out = old.run(SPEC, tmp_path / "old", stop_after_checkpoints=1)
    assert old.load_metadata(out)["status"] == "interrupted"
    assert not (out / runs.CHECKSUMS).exists() and not (out / runs.CHECKPOINT_PREV).exists()
    runs.run(SPEC, out, resume=True)
    assert_same_run(ref, out)
    # killed by the old code before its checkpoint: a half-started old run restarts too
    part = tmp_path / "oldkill"
    pid = os.fork()
    if pid == 0:                                           # pragma: no cover (child)
        real = old.atomic_savez

        def die(path, *a, **k):
            if Path(path).name == runs.CHECKPOINT:
                os.kill(os.getpid(), signal.SIGKILL)
            return real(path, *a, **k)
        old.atomic_savez = die
        try:
            old.run(SPEC, part)
        finally:
            os._exit(3)
    assert os.WIFSIGNALED(os.waitpid(pid, 0)[1])
    with pytest.warns(runs.RunWarning, match="restarting"):
        runs.run(SPEC, part, resume=True)
    assert_same_run(ref, part)
