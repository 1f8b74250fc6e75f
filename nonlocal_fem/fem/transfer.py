"""A scalar field of one mesh interpolated onto a Lagrange space on another mesh of the
same domain (a coarser mesh's solution as the start of a finer one's solve).

:func:`interpolate` evaluates the source Function at the target space's DOF coordinates
(the interpolation points of a Lagrange element). On affine simplex meshes (intervals,
triangles, tetrahedra with straight cells) the source cell of each point is found with
the bounding-box tree and barycentric coordinates in NumPy; the points no cell of this
process contains (under MPI: those in another rank's part of the source mesh), and
every point of other meshes, go through DOLFINx's ``interpolate_nonmatching``, whose
exact point location (GJK distances) costs about 40 us a point. A point outside the
source mesh is a ValueError.
"""

from __future__ import annotations

import numpy as np

from nonlocal_fem._dolfinx import MPI, dolfinx

__all__ = ["interpolate", "COVER_TOL"]

# A point counts as inside a cell when its smallest barycentric coordinate is above
# -COVER_TOL (round-off of the vertex coordinates); the same padding for DOLFINx's search.
COVER_TOL = 1e-10


def interpolate(src, V) -> np.ndarray:
    """The values of the scalar Function ``src`` at the DOFs of the Lagrange space V
    (ghosts included, after a forward scatter). Raises ValueError when a DOF of V lies
    outside src's mesh (by more than round-off)."""
    out = dolfinx.fem.Function(V)
    n_owned = V.dofmap.index_map.size_local
    x = V.tabulate_dof_coordinates()[:n_owned]
    found = np.zeros(n_owned, dtype=bool)
    if _affine_simplex(src.function_space.mesh):
        cells = _locate(src.function_space.mesh, x)
        found = cells >= 0
        if np.any(found):
            values = src.eval(x[found], cells[found].astype(np.int32))
            out.x.array[:n_owned][found] = np.asarray(values).reshape(-1)
    _interpolate_rest(src, out, ~found)
    out.x.scatter_forward()
    return out.x.array.copy()


def _affine_simplex(mesh) -> bool:
    """Straight simplex cells of the mesh's own dimension (no manifold)."""
    simplices = (dolfinx.mesh.CellType.interval, dolfinx.mesh.CellType.triangle,
                 dolfinx.mesh.CellType.tetrahedron)
    return (mesh.topology.cell_type in simplices and mesh.geometry.cmaps[0].degree == 1
            and mesh.topology.dim == mesh.geometry.dim)


def _locate(mesh, x: np.ndarray) -> np.ndarray:
    """For each point of x (n, 3), a cell of this process (owned or ghost) of the affine
    simplex mesh that contains it (all of its barycentric coordinates above
    ``-COVER_TOL``; of several, any: the source field is continuous), -1 where none."""
    dim = mesh.topology.dim
    imap = mesh.topology.index_map(dim)
    cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
    tree = dolfinx.geometry.bb_tree(mesh, dim, padding=COVER_TOL, entities=cells)
    candidates = dolfinx.geometry.compute_collisions_points(tree, np.ascontiguousarray(x))
    cand = candidates.array
    point = np.repeat(np.arange(len(x), dtype=np.int64), np.diff(candidates.offsets))
    vertices = mesh.geometry.x[mesh.geometry.dofmaps[0]][:, :, :dim]       # (cells, dim+1, dim)
    inverse = np.linalg.inv(np.transpose(vertices[:, 1:] - vertices[:, :1], (0, 2, 1)))
    rel = x[point, :dim] - vertices[cand, 0]
    coords = np.einsum("mij,mj->mi", inverse[cand], rel)
    inside = (coords.min(axis=1) >= -COVER_TOL) & (coords.sum(axis=1) <= 1.0 + COVER_TOL)
    out = np.full(len(x), -1, dtype=np.int64)
    out[point[inside]] = cand[inside]
    return out


def _interpolate_rest(src, out, missing: np.ndarray) -> None:
    """DOLFINx's ``interpolate_nonmatching`` on the cells of out's mesh that hold an
    owned DOF in ``missing`` (collective: every rank takes part, with no cells if it has
    none), after checking that src's mesh covers them (1 interpolated gives 1)."""
    V = out.function_space
    mesh, comm = V.mesh, V.mesh.comm
    if not comm.allreduce(bool(np.any(missing)), op=MPI.LOR):
        return
    n_cells = mesh.topology.index_map(mesh.topology.dim).size_local
    dofs = V.dofmap.list[:n_cells]
    flag = np.zeros(len(out.x.array), dtype=bool)
    flag[:len(missing)] = missing
    cells = np.flatnonzero(flag[dofs].any(axis=1)).astype(np.int32)
    data = dolfinx.fem.create_interpolation_data(V, src.function_space, cells, padding=COVER_TOL)
    one, probe = dolfinx.fem.Function(src.function_space), dolfinx.fem.Function(V)
    one.x.array[:] = 1.0
    probe.interpolate_nonmatching(one, cells, data)
    covered = probe.x.array[:len(missing)][missing]
    if not comm.allreduce(bool(np.all(np.abs(covered - 1.0) < 1e-8)), op=MPI.LAND):
        raise ValueError("the initial solution's mesh does not cover this problem's mesh: give "
                         "a solution on a mesh of the same domain")
    keep = out.x.array[:len(missing)].copy()
    out.interpolate_nonmatching(src, cells, data)
    out.x.array[:len(missing)][~missing] = keep[~missing]
