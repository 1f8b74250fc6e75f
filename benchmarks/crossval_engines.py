"""Cross-validation of the DEM engines: mu(I) and the grain-weighted cluster size from
pymunk (hard contacts) and LAMMPS (soft contacts, kappa = 1e-3) on the same Lees-Edwards
systems (same grain count, seed and protocol). Prints a table and writes a figure.

    .venv/bin/python benchmarks/crossval_engines.py [--grains 1000] [--inertial 0.02 0.05 0.1 0.2]
        [--strain 8] [--out results/crossval]

Runs go through the CLI (`dem-reference run ... --engine E`), so each leaves a normal run
directory; an existing completed run is reused, not recomputed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def run_and_analyze(engine: str, I: float, args) -> dict:
    out = Path(args.out) / f"{engine}_I{I:g}_N{args.grains}"
    meta = out / "metadata.json"
    if not (meta.exists() and json.loads(meta.read_text()).get("status") == "completed"):
        subprocess.run([str(BIN / "dem-reference"), "run", "plane-shear", "--lees-edwards",
                        "--engine", engine, "--grains", str(args.grains), "--inertial-number", str(I),
                        "--strain", str(args.strain), "--seed", str(args.seed), "--out", str(out),
                        "--no-progress"] + (["--resume"] if out.exists() else []), check=True)
    res = subprocess.run([str(BIN / "dem-reference"), "analyze", str(out), "--json"],
                         check=True, capture_output=True, text=True)
    s = json.loads(res.stdout)
    s["wall_seconds"] = json.loads(meta.read_text()).get("performance_last_session", {}).get("wall_time_s")
    return s


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--grains", type=int, default=1000)
    p.add_argument("--inertial", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2])
    p.add_argument("--strain", type=float, default=8.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default=str(ROOT / "results" / "crossval"))
    args = p.parse_args()
    rows = []
    for I in args.inertial:
        for engine in ("pymunk", "lammps"):
            s = run_and_analyze(engine, I, args)
            rows.append((engine, I, s))
            print(f"{engine:>7} I_imposed={I:<6g} I={s['inertial_number']['mean']:.4f} "
                  f"mu={s['mu']['mean']:.3f}+-{s['mu']['stderr']:.3f} "
                  f"P/P0={s['pressure']['mean'] / 1000.0:.3f} "
                  f"ell_w/d={s['cluster_ell_weighted_over_d']['mean']:.2f}"
                  f"+-{s['cluster_ell_weighted_over_d']['stderr']:.2f}", flush=True)
    print(f"\n{'I':>6} {'mu pymunk':>16} {'mu lammps':>16} {'diff/sigma':>10}")
    for I in args.inertial:
        a, b = (next(s for e, i, s in rows if e == eng and i == I) for eng in ("pymunk", "lammps"))
        d = a["mu"]["mean"] - b["mu"]["mean"]
        sig = (a["mu"]["stderr"] ** 2 + b["mu"]["stderr"] ** 2) ** 0.5
        print(f"{I:>6g} {a['mu']['mean']:>9.3f}+-{a['mu']['stderr']:.3f} "
              f"{b['mu']['mean']:>9.3f}+-{b['mu']['stderr']:.3f} {d / sig:>10.2f}")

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
    ax[1].set(xscale="log", yscale="log", xlabel="I", ylabel="grain-weighted ell / d")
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
