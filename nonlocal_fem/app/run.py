"""Run a parsed case: solve it and write its results, all-or-nothing.

:func:`run_case` is the one entry point for both kinds of case (``app.case.Case``:
the decoupled solver of eq. 4; ``app.case.CoupledCase``: the coupled anti-plane
solver); :func:`summary` writes the ``summary.json`` of both.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from nonlocal_fem.app.case import Case, CoupledCase

__all__ = ["run_case", "say", "summary"]

DECOUPLED_UNITS = {"lengths": "m", "shear_rate": "1/s", "pressure": "Pa",
                   "density": "kg/m^3", "velocity": "m/s"}
ANTI_PLANE_UNITS = {"lengths": "m", "velocity": "m/s", "flow_rate": "m^3/s",
                    "shear_rate": "1/s", "pressure": "Pa", "body_force": "N/m^3",
                    "force_per_length": "N/m", "mean_shear_stress": "Pa"}
PROFILE_COLUMNS = ("y", "x", "velocity", "shear_rate", "local_shear_rate", "stress_ratio",
                   "inertial_number", "cluster_size")
"""The columns of an anti-plane case's profile.csv (the cut through the mid-section)."""


def say(message: str) -> None:
    """Print a progress or result line, on rank 0 only under MPI."""
    from nonlocal_fem.parallel import on_rank0
    if on_rank0():
        print(message, flush=True)


def _quiet(message: str) -> None:
    """A progress callback that prints nothing."""


def run_case(case: Case | CoupledCase, out: str | Path, *,
             progress: Callable[[str], None] | None = say) -> dict:
    """Solve a parsed case and write its results into ``out``; returns the summary.

    ``out`` is written all-or-nothing (:class:`nonlocal_fem.io.ResultDir`: checked before
    the mesh is built, the previous result kept until the new one is complete).
    ``progress`` (default: print on rank 0; None: silent) receives the progress lines,
    the solver's among them (one per continuation stage and Newton iteration).

    A decoupled case writes summary.json, profile.csv and profile.png (1-d) or
    shear_rate.png (2-d); an anti-plane case summary.json, velocity.png and
    shear_rate.png (maps), profile.csv and profile.png (the vertical cut through the
    middle of the section); both fields.bp (VTX) and fields.npz when asked (``[output]``).

    On Ctrl-C (the solver's :class:`~nonlocal_fem.errors.Interrupted`) the last converged
    state, when there is one, is written as the result, with ``"interrupted": true`` in
    summary.json, and the interrupt is raised again with ``written`` set to ``out`` (None
    when nothing had converged: the previous result is left as it was).
    """
    from nonlocal_fem.io import ResultDir
    progress = progress or _quiet
    anti_plane = getattr(case, "kind", None) == "anti-plane"
    interrupt = None
    with ResultDir(out) as res:
        try:
            sol = (_solve_anti_plane if anti_plane else _solve_decoupled)(case, progress)
        except KeyboardInterrupt as exc:
            state = getattr(exc, "state", None)
            exc.written = None
            if state is None:
                raise
            sol, interrupt = state, exc
        write = _write_anti_plane if anti_plane else _write_decoupled
        out_summary = write(case, sol, res.path, interrupt is not None)
    if interrupt is not None:
        interrupt.written = Path(out)
        raise interrupt
    return out_summary


def summary(stage: Path, case, info: dict, units: dict, files: list, rank0: bool, *,
            head: dict | None = None, tail: dict | None = None,
            interrupted: bool = False) -> dict:
    """The summary of a solved case, written as ``stage/summary.json`` on rank 0.

    ``head`` goes before the Newton iteration count, ``tail`` after it; ``info`` (the
    solve's diagnostics) is stored as ``info``. ``interrupted``: the fields are the last
    converged state of an interrupted solve (``converged`` is then false).
    """
    from nonlocal_fem.io import SCHEMA_VERSION, versions, write_json
    state = {"interrupted": True, "stage": info.get("stage")} if interrupted else {}
    out = {"schema_version": SCHEMA_VERSION, "case": case.source, "converged": not interrupted,
           **state, **(head or {}), "newton_iterations": info.get("newton_iterations"),
           **(tail or {}), "info": info, "units": units,
           "parameters": case.parameters(), "versions": versions(), "files": files}
    if rank0:
        write_json(stage / "summary.json", out)
    return out


def _solve_decoupled(case, progress):
    from nonlocal_fem.fem.solve import solve
    progress(f"building the mesh ({case.mesh_kind})")
    problem = case.problem()
    progress(f"solving ({'non-linear' if case.model.closure.nonlinear else 'linear'} closure)")
    sol = solve(problem, case.options, progress=progress)
    info = sol.info
    progress(f"converged in {info['newton_iterations']} Newton iterations, "
             f"{info['ndofs']} DOFs, {info['solve_seconds']:.3f} s")
    return sol


def _solve_anti_plane(case, progress):
    from nonlocal_fem.coupled import solve, solve_sequence
    sequence = f", and {len(case.mesh_sequence)} coarser" if case.mesh_sequence else ""
    progress(f"building the mesh ({case.mesh_kind}{sequence})")
    problems = case.problems()
    progress("solving the coupled anti-plane flow (momentum + "
             f"{'local law' if problems[-1].local else 'eq. 4'})")
    sol = solve_sequence(problems, case.options, progress) if case.mesh_sequence else \
        solve(problems[-1], case.options, progress=progress)
    info = sol.info
    progress(f"converged in {info['newton_iterations']} Newton iterations, "
             f"{info['ndofs']} DOFs, {info['solve_seconds']:.3f} s; "
             f"flow rate {info['flow_rate']:.4g} m^3/s")
    return sol


def _write_fields(case, stage: Path, functions, write_vtx) -> list[str]:
    """fields.bp and fields.npz as ``[output]`` asks; the names written."""
    from nonlocal_fem.io import write_fields
    files = []
    if case.output["vtx"]:
        write_vtx(stage / "fields.bp")
        files.append("fields.bp")
    if case.output["npz"]:
        write_fields(stage / "fields.npz", functions)
        files.append("fields.npz")
    return files


def _write_decoupled(case, sol, stage: Path, interrupted: bool) -> dict:
    from nonlocal_fem.io import SCHEMA_VERSION, write_csv, write_vtx
    from nonlocal_fem.plot import map_figure, profile_figure

    rank0 = sol.gdot.function_space.mesh.comm.rank == 0
    title = Path(case.source).stem + (" (interrupted)" if interrupted else "")
    files = []
    if sol.problem.domain.gdim == 1:
        prof = sol.profile()
        if rank0:
            write_csv(stage / "profile.csv", prof, {"case": case.source, "schema": SCHEMA_VERSION})
            if case.output["figure"]:
                profile_figure(prof, stage / "profile.png", title, d=case.model.grain.d,
                               radial=sol.problem.flow.radial)
        files += ["profile.csv"] + (["profile.png"] if case.output["figure"] else [])
    elif case.output["figure"]:
        map_figure(sol.gdot, stage / "shear_rate.png", title, d=case.model.grain.d)
        files.append("shear_rate.png")
    fields = sol.fields()
    files += _write_fields(case, stage, fields, lambda p: write_vtx(p, list(fields.values())))
    return summary(stage, case, sol.info, DECOUPLED_UNITS, files, rank0, interrupted=interrupted)


def _write_anti_plane(case, sol, stage: Path, interrupted: bool) -> dict:
    from nonlocal_fem.coupled import section_cut, write_vtx
    from nonlocal_fem.io import SCHEMA_VERSION, write_csv
    from nonlocal_fem.plot import cut_figure, map_figure

    info = sol.info
    rank0 = sol.velocity.function_space.mesh.comm.rank == 0
    stem = (Path(case.source).stem if case.source else "anti-plane") + (
        " (interrupted)" if interrupted else "")
    d = case.model.grain.d
    cut = section_cut(sol)
    if rank0:
        write_csv(stage / "profile.csv", {k: cut[k] for k in PROFILE_COLUMNS},
                  {"case": case.source, "schema": SCHEMA_VERSION, "cut": "x = mid-section"})
    files = ["profile.csv"]
    if case.output["figure"]:
        map_figure(sol.velocity, stage / "velocity.png", f"{stem}: velocity",
                   "velocity $w$ [m/s]", d=d)
        map_figure(sol.shear_rate, stage / "shear_rate.png", f"{stem}: shear rate", d=d)
        if rank0:
            cut_figure({stem: cut}, stage / "profile.png", f"{stem}: cut at mid-section", d=d)
        files += ["velocity.png", "shear_rate.png", "profile.png"]
    files += _write_fields(case, stage, sol.fields(), lambda p: write_vtx(sol, p))
    return summary(stage, case, info, ANTI_PLANE_UNITS, files, rank0,
                   head={"kind": "anti-plane"}, interrupted=interrupted,
                   tail={"flow_rate": info.get("flow_rate"),
                         "wall_forces": info.get("wall_forces")})
