"""Post-processing on plain arrays: gathering 1D fields, velocity from shear rate,
sampling 2D fields at points."""

from __future__ import annotations

import numpy as np

from nonlocal_fem._dolfinx import dolfinx
from nonlocal_fem.reference.bvp import velocity

__all__ = ["gather_dofs", "velocity_profile", "sample"]


def gather_dofs(functions: dict) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Owned DOF values of Functions on one 1D space, gathered on every rank and
    sorted by coordinate.

    Returns:
        (y (n,), {name: (n,) values}) with n the global number of DOFs.
    """
    first = next(iter(functions.values()))
    V = first.function_space
    comm = V.mesh.comm
    n_owned = V.dofmap.index_map.size_local
    y = V.tabulate_dof_coordinates()[:n_owned, 0]
    local = np.vstack([y] + [f.x.array[:n_owned] for f in functions.values()])
    allv = np.hstack(comm.allgather(local))
    order = np.argsort(allv[0], kind="stable")
    allv = allv[:, order]
    return allv[0], {k: allv[i + 1] for i, k in enumerate(functions)}


def velocity_profile(y: np.ndarray, gdot: np.ndarray, sign, *, v0: float = 0.0,
                     radial: bool = False) -> np.ndarray:
    """Velocity [m/s] from the shear rate by the trapezoid rule.

    Planar: ``v(y) = v0 + Int_{y[0]}^{y} sign gdot dy'``, with ``sign`` (of dv/dy) a
    number, an (n-1,) array per element, or a callable of y evaluated at element
    mid-points (see :func:`nonlocal_fem.reference.bvp.velocity`). Radial (cylindrical
    Couette, coordinate r, outer wall fixed): ``v_theta = r omega``,
    ``omega(r) = Int_r^{R} gdot/r' dr'``.

    Args:
        y: (n,) increasing coordinates [m].
        gdot: (n,) shear-rate magnitude [1/s].
        v0: velocity at y[0] [m/s] (planar only).
    """
    if not radial:
        return velocity(y, gdot, sign, v0)
    y, gdot = np.asarray(y, dtype=float), np.asarray(gdot, dtype=float)
    omega = velocity(y, gdot / y, -1.0)
    return y * (omega - omega[-1])


def sample(function: dolfinx.fem.Function, points: np.ndarray) -> np.ndarray:
    """Values of a scalar Function at points (n, 3) [m], on every rank (NaN off-mesh)."""
    mesh = function.function_space.mesh
    points = np.ascontiguousarray(points, dtype=np.float64)
    tree = dolfinx.geometry.bb_tree(mesh, mesh.topology.dim)
    cands = dolfinx.geometry.compute_collisions_points(tree, points)
    cells = dolfinx.geometry.compute_colliding_cells(mesh, cands, points)
    vals = np.full(len(points), np.nan)
    for i in range(len(points)):
        links = cells.links(i)
        if len(links):
            vals[i] = function.eval(points[i], links[:1])[0]
    allv = np.vstack(mesh.comm.allgather(vals))
    return np.nanmax(np.where(np.isnan(allv), -np.inf, allv), axis=0)
