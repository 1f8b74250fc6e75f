"""Time the jammed-cluster analysis of synthetic sheared snapshots (target: 10,000 grains < 100 ms).

Usage: ``.venv/bin/python benchmarks/bench_clusters.py [--repeats R]``. Prints, per size
and per connectivity (:class:`~dem_reference.clusters.ClusterProtocol`), the median wall
time of ``find_clusters`` + ``cluster_stats`` on a bi-periodic Lees-Edwards snapshot
(jittered triangular lattice, noisy simple shear), the same with the shuffled-fluctuation
floor (``shuffle_seed``), the bare ``scipy.spatial.Delaunay`` call, and grains per second.
"""

import argparse
import time

import numpy as np
from scipy.spatial import Delaunay

from dem_reference.clusters import ClusterProtocol, cluster_stats, find_clusters, synthetic_shear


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
    print(f"{'grains':>7} {'connectivity':>12} {'analysis [ms]':>14} {'floor [ms]':>11} "
          f"{'Delaunay only [ms]':>19} {'grains/s':>10} {'clusters':>9}")
    for nx, ny in ((50, 20), (100, 100)):
        pos, vel, radii, box = synthetic_shear(nx, ny, d=1e-3, shear_rate=10.0, seed=0, x_offset=0.37 * nx * 1e-3)
        t_del = median_time(lambda: Delaunay(pos), args.repeats)
        for conn in ("vertex", "edge"):
            pr = ClusterProtocol(connectivity=conn)
            t = median_time(lambda: cluster_stats(find_clusters(pos, vel, radii, box, protocol=pr)), args.repeats)
            t_f = median_time(lambda: cluster_stats(find_clusters(pos, vel, radii, box, protocol=pr, shuffle_seed=1)),
                              args.repeats)
            n_c = cluster_stats(find_clusters(pos, vel, radii, box, protocol=pr)).n_clusters
            print(f"{len(pos):>7} {conn:>12} {t * 1e3:>14.1f} {t_f * 1e3:>11.1f} {t_del * 1e3:>19.1f} "
                  f"{len(pos) / t:>10.3g} {n_c:>9}")


if __name__ == "__main__":
    main()
