"""Figures of solutions (matplotlib, Agg; nothing happens at import time)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["pyplot", "profile_figure", "cut_figure", "map_figure", "save_figure"]


def pyplot():
    """``matplotlib.pyplot``, on the Agg backend when nothing imported pyplot before (a
    script, the CLI); a session that did (a notebook, an interactive shell) keeps its
    backend, so its own figures still show."""
    import sys

    import matplotlib
    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, axes, path, title: str = "") -> Path:
    """Grid every axis, title, save (dpi 120, folders made) and close a figure."""
    plt = pyplot()
    for a in np.atleast_1d(axes):
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _rate_axis(ax, values, label: str) -> None:
    """A positive quantity spanning decades on a log axis with a few labelled decades
    (no crowded minor labels); one spanning less than a decade on a linear axis."""
    from matplotlib.ticker import LogLocator, MaxNLocator, NullFormatter
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size and v.max() / v.min() > 10:
        ax.set_xscale("log")
        ax.xaxis.set_major_locator(LogLocator(base=10, numticks=5))
        ax.xaxis.set_minor_formatter(NullFormatter())
    else:
        ax.xaxis.set_major_locator(MaxNLocator(4))
    ax.set_xlabel(label)


def profile_figure(profile: dict, path, title: str = "", d: float | None = None,
                   extra: dict | None = None, radial: bool = False) -> Path:
    """Four panels of a 1D solution: shear rate (non-local and local), velocity,
    cluster size, inertial number. Coordinates in grain diameters when ``d`` is given.

    Args:
        profile: ``Solution.profile()`` arrays.
        path: The PNG to write.
        title: The figure's title.
        d: Grain diameter [m]: lengths in d (y/d, ell/d); None: in metres.
        extra: Optional {label: (y, gdot)} curves to overlay on the shear rate (e.g. an
            analytic or DEM profile).
        radial: The coordinate is the radius r (annular flow).
    """
    plt = pyplot()
    scale, unit = (d, " / d") if d else (1.0, " [m]")
    coord = "$r$" if radial else "$y$"
    y = profile["y"] / scale
    fig, ax = plt.subplots(1, 4, figsize=(15, 4), sharey=True)
    ax[0].plot(profile["shear_rate"], y, "C0", lw=2, label="non-local (eq. 4)")
    ax[0].plot(profile["local_shear_rate"], y, "k--", lw=1, label=r"local law $\mu(I)$")
    for i, (label, (ye, ge)) in enumerate((extra or {}).items()):
        ax[0].plot(ge, np.asarray(ye) / scale, ls=":", marker="o", ms=3, color=f"C{i + 1}",
                   label=label)
    ax[0].set_xlabel(r"shear rate $\dot\gamma$ [1/s]")
    ax[0].set_ylabel(coord + unit)
    ax[0].legend(fontsize=8)
    ax[1].plot(profile["velocity"], y, "C0", lw=2)
    ax[1].set_xlabel(r"velocity $v_\theta$ [m/s]" if radial else "velocity $v$ [m/s]")
    ell = np.where(profile["cluster_size"] < 1e29, profile["cluster_size"], np.nan)
    ax[2].plot(ell / scale, y, "C2", lw=2)
    ax[2].set_xlabel(r"cluster size $\ell$" + unit)
    inertial = np.maximum(profile["inertial_number"], 1e-12)
    ax[3].plot(inertial, y, "C3", lw=2)
    _rate_axis(ax[3], inertial, "inertial number $I$")
    return save_figure(fig, ax, path, title)


def cut_figure(cuts: dict, path, title: str = "", d: float | None = None) -> Path:
    """Velocity, shear rate (with the local law's, dotted) and stress ratio along cuts
    ``{label: cut}`` (:func:`nonlocal_fem.coupled.section_cut`) of anti-plane flows;
    coordinates in grain diameters when ``d`` [m] is given."""
    plt = pyplot()
    scale, unit = (d, " / d") if d else (1.0, " [m]")
    fig, ax = plt.subplots(1, 3, figsize=(13, 4), sharey=True)
    rates = []
    for i, (label, c) in enumerate(cuts.items()):
        y = c["y"] / scale
        ax[0].plot(c["velocity"], y, f"C{i}", lw=2, label=label)
        ax[1].plot(np.maximum(c["shear_rate"], 1e-12), y, f"C{i}", lw=2,
                   label="non-local (eq. 4)" if i == 0 else None)
        ax[1].plot(np.maximum(c["local_shear_rate"], 1e-12), y, f"C{i}:", lw=1.2,
                   label=r"local law $\mu(I)$" if i == 0 else None)
        ax[2].plot(c["stress_ratio"], y, f"C{i}", lw=2)
        rates += [c["shear_rate"], c["local_shear_rate"]]
    ax[0].set(xlabel="velocity $w$ [m/s]", ylabel="$y$" + unit)
    ax[0].legend(fontsize=8)
    allrates = np.concatenate(rates)
    top = np.nanmax(allrates)
    _rate_axis(ax[1], allrates[allrates > 1e-4 * top], r"shear rate $\dot\gamma$ [1/s]")
    if ax[1].get_xscale() == "log":
        ax[1].set_xlim(left=1e-4 * top)        # the local law's zero plug off the axis
    ax[1].legend(fontsize=8)
    ax[2].set_xlabel(r"stress ratio $\mu$")
    return save_figure(fig, ax, path, title)


def map_figure(function, path, title: str = "", label: str = r"shear rate $\dot\gamma$ [1/s]",
               d: float | None = None) -> Path:
    """A colour map of a scalar P1/P2 Function on a 2D mesh (vertex values, rank 0 writes).

    Coordinates in grain diameters (x/d, y/d) when ``d`` [m] is given, as on the
    profiles; the colour bar is as tall as the map."""
    plt = pyplot()
    import matplotlib.tri as mtri

    from nonlocal_fem._dolfinx import dolfinx

    V = function.function_space
    mesh = V.mesh
    V1 = dolfinx.fem.functionspace(mesh, ("Lagrange", 1))
    f1 = dolfinx.fem.Function(V1)
    f1.interpolate(function)
    tdim = mesh.topology.dim
    cells = dolfinx.mesh.entities_to_geometry(
        mesh, tdim, np.arange(mesh.topology.index_map(tdim).size_local, dtype=np.int32))
    xg = mesh.geometry.x
    # vertex values: geometry node -> P1 dof via interpolation at the node coordinates
    vals = np.empty(len(xg))
    dofs = V1.dofmap.list
    vals[cells.ravel()] = f1.x.array[dofs[: len(cells)].ravel()]
    data = mesh.comm.gather((xg[:, :2], cells, vals), root=0)
    path = Path(path)
    if mesh.comm.rank == 0:
        pts, tris, vv, off = [], [], [], 0
        for x, c, v in data:
            pts.append(x)
            tri_local = c if c.shape[1] == 3 else np.vstack([c[:, [0, 1, 3]], c[:, [0, 3, 2]]])
            tris.append(tri_local + off)
            vv.append(v)
            off += len(x)
        from mpl_toolkits.axes_grid1 import make_axes_locatable
        scale, unit = (d, "/ d") if d else (1.0, "[m]")
        tri = mtri.Triangulation(*(np.vstack(pts).T / scale), np.vstack(tris))
        x_all = np.vstack(pts)
        extent = np.ptp(x_all, axis=0)
        aspect = float(extent[1] / extent[0]) if extent[0] > 0 else 1.0
        fig, ax = plt.subplots(figsize=(7, float(np.clip(5.6 * aspect + 1.2, 3.0, 7.0))))
        tpc = ax.tripcolor(tri, np.concatenate(vv), shading="gouraud", cmap="viridis")
        ax.set_aspect("equal")
        cax = make_axes_locatable(ax).append_axes("right", size="4%", pad=0.12)
        fig.colorbar(tpc, cax=cax, label=label)
        ax.set_xlabel(f"$x$ {unit}")
        ax.set_ylabel(f"$y$ {unit}")
        ax.set_title(title)
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120, bbox_inches="tight")      # no margin around the map
        plt.close(fig)
    return path
