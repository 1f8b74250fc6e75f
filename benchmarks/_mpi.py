"""Shared by the benchmark scripts: run a script's ``--worker`` mode under MPI."""

import json
import os
import subprocess
import sys
from pathlib import Path


def run_worker(script: str, ranks: int, dofs_list: list[int]) -> list[dict]:
    """``mpiexec -n ranks python -m mpi4py script --worker DOFS...``; the JSON rows it prints
    last (rank 0)."""
    mpiexec = Path(sys.executable).parent / "mpiexec"
    cmd = [str(mpiexec), "-n", str(ranks), sys.executable, "-m", "mpi4py", script,
           "--worker", *map(str, dofs_list)]
    res = subprocess.run(cmd, capture_output=True, text=True,
                         env=dict(os.environ, OMP_NUM_THREADS="1"))
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-3000:])
    return json.loads(res.stdout.strip().splitlines()[-1])
