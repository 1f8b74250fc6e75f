"""What a coupled solve gives: the solution's fields and the quantities derived from them
(flow rate, wall forces, local shear rate, cluster size), the checks of the converged
field, the solve's summary, and the section cut, figure and VTX output.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nonlocal_fem._dolfinx import MPI, PETSc, dolfinx, ufl
from nonlocal_fem.parallel import global_extrema
from nonlocal_fem.coupled.forms import gradient_floor, velocity_shear_rate, \
    regularised_inertial_number, regularised_stress_ratio
from nonlocal_fem.coupled.problem import AntiPlaneProblem, Discrete, integral
from nonlocal_fem.fem.newton import check_not_jammed, check_shear_rate, rejected
from nonlocal_fem.model.rheology import JopLaw

__all__ = ["AntiPlaneSolution", "vertex_average", "write_vtx", "section_cut", "finish"]


@dataclass
class AntiPlaneSolution:
    """Fields of a converged coupled solve (DOLFINx Functions on one Lagrange space).

    Attributes:
        velocity: w [m/s] along z.
        shear_rate: gdot [1/s].
        stress_ratio: mu = |tau|/P [-].
        local_shear_rate: gdot_b = I_e(mu)/t0 [1/s] (regularised local law).
        inertial_number: I = gdot t0 [-].
        cluster_size: ell [m] (capped at 1e30 where infinite).
        pressure: P [Pa].
        info: Newton attempts (residual histories), timings, DOFs.
    """

    problem: AntiPlaneProblem
    velocity: object
    shear_rate: object
    stress_ratio: object
    local_shear_rate: object
    inertial_number: object
    cluster_size: object
    pressure: object
    info: dict = field(default_factory=dict)
    _mixed: object = None

    def fields(self) -> dict:
        return {"velocity": self.velocity, "shear_rate": self.shear_rate,
                "stress_ratio": self.stress_ratio, "local_shear_rate": self.local_shear_rate,
                "inertial_number": self.inertial_number, "cluster_size": self.cluster_size,
                "pressure": self.pressure}

    def flow_rate(self) -> float:
        """Volume flow rate ``Q = Int w dA`` [m^3/s] through the section."""
        return integral(self.velocity * ufl.dx, self.velocity)

    def area(self) -> float:
        return integral(1.0 * ufl.dx(domain=self.velocity.function_space.mesh), self.velocity)

    def wall_forces(self) -> dict[str, dict[str, float]]:
        """Per wall: the force per unit length along z that the flow exerts on it [N/m]
        and the mean wall shear stress [Pa] (force over wall length).

        Computed as the reaction of the discrete momentum balance (test function 1 on
        the wall's velocity DOFs, shared DOFs split between walls), so the forces on all
        walls add up to ``Int f dA`` to round-off.
        """
        return self.info["wall_forces"]

    def cut(self, p0, p1, n: int = 200) -> dict[str, np.ndarray]:
        """Fields sampled on the segment p0 -> p1 (points [m]); ``s`` is the distance."""
        from nonlocal_fem.fem.post import sample
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        t = np.linspace(0.0, 1.0, n)
        pts = np.zeros((n, 3))
        pts[:, :2] = p0[None, :2] + t[:, None] * (p1 - p0)[None, :2]
        out = {"s": t * np.linalg.norm(p1 - p0), "x": pts[:, 0], "y": pts[:, 1]}
        for k, f in self.fields().items():
            out[k] = sample(f, pts)
        return out


def vertex_average(expr, V) -> np.ndarray:
    """At each node of the P1 space V, the area-weighted mean of the cells' values of
    ``expr`` there (for fields that jump between cells, as grad w): a lumped projection
    with vertex quadrature; positive for a positive expr, exact for what the cells agree
    on, also on the boundary. Local array of V, ghosts included."""
    dv = ufl.dx(domain=V.mesh, metadata={"quadrature_rule": "vertex", "quadrature_degree": 1})
    te = ufl.TestFunction(V)
    num, den = (dolfinx.fem.assemble_vector(dolfinx.fem.form(e * te * dv)) for e in (expr, 1.0))
    for vec in (num, den):
        vec.scatter_reverse(dolfinx.la.InsertMode.add)
        vec.scatter_forward()
    return num.array / den.array


def finish(d: Discrete, attempts: list, t_start: float) -> AntiPlaneSolution:
    """The solution of a converged solve: the field checked (no negative or jammed root,
    mu below the Jop law's mu_2), its derived fields, wall forces and summary
    (``info``). Raises ConvergenceError for a rejected root."""
    wh, gh, mh = (d.u.sub(i).collapse() for i in range(3))
    wh.name, gh.name, mh.name = "velocity", "shear_rate", "stress_ratio"
    extrema = _checked_extrema(d, gh, mh, attempts)
    gb, I_f, ell = _derived_fields(d, gh, mh)
    W, comm = d.W, d.V.mesh.comm
    ndofs = W.dofmap.index_map.size_global * W.dofmap.index_map_bs
    options = d.options
    info = {"converged": True,
            "newton_iterations": sum(a["iterations"] for a in attempts),
            "attempts": attempts, "ndofs": int(ndofs), "ranks": comm.size,
            "linear_solver": options.linear_solver, "I_reg": options.I_reg,
            "solve_seconds": time.perf_counter() - t_start, "shear_rate_scale": d.g_ref,
            **extrema, "wall_forces": _wall_forces(d, wh, gh, mh)}
    sol = AntiPlaneSolution(d.problem, wh, gh, mh, gb, I_f, ell, d.P_f, info, _mixed=d.u)
    info["flow_rate"] = sol.flow_rate()
    info["area"] = sol.area()
    return sol


def _checked_extrema(d: Discrete, gh, mh, attempts: list) -> dict[str, float]:
    """Min and max of the shear rate and the stress ratio over all ranks; ConvergenceError
    for a negative or jammed shear rate and, with the Jop law, mu >= mu_2."""
    comm = d.V.mesh.comm
    (gmin, gmax), (mmin, mmax) = global_extrema(gh.x.array, mh.x.array, comm=comm)
    # checked, not clipped: the fields stay those Newton converged to
    check_shear_rate(gh.x.array, scale=d.g_ref, tol=d.options.negative_tol, attempts=attempts,
                     comm=comm)
    check_not_jammed(gmax, d.g_ref, attempts)
    law = d.problem.model.law
    if isinstance(law, JopLaw) and mmax >= law.mu_2:
        raise rejected(f"the stress ratio reaches {mmax:.4g} >= mu_2 = {law.mu_2}: "
                       "no steady flow with the Jop law", attempts)
    return {"shear_rate_min": gmin, "shear_rate_max": gmax,
            "stress_ratio_min": mmin, "stress_ratio_max": mmax}


def _derived_fields(d: Discrete, gh, mh) -> tuple:
    """gdot_b = I_e(mu)/t0 [1/s], I = gdot t0 [-] and ell [m] (0 for a local solve,
    capped at 1e30) as Functions on V."""
    V, law, I_reg = d.V, d.problem.model.law, d.options.I_reg

    def derived(expr, name):
        fn = dolfinx.fem.Function(V, name=name)
        fn.interpolate(dolfinx.fem.Expression(expr, V.element.interpolation_points))
        return fn

    gb = derived(regularised_inertial_number(law, mh, I_reg) / d.t0, "local_shear_rate")
    I_f = derived(gh * d.t0, "inertial_number")
    ell = dolfinx.fem.Function(V, name="cluster_size")
    if d.problem.local:
        ell.x.array[:] = 0.0
    else:
        inv = derived(d.inv_ell2(gh), "inv_ell2").x.array
        with np.errstate(divide="ignore"):
            ell.x.array[:] = np.minimum(1.0 / np.sqrt(np.maximum(inv, 0.0)), 1e30)
    return gb, I_f, ell


def _wall_forces(d: Discrete, wh, gh, mh) -> dict[str, dict[str, float]]:
    """Per wall, the reaction ``Int f v_i - tau . grad v_i`` [N/m] with v_i = 1 on the
    wall's velocity DOFs (DOFs shared by n walls count 1/n to each), its length [m] and
    the mean wall shear stress [Pa]."""
    problem, options, law = d.problem, d.options, d.problem.model.law
    dom, comm = problem.domain, d.V.mesh.comm
    Vw = wh.function_space
    fdim = dom.tdim - 1
    indicators = []
    for wl in problem.walls:  # 1 on the wall's dofs, made consistent across ranks
        ind = dolfinx.fem.Function(Vw)
        ind.x.array[dolfinx.fem.locate_dofs_topological(Vw, fdim, dom.facets(wl.where))] = 1.0
        ind.x.petsc_vec.ghostUpdate(addv=PETSc.InsertMode.MAX_VALUES, mode=PETSc.ScatterMode.REVERSE)
        ind.x.scatter_forward()
        indicators.append(ind.x.array.copy())
    count = np.maximum(np.sum(indicators, axis=0), 1.0)
    vi = dolfinx.fem.Function(Vw)
    if problem.local:  # the flux of the one-field problem that was solved
        gn = velocity_shear_rate(wh, law, d.t0, options.I_reg)
        tau = d.P * regularised_stress_ratio(law, gn * d.t0, options.I_reg) * ufl.grad(wh) / gn
    else:
        floor = gradient_floor(law, options.I_reg) / d.t0
        tau = d.P * mh * ufl.grad(wh) / ufl.sqrt(gh * gh + floor**2)
    form = dolfinx.fem.form((d.f * vi - ufl.inner(tau, ufl.grad(vi))) * d.dx) if indicators \
        else None
    forces = {}
    for wl, ind in zip(problem.walls, indicators):
        vi.x.array[:] = ind / count
        force = comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)
        length = integral(1.0 * ufl.ds(domain=dom.mesh, subdomain_data=dom.facet_tags,
                                       subdomain_id=dom.tag(wl.where)), wh)
        forces[str(wl.where)] = {"force_per_length": float(force), "length": float(length),
                                 "mean_shear_stress": float(force / length)}
    return forces


def write_vtx(solution: AntiPlaneSolution, path) -> Path:
    """All fields, interpolated onto the velocity space, in one VTX folder (ParaView)."""
    from nonlocal_fem.io import write_vtx as _write
    Vw = solution.velocity.function_space
    out = []
    for name, fn in solution.fields().items():
        g = dolfinx.fem.Function(Vw, name=name)
        g.interpolate(fn)
        out.append(g)
    return _write(path, out)


def section_cut(solution: AntiPlaneSolution, n: int = 200) -> dict[str, np.ndarray]:
    """A vertical cut through the middle of the section's bounding box (y from bottom to
    top at the mid x), the cut a 1D profile would be compared with."""
    x = solution.velocity.function_space.mesh.geometry.x
    comm = solution.velocity.function_space.mesh.comm
    (x_lo, x_hi), (y_lo, y_hi) = global_extrema(x[:, 0], x[:, 1], comm=comm)
    lo, hi = np.array([x_lo, y_lo]), np.array([x_hi, y_hi])
    xm = 0.5 * (lo[0] + hi[0])
    eps = 1e-9 * (hi[1] - lo[1])
    c = solution.cut((xm, lo[1] + eps), (xm, hi[1] - eps), n)
    keep = np.isfinite(c["velocity"]) & (c["velocity"] > -np.inf)
    return {k: v[keep] for k, v in c.items()}


