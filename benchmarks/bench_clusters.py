"""Time the jammed-cluster analysis of synthetic sheared snapshots (target: 10,000 grains < 100 ms).

Usage: ``.venv/bin/python benchmarks/bench_clusters.py [--repeats R]``. Prints, per size
and per protocol variant (:class:`~dem_reference.clusters.ClusterProtocol`, by its label),
the median wall time of ``find_clusters`` + ``cluster_stats`` on a bi-periodic
Lees-Edwards snapshot (jittered triangular lattice, noisy simple shear), the same with
the shuffled-fluctuation floor (``shuffle_seed``), the bare ``scipy.spatial.Delaunay``
call, grains per second, and, per size, one ``find_cluster_variants`` call measuring
both variants and their floor on one triangulation (what ``calibration.json`` v2 does
per snapshot) against the four separate calls.
"""

import argparse
import time

import numpy as np
from scipy.spatial import Delaunay

from dem_reference.clusters import (ClusterProtocol, cluster_stats, find_cluster_variants, find_clusters,
                                    synthetic_shear)


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    print(f"{'grains':>7} {'protocol':>36} {'analysis [ms]':>14} {'floor [ms]':>11} "
          f"{'Delaunay only [ms]':>19} {'grains/s':>10} {'clusters':>9}")
    for nx, ny in ((50, 20), (100, 100)):
        pos, vel, radii, box = synthetic_shear(nx, ny, d=1e-3, shear_rate=10.0, seed=0, x_offset=0.37 * nx * 1e-3)
        t_del = median_time(lambda: Delaunay(pos), args.repeats)
        sep = 0.0
        both = [ClusterProtocol(connectivity=c) for c in ("vertex", "edge")]
        for pr in both:
            t = median_time(lambda: cluster_stats(find_clusters(pos, vel, radii, box, protocol=pr)), args.repeats)
            t_f = median_time(lambda: cluster_stats(find_clusters(pos, vel, radii, box, protocol=pr, shuffle_seed=1)),
                              args.repeats)
            n_c = cluster_stats(find_clusters(pos, vel, radii, box, protocol=pr)).n_clusters
            sep += t + t_f
            print(f"{len(pos):>7} {pr.label:>36} {t * 1e3:>14.1f} {t_f * 1e3:>11.1f} {t_del * 1e3:>19.1f} "
                  f"{len(pos) / t:>10.3g} {n_c:>9}")
        t_v = median_time(lambda: [[cluster_stats(c) for c in row] for row in find_cluster_variants(
            pos, vel, radii, box, protocols=both, shuffle_seeds=(None, 1))], args.repeats)
        print(f"{len(pos):>7} {'both variants + floor, one call':>36} {t_v * 1e3:>14.1f}   "
              f"(four separate calls: {sep * 1e3:.1f} ms)")


if __name__ == "__main__":
    main()
