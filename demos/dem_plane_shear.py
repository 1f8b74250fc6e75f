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
# # The DEM reference: homogeneous plane shear and its jammed clusters
#
# The solver is calibrated on a 2D discrete-element model of the paper's flows
# (Kharel & Rognon, section 2): disks with diameters uniform in $[0.8, 1.2]\,d$,
# friction 0.5, restitution 0.5, sheared at constant pressure $P$ and prescribed
# inertial number $I = \dot\gamma\, d\sqrt{\rho/P}$. The engine is pymunk (hard
# contacts); the adapter adds periodic images, Lees-Edwards boundaries (the images above
# slide at $\dot\gamma L_y$) and a barostat on the box height. Everything after the
# engine works on plain arrays: the Love-Weber stress, the layer profiles, and the
# paper's jammed clusters (Delaunay triangles whose three relative normal velocities are
# below the mean).
#
# Cluster protocol: the paper's literal reading, `PAPER_HOMOGENEOUS` (vertex
# connectivity: two jammed triangles sharing a grain are one cluster; threshold the mean
# relative normal velocity of the whole system). Every number and figure below states it;
# the profiles use `PAPER_PROFILE` (the same with the mean of each layer).
#
# This notebook runs a short bi-periodic Lees-Edwards shear at $I = 0.05$ (about 10 s),
# checks $\mu$ against the paper's local law $\mu = 0.266 + 1.54\,I$, and shows the
# clusters as in the paper's Fig. 1a.

# %%
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dem_reference import runs
from dem_reference.analyze import analyze
from dem_reference.clusters import PAPER_HOMOGENEOUS, ClusterProtocol, cluster_stats, snapshot_clusters
from dem_reference.params import Numerics, PlaneShearSpec, RunSpec
from dem_reference.plot import plot_snapshot

spec = RunSpec(flow=PlaneShearSpec(n_grains=500, inertial_number=0.05, strain=5.0, lees_edwards=True),
               numerics=Numerics(snapshot_strain=0.2), seed=1)
out = Path(tempfile.mkdtemp()) / "le_I0.05"
runs.run(spec, out)
print(f"t0 = {spec.flow.t0:.3g} s, shear rate = {spec.flow.shear_rate:.3g} 1/s, run in {out}")

# %% [markdown]
# ## Start-up: the barostat compacts the loose packing
#
# The run starts from a loose, contact-free packing (solid fraction 0.55) with the
# linear velocity profile. The box height is a virtual wall of one grain layer's mass
# pushed by the contacts across the periodic seam and by $P L_x$: $\sigma_{yy}$ settles on
# $P$ within one strain unit, and $\mu = |\sigma_{xy}|/\sigma_{yy}$ on its steady value.

# %%
ts = runs.load_timeseries(out)
P = spec.flow.pressure
k = 20                                             # running mean over 20 samples
smooth = lambda x: np.convolve(x, np.ones(k) / k, mode="valid")
fig, ax = plt.subplots(1, 2, figsize=(10, 3.2))
ax[0].plot(smooth(ts["strain"]), smooth(ts["sigma_yy"]) / P, label=r"$\sigma_{yy}/P$")
ax[0].plot(smooth(ts["strain"]), smooth(ts["solid_fraction"]), label=r"solid fraction")
ax[0].axhline(1.0, color="k", lw=0.5)
ax[0].set_xlabel("strain")
ax[0].legend()
ax[1].plot(smooth(ts["strain"]), np.abs(smooth(ts["sigma_xy"])) / smooth(ts["sigma_yy"]))
ax[1].axhline(0.266 + 1.54 * 0.05, color="k", ls="--", lw=0.8, label="paper's local law")
ax[1].set_ylim(0, 0.7)
ax[1].set_xlabel("strain")
ax[1].set_ylabel(r"$\mu$")
ax[1].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Steady state: $\mu$, $I$ and cluster sizes with error bars
#
# `analyze` detects the end of the transient (MSER-5 on the per-snapshot $\mu$) and
# block-averages over the steady snapshots. Two cluster averages differ a lot: the
# number mean (every cluster counts once, lone triangles dominate) and the
# grain-weighted mean $\sum n^2/\sum n$ (the cluster a random grain belongs to).

# %%
s = analyze(out, plots=False)
print(f"cluster statistics by: {s['cluster_protocol']['label']}; "
      f"ell_m(y) by: {s['profiles']['ell_m_protocol']['label']}")
for key in ("mu", "inertial_number", "pressure", "cluster_n_number_mean", "cluster_n_weighted_mean",
            "largest_cluster_fraction"):
    print(f"{key:26s} {s[key]['mean']:.4g} +- {s[key]['stderr']:.2g}")
mu, I = s["mu"]["mean"], s["inertial_number"]["mean"]
assert abs(mu - (0.266 + 1.54 * I)) < 0.05, (mu, I)      # the paper's local law
assert abs(s["pressure"]["mean"] / P - 1) < 0.2
assert s["cluster_n_weighted_mean"]["mean"] > s["cluster_n_number_mean"]["mean"]

# %% [markdown]
# ## A snapshot like the paper's Fig. 1a
#
# Grains are coloured by their mean relative normal velocity with their Delaunay
# neighbours (in units of the system mean); the jammed clusters of at least three grains
# are dark blue. They are transient: the next snapshot has other ones.

# %%
snap, strain = runs.load_snapshot(runs.snapshot_paths(out)[-1])
c = snapshot_clusters(snap, protocol=PAPER_HOMOGENEOUS)
fig = plot_snapshot(snap, c, None, title=f"Lees-Edwards shear, I = {I:.3f}, strain {strain:.1f}\n"
                                         f"clusters: {PAPER_HOMOGENEOUS.label}")
plt.show()

# %% [markdown]
# ## Vertex or edge connectivity
#
# The same snapshot with edge connectivity (jammed triangles must share an edge), a
# stricter variant the paper does not use: the clusters split where they touch at a
# single grain, and the grain-weighted size drops.

# %%
EDGE = ClusterProtocol(connectivity="edge")
for pr in (PAPER_HOMOGENEOUS, EDGE):
    st = cluster_stats(snapshot_clusters(snap, protocol=pr))
    print(f"{pr.label:32s} ell_w/d = {st.ell_weighted / spec.flow.grain.diameter:.2f}, "
          f"largest cluster {st.largest_n} grains ({st.largest_fraction:.2f} of the system)")

# %% [markdown]
# ## Cluster-size distribution
#
# Per snapshot, the sizes of all clusters (in grains). The tail is what the
# grain-weighted mean sees.

# %%
sizes = np.concatenate([snapshot_clusters(runs.load_snapshot(p)[0], protocol=PAPER_HOMOGENEOUS).sizes
                        for p in runs.snapshot_paths(out)[-10:]])
fig, ax = plt.subplots(figsize=(5, 3.2))
bins = np.unique(np.round(np.logspace(0, np.log10(sizes.max() + 1), 25)))
ax.hist(sizes, bins=bins, log=True)
ax.set_xscale("log")
ax.set_xlabel("cluster size n [grains]")
ax.set_ylabel("count (last 10 snapshots)")
st = cluster_stats(c)                              # the snapshot above, PAPER_HOMOGENEOUS
ax.set_title(f"number mean {st.n_mean:.1f}, grain-weighted mean {st.n_weighted:.1f}\n"
             f"({PAPER_HOMOGENEOUS.label})", fontsize=9)
fig.tight_layout()
plt.show()
