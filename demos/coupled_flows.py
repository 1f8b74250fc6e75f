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
# # Ducts and chutes where the stress is not known: momentum balance + eq. 4
#
# In a duct or a chute of any cross-section the grains move along the axis $z$ with a
# velocity $w(x, y)$, driven by a body force $f$ (gravity along a slope, a pressure
# gradient). The stress $\tau = P\mu\,\nabla w/|\nabla w|$ is not known beforehand: the
# momentum balance $\nabla\cdot\tau + f = 0$ is solved together with the kinematics
# $|\nabla w| = \dot\gamma$ and the non-local relation of Kharel & Rognon,
#
# $$\dot\gamma - c\,\ell^2\nabla^2\dot\gamma = \dot\gamma_b(\mu),\qquad \ell = A d/\sqrt{I},\quad I = \dot\gamma t_0 .$$
#
# `nonlocal_fem.coupled` solves for $(w, \dot\gamma, \mu)$ in one mixed space
# ($P_2\times P_1\times P_1$), with $\mu$ the multiplier of $|\nabla w| = \dot\gamma$ below
# yield, a regularised inverse law (parameter `I_reg`, an inertial number) and Newton from
# the local solution. The local problem (`local=True`) is solved with $\mu$ eliminated,
# $\mu = \mu_r(t_0|\nabla w|)$: one convex problem in $w$. This notebook solves a rectangular duct and a half-pipe chute from
# gmsh meshes, local against non-local, and the flow rate against the driving force for
# several duct sizes.

# %%
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from nonlocal_fem.coupled import AntiPlaneProblem, CoupledOptions, HydrostaticPressure, Wall, solve
from nonlocal_fem.fem.forms import Flux, ShearRate
from nonlocal_fem.fem.mesh import read_gmsh
from nonlocal_fem.plot import map_figure
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel

grain = Grain(d=1e-3, rho=2500.0)
law = LinearLaw(mu0=0.266, b=1.54)
model = NonlocalModel(grain, law, ClusterLength(A=0.55))
P = 1000.0
t0 = grain.inertial_time(P)
MESHES = Path("examples/meshes")
OUT = Path("results/demos/coupled")
OUT.mkdir(parents=True, exist_ok=True)
SIDES = ("bottom", "right", "top", "left")


def duct(side_d):
    """The gmsh duct of examples/meshes/duct.geo (20 d, element 1 d), scaled to side_d."""
    dom = read_gmsh(MESHES / "duct.geo")
    dom.mesh.geometry.x[:] *= side_d * grain.d / 20e-3
    return dom


def display(fig, name):
    """Save a figure and show the saved PNG."""
    from IPython.display import Image, display as ipy_display
    path = OUT / f"{name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    ipy_display(Image(filename=str(path)))


def show(paths, titles, name):
    """The saved maps side by side, at most three (two for four) a row."""
    ncol = 2 if len(paths) == 4 else min(3, len(paths))
    nrow = -(-len(paths) // ncol)
    fig, ax = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.9 * nrow), squeeze=False)
    for a in ax.flat[len(paths):]:
        a.axis("off")
    for a, p, t in zip(ax.flat, paths, titles):
        a.imshow(plt.imread(p))
        a.set_title(t, fontsize=9)
        a.axis("off")
    fig.tight_layout()
    display(fig, name)


# %% [markdown]
# ## 1. A square duct, local against non-local
#
# A 20 d square duct at confining pressure $P$, driven so that the mean wall stress ratio
# $\mu_w = fA/(P\,\text{perimeter})$ is 0.35. The walls impose no slip and, for eq. 4,
# a small shear rate ($I_w = 10^{-3}$: rough walls where clusters jam). The local law
# gives a rigid plug in the centre and dead zones in the corners; the non-local relation
# makes both creep and spreads the shear away from the walls.

# %%
L = 20e-3
mu_w = 0.35
f = 4 * P * mu_w / L  # f L^2 = mu_w P 4 L
walls = [Wall(s) for s in SIDES]
wall_rates = [ShearRate(s, 1e-3 / t0) for s in SIDES]
nl = solve(AntiPlaneProblem(duct(20), model, f, P, walls=walls, bcs=wall_rates))
loc = solve(AntiPlaneProblem(duct(20), model, f, P, walls=walls, local=True))
for name, s in (("non-local", nl), ("local", loc)):
    forces = sum(v["force_per_length"] for v in s.wall_forces().values())
    print(f"{name:>9}: {s.info['newton_iterations']:3d} Newton iterations, {s.info['ndofs']} DOFs; "
          f"Q = {s.flow_rate():.3e} m^3/s; wall forces {forces:.4f} N/m (f A = {f * L * L:.4f})")
    assert abs(forces - f * L * L) < 1e-8 * f * L * L  # the walls hold the body force
paths = []
for name, s in (("nonlocal", nl), ("local", loc)):
    paths.append(map_figure(s.velocity, OUT / f"duct_{name}_velocity.png", f"duct, {name}",
                            "velocity $w$ [m/s]", d=grain.d))
    paths.append(map_figure(s.shear_rate, OUT / f"duct_{name}_shear_rate.png",
                            f"duct, {name}", r"shear rate $\dot\gamma$ [1/s]", d=grain.d))
show(paths, ["non-local: velocity", "non-local: shear rate", "local: velocity",
             "local: shear rate"], "duct_maps")

# %%
cut_nl = nl.cut((L / 2, 0.0), (L / 2, L), 161)
cut_loc = loc.cut((L / 2, 0.0), (L / 2, L), 161)
fig, ax = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True)
for c, lab, st in ((cut_nl, "non-local", "C0"), (cut_loc, "local mu(I)", "k--")):
    y = c["y"] / grain.d
    ax[0].plot(c["velocity"], y, st, lw=2, label=lab)
    ax[1].semilogx(np.maximum(c["shear_rate"] * t0, 1e-7), y, st, lw=2)
    ax[2].plot(c["stress_ratio"], y, st, lw=2)
ax[1].axvline(1e-3, color="gray", lw=0.8)
ax[2].axvline(law.mu0, color="gray", lw=0.8, label=r"$\mu_0$")
ax[0].set(xlabel="velocity $w$ [m/s]", ylabel="$y$ / d (cut at $x = L/2$)")
ax[1].set(xlabel=r"inertial number $I = \dot\gamma\,t_0$", xlim=(1e-6, 1))
ax[2].set(xlabel=r"stress ratio $\mu$")
ax[0].legend(fontsize=8)
ax[2].legend(fontsize=8)
fig.tight_layout()
display(fig, "duct_cut")

# %% [markdown]
# ## 2. A half-pipe chute with a free surface
#
# A half pipe of radius 20 d inclined at 25 degrees: body force $\rho\phi g\sin\theta$,
# hydrostatic pressure $\rho\phi g\cos\theta\,(0 - y)$ below the flat free surface (plus a
# 5 Pa lid, so $t_0$ stays finite), zero stress and zero shear-rate flux on the surface.
# The local law, evaluated at the stress the coupled solve finds, predicts no flow in the
# core near the surface (below yield); eq. 4 makes it creep. The local law solved on its
# own (`local=True`) gives its own stress and flow.

# %%
theta = np.radians(25.0)
rpg = grain.rho * 0.6 * 9.81
chute = dict(body_force=rpg * np.sin(theta),
             pressure=HydrostaticPressure(rpg * np.cos(theta), surface_pressure=5.0),
             walls=[Wall("wall")], free_surfaces=["surface"])
cnl = solve(AntiPlaneProblem(read_gmsh(MESHES / "halfpipe.geo"), model,
                             bcs=[Flux("surface")], **chute))
I_flow = cnl.inertial_number.x.array
plug = cnl.local_shear_rate.x.array < 1e-3 * cnl.shear_rate.x.array.max()
print(f"chute: {cnl.info['newton_iterations']} Newton iterations, flow rate {cnl.flow_rate():.3e} "
      f"m^3/s; wall force {cnl.wall_forces()['wall']['force_per_length']:.4f} N/m "
      f"(f A = {chute['body_force'] * cnl.area():.4f}); {plug.mean():.0%} of the nodes are below "
      f"yield (local law: no flow) yet creep at I up to {I_flow[plug].max():.2e}")
cloc = solve(AntiPlaneProblem(read_gmsh(MESHES / "halfpipe.geo"), model, local=True, **chute))
print(f"local law: {cloc.info['newton_iterations']} Newton iterations, flow rate "
      f"{cloc.flow_rate():.3e} m^3/s ({cloc.flow_rate() / cnl.flow_rate() - 1:+.1%} against eq. 4)")
for sol in (cnl, cloc):  # the wall holds the weight along the slope
    weight = chute["body_force"] * sol.area()
    assert abs(sol.wall_forces()["wall"]["force_per_length"] / weight - 1) < 1e-8
paths = [map_figure(cnl.velocity, OUT / "chute_nonlocal_velocity.png", "chute, non-local",
                    "velocity $w$ [m/s]", d=grain.d),
         map_figure(cnl.shear_rate, OUT / "chute_nonlocal_shear_rate.png", "chute, non-local",
                    r"shear rate $\dot\gamma$ [1/s]", d=grain.d),
         map_figure(cnl.local_shear_rate, OUT / "chute_local_shear_rate.png",
                    "chute, local law at the same stress", r"local shear rate $\dot\gamma_b$ [1/s]", d=grain.d),
         map_figure(cloc.shear_rate, OUT / "chute_local_solution_shear_rate.png",
                    "chute, local law solved", r"shear rate $\dot\gamma$ [1/s]", d=grain.d),
         map_figure(cnl.stress_ratio, OUT / "chute_stress_ratio.png", "chute", r"stress ratio $\mu$", d=grain.d)]
show(paths, ["non-local: velocity", "non-local: shear rate", "local law at that stress",
             "local law solved: shear rate", "stress ratio"], "chute_maps")

# %% [markdown]
# ## 3. Flow rate against driving force: a size-dependent threshold
#
# Square ducts of side 8, 16 and 32 d, driven at mean wall stress ratios $\mu_w$ from
# 0.25 to 0.45, with the same near-jammed walls. In the units $L^3/t_0$ the local law's
# flow rate depends on $\mu_w$ alone (the local problem has no length scale), and it
# flows as soon as $\mu_w$ exceeds the duct's yield value
# ($\mu_0 (4-\pi)/(4(2-\sqrt\pi)) = 0.943\,\mu_0 = 0.251$ for a square, from its Cheeger
# constant). The non-local relation shifts the threshold up, the more the smaller the
# duct: clusters of size $\ell$ jam a duct only a few $\ell$ wide. We call threshold the
# $\mu_w$ where $Q t_0/L^3$ reaches $10^{-3}$, five times the creep that the wall shear
# rate alone sustains; the local law, solved by the same code (`local=True`), is held to
# the same criterion.

# %%
mus = np.array([0.25, 0.275, 0.3, 0.325, 0.35, 0.375, 0.4, 0.45])
sizes = (8, 16, 32)
Q = {}
for n in sizes:
    dom, Ld = duct(n), n * grain.d
    Q[n] = np.array([solve(AntiPlaneProblem(dom, model, 4 * P * m / Ld, P, walls=walls,
                                            bcs=wall_rates)).flow_rate() / (Ld**3 / t0)
                     for m in mus])


def threshold(q, level=1e-3):
    """mu_w where q crosses level (log-linear interpolation)."""
    i = int(np.argmax(q > level))
    a, b = np.log(q[i - 1]), np.log(q[i])
    return mus[i - 1] + (np.log(level) - a) / (b - a) * (mus[i] - mus[i - 1])


# the local law's own flow rate (the solver's local mode), side 16 d; in these units it
# is the same for every size: checked at mu_w = 0.35 on sides 8 and 32 d
def local_Q(n, m):
    Ld = n * grain.d
    return solve(AntiPlaneProblem(duct(n), model, 4 * P * m / Ld, P, walls=walls,
                                  local=True)).flow_rate() / (Ld**3 / t0)


Q_local = np.array([local_Q(16, m) for m in mus])
for n in (8, 32):
    assert abs(local_Q(n, 0.35) / Q_local[mus == 0.35][0] - 1) < 1e-6  # no length scale

thresholds = {n: threshold(Q[n]) for n in sizes}
threshold_local = threshold(Q_local)
for n in sizes:
    print(f"side {n:2d} d: non-local threshold mu_w = {thresholds[n]:.3f}")
print(f"local law: threshold mu_w = {threshold_local:.3f} for every size (no length scale; "
      f"it yields at 0.943 mu0 = {0.943 * law.mu0:.3f}, creeping below Q t0/L^3 = 1e-3 up to "
      "the threshold)")
assert thresholds[8] > thresholds[16] > thresholds[32] > threshold_local > 0.943 * law.mu0

fig, ax = plt.subplots(figsize=(6.5, 4.5))
for i, n in enumerate(sizes):
    ax.semilogy(mus, Q[n], "o-", color=f"C{i}", label=f"non-local, side {n} d")
    ax.axvline(thresholds[n], color=f"C{i}", lw=0.8, ls=":")
ax.semilogy(mus, Q_local, "ks--", lw=1.5, label="local law, any size")
ax.axvline(threshold_local, color="k", lw=0.8, ls=":")
ax.axvline(0.943 * law.mu0, color="gray", lw=1.0, ls="-.", label="local law: yield (Cheeger)")
ax.axhline(1e-3, color="gray", lw=0.8)
ax.set(xlabel=r"mean wall stress ratio $\mu_w = fL/(4P)$", ylabel=r"flow rate $Q\,t_0/L^3$",
       title="flow threshold depends on the duct size (non-local only)")
ax.legend(fontsize=8)
fig.tight_layout()
display(fig, "flow_rate_threshold")
