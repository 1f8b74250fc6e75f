"""The coupled solver on 1 and 2 MPI ranks gives the same fields to 1e-10 (relative to
their maxima), the same flow rate and wall forces, and mesh sequencing reaches that
field, with progress lines on rank 0 only. Launched as ``mpiexec -n N python -m mpi4py``, as tests/mpi/test_mpi.py does."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def run(n, out):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [str(MPIEXEC), "-n", str(n), sys.executable, "-m", "mpi4py",
           str(HERE / "mpi_coupled.py"), str(out)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return np.load(out)


@pytest.mark.mpi
def test_coupled_one_and_two_ranks_agree(tmp_path):
    a = run(1, tmp_path / "one.npz")
    b = run(2, tmp_path / "two.npz")
    for name in ("w", "g", "m"):
        assert np.allclose(a[name + "_x"], b[name + "_x"], atol=1e-12)
        gap = np.abs(a[name] - b[name]).max() / np.abs(a[name]).max()
        assert gap < 1e-10, (name, gap)
    assert float(b["Q"]) == pytest.approx(float(a["Q"]), rel=1e-10)
    assert np.allclose(a["forces"], b["forces"], rtol=1e-9)
    # mesh sequencing (its coarse mesh split differently between the ranks) ends on the
    # same root on 1 and 2 ranks
    assert float(a["seq_gap"]) < 1e-9 and float(b["seq_gap"]) < 1e-9, (a["seq_gap"], b["seq_gap"])
    # progress lines on rank 0 only
    counts = list(b["progress_lines"])
    assert counts[0] > 0 and counts[1:] == [0] and int(a["progress_lines"][0]) > 0
