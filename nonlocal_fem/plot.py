"""Figures of solutions (matplotlib, Agg; nothing happens at import time)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["pyplot", "profile_figure", "map_figure", "save_figure"]


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (imported on first use)."""
    import matplotlib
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


def profile_figure(profile: dict, path, title: str = "", d: float | None = None,
                   extra: dict | None = None) -> Path:
    """Four panels of a 1D solution: shear rate (non-local and local), velocity,
    cluster size, inertial number. Coordinates in grain diameters when ``d`` is given.

    Args:
        profile: ``Solution.profile()`` arrays.
        extra: Optional {label: (y, gdot)} curves to overlay on the shear rate (e.g. an
            analytic or DEM profile).
    """
    plt = pyplot()
    scale, unit = (d, "d") if d else (1.0, "m")
    y = profile["y"] / scale
    fig, ax = plt.subplots(1, 4, figsize=(15, 4), sharey=True)
    ax[0].plot(profile["shear_rate"], y, "C0", lw=2, label="non-local (eq. 4)")
    ax[0].plot(profile["local_shear_rate"], y, "k--", lw=1, label="local law")
    for i, (label, (ye, ge)) in enumerate((extra or {}).items()):
        ax[0].plot(ge, np.asarray(ye) / scale, ls=":", marker="o", ms=3, color=f"C{i + 1}",
                   label=label)
    ax[0].set_xlabel(r"shear rate $\dot\gamma$ [1/s]")
    ax[0].set_ylabel(f"y [{unit}]")
    ax[0].legend(fontsize=8)
    ax[1].plot(profile["velocity"], y, "C0", lw=2)
    ax[1].set_xlabel("velocity [m/s]")
    ell = np.where(profile["cluster_size"] < 1e29, profile["cluster_size"], np.nan)
    ax[2].plot(ell / scale, y, "C2", lw=2)
    ax[2].set_xlabel(f"cluster size $\\ell$ [{unit}]")
    ax[3].semilogx(np.maximum(profile["inertial_number"], 1e-12), y, "C3", lw=2)
    ax[3].set_xlabel("inertial number I")
    return save_figure(fig, ax, path, title)


def map_figure(function, path, title: str = "", label: str = "shear rate [1/s]") -> Path:
    """A colour map of a scalar P1/P2 Function on a 2D mesh (vertex values, rank 0 writes)."""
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
        tri = mtri.Triangulation(*np.vstack(pts).T, np.vstack(tris))
        fig, ax = plt.subplots(figsize=(7, 5))
        tpc = ax.tripcolor(tri, np.concatenate(vv), shading="gouraud", cmap="viridis")
        fig.colorbar(tpc, ax=ax, label=label)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(title)
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return path
