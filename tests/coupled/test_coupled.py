"""The coupled anti-plane solver (momentum balance + eq. 4, ``nonlocal_fem.coupled.solver``):
the 1D Poiseuille limit, manufactured solutions, symmetry, the vanishing regularisation,
the local limit A -> 0, and bad input rejected before any solve.

Tolerances are set from measured values (quoted in each test) with a margin; each check
fails if the formulation loses its order, picks another root or breaks a symmetry.
"""

import numpy as np
import pytest

from nonlocal_fem._dolfinx import MPI, dolfinx, ufl
from nonlocal_fem.coupled import AntiPlaneProblem, CoupledOptions, HydrostaticPressure, Wall, \
    solve, solve_sequence, vertex_average
from nonlocal_fem.coupled.forms import gradient_floor, local_flow_potential, \
    regularised_inertial_number, regularised_stress_ratio
from nonlocal_fem.model.flows import Poiseuille
from nonlocal_fem.fem.forms import Flux, ShearRate
from nonlocal_fem.fem.mesh import Domain, _tag_sides, interval, rectangle
from nonlocal_fem.model.rheology import ClusterLength, Grain, JopLaw, LinearLaw, NonlocalModel
from nonlocal_fem.errors import ConvergenceError
from nonlocal_fem.fem.solve import Problem
from nonlocal_fem.fem.solve import solve as solve_decoupled

GRAIN = Grain(d=1e-3, rho=2500.0)
P = 1000.0
T0 = GRAIN.inertial_time(P)
LAW = LinearLaw()
CLUSTER = NonlocalModel(GRAIN, LAW, ClusterLength(A=0.55))
H = 40e-3
RHO_PHI_G = 2500.0 * 0.8 * 7.0  # body force [N/m^3]: mu_wall = 0.28, a plug of 95 % of H
POIS = Poiseuille(H=H, P=P, g=7.0, rho=2500.0, phi=0.8)


def _norm(expr, mesh, degree=8):
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": degree})
    return np.sqrt(mesh.comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(expr * dx)),
                                       op=MPI.SUM))


def channel(ny):
    """A channel H high, one quadrilateral column wide: no variation along x."""
    return rectangle(2 * H / ny, H, 1, ny, cell="quadrilateral")


@pytest.fixture(scope="module")
def poiseuille_1d():
    """The solver core's decoupled Poiseuille (stress known) on a fine interval, with the
    velocity integrated from the no-slip bottom wall."""
    walls = (ShearRate("bottom", 30.0), ShearRate("top", 30.0))
    return solve_decoupled(Problem(interval(H, 4000), CLUSTER, POIS, walls)).profile()


def test_wide_duct_reproduces_the_1d_poiseuille_solution(poiseuille_1d):
    """Channel with no-slip walls and the same wall shear rates (Dirichlet, 30 1/s) as the
    1D problem; the sides are stress free. BC mapping: the coupled no-slip condition at
    both walls is the 1D velocity's reference (v = 0 at the bottom wall; v = 0 at the
    top wall by symmetry), and the shear-rate data are the same in both. The stress is
    not given to the coupled solver; it finds mu = rho phi g |y - H/2|/P (exact in P1
    but for the flow rule's smoothing, which shifts mu by ~I_reg^2/2 = 5e-9: measured
    8e-9 / 1.7e-8 at 40 / 160 cells; 5e-12 without it) and converges to the 1D gdot and
    velocity at second order (measured rates 2.0-2.2, errors 2.7e-3 and 3.0e-3 at ny =
    160)."""
    ref = poiseuille_1d
    ns, eg, ew = (40, 80, 160), [], []
    for ny in ns:
        sol = solve(AntiPlaneProblem(channel(ny), CLUSTER, RHO_PHI_G, P,
                                     walls=(Wall("bottom"), Wall("top")),
                                     bcs=(ShearRate("bottom", 30.0), ShearRate("top", 30.0))))
        y = sol.shear_rate.function_space.tabulate_dof_coordinates()[:, 1]
        eg.append(np.abs(sol.shear_rate.x.array - np.interp(y, ref["y"], ref["shear_rate"])).max()
                  / ref["shear_rate"].max())
        mu_err = np.abs(sol.stress_ratio.x.array - np.interp(y, ref["y"], ref["stress_ratio"])).max()
        assert mu_err < 5 * CoupledOptions().I_reg**2, mu_err
        yw = sol.velocity.function_space.tabulate_dof_coordinates()[:, 1]
        ew.append(np.abs(sol.velocity.x.array - np.interp(yw, ref["y"], ref["velocity"])).max()
                  / ref["velocity"].max())
        # the wall reactions balance the body force exactly and split evenly
        forces = [v["force_per_length"] for v in sol.wall_forces().values()]
        assert forces == pytest.approx([RHO_PHI_G * H * 2 * H / ny / 2] * 2, rel=1e-9)
    for e in (eg, ew):
        rate = -np.polyfit(np.log(ns), np.log(e), 1)[0]
        assert 1.8 < rate < 2.5 and e[-1] < 5e-3, (rate, e)


def test_wide_duct_with_zero_flux_walls_matches_the_1d_solve():
    """Zero-flux walls in both problems (the paper's alternative BC): the coupled channel
    equals the decoupled 2D solve of the same mesh to the discretisation difference of
    the two formulations (measured 1.2e-3 on 80 cells)."""
    dom = channel(80)
    sol = solve(AntiPlaneProblem(dom, CLUSTER, RHO_PHI_G, P, walls=(Wall("bottom"), Wall("top")),
                                 bcs=(Flux("bottom"), Flux("top"))))
    ref = solve_decoupled(Problem(interval(H, 4000), CLUSTER, POIS,
                                  (Flux("bottom"), Flux("top")))).profile()
    y = sol.shear_rate.function_space.tabulate_dof_coordinates()[:, 1]
    gap = np.abs(sol.shear_rate.x.array - np.interp(y, ref["y"], ref["shear_rate"])).max()
    assert gap / ref["shear_rate"].max() < 5e-3, gap


# --- manufactured solution ------------------------------------------------------------

L = 20e-3
G0 = 0.03 / T0
I_MMS = 1e-3
MMS_MODEL = NonlocalModel(GRAIN, LAW, ClusterLength(A=1.0))


def w_exact(x, mod):
    """w = U (x + y + (beta/pi)(sin(pi x/L) + sin(pi y/L))): |grad w| is smooth, > 0 and
    has zero normal derivative on the square's sides (the zero-flux condition)."""
    U = G0 * L / np.sqrt(2)
    return U * ((x[0] + x[1]) / L + (0.5 / np.pi) * (mod.sin(np.pi * x[0] / L)
                                                     + mod.sin(np.pi * x[1] / L)))


def mms_errors(n, k):
    dom = rectangle(L, L, n, n)
    mesh = dom.mesh
    x = ufl.SpatialCoordinate(mesh)
    w = w_exact(x, ufl)
    d = gradient_floor(LAW, I_MMS) / T0
    g = ufl.sqrt(ufl.inner(ufl.grad(w), ufl.grad(w)) + d * d)  # (K) holds exactly
    inv = MMS_MODEL.closure.inv_ell2(g, T0, GRAIN)
    gb = g - MMS_MODEL.c / inv * ufl.div(ufl.grad(g))  # (N) holds exactly
    m = regularised_stress_ratio(LAW, gb * T0, I_MMS)
    tau = P * m * ufl.grad(w) / ufl.sqrt(g * g + d * d)
    F = dolfinx.fem.functionspace(mesh, ("Lagrange", k + 3))
    f = dolfinx.fem.Function(F)  # (M): f = -div(tau)
    f.interpolate(dolfinx.fem.Expression(-ufl.div(tau), F.element.interpolation_points))
    walls = [Wall(s, lambda xx: w_exact(xx, np)) for s in ("left", "right", "bottom", "top")]
    sol = solve(AntiPlaneProblem(dom, MMS_MODEL, f, P, walls=walls),
                CoupledOptions(degree=k, I_reg=I_MMS))
    ew, eg, em = sol.velocity - w, sol.shear_rate - g, sol.stress_ratio - m
    U = G0 * L
    q = 2 * k + 6
    return (L / n, _norm(ew**2, mesh, q) / U, _norm(ufl.inner(ufl.grad(ew), ufl.grad(ew)), mesh, q)
            * L / U, _norm(eg**2, mesh, q) / G0, _norm(em**2, mesh, q))


@pytest.mark.parametrize("k,ns", [(1, [8, 16, 32]), (2, [4, 8, 16])])
def test_manufactured_solution_rates(k, ns):
    """P_{k+1} x P_k x P_k: w in H1 and gdot in L2 at order k + 1 (measured 2.00/2.01 and
    2.95/2.91); mu in L2 at k + 1/2 (measured 1.55, 2.43): mu is tied to the Laplacian of
    gdot by eq. 4, whose discrete form loses half an order at the zero-flux boundary."""
    h, ewL2, ewH1, egL2, emL2 = np.array([mms_errors(n, k) for n in ns]).T
    rate = lambda e: np.polyfit(np.log(h), np.log(e), 1)[0]  # noqa: E731
    assert abs(rate(ewH1) - (k + 1)) < 0.15, ewH1
    assert abs(rate(egL2) - (k + 1)) < 0.15, egL2
    assert abs(rate(emL2) - (k + 0.5)) < 0.2, emL2
    assert rate(ewL2) > k + 1.7, ewL2
    assert egL2[-1] < 1e-4 and emL2[-1] < 1e-5


# --- symmetry, limits -----------------------------------------------------------------


def crossed_square(n, side=20e-3):
    """A square meshed with crossed diagonals: the mesh has the square's symmetries."""
    mesh = dolfinx.mesh.create_rectangle(MPI.COMM_WORLD, [[0.0, 0.0], [side, side]], [n, n],
                                         dolfinx.mesh.CellType.triangle,
                                         diagonal=dolfinx.mesh.DiagonalType.crossed)
    tol = 1e-12 * side
    return _tag_sides(mesh, {
        "left": (1, lambda x: np.isclose(x[0], 0.0, atol=tol)),
        "right": (2, lambda x: np.isclose(x[0], side, atol=tol)),
        "bottom": (3, lambda x: np.isclose(x[1], 0.0, atol=tol)),
        "top": (4, lambda x: np.isclose(x[1], side, atol=tol))})


def test_symmetric_section_gives_a_symmetric_field():
    """A square duct on a mesh with the square's symmetries (mirror in x, mirror in y,
    the diagonal): every field equals its mirror image to solver tolerance (measured
    < 1e-12 relative), so no orientation bias and no asymmetric root."""
    side = 20e-3
    dom = crossed_square(12, side)
    sol = solve(AntiPlaneProblem(dom, CLUSTER, 70000.0, P,
                                 walls=[Wall(s) for s in ("left", "right", "bottom", "top")],
                                 bcs=[ShearRate(s, 20.0) for s in ("left", "right", "bottom", "top")]))
    for name in ("velocity", "shear_rate", "stress_ratio"):
        fn = sol.fields()[name]
        x = fn.function_space.tabulate_dof_coordinates()
        key = {tuple(np.round(p[:2] / side, 9)): v for p, v in zip(x, fn.x.array)}
        scale = np.abs(fn.x.array).max()
        for mirror in (lambda p: (1 - p[0], p[1]), lambda p: (p[0], 1 - p[1]),
                       lambda p: (p[1], p[0])):
            gap = max(abs(v - key[tuple(np.round(mirror(k), 9))]) for k, v in key.items())
            assert gap < 1e-9 * scale, (name, gap / scale)


def test_regularisation_effect_vanishes():
    """Square duct, non-local: the distance to the solution at I_reg = 1e-5 (same mesh)
    falls with I_reg at a fitted rate of 1.74 (velocity), 1.71 (shear rate), 1.45
    (stress ratio) over I_reg = 1e-2 .. 3e-4 (theory: >= 1, the yield corner's first-order
    error where the stress crosses yield; 2 away from it), and is < 3e-4 at 3e-4."""
    dom = rectangle(20e-3, 20e-3, 16, 16)
    walls = [Wall(s) for s in ("left", "right", "bottom", "top")]
    prob = AntiPlaneProblem(dom, CLUSTER, 70000.0, P, walls=walls)
    ref = solve(prob, CoupledOptions(I_reg=1e-5))
    regs = [1e-2, 3e-3, 1e-3, 3e-4]
    errs = []
    for r in regs:
        s = solve(prob, CoupledOptions(I_reg=r))
        errs.append([_norm((a - b) ** 2, dom.mesh) / _norm(b**2, dom.mesh) for a, b in
                     ((s.velocity, ref.velocity), (s.shear_rate, ref.shear_rate),
                      (s.stress_ratio, ref.stress_ratio))])
    errs = np.array(errs)
    for i in range(3):
        rate = np.polyfit(np.log(regs), np.log(errs[:, i]), 1)[0]
        assert rate > 1.2 and errs[-1, i] < 3e-4, (i, rate, errs[:, i])


def test_small_cluster_size_tends_to_the_local_viscoplastic_solution():
    """A -> 0 (zero-flux walls, so no wall layers): the channel velocity tends to the
    local mu(I) Poiseuille solution in closed form (plug + Bagnold-like layers); max
    error 5.9 %, 2.5 %, 1.0 %, 0.42 % for A = 0.4 .. 0.05, fitted rate 1.27 (the creep
    that eq. 4 adds in the plug scales with ell ~ A)."""
    f = 2500.0 * 0.8 * 10.0  # mu_wall = 0.4
    dom = channel(160)
    y0 = LAW.mu0 * P / f  # half-width of the plug

    def local_exact(y):
        s = np.minimum(np.clip(H / 2 - np.abs(y - H / 2), 0, None), H / 2 - y0)
        k = f / (P * LAW.b * T0)
        return k * ((H / 2 - y0) * s - s**2 / 2)

    As, errs = [0.4, 0.2, 0.1, 0.05], []
    for A in As:
        sol = solve(AntiPlaneProblem(dom, NonlocalModel(GRAIN, LAW, ClusterLength(A)), f, P,
                                     walls=(Wall("bottom"), Wall("top")),
                                     bcs=(Flux("bottom"), Flux("top"))))
        y = sol.velocity.function_space.tabulate_dof_coordinates()[:, 1]
        ex = local_exact(y)
        errs.append(np.abs(sol.velocity.x.array - ex).max() / ex.max())
    assert np.all(np.diff(errs) < 0), errs
    rate = np.polyfit(np.log(As), np.log(errs), 1)[0]
    assert 1.0 < rate < 1.6 and errs[-1] < 6e-3, (rate, errs)


def test_local_mode_is_the_viscoplastic_solution():
    """``local=True`` solves the regularised mu(I) flow (mu eliminated: one convex problem
    in w). In the channel its stress ratio, derived from grad w, is the static one except
    within the gradient floor's reach of the zero-stress centre line (mu there is at most
    ~ mu0/100: measured 0.0027), and converges to it at second order elsewhere (measured
    1.4e-3, 3.5e-4, 8.7e-5 beyond 8 mm from the centre on 40, 80, 160 cells); its velocity
    tends to the closed form of the exact local law as I_reg falls (the regularised
    law's viscous creep in the plug)."""
    f = 2500.0 * 0.8 * 10.0
    y0 = LAW.mu0 * P / f
    errs, gaps = [], []
    for I_reg, ny in ((1e-2, 80), (1e-2, 160), (3e-3, 80)):
        sol = solve(AntiPlaneProblem(channel(ny), CLUSTER, f, P,
                                     walls=(Wall("bottom"), Wall("top")), local=True),
                    CoupledOptions(I_reg=I_reg))
        if ny == 80:
            yw = sol.velocity.function_space.tabulate_dof_coordinates()[:, 1]
            s = np.minimum(np.clip(H / 2 - np.abs(yw - H / 2), 0, None), H / 2 - y0)
            ex = f / (P * LAW.b * T0) * ((H / 2 - y0) * s - s**2 / 2)
            errs.append(np.abs(sol.velocity.x.array - ex).max() / ex.max())
        if I_reg == 1e-2:
            y = sol.stress_ratio.function_space.tabulate_dof_coordinates()[:, 1]
            gap = np.abs(sol.stress_ratio.x.array - f * np.abs(y - H / 2) / P)
            assert gap.max() < 0.011 * LAW.mu0
            gaps.append(gap[np.abs(y - H / 2) > 8e-3].max())
            assert np.all(sol.cluster_size.x.array == 0.0)  # no cluster size when local
    assert gaps[0] < 1e-3 and gaps[1] < gaps[0] / 3, gaps
    assert errs[1] < errs[0] / 5 and errs[1] < 0.025, errs


def test_local_mode_iterative_solver_gives_the_same_flow():
    """The local problem's Jacobian is symmetric positive definite: CG + GAMG
    (``linear_solver="iterative"``) reaches the MUMPS solution (to the Newton tolerance;
    measured 8e-16 relative, the same 75 iterations) in a duct with corner dead zones and
    a plug."""
    dom = rectangle(20e-3, 20e-3, 12, 12, diagonal="crossed")
    prob = AntiPlaneProblem(dom, CLUSTER, 70000.0, P, walls=[Wall(s) for s in
                                                             ("left", "right", "bottom", "top")],
                            local=True)
    a = solve(prob, CoupledOptions(I_reg=1e-3))
    b = solve(prob, CoupledOptions(I_reg=1e-3, linear_solver="iterative"))
    wa, wb = a.velocity.x.array, b.velocity.x.array
    assert np.abs(wa - wb).max() < 1e-7 * np.abs(wa).max()


def test_hydrostatic_pressure_and_free_surface():
    """An inclined layer (base wall, free top): the coupled solution has the incline's
    static stress (to the P1 interpolation of a ratio of linear functions, 6.5e-6) under P = weight (h - y) + P_s."""
    theta = np.radians(25.0)
    rpg = 2500.0 * 0.6 * 9.81
    h = 20e-3
    dom = rectangle(4e-3, h, 1, 40, cell="quadrilateral")
    sol = solve(AntiPlaneProblem(dom, CLUSTER, rpg * np.sin(theta),
                                 HydrostaticPressure(rpg * np.cos(theta), 5.0),
                                 walls=[Wall("bottom")], free_surfaces=["top"]))
    y = sol.stress_ratio.function_space.tabulate_dof_coordinates()[:, 1]
    Pn = rpg * np.cos(theta) * (h - y) + 5.0
    assert np.allclose(sol.pressure.x.array, Pn, rtol=1e-12)
    mu_static = rpg * np.sin(theta) * (h - y) / Pn  # = tan(theta) away from the lid
    deep = y < h / 2
    # mu = (linear)/(linear) is not in P1: measured 6.5e-6
    assert np.abs(sol.stress_ratio.x.array[deep] - mu_static[deep]).max() < 5e-5


def test_non_convergence_raises_with_history():
    with pytest.raises(ConvergenceError, match="residual history") as exc:
        solve(AntiPlaneProblem(channel(40), CLUSTER, RHO_PHI_G, P,
                               walls=(Wall("bottom"), Wall("top"))),
              CoupledOptions(max_it=1, continuation_steps=0))
    assert len(exc.value.history) == 2 and exc.value.reason <= 0


def test_coarse_mesh_negative_root_is_rejected():
    """16-20 cells cannot resolve the wall layer of a 30 1/s wall rate: Newton either
    converges to a field with negative shear rates (16 cells at I_reg = 3e-4: measured
    min -0.52 1/s) or does not converge at all (20 cells, default I_reg: the continuation
    steps stall); both are errors, never a returned field."""
    def channel_problem(ny):
        return AntiPlaneProblem(channel(ny), CLUSTER, RHO_PHI_G, P,
                                walls=(Wall("bottom"), Wall("top")),
                                bcs=(ShearRate("bottom", 30.0), ShearRate("top", 30.0)))

    with pytest.raises(ConvergenceError, match="negative shear rate"):
        solve(channel_problem(16), CoupledOptions(I_reg=3e-4))
    with pytest.raises(ConvergenceError):
        solve(channel_problem(20))


def test_regularised_law_limits():
    """I_e -> I_b as I_reg -> 0 (max gap I_reg at yield), I_e(0) = 0, monotone; and the
    closed-form inverse used by the manufactured solution inverts it."""
    mu = np.linspace(0.0, 0.8, 801)
    for I_reg in (1e-2, 1e-3, 1e-4):
        Ie = regularised_inertial_number(LAW, mu, I_reg, mod=np)
        gap = np.abs(Ie - LAW.inertial_number(mu)).max()
        assert I_reg * 0.9 < gap <= I_reg * 1.01 and Ie[0] == 0.0 and np.all(np.diff(Ie) > 0)
        I = Ie[1:]
        assert np.allclose(regularised_stress_ratio(LAW, I, I_reg, mod=np), mu[1:], atol=1e-10)


@pytest.mark.parametrize("law", [LAW, JopLaw()], ids=["linear", "jop"])
@pytest.mark.parametrize("I_reg", [1e-2, 1e-4])
def test_local_flow_potential_is_the_integral_of_the_inverse_law(law, I_reg):
    """The one-field local problem's energy: Phi(0) = 0 and dPhi/dI = mu_r(I) (central
    differences with h = 1e-4 I, for I >= 1e-4: below, the values of Phi cancel to
    round-off; the solver differentiates Phi symbolically), mu_r inverts I_e and stays
    below mu_2 for the Jop law, and Phi is convex (mu_r increasing)."""
    I = np.geomspace(1e-7, 0.5, 300)
    h = 1e-4 * I
    Phi = lambda x: local_flow_potential(law, x, I_reg, mod=np)  # noqa: E731
    mu_r = regularised_stress_ratio(law, I, I_reg, mod=np)
    assert abs(Phi(0.0)) < 1e-15
    fd = (Phi(I + h) - Phi(I - h)) / (2 * h)
    assert np.allclose(fd[I >= 1e-4], mu_r[I >= 1e-4], rtol=1e-6)
    assert np.all(np.diff(mu_r) > 0) and mu_r[0] > 0
    assert np.allclose(regularised_inertial_number(law, mu_r, I_reg, mod=np), I, rtol=1e-6)
    if isinstance(law, JopLaw):
        assert mu_r.max() < law.mu_2


# --- bad input ------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs,match", [
    ({"walls": ()}, "no wall holds the material"),
    ({"walls": (Wall("floor"),)}, r"boundary 'floor' does not exist on this mesh; known "
                                   r"boundaries: 1, 2, 3, 4, bottom, left, right, top"),
    ({"free_surfaces": ("top",), "bcs": (ShearRate("top", 3.0),)},
     "a free surface .'top'. cannot carry a Dirichlet shear rate"),
    ({"body_force": 0.0}, "nothing drives flow"),
    ({"free_surfaces": ("bottom",)}, "'bottom' cannot be both a wall and a free surface"),
    ({"pressure": -5.0}, r"UniformPressure.P must be a finite number > 0, got -5.0"),
    ({"pressure": HydrostaticPressure(1e4)}, "needs a free surface to measure depth"),
    ({"bcs": (Flux("bottom"), ShearRate("bottom", 2.0))}, "two shear-rate conditions"),
])
def test_bad_input_is_rejected_before_the_solve(kwargs, match):
    base = {"body_force": RHO_PHI_G, "pressure": P, "walls": (Wall("bottom"),)}
    with pytest.raises(ValueError, match=match):
        AntiPlaneProblem(rectangle(1e-2, 1e-2, 2, 2), CLUSTER, **(base | kwargs))


def test_anti_plane_needs_a_2d_mesh():
    with pytest.raises(ValueError, match="needs a 2D cross-section"):
        AntiPlaneProblem(interval(1e-2, 4), CLUSTER, 1.0, P, walls=(Wall("bottom"),))


def test_case_errors_name_the_problem(tmp_path):
    from nonlocal_fem.app.case import load_case
    from nonlocal_fem.errors import CaseError

    def case(flow: str) -> "object":
        p = tmp_path / "c.toml"
        p.write_text('[mesh]\nkind = "rectangle"\nLx = 0.01\nH = 0.01\nnx = 4\nny = 4\n'
                     f'[flow]\nkind = "anti-plane"\n{flow}\n')
        return load_case(p)

    with pytest.raises(CaseError, match="boundary 'wall' does not exist"):
        case('body_force = 1e4\nwalls = ["wall"]').problem()
    with pytest.raises(CaseError, match="no wall holds the material"):
        case('body_force = 1e4\nfree_surfaces = ["top"]').problem()
    with pytest.raises(CaseError, match="unknown key 'gravity'"):
        case('gravity = 9.81')
    with pytest.raises(CaseError, match=r"wall_velocity.left = 'fast' must be a number"):
        case('walls = ["bottom"]\nwall_velocity = {left = "fast"}')
    c = case('walls = ["bottom"]\nwall_velocity = {top = 0.1}\npressure = 500.0')
    prob = c.problem()
    assert [(w.where, w.velocity) for w in prob.walls] == [("bottom", 0.0), ("top", 0.1)]
    assert prob.pressure.P == 500.0


def test_case_mesh_sequence_on_a_gmsh_script(tmp_path):
    """[solver] mesh_sequence = [2] on the example duct's .geo script: the case is
    solved on gmsh's mesh of twice the element size first, and reaches the flow rate of
    the plain case (tolerance: the default rtol's 1e-5 near the corners, see
    test_initial_on_another_mesh_is_interpolated; the meshes' flow rates differ by
    percents). Bad sequences, and meshes that cannot be coarsened, are rejected when the
    case is read."""
    from pathlib import Path

    from nonlocal_fem.app.case import load_case
    from nonlocal_fem.errors import CaseError
    from nonlocal_fem.app.run import run_case
    geo = Path(__file__).parents[2] / "examples" / "meshes" / "duct.geo"
    sides = '["bottom", "right", "top", "left"]'

    def case(solver: str, mesh: str = f'kind = "gmsh"\npath = "{geo}"'):
        p = tmp_path / "c.toml"
        p.write_text(f'[mesh]\n{mesh}\n[flow]\nkind = "anti-plane"\nbody_force = 70000.0\n'
                     f'walls = {sides}\n[solver]\n{solver}\n')
        return load_case(p)

    plain = run_case(case(""), tmp_path / "plain", progress=lambda _: None)
    seq = run_case(case("mesh_sequence = [2]"), tmp_path / "seq", progress=lambda _: None)
    levels = seq["info"]["sequence"]
    assert len(levels) == 2 and levels[0]["ndofs"] < levels[1]["ndofs"] / 3
    assert levels[1]["ndofs"] == plain["info"]["ndofs"]
    assert seq["flow_rate"] == pytest.approx(plain["flow_rate"], rel=1e-6)
    assert seq["parameters"]["mesh_sequence"] == [2.0]
    for bad, match in (("mesh_sequence = [2, 4]", "decreasing"),
                       ("mesh_sequence = [1]", "> 1"), ("mesh_sequence = 2", "a list")):
        with pytest.raises(CaseError, match=match):
            case(bad)
    with pytest.raises(CaseError, match="can be made coarser"):
        case("mesh_sequence = [2]", 'kind = "xdmf"\npath = "mesh.xdmf"')


def test_moving_wall_without_body_force_is_plane_shear():
    """Wall velocity V on top, no body force, zero flux: uniform stress (plane shear) and
    the local rate everywhere; the velocity is linear (to 1e-9) and Q = V H W/2."""
    V, h = 0.05, 20e-3
    dom = rectangle(4e-3, h, 1, 20, cell="quadrilateral")
    sol = solve(AntiPlaneProblem(dom, CLUSTER, 0.0, P, walls=[Wall("bottom"), Wall("top", V)]))
    y = sol.velocity.function_space.tabulate_dof_coordinates()[:, 1]
    assert np.abs(sol.velocity.x.array - V * y / h).max() < 1e-9 * V
    assert sol.flow_rate() == pytest.approx(V * h * 4e-3 / 2, rel=1e-9)
    mu = LAW.mu(V / h * T0)
    # the flow rule's smoothing: gdot exceeds |grad w| by the fraction I_reg^2/(2 mu)
    # (coupled.forms; 1.7e-8 here); allowed: twice that
    assert np.allclose(sol.shear_rate.x.array, V / h, rtol=CoupledOptions().I_reg**2 / mu)
    # the regularised law at I_reg = 1e-4 shifts mu by b I_reg^2/(mu - mu0) ~ 3e-6 here
    assert np.allclose(sol.stress_ratio.x.array, mu, rtol=3e-5)


def _duct(n, diagonal="crossed"):
    """The square duct with no-slip walls and wall shear rates of several tests."""
    sides = ("left", "right", "bottom", "top")
    return AntiPlaneProblem(rectangle(20e-3, 20e-3, n, n, diagonal=diagonal), CLUSTER,
                            70000.0, P, walls=[Wall(s) for s in sides],
                            bcs=[ShearRate(s, 20.0) for s in sides])


def _duct_corners(diagonal, n):
    import warnings
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sol = solve(_duct(n, diagonal))
    g, m = sol.fields()["shear_rate"], sol.fields()["stress_ratio"]
    X = g.function_space.tabulate_dof_coordinates()[:, :2]
    at_corner = np.all(np.isclose(X, 0.0) | np.isclose(X, 20e-3), axis=1)
    return sol, g.x.array[at_corner], m.x.array, [str(w.message) for w in caught]


def _flow_rule_slack(sol):
    """(gdot - |grad w|)/gdot at the shear-rate nodes, |grad w| averaged over the cells
    around each node (vertex quadrature): 0 where the flow rule holds."""
    w, g = sol.velocity, sol.shear_rate
    grad_norm = vertex_average(ufl.sqrt(ufl.inner(ufl.grad(w), ufl.grad(w))), g.function_space)
    return (g.x.array - grad_norm) / g.x.array


def test_duct_corners_keep_eq4_instead_of_the_wall_rate():
    """At a corner of two no-slip walls grad w = 0, so |grad w| = gdot cannot meet an
    imposed wall rate there: the corner DOFs are left free (eq. 4 and the kinematics).
    Imposing 20 1/s at the corners made mu, the multiplier, negative there and some
    meshes fail; here the corners relax far below the wall rate, mu stays >= -0.01 and
    a mesh whose corners are split between two cells raises no warning."""
    sol, g_corner, mu, warned = _duct_corners("crossed", 12)
    assert len(g_corner) == 4 and np.all(g_corner < 0.5 * 20.0), g_corner
    assert np.ptp(g_corner) < 1e-8 * 20.0                      # the duct's symmetry
    assert mu.min() > -0.01, mu.min()
    assert not [w for w in warned if "locked" in w], warned


def test_flow_rule_complementarity_and_equality_agree():
    """The two forms of (K) differ only where the stress vanishes (a duct's corner
    bisectors and centre), a set whose area falls with h. On the crossed duct with wall
    shear rates the flow rates differ by 1.0e-3 / 9.6e-4 (12 / 24 cells; 7.4e-4 at 48),
    some 1/90 of what refining 12 -> 24 changes (8.5 %): a difference far inside the
    discretisation error. The complementarity keeps mu >= 0 and converges without the
    fallback; the equality's mu goes negative (-0.036 at 24 cells, measured)."""
    Q, mu_min = {}, {}
    for n in (12, 24):
        prob = _duct(n)
        for rule in ("complementarity", "equality"):
            sol = solve(prob, CoupledOptions(flow_rule=rule))
            Q[n, rule], mu_min[n, rule] = sol.flow_rate(), sol.stress_ratio.x.array.min()
            assert sol.info["flow_rule"] == rule        # no fallback
    refinement = abs(Q[24, "equality"] / Q[12, "equality"] - 1)
    for n in (12, 24):
        assert abs(Q[n, "complementarity"] / Q[n, "equality"] - 1) < 0.05 * refinement
        assert mu_min[n, "complementarity"] >= 0.0
    assert mu_min[24, "equality"] < -0.01           # the difference is real


def _relative_gap(a, b):
    return max(np.abs(fa.x.array - fb.x.array).max() / np.abs(fb.x.array).max()
               for fa, fb in ((a.velocity, b.velocity), (a.shear_rate, b.shear_rate),
                              (a.stress_ratio, b.stress_ratio)))


def test_mesh_sequence_reaches_the_direct_solution():
    """Mesh sequencing (6 -> 12 -> 24 cells a side): the coarse meshes are solved at
    I_reg = 0.1, the last starts from their solution interpolated onto it and continues
    down to the target. At a tight tolerance (rtol 1e-12) it ends on the root of the
    direct solve on the same mesh (a different root would differ by far more than 1e-9
    relative) and it does start from the coarse field (no local start and no
    continuation in s on the last mesh). (It no longer needs fewer Newton iterations
    there: with the step limited in mu the direct solve converges at the target without
    a continuation, 16 iterations against the sequence's 23 on the last mesh, measured.)"""
    problems = [_duct(n) for n in (6, 12, 24)]
    lines = []
    tight = CoupledOptions(rtol=1e-12)
    seq = solve_sequence(problems, tight, progress=lines.append)
    direct = solve(problems[-1], tight)
    assert _relative_gap(seq, direct) < 1e-9
    assert seq.flow_rate() == pytest.approx(direct.flow_rate(), rel=1e-12)
    levels = seq.info["sequence"]
    # one summary line per mesh among the per-iteration lines
    assert [lv["I_reg"] for lv in levels] == [0.1, 0.1, 1e-4]
    assert [line.split(":")[0] for line in lines if "DOFs" in line] == \
        ["mesh 1/3", "mesh 2/3", "mesh 3/3"]
    kinds = [a["kind"] for a in seq.info["attempts"]]
    assert kinds[0] == "nonlocal_initial" and "local" not in kinds, kinds
    assert not [k for k in kinds if "_s" in k], kinds


def test_initial_on_another_mesh_is_interpolated():
    """A solution on a coarser nested mesh, interpolated: the P2 velocity and the P1
    fields are represented exactly on the refined mesh (nested cells), so at the mesh
    nodes the start equals the coarse solution, and Newton converges from it to the
    direct solve's root. At the default tolerance (rtol 1e-9) the two differ by 4e-5
    relative in mu and 1.4e-5 in w, at the node next to a corner, where mu -> 0 and the
    last iterations converge only linearly; at rtol 1e-12 by 1e-13 (measured)."""
    tight = CoupledOptions(rtol=1e-12)
    coarse = solve(_duct(12))
    fine_problem = _duct(24)
    sol = solve(fine_problem, tight, initial=coarse)
    assert sol.info["attempts"][0]["kind"] == "nonlocal"     # no local start, no fallback
    assert _relative_gap(sol, solve(fine_problem, tight)) < 1e-9
    from nonlocal_fem.fem.post import sample
    X = coarse.velocity.function_space.tabulate_dof_coordinates()
    start = dolfinx.fem.Function(sol._mixed.function_space)
    from nonlocal_fem.coupled.problem import collapse as _collapse
    from nonlocal_fem.coupled.start import transfer as _transfer
    subs = [_collapse(start.function_space.sub(i)) for i in range(3)]
    _transfer(coarse, start, subs)
    w_start = dolfinx.fem.Function(subs[0][0])
    w_start.x.array[:] = start.x.array[subs[0][1]]
    gap = np.abs(sample(w_start, X) - coarse.velocity.x.array).max()
    assert gap < 1e-12 * np.abs(coarse.velocity.x.array).max(), gap


def test_failed_start_from_initial_falls_back_to_the_local_start():
    """An initial field Newton cannot converge from (here: the solution with every field
    x 30; measured: every attempt fails) gives a warning and the solve starts again from
    the local-rheology start: the field of the direct solve, with both sets of attempts
    recorded. A field that is not finite, or on a mesh that does not cover this one, is
    rejected before any solve."""
    prob = _duct(12)
    bad = solve(prob)
    ref_Q = bad.flow_rate()
    bad._mixed.x.array[:] *= 30.0
    with pytest.warns(RuntimeWarning, match="failed from the initial solution"):
        sol = solve(prob, initial=bad)
    kinds = [a["kind"] for a in sol.info["attempts"]]
    assert kinds[0] == "nonlocal" and kinds.count("local") == 1, kinds
    assert sol.flow_rate() == pytest.approx(ref_Q, rel=1e-10)
    bad._mixed.x.array[0] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        solve(prob, initial=bad)
    small = solve(AntiPlaneProblem(rectangle(10e-3, 20e-3, 6, 12, diagonal="crossed"), CLUSTER,
                                   70000.0, P, walls=[Wall("left"), Wall("right")]))
    with pytest.raises(ValueError, match="does not cover"):
        solve(prob, initial=small)


def test_mumps_out_of_memory_is_retried_with_more_workspace():
    """No extra workspace (icntl_14 = 0) and a strict pivot threshold (many delayed pivots,
    measured: the first non-local attempt runs out of memory, MUMPS INFOG(1) = -9): the
    attempt is repeated with twice the workspace and the solve ends on the field of the
    default options."""
    prob = _duct(12)
    tight = solve(prob, CoupledOptions(petsc_options={"mat_mumps_icntl_14": 0,
                                                      "mat_mumps_cntl_1": 0.5}))
    assert [a for a in tight.info["attempts"] if a["kind"].endswith("_out_of_memory")]
    ref = solve(prob)
    assert abs(tight.flow_rate() / ref.flow_rate() - 1) < 1e-8


def test_corner_locked_cells_are_reported():
    """With diagonal="right" two duct corners lie in one cell with two wall edges each:
    the velocity is locked there (w fixed on 5 of 6 P2 nodes), so |grad w| = 0 at those
    corners while eq. 4 gives gdot > 0: the flow rule cannot hold and mu sits at its
    bound 0 (before the bound, mu went to -0.5 there). Exactly those two nodes."""
    sol, _, mu, warned = _duct_corners("right", 16)
    assert [w for w in warned if w.startswith("2 cell(s) have two or more edges on walls")], warned
    broken = _flow_rule_slack(sol) > 0.5                      # what the warning is about
    assert broken.sum() == 2 and np.all(mu[broken] < 1e-10), (broken.sum(), mu[broken])


@pytest.fixture(scope="module")
def duct8():
    """The 8-cell duct's converged solution, the start of the restart tests."""
    return solve(_duct(8))


def test_petsc_options_reach_the_bounded_newton(capfd, duct8):
    """User PETSc options configure the VI Newton's line search too. A solve from a
    solution on the same mesh runs only bounded (VI) attempts, and the line-search
    monitor prints at each of their steps. The VI type used to be set after dolfinx had
    applied the options, and the monitor printed nothing there."""
    capfd.readouterr()
    again = solve(_duct(8), CoupledOptions(petsc_options={"snes_linesearch_monitor": None}),
                  initial=duct8)
    printed = capfd.readouterr().out.count("Line search:")
    steps = sum(a["iterations"] for a in again.info["attempts"])
    assert again.info["flow_rule"] == "complementarity" and steps > 0
    assert printed >= steps, (printed, steps)


def test_solves_leave_no_options_in_petscs_database():
    """Every Newton attempt's PETSc options are removed after it (dolfinx's own tidy-up
    missed the prefix: a duct's solve left 66 behind, and PETSc listed the unread ones
    at exit), for the coupled solve and the decoupled one."""
    from nonlocal_fem._dolfinx import PETSc
    from nonlocal_fem.model.flows import StressField
    before = set(PETSc.Options().getAll())
    sol = solve(_duct(8))
    solve_decoupled(Problem(sol.problem.domain, CLUSTER, StressField(mu=0.35, P=P),
                            [ShearRate("left", 20.0)]))
    assert len(sol.info["attempts"]) >= 3
    assert set(PETSc.Options().getAll()) == before


def test_a_converged_initial_on_the_same_mesh_is_kept(duct8):
    """A solve from its own solution (same mesh, same data) takes no Newton step but the
    final one. The tolerance is relative to the larger of the first residual and the
    residual at rest: relative to the first alone, a converged start made it unreachable
    (1e-9 of round-off), Newton failed there and the solve fell back to the local start."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)        # no fallback
        again = solve(_duct(8), initial=duct8)
    kinds = [(a["kind"], a["iterations"]) for a in again.info["attempts"]]
    assert kinds == [("nonlocal", 0), ("nonlocal_final", 1)], kinds
    assert _relative_gap(again, duct8) < 1e-10
