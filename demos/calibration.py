# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Calibrating the non-local model from DEM, step by step
#
# The chain of the paper (and of `docs/theory.md`, "The calibration chain"):
#
# 1. plane-shear DEM runs at several inertial numbers give the local law
#    $\mu(I) = \mu_0 + bI$ and the cluster law $\ell = c\,d\,I^{-\alpha}$;
# 2. Poiseuille DEM runs give the prefactor $A$ of the closure $\ell = A d/\sqrt{I}$, by
#    matching the solver's velocity profile to the DEM one with the measured wall shear
#    rates as boundary data.
#
# `nonlocal-fem calibrate RUN... --out params.toml` does all of it; here each step is done
# by hand with the same library functions. **Data**: the bundled dataset when
# `dem_reference/data/` holds one; otherwise a *tiny* dataset generated here
# (300-500 grains, strain 2: a pipeline check whose numbers are not physics).

# %%
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from nonlocal_fem.calibration.validate import bundled_dataset

data = bundled_dataset()
if data is None:
    from dem_reference.dataset import TINY, run_dataset
    data = Path("results/calibration_demo/runs")
    print("No bundled dataset: generating the TINY pipeline-check dataset "
          f"({len(TINY)} runs, a few hundred grains each) into {data}")
    run_dataset(data, table="tiny", resume=True, progress=lambda s: None)
    TINY_DATA = True
else:
    print(f"Using the bundled dataset {data}")
    TINY_DATA = False
runs_dirs = sorted(p.parent for p in data.glob("*/metadata.json"))

# %% [markdown]
# ## Loading the runs
#
# `nonlocal_fem.calibration.dem_data.load_runs` turns each run directory into plain arrays (it
# refuses runs with different grain parameters). Plane-shear runs give band averages;
# Poiseuille runs give profiles between the wall surfaces, the wall shear rates (slope
# of $v_x(y)$ of the grains within 2 d of each wall) and the slip.

# %%
from nonlocal_fem.calibration.dem_data import load_runs

runs = load_runs(runs_dirs)
plane = [r for r in runs if r.kind == "plane-shear"]
pois = [r for r in runs if r.kind == "poiseuille"]
d = runs[0].d
for r in plane:
    print(f"{r.name:18s} N = {r.n_grains:5d}  I = {r.I:.4f} +- {r.I_err:.4f}  mu = {r.mu:.3f} +- "
          f"{r.mu_err:.3f}  ell_w/d = {r.cluster.ell_w / d:.2f}  floor/d = {r.cluster.floor_w / d:.2f}  "
          f"largest = {r.cluster.largest_n:.0f}")
for r in pois:
    print(f"{r.name:18s} H = {r.H / d:.1f} d  g = {r.g} m/s^2  phi = {r.phi:.3f}  wall rates = "
          f"{np.round(r.wall_rates, 1)} 1/s  slip = {np.round(r.slip, 3)} m/s")

# %% [markdown]
# ## Step 1: the local law

# %%
from nonlocal_fem.calibration.calibrate import choose_law, fit_cluster_law, fit_local_laws, law_of

lin, jop, notes = fit_local_laws(plane)
print(f"mu0 = {lin['mu0']:.4f} +- {lin.errors['mu0']:.4f}, b = {lin['b']:.3f} +- {lin.errors['b']:.3f} "
      f"(paper: 0.266, 1.54)")
if jop is not None:
    print("Jop law: " + ", ".join(f"{k} = {jop[k]:.3f} +- {jop.errors[k]:.3f}" for k in ("mu_s", "mu_2", "I0")))
law_name, why = choose_law(lin, jop, pois)  # the law whose fitted range covers the Poiseuille layers
law_fit = jop if law_name == "jop" else lin
print(f"local law used below: {law_name} ({why})")
print(*notes, sep="\n")
I = np.array([r.I for r in plane])
fig, ax = plt.subplots(figsize=(6, 4))
ax.errorbar(I, [r.mu for r in plane], [r.mu_err for r in plane], xerr=[r.I_err for r in plane],
            fmt="o", label="DEM (plane shear)")
Ig = np.linspace(0, I.max() * 1.1, 50)
ax.plot(Ig, lin["mu0"] + lin["b"] * Ig, label="fit $\\mu_0 + bI$")
if jop is not None:
    ax.plot(Ig, law_of(jop).mu(Ig), label="fit, Jop law")
ax.set_xlabel("inertial number I")
ax.set_ylabel(r"stress ratio $\mu$")
ax.legend()
plt.show()

# %% [markdown]
# ## Step 2: the cluster law
#
# The grain-weighted mean cluster size (the cluster a random grain belongs to) is fitted
# over a range fixed by a rule that does not look at the exponent: drop points whose
# largest cluster holds more than 10 % of the grains (system-size saturation) and points
# less than 1.5 times the shuffled-velocity floor (no signal above the noise).

# %%
cl = fit_cluster_law(plane)
for n, k, why in zip(cl["names"], cl["keep"], cl["reasons"]):
    print(f"{n:18s} {'fitted' if k else 'excluded: ' + why}")
f = cl["fit"]
print(cl.get("note") or f"alpha = {f['alpha']:.3f} +- {f.errors['alpha']:.3f}, c = {f['c']:.3f}")
for e in cl["local_exponents"]:  # how the exponent runs with I, whatever the fitted range
    print(f"  local exponent over I = {e['I_low']:.3g}-{e['I_high']:.3g}: {e['alpha']:.2f} +- {e['alpha_err']:.2f}")
keep = cl["keep"]
fig, ax = plt.subplots(figsize=(6, 4))
ax.errorbar(I[keep], cl["ell_w_over_d"][keep], cl["ell_w_err_over_d"][keep], fmt="o", label="grain-weighted (fitted)")
ax.errorbar(I[~keep], cl["ell_w_over_d"][~keep], cl["ell_w_err_over_d"][~keep], fmt="o", mfc="none",
            label="grain-weighted (excluded)")
ax.plot(I, cl["ell_n_over_d"], "s", label="number mean")
ax.plot(I, cl["floor_over_d"], "x--", color="grey", label="shuffled floor")
ax.plot(I, cl["ell_w_over_d"][0] * (I / I[0]) ** -0.5, "k:", label="slope -1/2")
if f is not None:
    ax.plot(I[keep], f["c"] * I[keep] ** -f["alpha"], "-", label="fit")
ax.set_xscale("log")
ax.set_yscale("log")
ax.set_xlabel("inertial number I")
ax.set_ylabel(r"cluster size $\ell/d$")
ax.legend(fontsize=7)
fig.suptitle("tiny pipeline-check dataset (not physics)" if TINY_DATA else "bundled dataset")
plt.show()

# %% [markdown]
# ## Step 3: A from the Poiseuille profiles
#
# One least-squares problem over all widths; each evaluation is a solve of eq. 4 with the
# measured wall shear rates (Dirichlet) and the measured bottom slip.

# %%
from nonlocal_fem.calibration.fits import predict_velocity
from nonlocal_fem.calibration.calibrate import fit_A, model_of, velocity_profiles
from nonlocal_fem.model.rheology import ClusterLength
from nonlocal_fem.calibration.heldout import local_velocity

profiles = velocity_profiles(pois)
A = fit_A(profiles, model_of(runs[0].grain, law_fit), "cluster")
print(f"A = {A['A']:.3f} +- {A.errors['A']:.3f} (paper: 0.55, with its linear law); chi2_red = {A.chi2_red:.3g}")
model = model_of(runs[0].grain, law_fit, ClusterLength(A["A"]))
ncol = min(3, len(profiles))
nrow = -(-len(profiles) // ncol)
fig, ax = plt.subplots(nrow, ncol, figsize=(4.5 * ncol, 3.6 * nrow), squeeze=False)
for a in ax.flat[len(profiles):]:
    a.set_visible(False)
for a, p in zip(ax.flat, profiles):
    v_nl = predict_velocity(p, model)
    v_loc, _ = local_velocity(p, model, p.y)
    a.errorbar(p.y / d, p.v, p.v_err, fmt="o", ms=3, label="DEM")
    a.plot(p.y / d, v_nl, label=f"non-local (RMS {np.sqrt(np.mean((v_nl - p.v) ** 2)):.3g} m/s)")
    a.plot(p.y / d, v_loc, "--", label=f"local (RMS {np.sqrt(np.mean((v_loc - p.v) ** 2)):.3g} m/s)")
    a.set_xlabel("y/d")
    a.set_ylabel("$v_x$ [m/s]")
    a.set_title(p.label)
    a.legend(fontsize=8)
plt.show()
assert A.errors["A"] > 0 and np.isfinite(A["A"])

# %% [markdown]
# ## The parameter file
#
# `write_params` gives `[material]`, `[law]` and `[closure]` tables that drop into a case
# file, with the uncertainties and provenance in comments and in the JSON sidecar.

# %%
import tomllib

from nonlocal_fem.calibration.calibrate import calibrate_runs, write_params

cal = calibrate_runs(runs)
toml, side = write_params(cal, Path("results/calibration_demo/params.toml"))
print(toml.read_text())
assert tomllib.loads(toml.read_text())["closure"]["A"] == cal.A["A"]
