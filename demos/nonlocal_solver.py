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
# # The non-local shear-rate equation: plane shear, Poiseuille, and a gmsh mesh
#
# Kharel & Rognon derive, from clusters of jammed grains that redistribute vorticity over
# their size $\ell$, the non-local relation (their eq. 4)
#
# $$\dot\gamma - \dot\gamma_b = \frac{\ell^2}{24}\,\nabla^2\dot\gamma ,$$
#
# where $\dot\gamma_b = I_b(\mu)/t_0$ is the shear rate the local law $\mu(I) = \mu_0 + bI$
# predicts for the local stress ratio, $t_0 = d\sqrt{\rho/P}$, and the cluster size follows
# $\ell = A d/\sqrt{I}$ with $I = \dot\gamma t_0$ the inertial number of the actual flow.
# Because $\ell \to \infty$ as $\dot\gamma \to 0$, the solver works with the equation divided
# by $\ell^2$, which is regular everywhere. This notebook solves the three canonical
# situations and checks each against an independent answer.

# %%
import matplotlib.pyplot as plt
import numpy as np

from nonlocal_fem.model.flows import Annular, PlaneShear, Poiseuille
from nonlocal_fem.fem.forms import Flux, ShearRate
from nonlocal_fem.fem.mesh import interval, read_gmsh, write_annulus
from nonlocal_fem.plot import map_figure
from nonlocal_fem.fem.post import sample
from nonlocal_fem.model.rheology import ClusterLength, ConstantLength, Grain, LinearLaw, NonlocalModel
from nonlocal_fem.fem.solve import Problem, SolverOptions, solve

grain = Grain(d=1e-3, rho=2500.0)  # 1 mm grains, SI units everywhere
law = LinearLaw(mu0=0.266, b=1.54)  # the paper's fit for 2D disks
P = 1000.0  # Pa
t0 = grain.inertial_time(P)
print(f"inertial time t0 = {t0 * 1e3:.3f} ms")

# %% [markdown]
# ## 1. Plane shear between walls that shear less than the bulk
#
# Uniform $\mu$ gives uniform $\dot\gamma_b$. With a constant $\ell$ the solution is known in
# closed form: $\dot\gamma = \dot\gamma_b + (\dot\gamma_w - \dot\gamma_b)
# \cosh((y - H/2)/\lambda)/\cosh(H/2\lambda)$, $\lambda = \ell/\sqrt{24}$. With the cluster
# closure the wall layers are wider, since clusters grow where the shear rate is low.

# %%
H, mu = 30e-3, 0.32
gb = law.inertial_number(mu) / t0
walls = [ShearRate("bottom", 0.2 * gb), ShearRate("top", 0.2 * gb)]
dom = interval(H, 600)
ell = 3e-3
const = solve(Problem(dom, NonlocalModel(grain, law, ConstantLength(ell)), PlaneShear(mu, P), walls))
cluster = solve(Problem(dom, NonlocalModel(grain, law, ClusterLength(A=0.55)), PlaneShear(mu, P), walls))
pc, pn = const.profile(), cluster.profile()
lam = ell / np.sqrt(24)
y = pc["y"]
exact = gb + (0.2 * gb - gb) * np.cosh((y - H / 2) / lam) / np.cosh(H / (2 * lam))
err = np.abs(pc["shear_rate"] - exact).max() / gb
print(f"constant ell: max error against the cosh solution = {err:.2e} (relative to gdot_b)")
assert err < 1e-3

fig, ax = plt.subplots(1, 2, figsize=(10, 4))
ax[0].plot(exact * t0, y / grain.d, "k:", lw=3, label=r"analytic (constant $\ell$)")
ax[0].plot(pc["shear_rate"] * t0, y / grain.d, label=rf"FEM, constant $\ell$ = {ell / grain.d:.0f} d")
ax[0].plot(pn["shear_rate"] * t0, y / grain.d, label=r"FEM, $\ell = A\,d/\sqrt{I}$")
ax[0].axvline(gb * t0, color="gray", ls="--", label=r"local law $\mu(I)$")
ax[0].set(xlabel=r"$I = \dot\gamma\,t_0$", ylabel="$y$ / d", title="plane shear")
ax[0].legend(fontsize=8)
ax[1].plot(pn["cluster_size"] / grain.d, y / grain.d, "C1")
ax[1].set(xlabel=r"cluster size $\ell$ / d", title="cluster size (closure)")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 2. Poiseuille flow: creep in the plug
#
# Grains between rough walls driven by a body force: $\mu(y) = (\rho\phi g/P)|y - H/2|$
# vanishes on the centre line, so the local law predicts a rigid plug wherever
# $\mu < \mu_0$. The non-local relation predicts creep there, decaying as a power law
# into the plug with the cluster closure (docs/theory.md, "Analytic solutions"), as in the paper's
# Fig. 3c. The walls impose a measured shear rate (here a chosen value).

# %%
H = 60e-3
flow = Poiseuille(H=H, P=P, g=8.0, rho=grain.rho, phi=0.8)
model = NonlocalModel(grain, law, ClusterLength(A=0.55))
sol = solve(Problem(interval(H, 1200), model, flow, [ShearRate("bottom", 40.0), ShearRate("top", 40.0)]))
p = sol.profile()
from nonlocal_fem.fem.post import velocity_profile  # noqa: E402

sign = lambda yy: flow.shear_sign(np.vstack([yy, 0 * yy, 0 * yy]), 1)  # sign of dv/dy
v_local = velocity_profile(p["y"], p["local_shear_rate"], sign)
print(f"Newton iterations: {sol.info['newton_iterations']}, wall stress ratio {flow.mu_wall:.3f}")
print(f"centre-line shear rate: non-local {np.interp(H / 2, p['y'], p['shear_rate']):.3g} 1/s, local 0")

fig, ax = plt.subplots(1, 3, figsize=(14, 4))
ax[0].plot(p["velocity"], p["y"] / grain.d, lw=2, label="non-local")
ax[0].plot(v_local, p["y"] / grain.d, "k--", label="local law")
ax[0].set(xlabel="velocity $v$ [m/s]", ylabel="$y$ / d")
ax[0].legend()
ax[1].semilogy(p["y"] / grain.d, np.maximum(p["shear_rate"], 1e-12), lw=2, label="non-local")
ax[1].semilogy(p["y"] / grain.d, np.maximum(p["local_shear_rate"], 1e-12), "k--", label="local")
ax[1].set(xlabel="$y$ / d", ylabel=r"shear rate $\dot\gamma$ [1/s]", ylim=(1e-2, 200), title="creep in the plug")
ax[1].legend()
ax[2].loglog(p["inertial_number"], p["cluster_size"] / grain.d, ".", ms=2)
ax[2].set(xlabel="$I$", ylabel=r"$\ell$ / d", title=r"$\ell = A\,d\,I^{-1/2}$")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 3. A user mesh from gmsh: annular shear in 2D
#
# The same solver runs on any 2D mesh. Here gmsh meshes an annulus (boundaries named
# "inner" and "outer"); the stress of cylindrical Couette flow is
# $\mu(r) = \mu_{in} (R_{in}/r)^2$. On the 2D mesh the plain Laplacian applies; the 1D
# solve in $r$ uses the axisymmetric operator $(1/r)(r\dot\gamma')'$. They must agree.

# %%
from pathlib import Path  # noqa: E402

out = Path("results/demos")
out.mkdir(parents=True, exist_ok=True)
R_in, R_out = 0.05, 0.08
flow = Annular(mu_in=0.4, R_in=R_in, P=P)
dom2 = read_gmsh(write_annulus(out / "annulus.msh", R_in, R_out, h=1e-3))
sol2 = solve(Problem(dom2, model, flow, [ShearRate("inner", 20.0), Flux("outer")]), SolverOptions(degree=2))
sol1 = solve(Problem(interval(R_out - R_in, 2000, y0=R_in), model, flow,
                     [ShearRate("bottom", 20.0), Flux("top")]))
p1 = sol1.profile()
r = np.linspace(R_in + 1e-3, R_out - 1e-4, 40)
pts = np.column_stack([r * np.cos(1.0), r * np.sin(1.0), 0 * r])
g2 = sample(sol2.gdot, pts)
gap = np.abs(g2 - np.interp(r, p1["y"], p1["shear_rate"])).max() / p1["shear_rate"].max()
print(f"{sol2.info['ndofs']} P2 DOFs; 2D vs 1D axisymmetric: max gap {gap:.2e}")
assert gap < 1e-2
map_figure(sol2.gdot, out / "annulus_shear_rate.png", "annular shear", d=grain.d)

fig, ax = plt.subplots(figsize=(6, 4))
ax.semilogy(p1["y"] / grain.d, p1["shear_rate"], label="1D axisymmetric")
ax.semilogy(r / grain.d, g2, "o", ms=4, mfc="none", label="2D gmsh annulus")
ax.semilogy(p1["y"] / grain.d, np.maximum(p1["local_shear_rate"], 1e-6), "k--", label="local law")
ax.set(xlabel="$r$ / d", ylabel=r"shear rate $\dot\gamma$ [1/s]", ylim=(1e-3, 50))
ax.legend()
plt.show()
