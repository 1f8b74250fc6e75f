"""UFL residuals of the coupled anti-plane problem, as pure functions.

Out-of-plane velocity w(x, y) on a 2D cross-section, driven by a body force f [N/m^3]
along z and/or by walls moving along z. The strong form (``docs/theory.md``):

    div(tau) + f = 0,   tau = P mu grad(w)/|grad(w)|,   |grad(w)| = gdot,
    gdot - c ell^2 Laplacian(gdot) = gdot_b(mu) = I_b(mu)/t0.

Unknowns (one mixed space ``P_{k+1} x P_k x P_k``, Lagrange): the velocity ``w`` [m/s],
the shear rate ``g`` [1/s] and the stress ratio ``m`` [-] (the magnitude of the shear
stress over P). Equal order for (w, m) is unstable (a checkerboard mode in m); the
richer velocity space, as in Taylor-Hood, removes it. Below yield the local law gives ``gdot_b = 0`` for every
``mu < mu0``, so ``mu`` drops out of eq. 4 there and becomes the Lagrange multiplier of
the kinematic constraint ``|grad w| = gdot``; this is why ``mu`` is an unknown field
and not an expression of the kinematics. Three residuals, tested with (v, s, q):

    momentum   (M)  Int P m grad(w).grad(v)/g_d dx - Int f v dx                  = 0
    kinematics (K)  Int (g - |grad w|_d) q dx = 0, or its complementarity form
    non-local  (N)  Int grad(g).grad(s) + (1/(c ell^2)) (g - I_e(m)/t0) s dx
                    - Int_{flux, Robin} q_n s ds                                 = 0

The complementarity form of (K) (:func:`flow_rule_complementarity`, the first choice of
the non-local solve): ``Int phi(m g_ref, g - |grad w|_d) q dx = 0``, which holds mu >=
0, ``g >= |grad w|`` and one of them as an equality; phi is the Fischer-Burmeister
function ``phi(a, b) = a + b - sqrt(a^2 + b^2 + delta^2)`` (zero iff a, b > 0 and ab =
delta^2/2; delta is the smoothing, below), g_ref a rate scale. Wherever the material
carries stress (mu > 0) it is ``|grad w| = g``; where the stress vanishes, the velocity
gradient may fall below the rate of eq. 4 (no stress, nothing to shear the material). A
stress ratio is a magnitude, mu = |tau|/P, which the plain weak constraint ``Int (g -
|grad w|) q = 0`` does not enforce (a negative multiplier is a stress against the
velocity gradient, an anti-diffusion in (M)), where eq. 4 keeps gdot > 0 but the stress
vanishes, on the bisectors of a duct's corners. In the continuum the stress vanishes there on
lines and points only (the corner bisector, mu = f |x - y|/P near a corner; the centre
of a duct), so the complementarity changes nothing but the discrete problem; the solver
keeps Newton's iterates in mu >= 0 by bounds (SNES VI, :mod:`nonlocal_fem.coupled.solver`).

(N) is eq. 4 divided by ``c ell^2``, the residual of :mod:`nonlocal_fem.fem.forms`
(``nonlocal_residual``; regular where ell diverges). The local problem (the viscoplastic mu(I) flow) replaces (N) by
``Int (g - I_e(m)/t0) s dx = 0`` (the start of the non-local solve). Solved on its own,
the local problem eliminates m: ``m = mu_r(t0 |grad w|_d)`` with ``mu_r`` the inverse of
``I_e`` (:func:`regularised_stress_ratio`), one convex energy in w
(:func:`local_flow_energy`).

Regularisation (one parameter ``I_reg`` [-], an inertial number):

- the local law's inverse: ``I_e(mu) = I_b(mu_y + max_e(mu - mu_y)) - (same at 0)``
  with the smooth maximum ``max_e(x) = (x + sqrt(x^2 + e^2))/2`` and ``e = 2 b_y
  I_reg`` (``b_y`` the slope dmu/dI of the law at yield, b for the linear law). It
  predicts ``I_reg`` at the yield point (instead of 0), a viscous creep
  ``~ b_y I_reg^2 mu/(mu_y (mu_y - mu))`` below it and ``I_e(0) = 0`` (so a vanishing
  rate means a vanishing stress, never a negative one); it tends to the exact inverse
  as ``I_reg -> 0``, at first order near the yield surface, second order elsewhere.
- the gradient norm: ``|grad w|_d = sqrt(|grad w|^2 + d^2)`` and ``g_d = sqrt(g^2 +
  d^2)`` with ``d t0 = 0.01 b_y I_reg^2/mu_y`` (:func:`gradient_floor`), the rate at
  which the regularised law gives ``mu ~ mu_y/100``: smooth where grad w = 0 (a Newton
  start, a ridge of the velocity), with an O(d^2/g^2) effect wherever the material
  creeps faster than that.
- the complementarity form of (K): phi is smoothed at ``delta^2 = d^2 + I_reg^2 g_ref
  g_d``, so that ``mu (g - |grad w|) = I_reg^2 g_d/2``: the velocity gradient falls
  short of the rate by the fraction ``I_reg^2/(2 mu)`` (2e-8 at ``I_reg = 1e-4`` where
  mu ~ mu_y), more only where the stress vanishes; the effect goes as I_reg^2. The
  smoothing keeps the complementarity non-degenerate where mu -> 0 and g = |grad w|
  meet (the corners' bisectors). It scales with g_d, not with g_ref, so that the
  relative shortfall is the same in a slow plug as in the flowing layers.
"""

from __future__ import annotations

from nonlocal_fem._dolfinx import ufl
from nonlocal_fem.fem.forms import nonlocal_residual
from nonlocal_fem.model.rheology import JopLaw, LinearLaw

__all__ = ["smooth_max", "regularised_inertial_number", "regularised_stress_ratio",
           "gradient_floor", "velocity_shear_rate", "local_flow_potential", "local_flow_energy",
           "momentum_residual", "yield_slope",
           "kinematic_residual", "flow_rule_complementarity",
           "anti_plane_residual"]


def smooth_max(x, eps, mod=ufl):
    """``(x + sqrt(x^2 + eps^2))/2``: max(x, 0) with a corner of width eps (UFL or NumPy
    with ``mod=np``)."""
    return 0.5 * (x + mod.sqrt(x * x + eps * eps))


def yield_slope(law) -> float:
    if isinstance(law, LinearLaw):
        return law.b
    if isinstance(law, JopLaw):
        return (law.mu_2 - law.mu_s) / law.I0
    raise TypeError(f"law must be LinearLaw or JopLaw, got {type(law).__name__}")


def _hyperbolic(law, mu, eps, mod):
    mu_y = law.yield_ratio
    excess = smooth_max(mu - mu_y, eps, mod)
    if isinstance(law, LinearLaw):
        return excess / law.b
    # Jop: I0 m/(mu_2 - mu_s - m), the denominator kept away from zero (no flow at mu_2)
    gap = law.mu_2 - mu_y - excess
    floor = 1e-9 * (law.mu_2 - mu_y)
    gap = ufl.max_value(gap, floor) if mod is ufl else mod.maximum(gap, floor)
    return law.I0 * excess / gap


def regularised_inertial_number(law, mu, I_reg: float, mod=ufl):
    """The regularised inverse local law ``I_e(mu)`` [-] (see the module docstring):
    ``I_b(mu_y + max_e(mu - mu_y)) - (the same at mu = 0)``, so that I_e(0) = 0.

    Args:
        law: LinearLaw or JopLaw.
        mu: Stress ratio (UFL expression, or NumPy array with ``mod=np``).
        I_reg: Regularisation [-], >= 0 (0: the exact inverse, non-smooth at yield).
    """
    eps = 2.0 * yield_slope(law) * I_reg
    return _hyperbolic(law, mu, eps, mod) - _hyperbolic(law, 0.0 * mu, eps, mod)


def regularised_stress_ratio(law, I, I_reg: float, mod=ufl):
    """Exact inverse of :func:`regularised_inertial_number` (I >= 0, linear or Jop law).

    With ``J = I + I_e0`` (``I_e0`` the shift, the unshifted value at mu = 0), the excess
    ``x = max_e(mu - mu_y)`` is ``b J`` (linear) or ``(mu_2 - mu_s) J/(I0 + J)`` (Jop),
    and the smooth maximum inverts as ``mu = mu_y + x - e^2/(4 x)``. Increasing in I,
    ``mu(0) = 0``, below mu_2 for the Jop law. Used by the local problem with mu
    eliminated (:func:`local_flow_energy`) and by manufactured solutions.
    """
    eps = 2.0 * yield_slope(law) * I_reg
    J = I + _hyperbolic(law, 0.0, eps, mod)
    if isinstance(law, LinearLaw):
        x = law.b * J
    else:
        x = (law.mu_2 - law.mu_s) * J / (law.I0 + J)
    return law.yield_ratio + x - eps**2 / (4.0 * x)


def gradient_floor(law, I_reg: float) -> float:
    """``d t0`` [-]: the inertial number at which the regularised law gives a stress ratio
    of about mu_y/100 (``0.01 b_y I_reg^2/mu_y``): the smallest creep the smoothing of
    |grad w| allows, so it shows only where the stress nearly vanishes."""
    return 0.01 * yield_slope(law) * I_reg**2 / law.yield_ratio


def _norm_d(vec, d):
    return ufl.sqrt(ufl.inner(vec, vec) + d * d)


def momentum_residual(w, g, m, v, P, f, d, dx=ufl.dx):
    """(M): ``Int P m grad(w).grad(v)/sqrt(g^2 + d^2) - f v dx`` (zero stress on every
    boundary without a Dirichlet velocity: free surfaces and symmetry lines)."""
    return (P * m / ufl.sqrt(g * g + d * d)) * ufl.inner(ufl.grad(w), ufl.grad(v)) * dx \
        - f * v * dx


def kinematic_residual(w, g, q, d, dx=ufl.dx):
    """(K) as an equality: ``Int (g - sqrt(|grad w|^2 + d^2)) q dx``."""
    return (g - _norm_d(ufl.grad(w), d)) * q * dx


def flow_rule_complementarity(w, g, m, q, d, rate_scale, smoothing, dx=ufl.dx):
    """(K) as a complementarity: ``Int phi(m g_ref, g - |grad w|_d) q dx`` (module
    docstring), ``rate_scale`` [1/s] = g_ref, phi smoothed at ``delta^2 = d^2 +
    smoothing^2 g_ref g_d`` (``smoothing`` [-]: I_reg). Where mu > 0 its linearisation
    is the equality's."""
    a, b = m * rate_scale, g - _norm_d(ufl.grad(w), d)
    delta2 = d * d + smoothing * smoothing * rate_scale * ufl.sqrt(g * g + d * d)
    return (a + b - ufl.sqrt(a * a + b * b + delta2)) * q * dx


def local_flow_potential(law, I, I_reg, mod=ufl):
    """``Phi(I) = Int_0^I mu_r(s) ds`` [-] (``mu_r`` = :func:`regularised_stress_ratio`,
    UFL): with ``J = s + I_e0`` and the excess ``x`` of that function,
    ``Int x dJ = b (J^2 - I_e0^2)/2`` (linear) or ``D (J - I_e0) - D I0 ln((I0 + J)/(I0 +
    I_e0))`` (Jop, D = mu_2 - mu_s), and ``Int e^2/(4 x) dJ = e^2/(4 b) ln(J/I_e0)`` or
    ``e^2/(4 D) ((J - I_e0) + I0 ln(J/I_e0))``. UFL, or NumPy with ``mod=np``."""
    ln = ufl.ln if mod is ufl else mod.log
    eps = 2.0 * yield_slope(law) * I_reg
    c0 = _hyperbolic(law, 0.0, eps, mod)
    J = I + c0
    if isinstance(law, LinearLaw):
        excess = law.b * (J * J - c0 * c0) / 2
        corner = eps**2 / (4 * law.b) * ln(J / c0)
    else:
        D = law.mu_2 - law.mu_s
        excess = D * (J - c0) - D * law.I0 * ln((law.I0 + J) / (law.I0 + c0))
        corner = eps**2 / (4 * D) * ((J - c0) + law.I0 * ln(J / c0))
    return law.yield_ratio * I + excess - corner


def velocity_shear_rate(w, law, t0, I_reg):
    """``|grad w|_d`` [1/s], the shear rate of the local problem with mu eliminated (its
    stress ratio is ``regularised_stress_ratio(law, t0 |grad w|_d, I_reg)``)."""
    return _norm_d(ufl.grad(w), gradient_floor(law, I_reg) / t0)


def local_flow_energy(w, *, law, P, t0, f, I_reg, dx=ufl.dx):
    """The local mu(I) problem with mu eliminated, as a convex energy of one field, w:

    ``E(w) = Int (P/t0) Phi(t0 |grad w|_d) - f w dx`` (:func:`local_flow_potential`).
    Its derivative is the momentum balance ``Int P mu_r(I_w) grad(w).grad(v)/|grad w|_d
    - f v dx`` with ``I_w = t0 |grad w|_d`` and ``mu_r`` the pointwise inverse of the
    mixed form's ``g = I_e(m)/t0``. mu_r increases, so E is convex: Newton's Jacobian is
    symmetric positive definite and a line search on E converges also in plugs and in
    the dead zones of corners, where the mixed form (mu the multiplier of |grad w| = g)
    stalls.
    """
    I_w = t0 * velocity_shear_rate(w, law, t0, I_reg)
    return (P / t0) * local_flow_potential(law, I_w, I_reg) * dx - f * w * dx


def anti_plane_residual(u, tests, *, law, closure_inv_ell2, c, P, t0, f, I_reg, rate_scale=None,
                        boundary_terms=(), local=False, scales=(1.0, 1.0, 1.0), dx=ufl.dx):
    """The full residual (M) + (K) + (N) of the coupled anti-plane problem.

    Args:
        u: (w, g, m) UFL split of the mixed unknown.
        tests: (v, s, q) test functions.
        law: Local law (LinearLaw or JopLaw).
        closure_inv_ell2: Callable ``g -> 1/ell^2`` [1/m^2] (UFL), the closure.
        c: Window factor (1/24 square window, 1/32 disc).
        P: Pressure [Pa] (UFL). t0: inertial time [s] (UFL). f: body force [N/m^3].
        I_reg: Regularisation [-] (module docstring).
        rate_scale: g_ref [1/s]: (K) as the complementarity; None: as the equality.
        boundary_terms: (ds, Flux | Robin) pairs for the shear rate.
        local: The local mu(I) problem instead of eq. 4.
        scales: Factors multiplying (M), (K), (N) (conditioning of the residual norm).
    """
    w, g, m = u
    v, s, q = tests
    d = gradient_floor(law, I_reg) / t0
    gdot_b = regularised_inertial_number(law, m, I_reg) / t0
    FM = momentum_residual(w, g, m, v, P, f, d, dx)
    FK = kinematic_residual(w, g, q, d, dx) if rate_scale is None else \
        flow_rule_complementarity(w, g, m, q, d, rate_scale, I_reg, dx)
    if local:
        FN = (g - gdot_b) * s * dx
    else:
        FN = nonlocal_residual(g, s, closure_inv_ell2(g), gdot_b, c, 1.0, boundary_terms, dx)
    return scales[0] * FM + scales[1] * FK + scales[2] * FN
