"""Love-Weber stress, layer profiles, steady state and block averaging on known answers."""

import numpy as np
import pytest
from scipy.signal import lfilter

from dem_reference.measure import (block_average, layer_edges, layer_profiles, layer_stress,
                                   love_weber_stress, steady_state_start)
from dem_reference.snapshot import WALL, Box, Snapshot


def lattice(nx=6, ny=8, a=2e-3, f_n=3.0, f_t=0.0, vel=None, periodic_y=True, rho=2.0, shear_rate=0.0):
    """Square lattice, spacing a [m], bi-periodic; contacts to the right and upper
    neighbour (through the seams) carrying the normal force f_n [N] and the tangential
    force f_t [N], so that sigma = [[f_n, f_t], [f_t, f_n]] / a exactly."""
    j, i = np.divmod(np.arange(nx * ny), nx)
    pos = np.column_stack([(i + 0.5) * a, (j + 0.5) * a])
    right = j * nx + (i + 1) % nx
    up = ((j + 1) % ny) * nx + i
    pairs = np.concatenate([np.column_stack([np.arange(nx * ny), right]),
                            np.column_stack([np.arange(nx * ny), up])])
    n = nx * ny
    forces = np.concatenate([np.tile([f_n, f_t], (n, 1)), np.tile([f_t, f_n], (n, 1))])
    branches = np.concatenate([np.tile([a, 0.0], (n, 1)), np.tile([0.0, a], (n, 1))])
    r = np.full(n, 0.45 * a)
    box = Box(lx=nx * a, ly=ny * a, periodic_y=periodic_y, shear_rate=shear_rate, x_offset=0.4 * a)
    vel = np.zeros((n, 2)) if vel is None else vel(pos)
    return Snapshot(0.0, pos, vel, np.zeros(n), r, rho * np.pi * r**2, np.zeros(n, int), box,
                    pairs, forces, branches)


@pytest.mark.parametrize("f_t", [0.0, 1.2])
def test_static_lattice_gives_the_known_stress(f_t):
    s = lattice(f_t=f_t)
    a = 2e-3
    want = np.array([[3.0, f_t], [f_t, 3.0]]) / a
    np.testing.assert_allclose(love_weber_stress(s), want, rtol=1e-12)
    # layers that do not line up with the rows and wrap around the y seam
    edges = 0.3 * a + a * np.arange(9)
    np.testing.assert_allclose(layer_stress(s, edges), np.broadcast_to(want, (8, 2, 2)), rtol=1e-12)
    # finer layers: each contact split by its branch fraction, the sum is unchanged
    np.testing.assert_allclose(layer_stress(s, np.linspace(0, 8 * a, 33)).mean(axis=0), want, rtol=1e-12)


def test_stress_signs_follow_the_force_convention():
    """f is the force a exerts on b and r goes from a to b: swapping a and b (and so
    negating both f and r) leaves sigma unchanged; a tension flips its sign."""
    s = lattice(f_t=0.5)
    swapped = Snapshot(0.0, s.positions, s.velocities, s.omega, s.radii, s.masses, s.kind, s.box,
                       s.contact_pairs[:, ::-1], -s.contact_forces, -s.contact_branches)
    np.testing.assert_allclose(love_weber_stress(swapped), love_weber_stress(s), rtol=1e-12)
    assert love_weber_stress(lattice(f_n=-1.0))[1, 1] < 0


def test_kinetic_part_of_a_known_velocity_field():
    """Linear shear plus +-w fluctuations with zero mean in every row: the default mean
    flow (layer means interpolated between centroids) removes the shear exactly."""
    a, gdot, w, nx, ny = 2e-3, 40.0, 0.01, 6, 8

    def vel(pos):
        j, i = np.divmod(np.arange(len(pos)), nx)
        sgn = np.where(i % 2, 1.0, -1.0)
        return np.column_stack([gdot * pos[:, 1] + w * sgn, 0.5 * w * sgn * (-1.0) ** j])

    s = lattice(f_n=0.0, vel=vel)
    m = s.masses[0]
    area = s.box.area
    want = m * len(s.radii) * w**2 / area * np.array([[1.0, 0.0], [0.0, 0.25]])
    np.testing.assert_allclose(love_weber_stress(s), want, rtol=1e-10, atol=1e-12 * want.max())
    rows = m * nx * w**2 / (s.box.lx * a) * np.array(
        [[[1.0, 0.5 * (-1) ** j], [0.5 * (-1) ** j, 0.25]] for j in range(ny)])
    np.testing.assert_allclose(layer_stress(s, np.arange(ny + 1) * a), rows, rtol=1e-10, atol=1e-12 * want.max())
    # an explicit mean flow gives m v'v' about that flow
    u = np.zeros((len(s.radii), 2))
    dv = s.velocities - u
    np.testing.assert_allclose(love_weber_stress(s, mean_velocity=u),
                               np.einsum("i,ia,ib->ab", s.masses, dv, dv) / area, rtol=1e-12, atol=1e-15)
    # a pure linear shear has no kinetic stress
    pure = lattice(f_n=0.0, vel=lambda p: np.column_stack([gdot * p[:, 1], np.zeros(len(p))]))
    assert np.abs(love_weber_stress(pure)).max() < 1e-12 * m * (gdot * a) ** 2 / a**2


def test_layer_profiles_of_a_linear_shear_flow():
    """Disordered grains, v = gdot (y - ly/2) e_x plus noise, static contact stress."""
    gdot, a = 25.0, 2e-3
    rng = np.random.default_rng(3)
    snaps = []
    for k in range(20):
        s = lattice(nx=10, ny=10, f_n=3.0, f_t=0.9, a=a)
        pos = s.positions + rng.uniform(-0.05 * a, 0.05 * a, s.positions.shape)
        vel = np.column_stack([gdot * (pos[:, 1] - s.box.ly / 2), np.zeros(len(pos))])
        noise = rng.normal(0, 0.05 * gdot * a, vel.shape) if k else 0.0
        snaps.append(Snapshot(float(k), pos, vel + noise, s.omega, s.radii, s.masses, s.kind, s.box,
                              s.contact_pairs, s.contact_forces, s.contact_branches))
    edges = layer_edges(0.0, snaps[0].box.ly, a)
    exact = layer_profiles(snaps[:1], edges)
    np.testing.assert_allclose(exact.shear_rate, gdot, rtol=1e-10)
    np.testing.assert_allclose(exact.v_x, gdot * (exact.y - snaps[0].box.ly / 2), atol=1e-12)
    prof = layer_profiles(snaps, edges)
    np.testing.assert_allclose(prof.shear_rate, gdot, rtol=0.05)
    np.testing.assert_allclose(prof.solid_fraction.mean(), np.pi * 0.45**2, rtol=1e-10)
    p_want = 3.0 / a
    np.testing.assert_allclose(prof.pressure, p_want, rtol=0.02)
    np.testing.assert_allclose(prof.mu, 0.3, rtol=0.02)
    rho = 2.0
    np.testing.assert_allclose(prof.inertial_number, gdot * 0.9 * a * np.sqrt(rho / prof.pressure), rtol=0.05)
    assert prof.d == pytest.approx(0.9 * a) and prof.rho == pytest.approx(rho) and prof.n_snapshots == 20


def test_layer_profile_error_bars_match_the_spread_of_repeated_runs():
    """100 independent 'runs' of 16 snapshots each (noisy velocities, contact forces that
    scatter from snapshot to snapshot and contact to contact): each layer's reported
    standard error matches the spread of that layer's time average over the runs. The
    ratio, averaged over the 10 layers, is checked within [0.8, 1.25]: the spread of 100
    runs is known to 7 % (1/sqrt(2 x 99); the layers share each snapshot's force scale,
    so averaging over them does not shrink it); measured 0.90-1.13 over three seeds."""
    a, gdot, n_runs, n_snaps = 2e-3, 25.0, 100, 16
    rng = np.random.default_rng(11)
    keys = ("v_x", "shear_rate", "mu", "pressure", "inertial_number")
    means, errs = {k: [] for k in keys}, {k: [] for k in keys}
    for _ in range(n_runs):
        snaps = []
        for _ in range(n_snaps):
            s = lattice(nx=10, ny=10, a=a, f_n=3.0 * (1 + 0.2 * rng.standard_normal()),
                        f_t=0.9 + 0.2 * rng.standard_normal())
            forces = s.contact_forces * (1 + 0.3 * rng.standard_normal((len(s.contact_forces), 1)))
            vel = np.column_stack([gdot * (s.positions[:, 1] - s.box.ly / 2), np.zeros(s.n_grains)])
            vel += rng.normal(0, 0.1 * gdot * a, vel.shape)
            snaps.append(Snapshot(0.0, s.positions, vel, s.omega, s.radii, s.masses, s.kind, s.box,
                                  s.contact_pairs, forces, s.contact_branches))
        prof = layer_profiles(snaps, layer_edges(0.0, snaps[0].box.ly, a))
        for k in keys:
            means[k].append(getattr(prof, k))
            errs[k].append(prof.errors[k])
    for k in keys:
        spread = np.std(means[k], axis=0, ddof=1)
        ratio = np.mean(np.mean(errs[k], axis=0) / spread)
        assert 0.8 < ratio < 1.25, (k, ratio)
    assert np.all(np.isnan(layer_profiles(snaps[:3], layer_edges(0.0, snaps[0].box.ly, a)).errors["mu"]))


def test_lees_edwards_layers_use_the_image_velocity():
    """Grains that straddle the y seam enter the top layer as their image above, moving
    shear_rate * ly faster: the profile stays exactly linear and v' = 0."""
    gdot, a = 30.0, 2e-3
    s = lattice(f_n=1.0, shear_rate=gdot,
                vel=lambda p: np.column_stack([gdot * (p[:, 1] - 8 * a / 2), np.zeros(len(p))]))
    edges = 0.3 * a + a * np.arange(9)  # the top layer wraps around the seam
    prof = layer_profiles([s], edges)
    np.testing.assert_allclose(prof.v_x, gdot * (prof.y - 4 * a), atol=1e-12)
    np.testing.assert_allclose(prof.shear_rate, gdot, rtol=1e-10)
    np.testing.assert_allclose(prof.sigma, np.broadcast_to(np.eye(2) / a, (8, 2, 2)), rtol=1e-10, atol=1e-9)
    # the same grains, one of them described one period down (folded by the code)
    pos, vel = s.positions.copy(), s.velocities.copy()
    pos[0, 1] += s.box.ly
    vel[0, 0] += gdot * s.box.ly
    moved = Snapshot(0.0, pos, vel, s.omega, s.radii, s.masses, s.kind, s.box,
                     s.contact_pairs, s.contact_forces, s.contact_branches)
    np.testing.assert_allclose(layer_stress(moved, edges), layer_stress(s, edges), rtol=1e-10, atol=1e-9)


def test_wall_grains_left_out_of_grain_sums_by_default():
    s = lattice(f_n=1.0)
    kind = np.where(s.positions[:, 1] < 2e-3, WALL, 0)
    s = Snapshot(0.0, s.positions, s.velocities, s.omega, s.radii, s.masses, kind, s.box,
                 s.contact_pairs, s.contact_forces, s.contact_branches)
    edges = np.arange(9) * 2e-3
    prof = layer_profiles([s], edges)
    assert prof.solid_fraction[0] == 0 and np.isnan(prof.v_x[0])
    assert layer_profiles([s], edges, include_walls=True).solid_fraction[0] > 0
    np.testing.assert_allclose(prof.pressure, 1.0 / 2e-3)  # contacts always count


def ar1(phi, n, seed):
    eps = np.random.default_rng(seed).normal(size=n + 1000)
    return lfilter([np.sqrt(1 - phi**2)], [1, -phi], eps)[1000:]


def test_block_average_matches_the_ar1_variance_of_the_mean():
    phi, n = 0.9, 2**16
    k = np.arange(1, n)
    exact = np.sqrt((n + 2 * np.sum((n - k) * phi**k)) / n**2)  # unit variance AR(1)
    for seed in (0, 1, 2):
        res = block_average(ar1(phi, n, seed))
        assert res.reliable
        assert res.stderr == pytest.approx(exact, rel=0.15)
        assert res.stderr_by_level[0] < 0.3 * exact  # the naive error bar is far too small
        assert res.block_size >= 16
        fixed = block_average(ar1(phi, n, seed), block_size=512)
        assert fixed.stderr == pytest.approx(exact, rel=0.2) and fixed.n_blocks == 128
    white = block_average(np.random.default_rng(4).normal(size=4096))
    assert white.stderr == pytest.approx(1 / 64, rel=0.1) and white.block_size <= 4


def test_steady_state_finds_the_end_of_a_transient():
    rng = np.random.default_rng(7)
    noise = ar1(0.5, 2000, 7)
    step = np.where(np.arange(2000) < 400, 2.0, 0.0) + noise
    res = steady_state_start(step)
    assert res.reached and 400 <= res.start <= 430
    relax = 3.0 * np.exp(-np.arange(2000) / 60.0) + 0.3 * rng.normal(size=2000)
    res = steady_state_start(relax)  # 3 exp(-t/60) falls below the noise's SE near t ~ 250-400
    assert res.reached and 150 <= res.start <= 450
    assert steady_state_start(noise).start <= 100
    assert not steady_state_start(np.linspace(0, 20, 2000) + noise).reached  # a trend: never steady


def test_analysis_steady_start_skips_a_leading_stressless_snapshot():
    """A soft-contact run's first snapshot has no stress (mu = 0/0): the analysis skips it
    and still detects the steady state (it used to fall back to the second half)."""
    from dem_reference.analyze import steady_start
    step = np.where(np.arange(400) < 100, 2.0, 0.0) + ar1(0.5, 400, 3)
    start, detected = steady_start(np.r_[np.nan, step])
    assert detected and 101 <= start <= 131
    assert steady_start(np.r_[step[:200], np.nan, step[200:]]) == (200, False)  # NaN inside


@pytest.mark.parametrize("call, match", [
    (lambda s: layer_stress(s, [0.0, 0.0]), "edges must be >= 2 strictly increasing"),
    (lambda s: layer_stress(s, [[0.0, 1.0]]), r"edges must have shape \(n,\), got \(1, 2\)"),
    (lambda s: layer_profiles([], [0, 1]), "non-empty sequence, got 0"),
    (lambda s: layer_profiles([lattice(periodic_y=False)], [1.0, 2.0]), "no grain lies in the layers between 1.0 and 2.0"),
    (lambda s: layer_profiles([s], [0, 0.016], d=-1.0), "d must be > 0, got -1.0"),
    (lambda s: love_weber_stress(s, mean_velocity=np.zeros((3, 2))), r"mean_velocity must have shape \(48, 2\)"),
    (lambda s: layer_edges(0, 1, 0.0), "width must be > 0"),
    (lambda s: layer_stress(s, [0.0, 0.02]), "at most one period ly=0.016"),
    (lambda s: block_average([1.0, 2.0]), "at least 4 samples, got 2"),
    (lambda s: block_average(np.ones(10), block_size=6), r"block_size must be an integer in \[1, 5\], got 6"),
    (lambda s: block_average([1.0, np.inf, 2.0, 3.0]), "x must be finite, got inf"),
    (lambda s: steady_state_start(np.ones(9)), "at least 2 batches of 5 samples, got 9"),
    (lambda s: steady_state_start(np.ones(50), max_fraction=1.5), r"max_fraction must be in \(0, 1\), got 1.5"),
])
def test_bad_input_raises_naming_the_value(call, match):
    with pytest.raises(ValueError, match=match):
        call(lattice())


def test_negative_radii_rejected():
    s = lattice()
    bad = Snapshot(0.0, s.positions, s.velocities, s.omega, -s.radii, s.masses, s.kind, s.box)
    with pytest.raises(ValueError, match=r"radii must be > 0 \[m\], got min -0.0009"):
        love_weber_stress(bad)
