"""Shared by the benchmark scripts: their common options and their ``--worker`` mode
under MPI."""

import argparse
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


def parser(doc: str) -> argparse.ArgumentParser:
    """The options every DOF-sweep benchmark takes: ``--max-dofs``, ``--ranks`` and the
    hidden ``--worker DOFS...`` (what :func:`run_worker` launches)."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--max-dofs", type=float, default=1e6)
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    p.add_argument("--worker", type=int, nargs="+", help=argparse.SUPPRESS)
    return p


def worker_mode(args, worker) -> bool:
    """With ``--worker``: run ``worker(dofs_list)`` on every rank, print its rows as JSON
    on rank 0 and return True; otherwise return False."""
    if not args.worker:
        return False
    rows = worker(args.worker)
    from nonlocal_fem._dolfinx import MPI
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps(rows))
    return True
