"""fields.npz: the fields at the DOFs, written by every solve and read with NumPy alone
(``nonlocal_fem.io.read_fields``; the environment has no ADIOS2 bindings for fields.bp).
Round trip: write, read, compare with the solution at its DOFs, on 1 and 2 ranks."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nonlocal_fem.io import read_fields

HERE = Path(__file__).parent
ROOT = HERE.parents[1]
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def _run(n: int, out: Path) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "mpi4py", str(HERE / "mpi_fields.py"), str(out)]
    if n > 1:
        cmd = [str(MPIEXEC), "-n", str(n)] + cmd
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return read_fields(out)


def test_round_trip_in_serial(tmp_path):
    """In process: the file holds the solution's DOF coordinates and values exactly, and
    the values are the solution at those points (evaluated independently)."""
    from nonlocal_fem.fem.post import sample
    sys.path.insert(0, str(HERE))
    try:
        import mpi_fields
    finally:
        sys.path.remove(str(HERE))
    out = tmp_path / "fields.npz"
    sol, f = mpi_fields.main(str(out))      # asserts the exact round trip
    assert {"x", "shear_rate", "cluster_size", "stress_ratio"} <= set(f)
    assert set(read_fields(tmp_path)) == set(f)          # the directory works too
    points = np.column_stack([f["x"], np.zeros(len(f["x"]))])
    evaluated = sample(sol.gdot, points)
    assert np.abs(evaluated - f["shear_rate"]).max() <= 1e-9 * f["shear_rate"].max()


@pytest.mark.mpi
def test_one_and_two_ranks_write_the_same_fields(tmp_path):
    a = _run(1, tmp_path / "one.npz")
    b = _run(2, tmp_path / "two.npz")       # each rank checked its own DOFs in the file
    ia = np.lexsort(np.round(a["x"] / 1e-9).T[::-1])    # round-off of the coordinates off
    ib = np.lexsort(np.round(b["x"] / 1e-9).T[::-1])
    assert np.allclose(a["x"][ia], b["x"][ib], atol=1e-12)
    gap = np.abs(a["shear_rate"][ia] - b["shear_rate"][ib]).max() / a["shear_rate"].max()
    assert gap < 1e-10, gap


def test_a_solve_writes_fields_npz_matching_its_profile(tmp_path):
    from nonlocal_fem.app.cli import main
    out = tmp_path / "pois"
    assert main(["solve", str(ROOT / "examples" / "poiseuille.toml"), "--out", str(out),
                 "--quiet", "--set", "mesh.n=120"]) == 0
    f = read_fields(out / "fields.npz")
    from nonlocal_fem.io import read_csv
    prof = read_csv(out / "profile.csv")
    order = np.argsort(f["x"][:, 0])
    assert np.allclose(f["x"][order, 0], prof["y"], rtol=0, atol=1e-15)
    assert np.allclose(f["shear_rate"][order], prof["shear_rate"], rtol=1e-10)
