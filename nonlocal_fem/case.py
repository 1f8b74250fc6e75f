"""TOML case files -> the library's objects.

The keys of each table are the parameter names of the dataclass or builder they feed,
so the defaults live in one place (the Python signatures). Every key and type is
checked before any mesh is built: an unknown key, a wrong type or a bad value raises
:class:`CaseError` naming the table, the key, the value and what is allowed.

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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nonlocal_fem import flows, forms, rheology

__all__ = ["CaseError", "Case", "CoupledCase", "load_case", "parse_case"]


class CaseError(ValueError):
    """A case file that cannot be used."""


def _mesh_builders():
    from nonlocal_fem import mesh
    return {"interval": mesh.interval, "rectangle": mesh.rectangle,
            "gmsh": mesh.read_gmsh, "xdmf": mesh.read_xdmf}


MESH_KINDS = ("interval", "rectangle", "gmsh", "xdmf")
LAWS = {"linear": rheology.LinearLaw, "jop": rheology.JopLaw}
CLOSURES = {"cluster": rheology.ClusterLength, "constant": rheology.ConstantLength,
            "profile": rheology.ProfileLength}
FLOWS = {"plane-shear": flows.PlaneShear, "poiseuille": flows.Poiseuille,
         "incline": flows.Incline, "annular": flows.Annular, "uniform": flows.StressField}
BCS = {"shear_rate": forms.ShearRate, "flux": forms.Flux, "robin": forms.Robin}
TABLES = ("mesh", "material", "law", "closure", "flow", "bc", "solver", "output")
OUTPUT_KEYS = {"vtx": True, "figure": True}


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


def _check(table: str, values: dict, target, skip=("kind",)) -> dict:
    params = _parameters(target)
    kwargs = {}
    for key, value in values.items():
        if key in skip:
            continue
        if key not in params:
            raise CaseError(f"[{table}]: unknown key {key!r} = {value!r}; allowed keys: "
                            f"{', '.join(sorted(params))}")
        allowed = params[key]
        if isinstance(value, bool) and bool not in allowed:
            ok = False
        else:
            ok = object in allowed or isinstance(value, allowed)
        if not ok:
            raise CaseError(f"[{table}]: {key} = {value!r} has type {type(value).__name__}; "
                            f"allowed: {', '.join(t.__name__ for t in allowed)}")
        kwargs[key] = value
    return kwargs


def _kind(table: str, values: dict, choices) -> str:
    kind = values.get("kind")
    if kind not in choices:
        raise CaseError(f"[{table}]: kind = {kind!r}; allowed: {', '.join(choices)}")
    return kind


def _make(table, cls, kwargs):
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise CaseError(f"[{table}]: {exc}") from exc


def _bcs(data: dict) -> list:
    """The [[bc]] blocks as boundary-condition objects."""
    bcs = []
    bc_list = data.get("bc", [])
    if not isinstance(bc_list, list):
        raise CaseError("[[bc]] must be an array of tables ([[bc]] blocks)")
    for i, b in enumerate(bc_list):
        b = dict(b)
        btype = b.pop("type", None)
        if btype not in BCS:
            raise CaseError(f"[[bc]] #{i + 1}: type = {btype!r}; allowed: {', '.join(BCS)}")
        bcs.append(_make(f"bc #{i + 1}", BCS[btype], _check(f"bc #{i + 1}", b, BCS[btype])))
    return bcs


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

    def domain(self):
        """Build the mesh (raises FileNotFoundError/ValueError for a bad mesh file)."""
        return _mesh_builders()[self.mesh_kind](**self.mesh_args)

    def problem(self, domain=None):
        from nonlocal_fem.solve import Problem
        return Problem(domain or self.domain(), self.model, self.flow, self.bcs,
                       self.wall_velocity)

    def parameters(self) -> dict:
        """Everything the case sets, for summary.json."""
        return {"mesh": {"kind": self.mesh_kind, **self.mesh_args}, "model": self.model,
                "flow": self.flow, "bcs": list(self.bcs), "solver": self.options,
                "wall_velocity": self.wall_velocity}


def parse_case(data: dict, base: Path = Path(".")) -> Case:
    """Validate a case given as a dict (the parsed TOML)."""
    from nonlocal_fem.solve import SolverOptions

    unknown = set(data) - set(TABLES)
    if unknown:
        raise CaseError(f"unknown table(s) {sorted(unknown)}; allowed: {', '.join(TABLES)}")
    for t in ("mesh", "flow"):
        if t not in data:
            raise CaseError(f"missing table [{t}]")

    m = dict(data["mesh"])
    kind = _kind("mesh", m, MESH_KINDS)
    builder = _mesh_builders()[kind]
    mesh_args = _check("mesh", m, builder)
    if "path" in mesh_args:
        mesh_args["path"] = str((base / mesh_args["path"]).resolve())

    grain = _make("material", rheology.Grain,
                  _check("material", data.get("material", {}), rheology.Grain))
    law_t = dict(data.get("law", {"kind": "linear"}))
    law_cls = LAWS[_kind("law", law_t, LAWS)]
    law = _make("law", law_cls, _check("law", law_t, law_cls))

    cl = dict(data.get("closure", {"kind": "cluster"}))
    c = cl.pop("c", 1.0 / 24.0)
    if not isinstance(c, (int, float)) or isinstance(c, bool):
        raise CaseError(f"[closure]: c = {c!r} must be a number (1/24 square, 1/32 disc)")
    ckind = _kind("closure", cl, CLOSURES)
    cls = CLOSURES[ckind]
    if ckind == "profile" and "path" in cl:
        from nonlocal_fem.io import read_csv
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
    model = _make("closure", rheology.NonlocalModel,
                  {"grain": grain, "law": law, "closure": closure, "c": float(c)})

    fl = dict(data["flow"])
    if fl.get("kind") == "anti-plane":
        return _parse_anti_plane(data, fl, kind, mesh_args, model)
    wall_velocity = fl.pop("wall_velocity", 0.0)
    if not isinstance(wall_velocity, (int, float)) or isinstance(wall_velocity, bool):
        raise CaseError(f"[flow]: wall_velocity = {wall_velocity!r} must be a number (m/s)")
    fcls = FLOWS[_kind("flow", fl, FLOWS)]
    fkw = _check("flow", fl, fcls)
    if fcls is flows.StressField:
        for k in ("mu", "P"):
            if not isinstance(fkw.get(k), (int, float)):
                raise CaseError(f"[flow]: kind = 'uniform' needs numbers mu and P, got "
                                f"{k} = {fkw.get(k)!r}")
    flow = _make("flow", fcls, fkw)

    bcs = _bcs(data)

    options = _make("solver", SolverOptions, _check("solver", data.get("solver", {}), SolverOptions))
    out = dict(OUTPUT_KEYS)
    for k, v in data.get("output", {}).items():
        if k not in OUTPUT_KEYS or not isinstance(v, bool):
            raise CaseError(f"[output]: {k} = {v!r}; allowed: vtx, figure (true/false)")
        out[k] = v
    return Case(kind, mesh_args, model, flow, tuple(bcs), options, float(wall_velocity), out)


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

    def domain(self, coarsen: float = 1.0):
        """The mesh, or one ``coarsen`` times coarser (cells a side divided for a
        rectangle, element sizes multiplied for a gmsh .geo script)."""
        args = dict(self.mesh_args)
        if coarsen != 1.0 and self.mesh_kind == "rectangle":
            for k in ("nx", "ny"):
                args[k] = max(2, int(round(args[k] / coarsen)))
        elif coarsen != 1.0:
            args["size_factor"] = coarsen * args.get("size_factor", 1.0)
        return _mesh_builders()[self.mesh_kind](**args)

    def problems(self) -> list:
        """The problems of the mesh sequence, coarse to fine (just the case's problem
        without ``mesh_sequence``)."""
        return [self.problem(self.domain(f)) for f in self.mesh_sequence] + [self.problem()]

    def problem(self, domain=None):
        from nonlocal_fem.coupled import AntiPlaneProblem
        try:
            return AntiPlaneProblem(domain or self.domain(), self.model, bcs=self.bcs, **self.flow)
        except (ValueError, TypeError) as exc:
            raise CaseError(f"[flow] anti-plane: {exc}") from exc

    def parameters(self) -> dict:
        return {"mesh": {"kind": self.mesh_kind, **self.mesh_args}, "model": self.model,
                "flow": {"kind": "anti-plane", **self.flow}, "bcs": list(self.bcs),
                "solver": self.options, "mesh_sequence": list(self.mesh_sequence)}


def _names(table: str, key: str, value) -> tuple:
    if not (isinstance(value, list) and all(isinstance(v, (str, int)) for v in value)):
        raise CaseError(f"[{table}]: {key} = {value!r} must be a list of boundary names")
    return tuple(value)


def _number(table: str, key: str, value) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise CaseError(f"[{table}]: {key} = {value!r} must be a number")
    return float(value)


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
        raise CaseError(f"[flow]: wall_velocity = {moving!r} must be a table {{name = m/s}}")
    for name, value in moving.items():
        walls[name] = _number("flow", f"wall_velocity.{name}", value)
    p = fl.get("pressure", 1000.0)
    try:
        if isinstance(p, dict):
            p = dict(p)
            pkind = _kind("flow.pressure", p, ("uniform", "hydrostatic"))
            pcls = coupled.UniformPressure if pkind == "uniform" else coupled.HydrostaticPressure
            pressure = pcls(**_check("flow.pressure", p, pcls))
        else:
            pressure = coupled.UniformPressure(_number("flow", "pressure", p))
        flow = {"body_force": _number("flow", "body_force", fl.get("body_force", 0.0)),
                "pressure": pressure,
                "walls": tuple(coupled.Wall(n, v) for n, v in walls.items()),
                "free_surfaces": _names("flow", "free_surfaces", fl.get("free_surfaces", [])),
                "local": fl.get("local", False)}
    except (ValueError, TypeError) as exc:
        raise CaseError(f"[flow]: {exc}") from exc
    if not isinstance(flow["local"], bool):
        raise CaseError(f"[flow]: local = {flow['local']!r} must be true or false")
    bcs = _bcs(data)
    solver = dict(data.get("solver", {}))
    sequence = _mesh_sequence(solver.pop("mesh_sequence", []), mesh_kind, mesh_args, flow)
    options = _make("solver", coupled.CoupledOptions,
                    _check("solver", solver, coupled.CoupledOptions))
    out = dict(OUTPUT_KEYS)
    for k, v in data.get("output", {}).items():
        if k not in OUTPUT_KEYS or not isinstance(v, bool):
            raise CaseError(f"[output]: {k} = {v!r}; allowed: vtx, figure (true/false)")
        out[k] = v
    # the walls, free surfaces and bcs name boundaries: checked against the mesh when the
    # problem is built (CoupledCase.problem), before any solve
    return CoupledCase(mesh_kind, mesh_args, model, flow, tuple(bcs), options, out,
                       mesh_sequence=sequence)


def _mesh_sequence(value, mesh_kind: str, mesh_args: dict, flow: dict) -> tuple:
    """[solver] mesh_sequence: coarsening factors > 1, decreasing, on a mesh that can
    be coarsened (a rectangle, or a gmsh .geo script), for the non-local problem."""
    ok = isinstance(value, list) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and v > 1 for v in value) \
        and all(a > b for a, b in zip(value, value[1:]))
    if not ok:
        raise CaseError(f"[solver]: mesh_sequence = {value!r} must be a list of decreasing "
                        "coarsening factors > 1 (e.g. [4, 2])")
    if value and not (mesh_kind == "rectangle" or (
            mesh_kind == "gmsh" and str(mesh_args.get("path", "")).endswith(".geo"))):
        raise CaseError(f"[solver]: mesh_sequence needs a mesh that can be made coarser: "
                        f"[mesh] kind = 'rectangle' or a gmsh .geo script, got {mesh_kind!r}"
                        + (f" ({mesh_args['path']})" if "path" in mesh_args else ""))
    if value and flow["local"]:
        raise CaseError("[solver]: mesh_sequence is for the non-local problem (local = false)")
    return tuple(float(v) for v in value)


def load_case(path) -> Case:
    """Read and validate a TOML case file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise CaseError(f"case file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"case file {str(path)!r} is not valid TOML: {exc}") from exc
    case = parse_case(data, path.parent)
    return dataclasses.replace(case, source=str(path.resolve()))
