"""LAMMPS engine benchmark and cross-validation figures (prints numbers; not a test).

Speed (steady Lees-Edwards shear, I = 0.05, kappa = 1e-3, after compaction)::

    .venv/bin/python benchmarks/bench_lammps.py speed --grains 10000
    .venv/bin/mpiexec -n 2 .venv/bin/python -m mpi4py benchmarks/bench_lammps.py speed --grains 10000

prints grain-steps/s, simulated time in t0 per wall-second and each rank's CPU time over
wall time (below 1: the rank was not running all the time -- other jobs on the cores;
MPICH busy-waits, so a rank waiting for a descheduled partner still counts as busy), and
with ``--breakdown 2000`` LAMMPS' own Pair/Neigh/Comm/Modify timing of 2000 steps (the
same for the pymunk engine on one rank when it is importable, ``--pymunk``).

mu(I) and the grain-weighted mean cluster size (Lees-Edwards, 1000 grains)::

    .venv/bin/python benchmarks/bench_lammps.py mu --grains 1000 --inertial 0.01 0.05 0.1 0.2

Each point: compaction and ``--warmup`` strain units, then ``--measure`` strain units
with a snapshot every 0.1 strain; Love-Weber mu (time-averaged stresses, block-averaged
error), clusters from :mod:`dem_reference.clusters` by the paper's homogeneous protocol
(:data:`~dem_reference.clusters.PAPER_HOMOGENEOUS`: vertex connectivity, threshold the
system mean |dv|; its label is printed with the numbers): grain-weighted mean n,
ell = sqrt(n) d and the largest cluster's share of the grains.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from dem_reference.clusters import PAPER_HOMOGENEOUS, cluster_stats, snapshot_clusters
from dem_reference.engines.lammps_engine import LammpsEngine, LammpsOptions
from dem_reference.flows import build_system
from dem_reference.measure import block_average, love_weber_stress
from dem_reference.params import PlaneShearSpec, RunSpec


def _engine(n, inertial, seed, kappa):
    spec = RunSpec(flow=PlaneShearSpec(n_grains=n, inertial_number=inertial, lees_edwards=True), seed=seed)
    return spec.flow, LammpsEngine(build_system(spec), options=LammpsOptions(kappa=kappa))


def speed(args):
    flow, eng = _engine(args.grains, 0.05, 1, args.kappa)
    t0 = flow.t0
    per = int(round(1.0 / (flow.shear_rate * eng.dt)))             # steps per strain unit
    w = time.perf_counter()
    eng.step(int(args.compact * per))                               # compaction + start-up
    wc = time.perf_counter() - w
    steps = args.steps
    w, c = time.perf_counter(), time.process_time()
    eng.step(steps)
    wall, cpu = time.perf_counter() - w, time.process_time() - c
    cpus = [cpu] if eng.comm is None or eng.size == 1 else eng.comm.allgather(cpu)
    s = eng.sample()                                                # collective
    if eng.rank == 0:
        print(f"lammps ranks={eng.size} grains={args.grains} kappa={args.kappa} dt={eng.dt / t0:.3g} t0 "
              f"phi={s['solid_fraction']:.3f} P/P0={s['sigma_yy'] / flow.pressure:.3f} "
              f"(start-up {args.compact} strain: {wc:.1f} s; load average {os.getloadavg()[0]:.1f} "
              f"on {os.cpu_count()} CPUs)")
        print(f"  {steps} steps in {wall:.2f} s: {args.grains * steps / wall / 1e6:.2f} M grain-steps/s, "
              f"{steps * eng.dt / t0 / wall:.2f} t0 per wall-second; CPU time / wall time per rank "
              + " ".join(f"{x / wall:.2f}" for x in cpus))
    if args.breakdown:
        # LAMMPS' own timing of one uninterrupted run (no barostat update inside): Pair and
        # Neigh are the work a rank does, Comm and Modify include its waits for the others
        # (ghost exchange, the pressure reductions of the shear control)
        import tempfile
        with tempfile.TemporaryDirectory() as tmp:
            path = eng.comm.bcast(os.path.join(tmp, "log.lammps"), root=0) if eng.size > 1 else \
                os.path.join(tmp, "log.lammps")
            eng._lmp.command(f"log {path}")
            eng._lmp.command(f"run {args.breakdown} pre no post yes")
            eng._lmp.command("log none")
            if eng.rank == 0:
                text = open(path).read()
                keep = ("Loop time", "CPU use", "Section", "Pair ", "Neigh ", "Comm ", "Modify ",
                        "Other ", "Neighbor list builds", "Nlocal", "Nghost")
                print("  LAMMPS timing of", args.breakdown, "steps:")
                for line in text.splitlines():
                    if line.startswith(keep):
                        print("   ", line)
            if eng.size > 1:
                eng.comm.Barrier()
        eng._pre = True
    if args.pymunk and eng.size == 1:
        try:
            from dem_reference.engines.pymunk_engine import PymunkEngine
            from dem_reference.params import Numerics
        except ImportError as exc:
            print(f"pymunk engine not importable: {exc}")
            return
        spec = RunSpec(flow=flow, seed=1)
        pe = PymunkEngine(build_system(spec), Numerics())
        pe.step(200)
        w = time.perf_counter()
        pe.step(args.pymunk_steps)
        wall = time.perf_counter() - w
        dt = build_system(spec).dt
        print(f"pymunk grains={args.grains} dt={dt / t0:.3g} t0 (not compacted): "
              f"{args.grains * args.pymunk_steps / wall / 1e6:.2f} M grain-steps/s, "
              f"{args.pymunk_steps * dt / t0 / wall:.2f} t0 per wall-second")


def mu(args):
    for inertial in args.inertial:
        flow, eng = _engine(args.grains, inertial, args.seed, args.kappa)
        per = int(round(0.1 / (flow.shear_rate * eng.dt)))          # steps per 0.1 strain
        w = time.perf_counter()
        # compaction needs about ln(0.8/0.55)/(0.2 kappa) barostat updates
        n_compact = int(np.log(0.8 / 0.55) / (0.2 * args.kappa) * eng.options.barostat_steps * 1.2)
        eng.step(n_compact + int(10 * args.warmup) * per)
        sig, nw, ell, big = [], [], [], []
        for _ in range(int(10 * args.measure)):
            eng.step(per)
            sn = eng.snapshot()
            sig.append(love_weber_stress(sn))
            cs = cluster_stats(snapshot_clusters(sn, protocol=PAPER_HOMOGENEOUS))
            nw.append(cs.n_weighted)
            ell.append(cs.ell_weighted / flow.grain.diameter)
            big.append(cs.largest_fraction)
        sig = np.array(sig)
        m = abs(sig[:, 0, 1].mean()) / sig[:, 1, 1].mean()
        bm = block_average(np.abs(sig[:, 0, 1]) / sig[:, 1, 1])
        bp = block_average(sig[:, 1, 1] / flow.pressure)
        bn = block_average(np.array(nw))
        if eng.rank == 0:
            print(f"I={inertial:<6g} mu={m:.3f} +- {bm.stderr:.3f}  P/P0={bp.mean:.3f} +- {bp.stderr:.3f}  "
                  f"n_w={bn.mean:.1f} +- {bn.stderr:.1f}  ell_w/d={np.mean(ell):.2f}  "
                  f"largest={np.mean(big):.3f} of the grains  [clusters: {PAPER_HOMOGENEOUS.label}]  "
                  f"({time.perf_counter() - w:.0f} s, {len(sig)} snapshots)", flush=True)
        eng.close()


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("speed")
    s.add_argument("--grains", type=int, default=10000)
    s.add_argument("--steps", type=int, default=5000)
    s.add_argument("--compact", type=float, default=0.5, help="start-up strain before timing")
    s.add_argument("--kappa", type=float, default=1e-3)
    s.add_argument("--breakdown", type=int, default=0, metavar="STEPS",
                   help="also print LAMMPS' timing breakdown (Pair/Neigh/Comm/Modify) of STEPS steps")
    s.add_argument("--pymunk", action="store_true")
    s.add_argument("--pymunk-steps", type=int, default=500)
    m = sub.add_parser("mu")
    m.add_argument("--grains", type=int, default=1000)
    m.add_argument("--inertial", type=float, nargs="+", default=[0.01, 0.05, 0.1, 0.2])
    m.add_argument("--warmup", type=float, default=3.0)
    m.add_argument("--measure", type=float, default=6.0)
    m.add_argument("--kappa", type=float, default=1e-3)
    m.add_argument("--seed", type=int, default=1)
    a = p.parse_args()
    speed(a) if a.what == "speed" else mu(a)


if __name__ == "__main__":
    main()
