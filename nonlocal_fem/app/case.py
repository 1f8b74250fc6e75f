"""TOML case files -> the library's objects.

The keys of each table are the parameter names of the dataclass or builder they feed,
so the defaults live in one place (the Python signatures). Every key and type is
checked before any mesh is built: an unknown or missing key, a wrong type or a bad
value raises :class:`CaseError` naming the table, the key, the value and what is
allowed. Every number must be finite and inside a physical
:class:`~nonlocal_fem.model.ranges.Range` (:func:`~nonlocal_fem.app.tables.ranges`; mesh
sizes and cell counts by mesh.py's ``check_interval`` / ``check_rectangle``: at most
``mesh.MAX_CELLS`` cells). Consistency: a Poiseuille channel's ``H``, ``y0`` are the
mesh's sides, an incline's layer contains the mesh, an annulus lies outside ``R_in``,
the grain is 10 times smaller than the domain (:func:`check_scale_separation`); for a mesh file these, the file's format and every
boundary name are checked when the problem is built (``Case.problem``), before a solve.
A case file must be UTF-8 TOML; :func:`load_case` prefixes every message with its name.

Layout (see ``examples/*.toml``; all values SI)::

    [mesh]      kind = "interval" | "rectangle" | "gmsh" | "xdmf", then the builder's
                arguments (interval: H, n, y0; rectangle: Lx, H, nx, ny, cell;
                gmsh: path, gdim; xdmf: path, mesh_name, facet_name, names)
    [material]  d, rho                                    (Grain)
    [law]       kind = "linear" (mu0, b) | "jop" (mu_s, mu_2, I0)
    [closure]   kind = "cluster" (A, ell_max) | "constant" (ell) |
                "profile" (path of a CSV with columns s, ell; or s = [...], ell = [...];
                axis); c = window factor (default 1/24)
    [flow]      kind = "plane-shear" (mu, P) | "poiseuille" (H, P, g, rho, phi, y0) |
                "incline" (angle_deg, h, g, rho, phi, surface_pressure) |
                "annular" (mu_in, R_in, P) | "uniform" (mu, P); wall_velocity
    [[bc]]      where = boundary name or tag; type = "shear_rate" (value) |
                "flux" (value) | "robin" (alpha, value)
    [solver]    SolverOptions fields
    [output]    vtx (bool), figure (bool)

Coupled anti-plane flows (stress not known; :mod:`nonlocal_fem.coupled`) on a 2D mesh::

    [flow]      kind = "anti-plane"; body_force [N/m^3]; walls = [names] (no slip);
                wall_velocity = {name = m/s, ...} (moving walls, added to walls);
                free_surfaces = [names]; local (bool: the local mu(I) problem);
                pressure = number [Pa] or a table
    [flow.pressure]  kind = "uniform" (P) | "hydrostatic" (weight, surface_pressure,
                level, axis)
    [solver]    CoupledOptions fields (degree, I_reg, rtol, ...); mesh_sequence =
                [4, 2]: mesh sequencing (``coupled.solve_sequence``) on meshes 4 and 2
                times coarser first (rectangle: nx, ny divided; gmsh .geo: element sizes
                times the factor)
"""

from __future__ import annotations

import dataclasses
import inspect
import tomllib
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from nonlocal_fem.app import schema
from nonlocal_fem.app.tables import BCS, BODY_FORCE, CLOSURES, FLOWS, LAWS, MESH_BUILDERS, \
    MESH_KINDS, MESH_SEQUENCE, OUTPUT_KEYS, PARAMS_TABLES, PRESSURE, TABLES, VELOCITY, WINDOW, \
    mesh_ranges, ranges
from nonlocal_fem.errors import CaseError
from nonlocal_fem.model import flows, rheology
from nonlocal_fem.model.ranges import Range, show

if TYPE_CHECKING:
    from nonlocal_fem.coupled import AntiPlaneProblem
    from nonlocal_fem.fem.mesh import Domain
    from nonlocal_fem.fem.solve import Problem

__all__ = ["Case", "CoupledCase", "apply_overrides", "load_case", "parse_case"]


# the grain must be much smaller than the domain (see check_scale_separation)
MIN_GRAINS_ACROSS = 10
ANY_NUMBER = Range(-np.inf, np.inf)


def _number(table: str, key: str, value, allowed: Range = ANY_NUMBER) -> float:
    """A number of the case, checked against ``allowed`` (default: any finite number)."""
    return allowed.check(f"[{table}]: {key}", value, CaseError)


def _allowed_types(annotation) -> tuple:
    """Python types a TOML value may have for a parameter annotation."""
    text = str(annotation)
    types = []
    if "float" in text:
        types += [float, int]
    if "int" in text and int not in types:
        types.append(int)
    if "str" in text:
        types.append(str)
    if "bool" in text:
        types.append(bool)
    if "dict" in text:
        types.append(dict)
    if "ndarray" in text or "list" in text:
        types.append(list)
    if "None" in text:
        types.append(type(None))
    return tuple(types) or (object,)


def _parameters(target) -> dict[str, tuple]:
    """{name: allowed types} of a dataclass's fields or a function's arguments."""
    if dataclasses.is_dataclass(target):
        hints = typing.get_type_hints(target)
        return {f.name: _allowed_types(hints.get(f.name, f.type))
                for f in dataclasses.fields(target) if f.init}
    sig = inspect.signature(target)
    return {n: _allowed_types(p.annotation) for n, p in sig.parameters.items() if n != "comm"}


def _required(target) -> list[str]:
    """Parameters without a default."""
    if dataclasses.is_dataclass(target):
        return [f.name for f in dataclasses.fields(target) if f.init
                and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    return [n for n, p in inspect.signature(target).parameters.items()
            if p.default is inspect.Parameter.empty and n != "comm"]


def _check(table: str, values: dict, target, skip=("kind",), finite=True) -> dict:
    """The keys of a table as keyword arguments of ``target``: known keys, allowed
    types, required keys present, numbers within their :class:`Range` and finite
    (``finite=False``: the caller checks them, as mesh.py does the mesh's)."""
    params = _parameters(target)
    bounds = ranges().get(target, {})
    kwargs = {}
    for key, value in values.items():
        if key in skip:
            continue
        if key not in params:
            raise CaseError(f"[{table}]: unknown key {key!r} = {show(value)}; allowed keys: "
                            f"{', '.join(sorted(params))}")
        allowed = params[key]
        if isinstance(value, bool) and bool not in allowed:
            ok = False
        else:
            ok = object in allowed or isinstance(value, allowed)
        if not ok:
            raise CaseError(f"[{table}]: {key} = {show(value)} has type {type(value).__name__}; "
                            f"allowed: {', '.join(t.__name__ for t in allowed)}")
        if key in bounds and value is not None:
            if isinstance(value, list):
                for i, v in enumerate(value):
                    _number(table, f"{key}[{i}]", v, bounds[key])
            else:
                _number(table, key, value, bounds[key])
        if finite and isinstance(value, float) and not np.isfinite(value):
            raise CaseError(f"[{table}]: {key} = {show(value)} must be a finite number")
        kwargs[key] = value
    missing = [k for k in _required(target) if k not in kwargs and k not in skip]
    if missing:
        raise CaseError(f"[{table}]: missing key{'s' if len(missing) > 1 else ''} "
                        f"{', '.join(missing)} (required: {', '.join(_required(target))})")
    return kwargs


def _table(data: dict, name: str, default=None) -> dict:
    """A table of the case (a copy), or ``default`` when it is absent."""
    if name not in data:
        if default is None:
            raise CaseError(f"missing table [{name}]")
        return dict(default)
    value = data[name]
    if not isinstance(value, dict):
        raise CaseError(f"[{name}] must be a table of keys, got {name} = {show(value)}")
    return dict(value)


def _kind(table: str, values: dict, choices) -> str:
    kind = values.get("kind")
    if not isinstance(kind, str) or kind not in choices:
        raise CaseError(f"[{table}]: kind = {show(kind)}; allowed: {', '.join(choices)}")
    return kind


def _make(table, cls, kwargs):
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise CaseError(f"[{table}]: {exc}") from exc


def _petsc_types() -> dict:
    """{option suffix: PETSc's known type names} for the ``*_type`` options."""
    from nonlocal_fem._dolfinx import PETSc

    def names(t):
        return {v for k, v in vars(t).items() if k.isupper() and isinstance(v, str)}
    return {"snes_type": names(PETSc.SNES.Type), "ksp_type": names(PETSc.KSP.Type),
            "pc_type": names(PETSc.PC.Type), "snes_linesearch_type": names(PETSc.SNESLineSearch.Type),
            "pc_factor_mat_solver_type": names(PETSc.Mat.SolverType)}


def _petsc_options(table: str, options) -> dict:
    """[solver] petsc_options: option names to strings, finite numbers or booleans; the
    ``*_type`` options (snes, ksp, pc, line search, factorisation package) must name a
    type PETSc knows. Other option names cannot be checked before PETSc reads them."""
    if not isinstance(options, dict):
        raise CaseError(f"[{table}]: petsc_options = {show(options)} must be a table "
                        "{option = value}")
    types = _petsc_types()
    for key, value in options.items():
        name = f"petsc_options.{key}"
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            _number(table, name, value)
        elif not isinstance(value, (str, bool)):
            raise CaseError(f"[{table}]: {name} = {show(value)} must be a string, a number or "
                            "a boolean")
        for suffix, known in types.items():
            if key.lstrip("-").endswith(suffix) and not (suffix == "snes_type" and key.endswith(
                    "linesearch_type")) and value not in known:
                raise CaseError(f"[{table}]: {name} = {show(value)} is not a PETSc {suffix}; "
                                f"known: {', '.join(sorted(known))}")
    return options


def _solver(table: str, values: dict, options_cls):
    kw = _check(table, values, options_cls)
    if "petsc_options" in kw:
        _petsc_options(table, kw["petsc_options"])
    return _make(table, options_cls, kw)


def _output(data: dict) -> dict:
    out = dict(OUTPUT_KEYS)
    for k, v in _table(data, "output", {}).items():
        if k not in OUTPUT_KEYS or not isinstance(v, bool):
            raise CaseError(f"[output]: {k} = {show(v)}; allowed: {', '.join(OUTPUT_KEYS)} "
                            "(true/false)")
        out[k] = v
    return out


def _bcs(data: dict) -> list:
    """The [[bc]] blocks as boundary-condition objects."""
    bcs = []
    bc_list = data.get("bc", [])
    if not isinstance(bc_list, list) or not all(isinstance(b, dict) for b in bc_list):
        raise CaseError(f"[[bc]] must be an array of tables ([[bc]] blocks), got bc = "
                        f"{show(bc_list)}")
    for i, b in enumerate(bc_list):
        b = dict(b)
        btype = b.pop("type", None)
        if not isinstance(btype, str) or btype not in BCS:
            raise CaseError(f"[bc #{i + 1}]: type = {show(btype)}; allowed: {', '.join(BCS)}")
        bcs.append(_make(f"bc #{i + 1}", BCS[btype], _check(f"bc #{i + 1}", b, BCS[btype])))
    return bcs


# --- consistency of the case with its domain ------------------------------------------


def check_scale_separation(d: float, extent: float, what: str) -> None:
    """The grain must be much smaller than the domain: ``d <= extent/10``.

    Eq. 4 is a continuum relation: its bulk shear rate, cluster size ell = A d/sqrt(I)
    >= A d and the wall layers (a few ell wide) need a domain many grains across; the
    DEM data it is calibrated on (dem_reference) have 20 to 40 grains across. Below 10
    grains the boundary layers fill the domain and the model is outside its validity.
    """
    if not d * MIN_GRAINS_ACROSS <= extent:
        raise CaseError(f"[material]: d = {d:g} m is not much smaller than the domain ({what} "
                        f"{extent:.4g} m): the continuum model needs at least "
                        f"{MIN_GRAINS_ACROSS} grains across (d <= {extent / MIN_GRAINS_ACROSS:.4g} m)")


def check_flow_geometry(flow, lo: float, hi: float, gdim: int, r_min: float | None = None,
                        mesh: str = "the mesh") -> None:
    """The stress field must match the domain: a Poiseuille channel's walls are the
    domain's sides (``[flow] y0, H`` = the transverse extent [lo, hi]); an incline's
    layer 0 <= y <= h contains the domain; an annulus' domain lies outside R_in (to 2 %,
    as :class:`flows.Annular`; ``r_min`` the smallest radius of the domain)."""
    tol = 1e-6 * (hi - lo)
    axis = "x" if gdim == 1 else "y"
    if isinstance(flow, flows.Poiseuille):
        if abs(flow.y0 - lo) > tol or abs(flow.y0 + flow.H - hi) > tol:
            raise CaseError(f"[flow]: H = {flow.H:g}, y0 = {flow.y0:g} put the walls at {axis} = "
                            f"{flow.y0:g} and {flow.y0 + flow.H:g} m, but {mesh} spans {axis} in "
                            f"[{lo:g}, {hi:g}] m: the walls must be the mesh's sides (allowed: "
                            f"H = {hi - lo:g}, y0 = {lo:g})")
    elif isinstance(flow, flows.Incline):
        if lo < -tol or hi > flow.h + tol:
            raise CaseError(f"[flow]: h = {flow.h:g}: the layer 0 <= {axis} <= h must contain the "
                            f"mesh: {mesh} spans {axis} in [{lo:g}, {hi:g}] m (allowed: h >= {hi:g} "
                            f"and the mesh above {axis} = 0)")
    elif isinstance(flow, flows.Annular) and r_min is not None:
        if r_min < flow.inner_tolerance * flow.R_in:
            raise CaseError(f"[flow]: R_in = {flow.R_in:g} m, but {mesh} reaches r = {r_min:.4g} m "
                            f"inside the inner wall (allowed: R_in <= {r_min / flow.inner_tolerance:.4g} m; in 1D the "
                            "coordinate is r, so [mesh] y0 >= R_in)")


def check_stress_below_mu2(law, flow, x: np.ndarray, gdim: int, comm=None) -> None:
    """The Jop law has no steady flow where mu >= mu_2: the flow's largest stress ratio
    on the points ``x`` (3, n) (the ends of a 1D domain, where the canonical flows' mu
    is largest, or a mesh's nodes, reduced over ``comm``) must stay below mu_2."""
    if not isinstance(law, rheology.JopLaw) or isinstance(flow, dict):
        return
    try:
        mu = flow.stress(x, gdim)[0]
    except ValueError:  # a domain outside the flow's: check_flow_geometry says why
        mu = ()         # (this rank still joins the reduction below)
    mu_max = float(np.max(mu)) if len(mu) else -np.inf
    if comm is not None:
        from nonlocal_fem._dolfinx import MPI
        mu_max = comm.allreduce(mu_max, op=MPI.MAX)
    if not mu_max < law.mu_2:
        raise CaseError(f"[law]: mu_2 = {law.mu_2:g}, but the [flow] stress ratio reaches "
                        f"{mu_max:.4g} on the domain, where the Jop law has no steady flow "
                        f"(allowed: a flow with mu < mu_2 everywhere, or mu_2 > {mu_max:.4g})")


def _domain_extent(domain) -> tuple:
    """(lower, upper) corners of the mesh's bounding box (on every rank)."""
    from nonlocal_fem._dolfinx import MPI
    x = domain.mesh.geometry.x[:, :domain.gdim]
    comm = domain.mesh.comm
    lo = [comm.allreduce(float(x[:, i].min()) if len(x) else np.inf, op=MPI.MIN)
          for i in range(domain.gdim)]
    hi = [comm.allreduce(float(x[:, i].max()) if len(x) else -np.inf, op=MPI.MAX)
          for i in range(domain.gdim)]
    return np.array(lo), np.array(hi)


def _r_min(domain) -> float:
    from nonlocal_fem._dolfinx import MPI
    x = domain.mesh.geometry.x
    r = flows.Annular.radius(x.T, domain.gdim)
    return domain.mesh.comm.allreduce(float(r.min()) if len(r) else np.inf, op=MPI.MIN)


def _check_domain(case, domain) -> None:
    """The checks that need the built mesh: scale separation and the flow's geometry
    (from the mesh's bounding box) for read meshes, the boundary names of every
    condition. Collective: every rank gets the same answer."""
    lo, hi = _domain_extent(domain)
    if case.mesh_kind in ("gmsh", "xdmf"):
        size = hi - lo
        check_scale_separation(case.model.grain.d, float(size.min()),
                               "smallest side of its bounding box")
        if not isinstance(case.flow, dict):
            t = 0 if domain.gdim == 1 else 1
            check_flow_geometry(case.flow, float(lo[t]), float(hi[t]), domain.gdim,
                                _r_min(domain) if isinstance(case.flow, flows.Annular) else None,
                                f"the mesh {case.mesh_args['path']!r}")
            check_stress_below_mu2(case.model.law, case.flow, domain.mesh.geometry.x.T,
                                   domain.gdim, domain.mesh.comm)
    seen = {}
    for i, bc in enumerate(case.bcs):
        try:
            tag = domain.tag(bc.where)
        except ValueError as exc:
            raise CaseError(f"[bc #{i + 1}]: where = {show(bc.where)}: {exc}") from exc
        if tag in seen:
            raise CaseError(f"[bc #{i + 1}]: where = {show(bc.where)}: that boundary already has "
                            f"a condition ([bc #{seen[tag] + 1}]); one condition per boundary")
        seen[tag] = i
    if isinstance(case.flow, dict):
        for key in ("walls", "free_surfaces"):
            for w in case.flow[key]:
                where = getattr(w, "where", w)
                try:
                    domain.tag(where)
                except ValueError as exc:
                    raise CaseError(f"[flow]: {key}: {exc}") from exc


def _source_prefix(source: str) -> str:
    return f"case file {source!r}: " if source else ""


def _build_domain(mesh_kind: str, args: dict, source: str = ""):
    """Build the mesh; an unreadable or unusable mesh file is a CaseError naming it."""
    try:
        return MESH_BUILDERS[mesh_kind](**args)
    except (ValueError, OSError, RuntimeError) as exc:
        key = " path" if "path" in args else ""
        raise CaseError(f"{_source_prefix(source)}[mesh]{key}: {str(exc).splitlines()[0]}") from exc


@dataclass(frozen=True)
class Case:
    """A parsed, validated case: everything but the mesh is built."""

    mesh_kind: str
    mesh_args: dict
    model: rheology.NonlocalModel
    flow: object
    bcs: tuple
    options: object
    wall_velocity: float = 0.0
    output: dict = field(default_factory=lambda: dict(OUTPUT_KEYS))
    source: str = ""
    provenance: dict = field(default_factory=dict)

    def domain(self) -> Domain:
        """Build the mesh (raises CaseError for a missing or unreadable mesh file)."""
        return _build_domain(self.mesh_kind, self.mesh_args, self.source)

    def problem(self, domain: Domain | None = None) -> Problem:
        """The solver's problem, after the checks that need the mesh (the boundary
        names, and for a read mesh the grain size and the flow's geometry)."""
        from nonlocal_fem.fem.solve import Problem
        domain = domain or self.domain()
        try:
            _check_domain(self, domain)
        except CaseError as exc:
            raise CaseError(f"{_source_prefix(self.source)}{exc}") from exc
        return Problem(domain, self.model, self.flow, self.bcs, self.wall_velocity)

    def parameters(self) -> dict:
        """Everything the case sets, for summary.json."""
        return {"mesh": {"kind": self.mesh_kind, **self.mesh_args}, "model": self.model,
                "flow": self.flow, "bcs": list(self.bcs), "solver": self.options,
                "wall_velocity": self.wall_velocity, **self.provenance}


def _mesh(data: dict, base: Path) -> tuple[str, dict]:
    """[mesh]: the builder and its checked arguments (sizes and cell counts checked by
    mesh.py's own rules, without building anything)."""
    from nonlocal_fem.fem import mesh

    m = _table(data, "mesh")
    kind = _kind("mesh", m, MESH_KINDS)
    if kind in ("gmsh", "xdmf") and "path" in m and not (isinstance(m["path"], str) and m["path"]):
        raise CaseError(f"[mesh]: path = {show(m['path'])} must name a mesh file (a string)")
    args = _check("mesh", m, MESH_BUILDERS[kind], finite=False)
    try:
        if kind == "interval":
            mesh.check_interval(**args)
        elif kind == "rectangle":
            mesh.check_rectangle(args["Lx"], args["H"], args["nx"], args["ny"])
    except ValueError as exc:
        raise CaseError(f"[mesh]: {exc}") from exc
    if kind in ("gmsh", "xdmf"):
        args["path"] = str((base / args["path"]).resolve())
    if kind == "gmsh":
        for key, allowed in mesh_ranges()[mesh.read_gmsh].items():
            if key in args:
                _number("mesh", key, args[key], allowed)
    return kind, args


def _model(data: dict, base: Path) -> rheology.NonlocalModel:
    grain = _make("material", rheology.Grain,
                  _check("material", _table(data, "material", {}), rheology.Grain))
    law_t = _table(data, "law", {"kind": "linear"})
    law_cls = LAWS[_kind("law", law_t, LAWS)]
    law = _make("law", law_cls, _check("law", law_t, law_cls))

    cl = _table(data, "closure", {"kind": "cluster"})
    c = _number("closure", "c", cl.pop("c", 1.0 / 24.0), WINDOW)
    ckind = _kind("closure", cl, CLOSURES)
    cls = CLOSURES[ckind]
    if ckind == "profile" and "path" in cl:
        from nonlocal_fem.io import read_csv
        if not isinstance(cl["path"], str) or not cl["path"]:
            raise CaseError(f"[closure]: path = {show(cl['path'])} must name a CSV file")
        p = base / cl.pop("path")
        try:
            cols = read_csv(p)
            cl["s"], cl["ell"] = cols["s"].tolist(), cols["ell"].tolist()
        except (OSError, KeyError, ValueError) as exc:
            raise CaseError(f"[closure]: cannot read the profile CSV {str(p)!r} (columns s, ell): "
                            f"{exc}") from exc
    kw = _check("closure", cl, cls)
    if ckind == "profile":
        kw = {k: (np.asarray(v, float) if k in ("s", "ell") else v) for k, v in kw.items()}
    closure = _make("closure", cls, kw)
    return _make("closure", rheology.NonlocalModel,
                 {"grain": grain, "law": law, "closure": closure, "c": c})


def _extent(kind: str, args: dict) -> tuple | None:
    """(smallest side, transverse lo, hi) of a built-in mesh from its arguments."""
    if kind == "interval":
        y0 = args.get("y0", 0.0)
        return args["H"], y0, y0 + args["H"]
    if kind == "rectangle":
        return min(args["Lx"], args["H"]), 0.0, args["H"]
    return None


def parse_case(data: dict, base: Path = Path("."), *,
               overrides: Sequence[str] = ()) -> Case | CoupledCase:
    """Validate a case given as a dict (the parsed TOML).

    Args:
        data: The case's tables.
        base: The folder relative paths start from (the case file's).
        overrides: ``"table.key=value"`` strings (``--set``), applied after ``[params]``
            (:func:`apply_overrides`).
    """
    if not isinstance(data, dict):
        raise CaseError(f"a case is a table of tables, got {show(data)}")
    unknown = set(data) - set(TABLES)
    if unknown:
        raise CaseError(f"unknown table(s) {sorted(unknown)}; allowed: {', '.join(TABLES)}")
    first = [o for o in overrides if str(o).strip().startswith("params.")]
    data, applied = apply_overrides(data, first)      # --set params.from=... first
    rest = [o for o in overrides if o not in first]
    data, params_from = _with_params(data, base, {str(o).partition("=")[0].strip() for o in rest})
    data, rest = apply_overrides(data, rest)
    applied.update(rest)
    provenance = {"params_from": params_from} if params_from else {}
    if applied:
        provenance["overrides"] = applied
    case = _parse(data, base)
    return dataclasses.replace(case, provenance=provenance) if provenance else case


def _parse(data: dict, base: Path) -> Case | CoupledCase:
    from nonlocal_fem.fem.solve import SolverOptions

    kind, mesh_args = _mesh(data, base)
    fl = _table(data, "flow")
    model = _model(data, base)
    extent = _extent(kind, mesh_args)
    if extent is not None:
        check_scale_separation(model.grain.d, extent[0],
                               "[mesh] H" if kind == "interval" else "smallest side")

    if fl.get("kind") == "anti-plane":
        return _parse_anti_plane(data, fl, kind, mesh_args, model)
    wall_velocity = _number("flow", "wall_velocity", fl.pop("wall_velocity", 0.0), VELOCITY)
    fcls = FLOWS[_kind("flow", fl, FLOWS)]
    flow = _make("flow", fcls, _check("flow", fl, fcls))
    if extent is not None:
        given = ", ".join(f"{k} = {mesh_args[k]:g}" for k in ("y0", "H") if k in mesh_args)
        gdim = 1 if kind == "interval" else 2
        check_flow_geometry(flow, extent[1], extent[2], gdim,
                            extent[1] if kind == "interval" else None, f"the mesh ([mesh] {given})")
        ends = np.zeros((3, 2))
        ends[gdim - 1] = extent[1:]
        check_stress_below_mu2(model.law, flow, ends, gdim)

    bcs = _bcs(data)
    options = _solver("solver", _table(data, "solver", {}), SolverOptions)
    return Case(kind, mesh_args, model, flow, tuple(bcs), options, wall_velocity, _output(data))


@dataclass(frozen=True)
class CoupledCase:
    """A parsed anti-plane case (``[flow] kind = "anti-plane"``): everything but the mesh."""

    mesh_kind: str
    mesh_args: dict
    model: rheology.NonlocalModel
    flow: dict
    bcs: tuple
    options: object
    output: dict = field(default_factory=lambda: dict(OUTPUT_KEYS))
    source: str = ""
    kind: str = "anti-plane"
    mesh_sequence: tuple = ()
    provenance: dict = field(default_factory=dict)

    def domain(self, coarsen: float = 1.0) -> Domain:
        """The mesh, or one ``coarsen`` times coarser (cells a side divided for a
        rectangle, element sizes multiplied for a gmsh .geo script)."""
        args = dict(self.mesh_args)
        if coarsen != 1.0 and self.mesh_kind == "rectangle":
            for k in ("nx", "ny"):
                args[k] = max(2, int(round(args[k] / coarsen)))
        elif coarsen != 1.0:
            args["size_factor"] = coarsen * args.get("size_factor", 1.0)
        return _build_domain(self.mesh_kind, args, self.source)

    def problems(self) -> list[AntiPlaneProblem]:
        """The problems of the mesh sequence, coarse to fine (just the case's problem
        without ``mesh_sequence``)."""
        return [self.problem(self.domain(f)) for f in self.mesh_sequence] + [self.problem()]

    def problem(self, domain: Domain | None = None) -> AntiPlaneProblem:
        """The anti-plane problem on ``domain`` (default: the case's mesh), after the
        checks that need the mesh (the boundary names of walls, free surfaces and bcs)."""
        from nonlocal_fem.coupled import AntiPlaneProblem
        domain = domain or self.domain()
        try:
            _check_domain(self, domain)
        except CaseError as exc:
            raise CaseError(f"{_source_prefix(self.source)}{exc}") from exc
        try:
            return AntiPlaneProblem(domain, self.model, bcs=self.bcs, **self.flow)
        except (ValueError, TypeError) as exc:
            raise CaseError(f"{_source_prefix(self.source)}[flow] anti-plane: {exc}") from exc

    def parameters(self) -> dict:
        return {"mesh": {"kind": self.mesh_kind, **self.mesh_args}, "model": self.model,
                "flow": {"kind": "anti-plane", **self.flow}, "bcs": list(self.bcs),
                "solver": self.options, "mesh_sequence": list(self.mesh_sequence),
                **self.provenance}


def _names(table: str, key: str, value) -> tuple:
    if not (isinstance(value, list) and all(isinstance(v, (str, int)) and not isinstance(v, bool)
                                            for v in value)):
        raise CaseError(f"[{table}]: {key} = {show(value)} must be a list of boundary names")
    return tuple(value)


def _parse_anti_plane(data, fl, mesh_kind, mesh_args, model) -> CoupledCase:
    from nonlocal_fem import coupled

    allowed = {"kind", "body_force", "walls", "wall_velocity", "free_surfaces", "pressure",
               "local"}
    for key in fl:
        if key not in allowed:
            raise CaseError(f"[flow]: unknown key {key!r} for kind = 'anti-plane'; allowed keys: "
                            f"{', '.join(sorted(allowed - {'kind'}))}")
    if mesh_kind in ("interval",):
        raise CaseError("[flow] kind = 'anti-plane' needs a 2D cross-section: [mesh] kind = "
                        "'rectangle', 'gmsh' or 'xdmf'")
    walls = {w: 0.0 for w in _names("flow", "walls", fl.get("walls", []))}
    moving = fl.get("wall_velocity", {})
    if not isinstance(moving, dict):
        raise CaseError(f"[flow]: wall_velocity = {show(moving)} must be a table {{name = m/s}}")
    for name, value in moving.items():
        walls[name] = _number("flow", f"wall_velocity.{name}", value, VELOCITY)
    body_force = _number("flow", "body_force", fl.get("body_force", 0.0), BODY_FORCE)
    if body_force == 0 and not any(v != 0 for v in walls.values()):
        raise CaseError("[flow]: body_force = 0 and no moving wall (wall_velocity): nothing drives "
                        "the flow; set body_force != 0 [N/m^3] or a wall velocity [m/s]")
    p = fl.get("pressure", 1000.0)
    if isinstance(p, dict):
        p = dict(p)
        pkind = _kind("flow.pressure", p, ("uniform", "hydrostatic"))
        pcls = coupled.UniformPressure if pkind == "uniform" else coupled.HydrostaticPressure
        pressure = _make("flow.pressure", pcls, _check("flow.pressure", p, pcls))
    else:
        pressure = coupled.UniformPressure(_number("flow", "pressure", p, PRESSURE))
    local = fl.get("local", False)
    if not isinstance(local, bool):
        raise CaseError(f"[flow]: local = {show(local)} must be true or false")
    try:
        flow = {"body_force": body_force, "pressure": pressure,
                "walls": tuple(coupled.Wall(n, v) for n, v in walls.items()),
                "free_surfaces": _names("flow", "free_surfaces", fl.get("free_surfaces", [])),
                "local": local}
    except (ValueError, TypeError) as exc:
        raise CaseError(f"[flow]: {exc}") from exc
    bcs = _bcs(data)
    solver = _table(data, "solver", {})
    sequence = _mesh_sequence(solver.pop("mesh_sequence", []), mesh_kind, mesh_args, flow)
    options = _solver("solver", solver, coupled.CoupledOptions)
    # the walls, free surfaces and bcs name boundaries: checked against the mesh when the
    # problem is built (CoupledCase.problem), before any solve
    return CoupledCase(mesh_kind, mesh_args, model, flow, tuple(bcs), options, _output(data),
                       mesh_sequence=sequence)


def _mesh_sequence(value, mesh_kind: str, mesh_args: dict, flow: dict) -> tuple:
    """[solver] mesh_sequence: coarsening factors in (1, 100], decreasing, on a mesh that
    can be coarsened (a rectangle, or a gmsh .geo script), for the non-local problem."""
    ok = isinstance(value, list) and all(
        MESH_SEQUENCE.contains(v) for v in value) and all(a > b for a, b in zip(value, value[1:]))
    if not ok:
        raise CaseError(f"[solver]: mesh_sequence = {show(value)} must be a list of decreasing "
                        "coarsening factors > 1 (e.g. [4, 2]), at most 100")
    if value and not (mesh_kind == "rectangle" or (
            mesh_kind == "gmsh" and str(mesh_args.get("path", "")).endswith(".geo"))):
        raise CaseError(f"[solver]: mesh_sequence needs a mesh that can be made coarser: "
                        f"[mesh] kind = 'rectangle' or a gmsh .geo script, got {mesh_kind!r}"
                        + (f" ({mesh_args['path']})" if "path" in mesh_args else ""))
    if value and flow["local"]:
        raise CaseError("[solver]: mesh_sequence is for the non-local problem (local = false)")
    return tuple(float(v) for v in value)


def _read_toml(path: Path, where: str) -> dict:
    """A UTF-8 TOML file as a dict; CaseError starting with ``where`` otherwise."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CaseError(f"{where} does not exist") from None
    except OSError as exc:
        raise CaseError(f"{where} cannot be read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CaseError(f"{where} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                        f"{exc.start}): save it as UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{where} is not valid TOML: {exc}") from None


def load_case(path: str | Path, *, overrides: Sequence[str] = ()) -> Case | CoupledCase:
    """Read and validate a TOML case file (UTF-8), with ``--set`` ``overrides``
    (:func:`apply_overrides`). Every problem is a CaseError whose message starts with
    the file's name."""
    path = Path(path)
    where = f"case file {str(path)!r}"
    data = _read_toml(path, where)
    try:
        case = parse_case(data, path.parent, overrides=overrides)
    except CaseError as exc:
        raise CaseError(f"{where}: {exc}") from exc
    return dataclasses.replace(case, source=str(path.resolve()))


# --- [params] from = "params.toml" and --set table.key=value ---------------------------


def _with_params(data: dict, base: Path, overridden=frozenset()) -> tuple[dict, str | None]:
    """``[params] from = FILE``: the case with [material], [law] and [closure] of a
    calibration (the params.toml of ``nonlocal-fem calibrate``; its other tables are
    ignored), and the file's resolved path. A key set both in the case and in the file
    (with different values) is an error naming both; the case may add keys the file
    does not set (e.g. ``[closure] ell_max``); a key ``--set`` overrides (``overridden``,
    ``"table.key"``) is no conflict."""
    if "params" not in data:
        return data, None
    p = _table(data, "params")
    for key in p:
        if key != "from":
            raise CaseError(f"[params]: unknown key {key!r} = {show(p[key])}; allowed keys: from")
    src = p.get("from")
    if not (isinstance(src, str) and src):
        raise CaseError(f"[params]: from = {show(src)} must name a calibration file (the "
                        "params.toml of `nonlocal-fem calibrate`), relative to the case file")
    path = (base / src).resolve()
    calib = _read_toml(path, f"[params]: from = {src!r}: {str(path)!r}")
    taken = {t: calib[t] for t in PARAMS_TABLES if t in calib}
    if not taken:
        raise CaseError(f"[params]: from = {src!r}: {str(path)!r} has none of the tables "
                        f"{', '.join(f'[{t}]' for t in PARAMS_TABLES)} (a params.toml of "
                        "`nonlocal-fem calibrate` has them)")
    merged = {k: v for k, v in data.items() if k != "params"}
    for t, values in taken.items():
        if not isinstance(values, dict):
            raise CaseError(f"[params]: from = {src!r}: [{t}] of {str(path)!r} is not a table")
        inline = data.get(t, {})
        if not isinstance(inline, dict):
            continue                       # _table reports it
        for key in sorted(set(inline) & set(values)):
            if inline[key] != values[key] and f"{t}.{key}" not in overridden:
                raise CaseError(
                    f"[{t}]: {key} = {show(inline[key])} in the case, but {key} = "
                    f"{show(values[key])} in [params] from = {src!r} ({path}): set it in one "
                    f"place (delete it from the case to take the calibration's; --set "
                    f"{t}.{key}=... overrides both)")
        merged[t] = {**values, **inline}
    return merged, str(path)


def _override_target(data: dict, item: str, parts: list[str]) -> tuple[dict, str, str]:
    """(the table an override writes into, its key, the table's name for messages)."""
    table = parts[0]
    if table not in TABLES:
        raise CaseError(f"--set {item}: unknown table [{table}]; allowed: {', '.join(TABLES)}")
    if table == "bc":
        bcs = data.get("bc", [])
        n = len(bcs) if isinstance(bcs, list) else 0
        if len(parts) != 3 or not parts[1].isdigit() or not 1 <= int(parts[1]) <= n:
            raise CaseError(f"--set {item}: a boundary condition is set as bc.N.key=value, N "
                            f"the [[bc]] block's number (1 to {n} in this case)")
        return bcs[int(parts[1]) - 1], parts[2], f"bc #{parts[1]}"
    where = data.setdefault(table, {})
    if not isinstance(where, dict):
        raise CaseError(f"--set {item}: [{table}] is not a table in the case")
    name = table
    for sub in parts[1:-1]:
        anti_plane = where.get("kind") == "anti-plane"
        if (table, sub) not in ((("flow", "pressure"),) if anti_plane else ()) + (
                ("solver", "petsc_options"),) or name != table:
            raise CaseError(f"--set {item}: [{name}] has no sub-table {sub!r} (sub-tables: "
                            "flow.pressure of an anti-plane flow, solver.petsc_options)")
        if not isinstance(where.get(sub), dict):
            where[sub] = {} if sub == "petsc_options" else {"kind": "uniform"}
        where, name = where[sub], f"{name}.{sub}"
    return where, parts[-1], name


def _allowed_keys(data: dict, name: str, where: dict) -> set | None:
    """The keys [name] takes for its kind (None: not checked here)."""
    if name == "solver.petsc_options":
        return None
    table = "bc" if name.startswith("bc #") else name
    kind_key = "type" if table == "bc" else "kind"
    default = {"law": "linear", "closure": "cluster"}.get(table)
    kind = where.get(kind_key, default)
    if table == "solver":
        flow = data.get("flow", {})
        kind = "anti-plane" if isinstance(flow, dict) and flow.get("kind") == "anti-plane" else None
    elif table not in ("material", "output", "params") and kind not in schema.kinds(table):
        return None                        # a bad kind: parse_case names it
    extra = {kind_key} if table not in ("material", "solver", "output", "params") else set()
    return {k.name for k in schema.keys(table, kind)} | extra


def apply_overrides(data: dict, overrides: Sequence[str]) -> tuple[dict, dict]:
    """``--set table.key=value`` overrides applied to a copy of the case's tables.

    The value is a TOML value (``flow.H=0.05``, ``closure.kind="cluster"``,
    ``solver.mesh_sequence=[4, 2]``); ``bc.N.key`` sets a key of the N-th [[bc]] block,
    ``flow.pressure.key`` and ``solver.petsc_options.key`` keys of those sub-tables.
    Overrides win over the case and its ``[params]``. Setting ``kind`` to another kind
    drops the table's keys that the new kind does not take. Returns the new tables and
    ``{"table.key": value}`` of what was set; an unknown table or key is a CaseError
    naming it and the allowed ones.
    """
    import copy
    data = copy.deepcopy(data)
    applied = {}
    for item in overrides:
        path, eq, text = str(item).partition("=")
        parts = path.strip().split(".")
        if not eq or len(parts) < 2 or not all(parts):
            raise CaseError(f"--set {item}: expected table.key=value (e.g. --set flow.H=0.05)")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raise CaseError(f"--set {item}: {text.strip()!r} is not a TOML value (a string needs "
                            f"quotes: --set '{path}=\"{text.strip()}\"')") from None
        where, key, name = _override_target(data, str(item), parts)
        if key in ("kind", "type"):
            before = _allowed_keys(data, name, where)
            where[key] = value
            after = _allowed_keys(data, name, where)
            if before is not None and after is not None and before != after:
                for k in [k for k in where if k not in after]:
                    del where[k]
        allowed = _allowed_keys(data, name, where)
        if allowed is not None and key not in allowed:
            raise CaseError(f"--set {item}: unknown key {key!r} in [{name}]; allowed keys: "
                            f"{', '.join(sorted(allowed))}")
        where[key] = value
        applied[path.strip()] = value
    return data, applied
