"""Manufactured solutions of the non-linear problem (closure ell = A d/sqrt(I)) in 1D
and 2D, P1 and P2: the fitted convergence rates of the L2 and H1 errors must lie within
0.1 of the theory (p + 1 and p).

The exact shear rate is written once for NumPy and UFL (``exact(x, mod)``); the local
shear rate that makes it a solution is ``gdot_b = g - c ell(g)^2 Laplacian(g)``, fed to
the solver through the stress ratio mu = mu0 + b gdot_b t0 of the linear law.
"""

import numpy as np
import pytest

from nonlocal_fem._dolfinx import MPI, dolfinx, ufl
from nonlocal_fem.model.flows import StressField
from nonlocal_fem.fem.forms import ShearRate
from nonlocal_fem.fem.mesh import interval, rectangle
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel
from nonlocal_fem.fem.solve import Problem, SolverOptions, solve

GRAIN = Grain(d=1e-3, rho=2500.0)
P = 1000.0
T0 = GRAIN.d * np.sqrt(GRAIN.rho / P)
L = 20e-3  # 20 d: the non-local term is about a third of gdot
G0 = 0.02 / T0  # wall shear rate: I = 0.02
MODEL = NonlocalModel(GRAIN, LinearLaw(), ClusterLength(A=1.0))


def exact(x, gdim, mod):
    """g = G0 (1 + sin(pi x/L) [sin(pi y/L)]) [1/s]: equal to G0 on the boundary."""
    s = mod.sin(np.pi * x[0] / L)
    if gdim == 2:
        s = s * mod.sin(np.pi * x[1] / L)
    return G0 * (1 + s)


def laplacian(x, gdim):
    return -gdim * (np.pi / L) ** 2 * (exact(x, gdim, np) - G0)


def stress(gdim):
    def mu(x):
        g = exact(x, gdim, np)
        ell2 = (MODEL.closure.A * GRAIN.d) ** 2 / (g * T0)
        gb = g - MODEL.c * ell2 * laplacian(x, gdim)
        assert np.all(gb > 0)
        return MODEL.law.mu0 + MODEL.law.b * gb * T0
    return StressField(mu=mu, P=P)


def errors(gdim, degree, n):
    dom = interval(L, n) if gdim == 1 else rectangle(L, L, n, n)
    sides = ("bottom", "top") if gdim == 1 else ("left", "right", "bottom", "top")
    sol = solve(Problem(dom, MODEL, stress(gdim), [ShearRate(s, G0) for s in sides]),
                SolverOptions(degree=degree))
    x = ufl.SpatialCoordinate(dom.mesh)
    e = sol.gdot - exact(x, gdim, ufl)
    dx = ufl.dx(metadata={"quadrature_degree": 2 * degree + 6})
    comm = dom.mesh.comm

    def norm(form):
        return np.sqrt(comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(form)),
                                      op=MPI.SUM))
    return L / n, norm(e**2 * dx) / G0, norm(ufl.inner(ufl.grad(e), ufl.grad(e)) * dx) / G0


@pytest.mark.parametrize("gdim,degree,ns", [
    (1, 1, [16, 32, 64, 128]),
    (1, 2, [8, 16, 32, 64]),
    (2, 1, [8, 16, 32, 64]),
    (2, 2, [4, 8, 16, 32]),
])
def test_convergence_rates(gdim, degree, ns):
    h, eL2, eH1 = np.array([errors(gdim, degree, n) for n in ns]).T
    rate_L2 = np.polyfit(np.log(h), np.log(eL2), 1)[0]
    rate_H1 = np.polyfit(np.log(h), np.log(eH1), 1)[0]
    assert abs(rate_L2 - (degree + 1)) < 0.1, (rate_L2, eL2)
    assert abs(rate_H1 - degree) < 0.1, (rate_H1, eH1)
    assert eL2[-1] < 1e-3  # and the error itself is small, not only its rate
