"""The same case on 1 and 2 MPI ranks gives the same field to 1e-10 (relative to its
maximum). Launched as ``mpiexec -n N python -m mpi4py``, so an exception on one rank
aborts the job instead of leaving the other spinning."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def run(n, out, linear_solver):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [str(MPIEXEC), "-n", str(n), sys.executable, "-m", "mpi4py", str(HERE / "mpi_solve.py"),
           str(out), linear_solver]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return np.load(out)


@pytest.mark.mpi
@pytest.mark.parametrize("linear_solver", ["lu", "cg-gamg"])
def test_one_and_two_ranks_agree(tmp_path, linear_solver):
    a = run(1, tmp_path / "one.npz", linear_solver)
    b = run(2, tmp_path / "two.npz", linear_solver)
    assert a["x"].shape == b["x"].shape and np.allclose(a["x"], b["x"], atol=1e-12)
    gap = np.abs(a["g"] - b["g"]).max() / np.abs(a["g"]).max()
    assert gap < 1e-10, gap
