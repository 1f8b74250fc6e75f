"""Cross-validation of the DEM engines: mu(I) and the grain-weighted cluster size from
pymunk (hard contacts) and LAMMPS (soft contacts, kappa = 1e-3) on the same Lees-Edwards
systems (same grain count, seed and protocol). Prints a table and writes a figure.

    .venv/bin/python benchmarks/crossval_engines.py [--grains 1000] [--inertial 0.02 0.05 0.1 0.2]
        [--strain 16] [--from-strain S] [--seeds 1 2 3 4] [--out results/crossval]

Runs go through the CLI (`dem-reference run ... --engine E`), so each leaves a normal run
directory; an existing completed run is reused, not recomputed.

Both engines are compared over the same strain window (``--from-strain``, default half the
run), not over each run's MSER steady state: MSER looks at mu, which settles within a strain
unit or two of jamming, while the cluster size relaxes for 3-4 more strain units; LAMMPS
(whose barostat compacts the loose start at a capped rate, 3.7 strain units at I = 0.1)
jams later than pymunk, so the MSER windows of 8-strain runs put more of that relaxation
into the LAMMPS figure (README, "Cross-validation of the engines"). With several seeds the
table gives the mean over seeds and the seed-to-seed standard error.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def window_stats(run_dir: Path, from_strain: float) -> dict:
    """mu, I, P and grain-weighted ell/d over the snapshots at strain >= from_strain
    (the same per-snapshot quantities as `dem-reference analyze`, block errors)."""
    import numpy as np
    from dem_reference.analyze import _stat, snapshot_measures
    from dem_reference.runs import load_spec, load_snapshot, snapshot_paths
    flow = load_spec(run_dir).flow
    d, rho = flow.grain.diameter, flow.grain.density
    mu, P, I, ell, jf = [], [], [], [], []
    for p in snapshot_paths(run_dir):
        snap, strain = load_snapshot(p)
        if strain < from_strain:
            continue
        m = snapshot_measures(snap, flow)
        mu.append(m["mu"])
        P.append(m["pressure"])
        I.append(abs(m["shear_rate"]) * d * np.sqrt(rho / m["pressure"]))
        ell.append(m["cluster_stats"].ell_weighted / d)
        jf.append(m["cluster_stats"].jammed_fraction)
    return {"mu": _stat(mu), "pressure": _stat(P), "inertial_number": _stat(I),
            "cluster_ell_weighted_over_d": _stat(ell), "jammed_fraction": _stat(jf)}


def run_and_analyze(engine: str, I: float, seed: int, args) -> dict:
    opts = list(args.lammps_option) if engine == "lammps" else []
    out = Path(args.out) / (f"{engine}_I{I:g}_N{args.grains}" + (f"_s{seed}" if seed != 1 else "")
                            + (f"_S{args.strain:g}" if args.strain != 8 else "")
                            + "".join("_" + o.replace("=", "") for o in opts))
    meta = out / "metadata.json"
    if not (meta.exists() and json.loads(meta.read_text()).get("status") == "completed"):
        subprocess.run([str(BIN / "dem-reference"), "run", "plane-shear", "--lees-edwards",
                        "--engine", engine, "--grains", str(args.grains), "--inertial-number", str(I),
                        "--strain", str(args.strain), "--seed", str(seed), "--out", str(out),
                        "--no-progress"] + [a for o in opts for a in ("--engine-option", o)]
                       + (["--resume"] if out.exists() else []), check=True)
    from_strain = args.strain / 2 if args.from_strain is None else args.from_strain
    s = window_stats(out, from_strain)
    s["from_strain"] = from_strain
    s["wall_seconds"] = json.loads(meta.read_text()).get("performance_last_session", {}).get("wall_time_s")
    return s


def over_seeds(runs: list[dict], key: str) -> dict:
    """One run: its block-averaged mean and error; several: mean and standard error over seeds."""
    import numpy as np
    if len(runs) == 1:
        return runs[0][key]
    x = np.array([r[key]["mean"] for r in runs])
    return {"mean": float(x.mean()), "stderr": float(x.std(ddof=1) / np.sqrt(len(x))), "n": len(x)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--grains", type=int, default=1000)
    p.add_argument("--inertial", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2])
    p.add_argument("--strain", type=float, default=16.0)
    p.add_argument("--from-strain", type=float, default=None,
                   help="start of the common measurement window (default: half the run)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1])
    p.add_argument("--lammps-option", action="append", default=[], metavar="KEY=VALUE",
                   help="an --engine-option of the LAMMPS runs (repeatable), e.g. kappa=1e-4")
    p.add_argument("--out", default=str(ROOT / "results" / "crossval"))
    args = p.parse_args()
    rows = []
    for I in args.inertial:
        for engine in ("pymunk", "lammps"):
            runs = []
            for seed in args.seeds:
                r = run_and_analyze(engine, I, seed, args)
                runs.append(r)
                print(f"{engine:>7} I_imposed={I:<6g} seed={seed} strain>={r['from_strain']:g}: "
                      f"I={r['inertial_number']['mean']:.4f} "
                      f"mu={r['mu']['mean']:.3f}+-{r['mu']['stderr']:.3f} "
                      f"P/P0={r['pressure']['mean'] / 1000.0:.3f} "
                      f"ell_w/d={r['cluster_ell_weighted_over_d']['mean']:.2f}"
                      f"+-{r['cluster_ell_weighted_over_d']['stderr']:.2f} "
                      f"jammed={r['jammed_fraction']['mean']:.3f}", flush=True)
            s = {k: over_seeds(runs, k) for k in ("mu", "pressure", "inertial_number",
                                                  "cluster_ell_weighted_over_d", "jammed_fraction")}
            rows.append((engine, I, s))
    from dem_reference.analyze import SUMMARY_PROTOCOL
    print(f"\nclusters: {SUMMARY_PROTOCOL.label}")
    print(f"{'I':>6} {'mu pymunk':>16} {'mu lammps':>16} {'diff/sigma':>10} {'ell pymunk':>14} "
          f"{'ell lammps':>14} {'diff/sigma':>10}")
    for I in args.inertial:
        a, b = (next(s for e, i, s in rows if e == eng and i == I) for eng in ("pymunk", "lammps"))
        line = f"{I:>6g}"
        for key in ("mu", "cluster_ell_weighted_over_d"):
            d = a[key]["mean"] - b[key]["mean"]
            sig = (a[key]["stderr"] ** 2 + b[key]["stderr"] ** 2) ** 0.5
            line += (f" {a[key]['mean']:>9.3f}+-{a[key]['stderr']:.3f} "
                     f"{b[key]['mean']:>9.3f}+-{b[key]['stderr']:.3f} {d / sig:>10.2f}")
        print(line)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for engine, mk in (("pymunk", "o"), ("lammps", "s")):
        sel = [s for e, _, s in rows if e == engine]
        I = [s["inertial_number"]["mean"] for s in sel]
        ax[0].errorbar(I, [s["mu"]["mean"] for s in sel], [s["mu"]["stderr"] for s in sel],
                       fmt=mk, label=engine, capsize=3)
        ax[1].errorbar(I, [s["cluster_ell_weighted_over_d"]["mean"] for s in sel],
                       [s["cluster_ell_weighted_over_d"]["stderr"] for s in sel], fmt=mk,
                       label=engine, capsize=3)
    ax[0].set(xlabel="I (measured)", ylabel="mu (Love-Weber)", title=f"{args.grains} grains, Lees-Edwards")
    ax[1].set(xscale="log", yscale="log", xlabel="I", ylabel="grain-weighted ell / d",
              title=f"clusters: {SUMMARY_PROTOCOL.label}")
    from matplotlib.ticker import NullFormatter
    ax[1].xaxis.set_minor_formatter(NullFormatter())
    for a in ax:
        a.legend()
        a.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(args.out) / "crossval_engines.png"
    fig.savefig(path, dpi=120)
    print(f"\nfigure: {path}")


if __name__ == "__main__":
    main()
