"""Benchmark of the pymunk DEM adapter: grain-steps/s and the wrapper's overhead.

The overhead is the time the adapter spends outside ``pymunk.Space.step`` (reading the
contacts, folding the periodic images back, wraps, barostat, ghost bands) relative to the
time inside it, both measured in the same run on the same system. Target: <= 25 %. The part
of it spent in the bulk ``pymunk.batch`` calls themselves (with the Lees-Edwards barostat,
the read of every contact at every step; the bodies are read and written in a view of
Chipmunk's body structs) is shown separately ("batch I/O", also relative to the time inside
the step): that part is C inside pymunk, and it sets a floor under the overhead. The last
column is the overhead as a run sees it: the runner calls ``step(sample_steps)`` (10 steps)
between samples, and every call ends on a sync step (ghost bands rebuilt), which the long
call of the first measurement makes only every ~18 steps.

    .venv/bin/python benchmarks/bench_dem.py [--grains 1000 10000] [--steps 400] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

from dem_reference.engines import create_engine
from dem_reference.flows import build_system
from dem_reference.params import PlaneShearSpec, RunSpec


def bench(n: int, lees_edwards: bool, steps: int, warmup: int, I: float = 0.05) -> dict:
    spec = RunSpec(flow=PlaneShearSpec(n_grains=n, inertial_number=I, lees_edwards=lees_edwards), seed=1)
    t = time.perf_counter()
    system = build_system(spec)
    e = create_engine("pymunk", system, spec.numerics)
    t_build = time.perf_counter() - t
    e.step(warmup)                           # compaction and start-up (dense steady contacts)
    t0 = e.timing()
    e.step(steps)
    t1 = e.timing()
    chunk = spec.numerics.sample_steps
    for _ in range(steps // chunk):          # as the runner steps between two samples
        e.step(chunk)
    t2 = e.timing()
    space = t1["space_step"] - t0["space_step"]
    total = t1["total"] - t0["total"]
    io = t1.get("batch_io", 0.0) - t0.get("batch_io", 0.0)
    space_r, total_r = (t2[k] - t1[k] for k in ("space_step", "total"))
    return {"grains": n, "flow": "lees-edwards" if lees_edwards else "walls", "steps": steps,
            "build_s": t_build, "grain_steps_per_s": n * steps / total,
            "bare_grain_steps_per_s": n * steps / space, "overhead": (total - space) / space,
            "batch_io": io / space, "runner_chunk": chunk,
            "runner_overhead": (total_r - space_r) / space_r,
            "ghosts": int(e.sample()["n_ghosts"])}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--grains", type=int, nargs="+", default=[1000, 10000])
    p.add_argument("--steps", type=int, default=600, help="timed steps (fewer for 10,000 grains)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    rows = []
    for n in a.grains:
        steps = a.steps if n <= 2000 else max(100, a.steps // 3)
        warmup = 3000
        for le in (False, True):
            rows.append(bench(n, le, steps, warmup))
    if a.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'grains':>7} {'flow':>13} {'M grain-steps/s':>16} {'bare pymunk':>12} {'overhead':>9} "
          f"{'batch I/O':>10} {'ghosts':>7} {'overhead, step(' + str(rows[0]['runner_chunk']) + ')':>18}")
    for r in rows:
        print(f"{r['grains']:>7} {r['flow']:>13} {r['grain_steps_per_s'] / 1e6:>16.3f} "
              f"{r['bare_grain_steps_per_s'] / 1e6:>12.3f} {100 * r['overhead']:>8.1f}% "
              f"{100 * r['batch_io']:>9.1f}% {r['ghosts']:>7} {100 * r['runner_overhead']:>17.1f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
