"""Domains: a mesh with named, tagged boundaries.

Builders for intervals and rectangles tag their sides; user meshes come from gmsh
``.msh`` files (physical names become boundary names) or XDMF files (tags, with names
given by the user).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nonlocal_fem._dolfinx import MPI, dolfinx
from nonlocal_fem.model.ranges import Range

__all__ = ["Domain", "interval", "rectangle", "read_gmsh", "read_xdmf", "write_annulus"]


@dataclass(frozen=True)
class Domain:
    """A mesh and its boundary tags.

    Attributes:
        mesh: The DOLFINx mesh (coordinates in m).
        facet_tags: Facet MeshTags (None when the mesh has no tagged boundary).
        names: Boundary name -> facet tag value.
    """

    mesh: dolfinx.mesh.Mesh
    facet_tags: dolfinx.mesh.MeshTags | None
    names: dict[str, int] = field(default_factory=dict)

    @property
    def gdim(self) -> int:
        return self.mesh.geometry.dim

    @property
    def tdim(self) -> int:
        return self.mesh.topology.dim

    def tag(self, where: str | int) -> int:
        """The facet tag of a boundary given by name or tag value.

        Raises:
            ValueError: naming the boundary and listing those that exist.
        """
        known = sorted(set(self.names) | {str(v) for v in self.tag_values()})
        if isinstance(where, str) and where in self.names:
            return self.names[where]
        try:
            value = int(where)
        except (TypeError, ValueError):
            value = None
        if value is not None and value in self.tag_values():
            return value
        raise ValueError(f"boundary {where!r} does not exist on this mesh; known boundaries: "
                         f"{', '.join(known) or 'none (the mesh has no facet tags)'}")

    def tag_values(self) -> set[int]:
        """All facet tag values present on any rank."""
        local = set() if self.facet_tags is None else set(np.unique(self.facet_tags.values).tolist())
        return set().union(*self.mesh.comm.allgather(local))

    def facets(self, where: str | int) -> np.ndarray:
        """Local facet indices of a boundary."""
        return self.facet_tags.find(self.tag(where))


def _tag_sides(mesh, sides: dict[str, tuple[int, callable]]) -> Domain:
    fdim = mesh.topology.dim - 1
    mesh.topology.create_connectivity(fdim, mesh.topology.dim)
    ents, vals = [], []
    for value, marker in sides.values():
        f = dolfinx.mesh.locate_entities_boundary(mesh, fdim, marker)
        ents.append(f)
        vals.append(np.full(len(f), value, dtype=np.int32))
    ents, vals = np.concatenate(ents), np.concatenate(vals)
    order = np.argsort(ents)
    tags = dolfinx.mesh.meshtags(mesh, fdim, ents[order].astype(np.int32), vals[order])
    return Domain(mesh, tags, {name: v for name, (v, _) in sides.items()})


# Upper bound on the cell count of a built mesh: a 1D solve takes about 0.8 kB per cell
# (measured: 10^6 cells, 0.8 GB), so 10^7 cells fit in the memory of a workstation; a
# typo such as n = 10**12 is refused before any allocation.
MAX_CELLS = 10**7
# Lengths [m] a builder accepts: finite, in [MIN_LENGTH, MAX_LENGTH] (DOLFINx refuses
# an interval shorter than the machine epsilon); coordinates |x| <= MAX_LENGTH.
MIN_LENGTH, MAX_LENGTH = 1.0e-9, 1.0e3
LENGTH = Range(MIN_LENGTH, MAX_LENGTH, "m", noun="a finite length")
"""A length [m] of a mesh (and of a case: cluster sizes, a channel's width)."""
COORDINATE = Range(-MAX_LENGTH, MAX_LENGTH, "m", noun="a finite coordinate")
"""A coordinate [m] of a mesh (and of a case)."""
CELLS = Range(1, MAX_CELLS, integer=True, note="at most that many cells fit in memory")
"""A cell count of a mesh builder."""


def _cell_size(name: str, L: float, n: int, origin: float) -> None:
    """Cells must be distinguishable in floating point: L/n > 1e-12 (|origin| + L)."""
    if not L / n > 1e-12 * (abs(origin) + L):
        raise ValueError(f"{name}: cells of {L / n:.3g} m cannot be told apart at coordinates of "
                         f"{abs(origin) + L:.3g} m (need a cell size > 1e-12 times the coordinates)")


def check_interval(H: float, n: int, y0: float = 0.0) -> None:
    """Validate the arguments of :func:`interval` (raises ValueError naming the value)."""
    H, y0 = LENGTH.check("H", H), COORDINATE.check("y0", y0)
    n = CELLS.check("n", n)
    _cell_size("H/n", H, n, y0)


def check_rectangle(Lx: float, H: float, nx: int, ny: int) -> None:
    """Validate the sizes and cell counts of :func:`rectangle` (2 triangles a square
    counted against :data:`MAX_CELLS`)."""
    Lx, H = LENGTH.check("Lx", Lx), LENGTH.check("H", H)
    nx, ny = CELLS.check("nx", nx), CELLS.check("ny", ny)
    if 2 * nx * ny > MAX_CELLS:
        raise ValueError(f"nx * ny = {nx} * {ny} gives {2 * nx * ny:.3g} triangles: at most "
                         f"{MAX_CELLS:.0e} cells fit in memory")
    _cell_size("Lx/nx", Lx, nx, 0.0)
    _cell_size("H/ny", H, ny, 0.0)


def interval(H: float, n: int, *, y0: float = 0.0, comm: MPI.Comm = MPI.COMM_WORLD) -> Domain:
    """The interval [y0, y0 + H] with n cells; boundaries "bottom" (1) and "top" (2).

    H [m] in [1e-9, 1e3], |y0| <= 1e3 m, 1 <= n <= :data:`MAX_CELLS`."""
    check_interval(H, n, y0)
    mesh = dolfinx.mesh.create_interval(comm, n, [y0, y0 + H])
    tol = 1e-12 * H
    return _tag_sides(mesh, {
        "bottom": (1, lambda x: np.isclose(x[0], y0, atol=tol)),
        "top": (2, lambda x: np.isclose(x[0], y0 + H, atol=tol)),
    })


CELL_KINDS = ("triangle", "quadrilateral")
"""The cells of :func:`rectangle`."""
DIAGONALS = ("right", "left", "crossed", "left/right", "right/left")
"""How :func:`rectangle` cuts each square into triangles (DOLFINx's diagonal types)."""


def rectangle(Lx: float, H: float, nx: int, ny: int, *, cell: str = "triangle",
              comm: MPI.Comm = MPI.COMM_WORLD, diagonal: str = "right") -> Domain:
    """[0, Lx] x [0, H]; boundaries "left" (1), "right" (2), "bottom" (3), "top" (4).

    ``diagonal`` (triangles): how each square is cut (DOLFINx's options). With "right"
    or "left", two corners of the rectangle lie in a single triangle with two edges on
    the boundary; "crossed" (four triangles per square) has none, which matters when
    both sides are no-slip walls (:mod:`nonlocal_fem.coupled`)."""
    check_rectangle(Lx, H, nx, ny)
    if cell not in CELL_KINDS:
        raise ValueError(f"cell must be one of {list(CELL_KINDS)}, got {cell!r}")
    if diagonal not in DIAGONALS:
        raise ValueError(f"diagonal must be one of {DIAGONALS}, got {diagonal!r}")
    extra = {} if cell != "triangle" else {
        "diagonal": getattr(dolfinx.mesh.DiagonalType, diagonal.replace("/", "_"))}
    mesh = dolfinx.mesh.create_rectangle(comm, [[0.0, 0.0], [Lx, H]],
                                         [nx, ny], getattr(dolfinx.mesh.CellType, cell), **extra)
    tx, ty = 1e-12 * Lx, 1e-12 * H
    return _tag_sides(mesh, {
        "left": (1, lambda x: np.isclose(x[0], 0.0, atol=tx)),
        "right": (2, lambda x: np.isclose(x[0], Lx, atol=tx)),
        "bottom": (3, lambda x: np.isclose(x[1], 0.0, atol=ty)),
        "top": (4, lambda x: np.isclose(x[1], H, atol=ty)),
    })


def _readable(path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file {str(path)!r} does not exist or is not a file")
    return path


def read_gmsh(path: str | Path, *, gdim: int = 2, comm: MPI.Comm = MPI.COMM_WORLD,
              size_factor: float = 1.0) -> Domain:
    """Read a gmsh mesh: a ``.msh`` file, or a ``.geo`` script that gmsh meshes first.

    Physical groups of facets become named boundaries (physical names, or their tag
    numbers as names when a group has no name). ``size_factor`` (a ``.geo`` script
    only): gmsh's ``Mesh.MeshSizeFactor``, the script's element sizes times this factor
    (> 1: a coarser mesh of the same geometry, as for mesh sequencing).
    """
    path = _readable(path)
    if gdim not in (1, 2):
        raise ValueError(f"gdim must be 1 or 2, got {gdim!r}")
    if not (isinstance(size_factor, (int, float)) and np.isfinite(size_factor) and size_factor > 0):
        raise ValueError(f"size_factor must be a number > 0, got {size_factor!r}")
    if size_factor != 1.0 and path.suffix != ".geo":
        raise ValueError(f"size_factor = {size_factor!r} needs a .geo script that gmsh meshes; "
                         f"{str(path)!r} is meshed already")
    if path.suffix != ".geo":
        # gmsh parses a file without this header as a .geo script, and a syntax error
        # there corrupts its parser state for the next file read in the process
        with open(path, "rb") as f:
            if not f.read(64).lstrip().startswith(b"$MeshFormat"):
                raise ValueError(f"could not read gmsh mesh {str(path)!r}: not a .msh file (no "
                                 "$MeshFormat header); pass a .msh file or a .geo script")
    try:
        data = _gmsh_model(path, gdim, comm, size_factor)
    except Exception as exc:  # gmsh raises bare Exceptions on unreadable files
        import gmsh
        if gmsh.isInitialized():  # a failed read leaves gmsh initialised
            gmsh.finalize()
        raise ValueError(f"could not read gmsh mesh {str(path)!r}: {exc}") from exc
    tdim = data.mesh.topology.dim
    if data.facet_tags is None:
        raise ValueError(f"gmsh mesh {str(path)!r} has no physical group of boundary facets: "
                         "tag the boundaries (Physical Curve in 2D, Physical Point in 1D)")
    names = {name: int(tag) for name, (dim, tag) in data.physical_groups.items()
             if dim == tdim - 1 and name}
    return Domain(data.mesh, data.facet_tags, names)


def _gmsh_model(path: Path, gdim: int, comm, size_factor: float = 1.0):
    """gmsh, quiet, on rank 0: a ``.geo`` script meshed (its sizes times ``size_factor``)
    or a ``.msh`` file read; the mesh distributed over ``comm``."""
    import gmsh

    initialized = gmsh.isInitialized()
    if not initialized:
        gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        failure = None
        if comm.rank == 0:
            try:
                if path.suffix == ".geo":
                    gmsh.open(str(path))
                    gmsh.option.setNumber("Mesh.MeshSizeFactor", float(size_factor))
                    gmsh.model.mesh.generate(gdim)
                else:
                    gmsh.merge(str(path))
            except Exception as exc:  # gmsh raises bare Exceptions
                failure = str(exc) or type(exc).__name__
        failure = comm.bcast(failure, root=0)   # every rank raises, none waits in model_to_mesh
        if failure is not None:
            raise ValueError(failure)
        return dolfinx.io.gmsh.model_to_mesh(gmsh.model, comm, 0, gdim=gdim)
    finally:
        gmsh.clear()
        if not initialized:
            gmsh.finalize()


def write_annulus(path: str | Path, R_in: float, R_out: float, h: float) -> Path:
    """Write a gmsh ``.msh`` annulus R_in < r < R_out with element size h [m] and
    boundaries "inner" and "outer" (a ready user-style mesh for demos and tests)."""
    import gmsh

    if not (0 < R_in < R_out and h > 0):
        raise ValueError(f"need 0 < R_in < R_out and h > 0, got {R_in!r}, {R_out!r}, {h!r}")
    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        occ = gmsh.model.occ
        disk = occ.cut([(2, occ.addDisk(0, 0, 0, R_out, R_out))],
                       [(2, occ.addDisk(0, 0, 0, R_in, R_in))])[0]
        occ.synchronize()
        curves = [c[1] for c in gmsh.model.getBoundary(disk, oriented=False)]
        # each boundary curve is a circle: its bounding-box half-width is its radius
        radius = {c: 0.5 * (gmsh.model.getBoundingBox(1, c)[3] - gmsh.model.getBoundingBox(1, c)[0])
                  for c in curves}
        for name, tag, R in (("inner", 1, R_in), ("outer", 2, R_out)):
            gmsh.model.addPhysicalGroup(1, [c for c in curves if abs(radius[c] - R) < 1e-3 * R],
                                        tag, name)
        gmsh.model.addPhysicalGroup(2, [disk[0][1]], 1, "granular")
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", h)
        gmsh.model.mesh.generate(2)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    return path


def read_xdmf(path: str | Path, *, mesh_name: str = "mesh", facet_name: str | None = "facets",
              names: dict[str, int] | None = None, comm: MPI.Comm = MPI.COMM_WORLD) -> Domain:
    """Read a mesh (and its facet tags, if ``facet_name``) from an XDMF file.

    XDMF stores no boundary names: pass ``names`` (name -> tag value) to use them.
    """
    path = _readable(path)
    with open(path, "rb") as f:
        head = f.read(4096)
    if b"<Xdmf" not in head:
        raise ValueError(f"could not read XDMF mesh {str(path)!r}: not an XDMF file (no <Xdmf> "
                         "element in its first 4 kB); pass the .xdmf file DOLFINx or meshio wrote")
    for name, tag in (names or {}).items():
        if not (isinstance(name, str) and isinstance(tag, (int, np.integer))
                and not isinstance(tag, bool)):
            raise ValueError(f"names: {name!r} = {tag!r}: boundary names map to integer tags")
    try:
        with dolfinx.io.XDMFFile(comm, str(path), "r") as f:
            mesh = f.read_mesh(name=mesh_name)
            tags = None
            if facet_name is not None:
                mesh.topology.create_connectivity(mesh.topology.dim - 1, mesh.topology.dim)
                tags = f.read_meshtags(mesh, name=facet_name)
    except RuntimeError as exc:  # a missing .h5, a wrong mesh or tag name, a broken file
        raise ValueError(f"could not read XDMF mesh {str(path)!r} (mesh_name = {mesh_name!r}, "
                         f"facet_name = {facet_name!r}): {str(exc).splitlines()[0]}") from exc
    return Domain(mesh, tags, dict(names or {}))
