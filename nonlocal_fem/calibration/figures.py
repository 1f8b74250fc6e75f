"""The validation's figures (``nonlocal-fem validate``): plain matplotlib on the arrays of
:mod:`nonlocal_fem.calibration.validate`. Lengths in grain diameters d, DEM runs named by
their width H/d and wall stress ratio mu_w, every cluster figure titled with its variant."""

from __future__ import annotations

import numpy as np

__all__ = ["run_label", "fig_mu_of_I", "fig_cluster_size", "fig_cluster_profiles",
           "fig_velocity", "fig_heldout"]

WALL_NAMES = {"measured": "measured wall rates", "zero_flux": "zero flux", "robin": "transparent (Robin)"}


def run_label(H_over_d: float, mu_wall: float) -> str:
    """A Poiseuille run in words: ``H = 40 d, μ_w = 0.50``."""
    return rf"$H$ = {H_over_d:.0f} $d$, $\mu_w$ = {mu_wall:.2f}"


def fig_mu_of_I(cal, layers: dict, path):
    """μ(I) of the plane-shear runs with the linear law over its fitted range and the Jop
    law, and the Poiseuille layers coloured by their distance to the wall."""
    from nonlocal_fem.calibration.calibrate import law_of
    from nonlocal_fem.plot import pyplot, save_figure
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.8, 4.8))
    I = np.array([r.I for r in cal.plane])
    mu = np.array([r.mu for r in cal.plane])
    err = np.nan_to_num(np.array([r.mu_err for r in cal.plane]))
    sc = None
    for k, L in enumerate(layers.values()):
        sc = ax.scatter(L["I"], L["mu"], c=L["wall_distance_over_d"], s=10, cmap="viridis",
                        vmin=0, vmax=15, marker="s", alpha=0.7,
                        label=r"Poiseuille layers ($\mu$ from the momentum balance)" if k == 0 else None)
    ax.errorbar(I, mu, err, fmt="o", color="C3", ms=6, label="plane shear (Lees-Edwards)", zorder=3)
    lo, hi = cal.linear.info["I_range"]
    Ig = np.geomspace(min(1e-3, I.min()), 0.6, 100)
    inside = (Ig >= lo) & (Ig <= hi)
    ax.plot(Ig, law_of(cal.linear).mu(Ig), "k:", lw=1)
    ax.plot(Ig[inside], law_of(cal.linear).mu(Ig[inside]), "k--", lw=1.5,
            label=rf"$\mu_0 + bI$ over its range I $\leq$ {hi:.3g} ($\chi^2_r$ {cal.linear.chi2_red:.2g})")
    if cal.jop is not None:
        ax.plot(Ig, law_of(cal.jop).mu(Ig), "k-", lw=1, label=rf"Jop law, all points ($\chi^2_r$ {cal.jop.chi2_red:.2g})")
    if sc is not None:
        fig.colorbar(sc, ax=ax, label=r"Poiseuille layer: distance to the wall / $d$")
    ax.set(xscale="log", xlim=(1e-3, 0.6), ylim=(0.0, 0.75), xlabel=r"inertial number $I$",
           ylabel=r"stress ratio $\mu$")
    ax.legend(fontsize=7, loc="upper left")
    save_figure(fig, ax, path, r"local rheology $\mu(I)$: plane shear and Poiseuille layers")


def fig_cluster_size(cl: dict, path):
    """Fig. 1b of one variant: grain-weighted and number-mean cluster sizes against I with
    the shuffled-velocity floor, the points the fit kept, each point's number of grains
    ("2.5k"), the fitted law and slope -1/2."""
    from nonlocal_fem.plot import pyplot, save_figure
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.2, 4.8))
    I, keep = np.asarray(cl["I"]), np.asarray(cl["keep"], bool)
    e, ee = np.asarray(cl["ell_w_over_d"]), np.nan_to_num(cl["ell_w_err_over_d"])
    if keep.any():
        ax.errorbar(I[keep], e[keep], ee[keep], fmt="o", color="C0", label=r"grain-weighted $\ell_w$ (fitted)")
    if not keep.all():
        ax.errorbar(I[~keep], e[~keep], ee[~keep], fmt="o", mfc="none", color="C0",
                    label=r"grain-weighted $\ell_w$ (excluded: floor or saturation)")
    for x, y, n in zip(I, e, cl["n_grains"]):     # the system size of each point
        ax.annotate(f"{n / 1000:g}k", (x, y), textcoords="offset points", xytext=(5, 3),
                    fontsize=6, color="C0")
    ax.errorbar(I, cl["ell_n_over_d"], np.nan_to_num(cl["ell_n_err_over_d"]), fmt="s", ms=4,
                color="C2", label=r"number mean $\ell_n$")
    ax.errorbar(I, cl["floor_over_d"], np.nan_to_num(cl["floor_err_over_d"]), fmt="x", ls="none",
                color="grey", label="shuffled fluctuations (noise floor)")
    Ig = np.geomspace(I.min() / 1.5, I.max() * 1.5, 50)
    ref, Iref = (e[keep], I[keep]) if keep.any() else (e, I)
    ax.plot(Ig, np.exp(np.mean(np.log(ref) + 0.5 * np.log(Iref))) * Ig**-0.5, "k:", label=r"slope $-1/2$")
    f = cl.get("fit")
    if f is not None:
        lo, hi = f.info["I_range"]
        Ir = np.geomspace(lo, hi, 20)
        ax.plot(Ir, f["c"] * Ir ** -f["alpha"], "C1-",
                label=rf"fit: $\alpha$ = {f['alpha']:.2f} $\pm$ {f.errors['alpha']:.2f}")
    ax.set(xscale="log", yscale="log", xlabel=r"inertial number $I$", ylabel=r"cluster size $\ell/d$")
    ax.legend(fontsize=7)
    save_figure(fig, ax, path, f"Fig. 1b: cluster size vs I\n{cl['variant_label']}")


def fig_cluster_profiles(curves: list, cl: dict, d: float, path):
    """Fig. 3b and 3d of one variant: ell_m(y) per width, and ell_m against the local I."""
    from nonlocal_fem.plot import pyplot, save_figure
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.3))
    for i, c in enumerate(curves):
        r = c["run"]
        yh = (r.y - r.y_bottom) / r.H
        ax[0].plot(yh, r.ell_m / d, "o-", ms=3, color=f"C{i}", label=c["label"])
        ax[1].loglog(np.abs(r.I_profile), r.ell_m / d, "o", ms=3, color=f"C{i}", label=c["label"])
    f = cl.get("fit")
    Ig = np.geomspace(1e-4, 1.0, 30)
    if f is not None:
        ax[1].loglog(Ig, f["c"] * Ig ** -f["alpha"], "k-", label="plane-shear cluster law")
    ax[1].loglog(Ig, Ig**-0.5, "k:", label=r"$I^{-1/2}$")
    ax[0].set(xlabel=r"$y/H$", ylabel=r"$\ell_m/d$", title="Fig. 3b: cluster size across the channel")
    ax[1].set(xlabel=r"local inertial number $I(y)$", ylabel=r"$\ell_m/d$", title="Fig. 3d: cluster size vs local I")
    for a in ax:
        a.legend(fontsize=7)
    labels = sorted({c["run"].ell_m_variants[c["run"].variant][0] for c in curves})
    save_figure(fig, ax, path, "; ".join(labels))


def fig_velocity(curves: list, A: dict, path):
    """Fig. 3c: v_x(y) of DEM, the non-local prediction held out from the fit of A and the
    local law; and the local inertial number I(y) = |dv/dy| t0 on a log scale, where the
    creep of the plug shows (measured wall rates)."""
    from nonlocal_fem.plot import pyplot, save_figure
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.6))
    for i, c in enumerate(curves):
        r, (held, v_loc, gb_loc) = c["run"], c["curves"]
        t0 = r.d * np.sqrt(r.rho / r.P)
        yh, ys = (r.y - r.y_bottom) / r.H, (held["y"] - r.y_bottom) / r.H
        col = f"C{i}"
        ax[0].errorbar(yh, r.v, r.v_err, fmt="o", ms=3, color=col, label=f"DEM, {c['label']}")
        ax[0].plot(ys, held["velocity"], "-", color=col, label="non-local, held out" if i == 0 else None)
        ax[0].plot(yh, v_loc, "--", color=col, label="local law" if i == 0 else None)
        ax[1].plot(yh, np.abs(r.I_profile), "o", ms=3, color=col)
        ax[1].plot(ys, np.abs(held["shear_rate"]) * t0, "-", color=col)
        ax[1].plot(yh, np.where(gb_loc > 0, gb_loc * t0, np.nan), "--", color=col)
    ax[0].set(xlabel=r"$y/H$", ylabel=r"$v_x$ [m/s]",
              title=rf"Fig. 3c: velocity ($\ell = A d/\sqrt{{I}}$; in sample A = {A['value']:.3g} $\pm$ {A['error']:.2g})")
    ax[1].set(xlabel=r"$y/H$", ylabel=r"local inertial number $|\dot\gamma|\, t_0$", yscale="log",
              ylim=(1e-5, 1.0), title="local I(y): DEM (dots), non-local (lines), local law (dashed)")
    ax[0].legend(fontsize=6, ncol=2)
    save_figure(fig, ax, path)


def fig_heldout(heldout: dict, labels: dict, path):
    """Held-out velocity RMS per width: the local law and the non-local model for each
    wall condition (A fitted on the other widths)."""
    from nonlocal_fem.plot import pyplot, save_figure
    plt = pyplot()
    names = list(labels)
    walls = list(heldout)
    x = np.arange(len(names))
    w = 0.8 / (len(walls) + 1)
    fig, ax = plt.subplots(figsize=(max(6.5, 1.4 * len(names)), 4.4))
    loc = [heldout[walls[0]]["widths"][n]["rms_local"] for n in names]
    ax.bar(x - 0.4 + w / 2, loc, w, color="grey", label="local law")
    for k, wall in enumerate(walls):
        vals = [heldout[wall]["widths"][n]["rms_nonlocal"] for n in names]
        ax.bar(x - 0.4 + (k + 1.5) * w, vals, w, color=f"C{k}", label=f"non-local, {WALL_NAMES.get(wall, wall)}")
    ax.set_xticks(x, [labels[n] for n in names], fontsize=7, rotation=15)
    ax.set(ylabel="velocity RMS error [m/s]")
    ax.legend(fontsize=7)
    save_figure(fig, ax, path, "held-out prediction: A fitted on the other widths")
