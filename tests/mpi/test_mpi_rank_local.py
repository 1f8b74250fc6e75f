"""A check on rank-local data, called through the Python API on 2 ranks, raises on every
rank (nonlocal_fem.parallel.collective): no rank is left waiting in the solver."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"


@pytest.mark.mpi
def test_stress_check_on_one_rank_raises_on_both():
    env = dict(os.environ, OMP_NUM_THREADS="1", NONLOCAL_FEM_MPI_TIMEOUT="600")
    cmd = [str(MPIEXEC), "-n", "2", sys.executable, "-m", "mpi4py",
           str(HERE / "mpi_rank_local.py")]
    # a generous limit: a hang (the old behaviour) runs into it, a collective error ends in s
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr[-3000:]
    # the two ranks' lines may interleave in the captured stream
    said = sorted(re.findall(r"rank (\d): (\w+): Annular flow: the domain reaches r", res.stdout))
    assert said == [("0", "ValueError"), ("1", "RemoteError")], res.stdout


@pytest.mark.mpi
def test_unreadable_gmsh_file_raises_on_both_ranks(tmp_path):
    """gmsh reads on rank 0 only; its failure is broadcast, so rank 1 raises too instead of
    waiting in the mesh distribution (dolfinx's read_from_msh left it waiting)."""
    bad = tmp_path / "bad.msh"
    bad.write_text("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\ngarbage\n")
    code = ("import nonlocal_fem\nfrom nonlocal_fem._dolfinx import MPI\n"
            "from nonlocal_fem.fem.mesh import read_gmsh\n"
            f"try:\n    read_gmsh({str(bad)!r})\n    print('rank', MPI.COMM_WORLD.rank, 'read')\n"
            "except ValueError as exc:\n    print('rank', MPI.COMM_WORLD.rank, 'ValueError', exc)\n")
    script = tmp_path / "read_bad.py"
    script.write_text(code)
    cmd = [str(MPIEXEC), "-n", "2", sys.executable, "-m", "mpi4py", str(script)]
    res = subprocess.run(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True,
                         text=True, timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr[-3000:]
    said = sorted(re.findall(r"rank (\d) (\w+) could not read gmsh mesh", res.stdout))
    assert said == [("0", "ValueError"), ("1", "ValueError")], res.stdout
