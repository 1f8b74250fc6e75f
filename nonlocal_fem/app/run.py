"""Run a parsed case: solve it and write its results, all-or-nothing.

:func:`run_case` is the one entry point for both kinds of case (``app.case.Case``:
the decoupled solver of eq. 4; ``app.case.CoupledCase``: the coupled anti-plane
solver); :func:`summary` writes the ``summary.json`` of both.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["run_case", "say", "summary"]

DECOUPLED_UNITS = {"lengths": "m", "shear_rate": "1/s", "pressure": "Pa",
                   "density": "kg/m^3", "velocity": "m/s"}
ANTI_PLANE_UNITS = {"lengths": "m", "velocity": "m/s", "flow_rate": "m^3/s",
                    "shear_rate": "1/s", "pressure": "Pa", "body_force": "N/m^3",
                    "force_per_length": "N/m", "mean_shear_stress": "Pa"}


def say(message: str) -> None:
    """Print a progress or result line, on rank 0 only under MPI."""
    from nonlocal_fem.parallel import on_rank0
    if on_rank0():
        print(message, flush=True)


def run_case(case, out: Path, progress=say) -> dict:
    """Solve a parsed case and write its results into ``out``; returns the summary.

    ``out`` is written all-or-nothing (:class:`nonlocal_fem.io.ResultDir`: checked before
    the mesh is built, the previous result kept until the new one is complete).
    ``progress`` (default: print on rank 0) receives the progress lines.

    A decoupled case writes summary.json, profile.csv and profile.png (1-d) or
    shear_rate.png (2-d), and fields.bp (VTX) when asked; an anti-plane case
    summary.json, fields.bp, velocity.png and shear_rate.png (maps), profile.csv and
    profile.png (the vertical cut through the middle of the section).
    """
    if getattr(case, "kind", None) == "anti-plane":
        return _run_anti_plane(case, out, progress)
    return _run_decoupled(case, out, progress)


def summary(stage: Path, case, info: dict, units: dict, files: list, rank0: bool, *,
            head: dict | None = None, tail: dict | None = None) -> dict:
    """The summary of a solved case, written as ``stage/summary.json`` on rank 0.

    ``head`` goes before the Newton iteration count, ``tail`` after it; ``info`` (the
    solve's diagnostics) is stored as ``info``.
    """
    from nonlocal_fem.io import SCHEMA_VERSION, versions, write_json
    out = {"schema_version": SCHEMA_VERSION, "case": case.source, "converged": True,
           **(head or {}), "newton_iterations": info["newton_iterations"], **(tail or {}),
           "info": info, "units": units,
           "parameters": case.parameters(), "versions": versions(), "files": files}
    if rank0:
        write_json(stage / "summary.json", out)
    return out


def _run_decoupled(case, out: Path, progress) -> dict:
    from nonlocal_fem.fem.solve import solve
    from nonlocal_fem.io import SCHEMA_VERSION, ResultDir, write_csv, write_vtx
    from nonlocal_fem.plot import map_figure, profile_figure

    with ResultDir(out) as res:
        stage = res.path
        progress(f"building the mesh ({case.mesh_kind})")
        problem = case.problem()
        progress(f"solving ({'non-linear' if case.model.closure.nonlinear else 'linear'} closure)")
        sol = solve(problem, case.options)
        info = sol.info
        progress(f"converged in {info['newton_iterations']} Newton iterations, "
                 f"{info['ndofs']} DOFs, {info['solve_seconds']:.3f} s")
        rank0 = problem.domain.mesh.comm.rank == 0
        files = []
        if problem.domain.gdim == 1:
            prof = sol.profile()
            if rank0:
                write_csv(stage / "profile.csv", prof,
                          {"case": case.source, "schema": SCHEMA_VERSION})
                if case.output["figure"]:
                    profile_figure(prof, stage / "profile.png", Path(case.source).stem,
                                   d=case.model.grain.d)
            files += ["profile.csv"] + (["profile.png"] if case.output["figure"] else [])
        elif case.output["figure"]:
            map_figure(sol.gdot, stage / "shear_rate.png", Path(case.source).stem)
            files.append("shear_rate.png")
        if case.output["vtx"]:
            write_vtx(stage / "fields.bp", list(sol.fields().values()))
            files.append("fields.bp")
        out_summary = summary(stage, case, info, DECOUPLED_UNITS, files, rank0)
    return out_summary


def _run_anti_plane(case, out: Path, progress) -> dict:
    from nonlocal_fem.coupled import cut_figure, section_cut, solve, solve_sequence, \
        write_vtx
    from nonlocal_fem.io import SCHEMA_VERSION, ResultDir, write_csv
    from nonlocal_fem.plot import map_figure

    with ResultDir(out) as res:
        stage = res.path
        sequence = f", and {len(case.mesh_sequence)} coarser" if case.mesh_sequence else ""
        progress(f"building the mesh ({case.mesh_kind}{sequence})")
        problems = case.problems()
        problem = problems[-1]
        progress("solving the coupled anti-plane flow (momentum + "
                 f"{'local law' if problem.local else 'eq. 4'})")
        sol = solve_sequence(problems, case.options, progress) if case.mesh_sequence else \
            solve(problem, case.options)
        info = sol.info
        progress(f"converged in {info['newton_iterations']} Newton iterations, "
                 f"{info['ndofs']} DOFs, {info['solve_seconds']:.3f} s; "
                 f"flow rate {info['flow_rate']:.4g} m^3/s")
        rank0 = problem.domain.mesh.comm.rank == 0
        stem = Path(case.source).stem if case.source else "anti-plane"
        files = []
        cut = section_cut(sol)
        if rank0:
            write_csv(stage / "profile.csv",
                      {k: cut[k] for k in ("y", "x", "velocity", "shear_rate", "local_shear_rate",
                                           "stress_ratio", "inertial_number", "cluster_size")},
                      {"case": case.source, "schema": SCHEMA_VERSION, "cut": "x = mid-section"})
        files.append("profile.csv")
        if case.output["figure"]:
            map_figure(sol.velocity, stage / "velocity.png", f"{stem}: velocity",
                       "velocity w [m/s]")
            map_figure(sol.shear_rate, stage / "shear_rate.png", f"{stem}: shear rate")
            if rank0:
                cut_figure({stem: cut}, stage / "profile.png", f"{stem}: cut at mid-section",
                           d=case.model.grain.d)
            files += ["velocity.png", "shear_rate.png", "profile.png"]
        if case.output["vtx"]:
            write_vtx(sol, stage / "fields.bp")
            files.append("fields.bp")
        out_summary = summary(stage, case, info, ANTI_PLANE_UNITS, files, rank0,
                              head={"kind": "anti-plane"},
                              tail={"flow_rate": info["flow_rate"],
                                    "wall_forces": info["wall_forces"]})
    return out_summary
