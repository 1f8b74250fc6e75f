"""Figures of a DEM run: layer profiles and a snapshot coloured by relative velocity.

matplotlib is imported inside the functions (nothing happens at import time).
"""

from __future__ import annotations

import numpy as np

__all__ = ["grain_relative_velocity", "plot_profiles", "plot_snapshot"]


def grain_relative_velocity(c) -> np.ndarray:
    """(N,) mean ``|dv|`` [m/s] of the Delaunay edges touching each grain (NaN if none).

    Args:
        c: :class:`~dem_reference.clusters.Clusters` of the snapshot.
    """
    n = len(c.positions)
    e = c.edges[c.edge_included]
    dv = np.abs(c.edge_dv[c.edge_included])
    i, j = c.real_index[e[:, 0]], c.real_index[e[:, 1]]
    s = np.bincount(i, dv, n) + np.bincount(j, dv, n)
    k = np.bincount(i, minlength=n) + np.bincount(j, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return s / k


def plot_snapshot(snap, c, path, *, title: str = "", min_cluster: int = 3) -> None:
    """A snapshot like the paper's Fig. 1a: grains coloured by the relative velocity
    with their neighbours, jammed clusters (``n >= min_cluster`` grains) in dark blue.

    Args:
        snap: :class:`~dem_reference.snapshot.Snapshot`.
        c: Its :class:`~dem_reference.clusters.Clusters`.
        path: Output image file, or None to return the figure.
        title: Figure title.
        min_cluster: Smallest cluster drawn [grains].
    """
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection, PolyCollection

    d = c.d
    box = snap.box
    rel = grain_relative_velocity(c)
    ref = np.nanmean(rel)
    fig_w = 7.0
    fig, ax = plt.subplots(figsize=(fig_w, fig_w * min(box.ly / box.lx, 3.0) * 0.9 + 0.8))
    pos = snap.positions / d
    col = EllipseCollection(2 * snap.radii / d, 2 * snap.radii / d, np.zeros(snap.n_grains), units="xy",
                            offsets=pos, offset_transform=ax.transData, cmap="YlOrRd",
                            edgecolors="none")
    val = np.where(snap.kind == 0, rel / ref, np.nan)
    col.set_array(np.ma.masked_invalid(val))
    col.set_clim(0, 2.5)
    ax.add_collection(col)
    wall = snap.kind != 0
    if wall.any():
        ax.add_collection(EllipseCollection(2 * snap.radii[wall] / d, 2 * snap.radii[wall] / d,
                                            np.zeros(wall.sum()), units="xy", offsets=pos[wall],
                                            offset_transform=ax.transData, facecolors="0.2"))
    big = np.flatnonzero(c.sizes >= min_cluster)
    tri = np.flatnonzero(np.isin(c.triangle_cluster, big))
    if len(tri):
        ax.add_collection(PolyCollection(c.points[c.triangles[tri]] / d, facecolors="#0b1f6b",
                                         edgecolors="#0b1f6b", linewidths=0.3, alpha=0.85))
    cb = fig.colorbar(col, ax=ax, shrink=0.8)
    cb.set_label(r"$\langle|\Delta v|\rangle_{\rm grain} / \langle|\Delta v|\rangle$")
    ax.set_xlim(0, box.lx / d)
    ax.set_ylim(box.y0 / d - (1.5 if wall.any() else 0), (box.y0 + box.ly) / d + (1.5 if wall.any() else 0))
    ax.set_aspect("equal")
    ax.set_xlabel("x / d")
    ax.set_ylabel("y / d")
    ax.set_title(title + (f"\njammed clusters of >= {min_cluster} grains in dark blue "
                          f"({len(big)} clusters, largest {int(c.sizes[0]) if len(c.sizes) else 0} grains)"),
                 fontsize=9)
    fig.tight_layout()
    if path is None:
        return fig
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_profiles(prof, ell, path, *, title: str = "", d: float, band=None) -> None:
    """Layer profiles: v_x, shear rate, solid fraction, mu and I, cluster size.

    Args:
        prof: :class:`~dem_reference.measure.LayerProfiles`.
        ell: (L,) grain-weighted cluster size per layer [m] (or None).
        path: Output image file, or None to return the figure.
        title: Figure title.
        d: Grain diameter [m] (unit of the axes).
        band: Optional (y_min, y_max) [m] of the central band used for the summary.
    """
    import matplotlib.pyplot as plt

    y = prof.y / d
    t0 = d * np.sqrt(prof.rho / np.nanmean(prof.pressure))
    fig, axs = plt.subplots(1, 5, figsize=(15, 4.2), sharey=True)

    def curve(ax, key, scale=1.0, fmt="o-", **kw):
        # the profile with +-2 standard errors of its time average (a band; none if unknown)
        x, e = scale * getattr(prof, key), scale * prof.errors[key]
        line, = ax.plot(x, y, fmt, ms=3, **kw)
        ax.fill_betweenx(y, x - 2 * e, x + 2 * e, color=line.get_color(), alpha=0.25, lw=0)

    curve(axs[0], "v_x", t0 / d)
    axs[0].set_xlabel(r"$v_x\,t_0/d$ ($\pm 2$ s.e.)")
    curve(axs[1], "shear_rate", t0)
    axs[1].set_xlabel(r"$\dot\gamma\,t_0$")
    curve(axs[2], "solid_fraction")
    axs[2].set_xlabel(r"solid fraction $\phi$")
    curve(axs[3], "mu", label=r"$\mu$")
    curve(axs[3], "inertial_number", fmt="s-", label="$I$")
    axs[3].set_xlabel(r"$\mu$, $I$")
    axs[3].legend(fontsize=8)
    if ell is not None:
        axs[4].plot(np.asarray(ell) / d, y, "o-", ms=3)
    axs[4].set_xlabel(r"$\ell_m / d$ (grain-weighted)")
    axs[0].set_ylabel("y / d")
    for a in axs:
        a.grid(alpha=0.3)
        if band is not None:
            a.axhspan(band[0] / d, band[1] / d, color="0.9", zorder=-1)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    if path is None:
        return fig
    fig.savefig(path, dpi=120)
    plt.close(fig)
