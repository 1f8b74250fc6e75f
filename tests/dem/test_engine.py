"""pymunk adapter: contact laws, periodic images, walls, Lees-Edwards, determinism, physics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dem_reference.engines import create_engine, restore_engine
from dem_reference.flows import System, build_system
from dem_reference.params import Numerics, PlaneShearSpec, PoiseuilleSpec, RunSpec

D, RHO, P = 1e-3, 2500.0, 1000.0
T0 = D * np.sqrt(RHO / P)


def two_grains(x, v, *, lx=20 * D, ly=20 * D, omega=(0.0, 0.0), r=0.5 * D, **kw) -> System:
    """Two equal disks in a fixed bi-periodic box (no barostat, no shear)."""
    x, v = np.asarray(x, float), np.asarray(v, float)
    m = RHO * np.pi * r**2
    return System(lx=lx, ly=ly, periodic_y=True, shear_rate=0.0, positions=x, velocities=v,
                  omega=np.asarray(omega, float), radii=np.full(2, r), masses=np.full(2, m),
                  pressure=P, diameter=D, density=RHO, dt=0.002 * T0, **kw)


def collide(system, n_steps=400):
    e = create_engine("pymunk", system, Numerics())
    p0 = system.velocities * system.masses[:, None]
    e.step(n_steps)
    _, vel, om, _ = e._grain_state()
    v = vel * system.diameter / e._T        # internal -> SI
    return v, om / e._T, p0


@pytest.mark.parametrize("where", ["bulk", "x-seam", "y-seam"])
def test_head_on_collision_gives_the_restitution_asked_for(where):
    v0 = 0.05                                            # m/s, well below sqrt(P/rho)
    if where == "bulk":
        x = [[9.5 * D, 10 * D], [10.51 * D, 10 * D]]
        v, u = [[v0, 0], [-v0, 0]], np.array([1.0, 0.0])
    elif where == "x-seam":                              # meet across x = 0 / lx
        x = [[19.5 * D, 10 * D], [0.51 * D, 10 * D]]
        v, u = [[v0, 0], [-v0, 0]], np.array([1.0, 0.0])
    else:                                                # meet across y = 0 / ly
        x = [[10 * D, 19.5 * D], [10 * D, 0.51 * D]]
        v, u = [[0, v0], [0, -v0]], np.array([0.0, 1.0])
    for e_target in (0.5, 0.8):
        s = dataclasses.replace(two_grains(x, v), restitution=e_target)
        vel, _, _ = collide(s)
        e_eff = -((vel[1] - vel[0]) @ u) / (-2 * v0)
        assert e_eff == pytest.approx(e_target, abs=0.02), (where, e_target, vel)
        # momentum conserved (also through the periodic image)
        assert np.allclose(vel.sum(0), 0.0, atol=1e-9)


@pytest.mark.parametrize("where", ["bulk", "x-seam"])
def test_sliding_collision_gives_the_friction_asked_for(where):
    """An oblique impact that slides throughout: tangential/normal impulse = mu."""
    vn, vt = 0.05, 0.5
    x = [[9.0 * D, 10 * D], [10.0002 * D, 10 * D]] if where == "bulk" else \
        [[19.5 * D, 10 * D], [0.5002 * D, 10 * D]]
    s = two_grains(x, [[vn, vt], [0.0, 0.0]])
    for mu in (0.5, 0.3):
        vel, om, p0 = collide(dataclasses.replace(s, friction=mu), n_steps=600)
        # impulse received by grain 2 (equal masses; robust to a common velocity shift)
        dp = 0.5 * s.masses[1] * ((vel[1] - vel[0]) - (s.velocities[1] - s.velocities[0]))
        assert dp[1] / dp[0] == pytest.approx(mu, rel=0.03), (where, mu, dp)
        # the impact separates the grains (normal impulse > 0)
        assert dp[0] > 0
        # angular momentum about the contact: friction spins both grains the same way
        assert om[0] * om[1] > 0


def test_pair_coefficients_are_not_squared():
    """Per-shape values are sqrt(target): a naive per-shape 0.5 would give 0.25."""
    s = two_grains([[9.5 * D, 10 * D], [10.51 * D, 10 * D]], [[0.05, 0], [-0.05, 0]])
    e = create_engine("pymunk", s, Numerics())
    shapes = [sh for b in e._rbody[e._nw:] for sh in b.shapes]
    assert shapes[0].elasticity * shapes[1].elasticity == pytest.approx(0.5)
    assert shapes[0].friction * shapes[1].friction == pytest.approx(0.5)


def _small(flow_kw=None, num_kw=None, lees_edwards=False, seed=3):
    kw = {"n_grains": 200, "inertial_number": 0.1, "strain": 1.0, **(flow_kw or {})}
    flow = PlaneShearSpec(lees_edwards=lees_edwards, **kw)
    return RunSpec(flow=flow, numerics=Numerics(**(num_kw or {})), seed=seed)


def test_top_wall_force_balance():
    """Mean contact force on the pressed wall = P lx (momentum balance and arbiter impulses)."""
    spec = _small({"inertial_number": 0.05})
    system = build_system(spec)
    e = create_engine("pymunk", system, spec.numerics)
    e.step(3000)                                          # compaction and start-up
    e.sample()
    s = [e.sample() for _ in range(300) if e.step(10) is None]
    target = spec.flow.pressure * system.lx
    fy_mom = np.mean([x["top_fy_mean"] for x in s])     # from the wall's momentum change
    fy_arb = np.mean([x["top_fy"] for x in s])          # from the contact impulses
    assert fy_mom == pytest.approx(target, rel=0.02)
    assert fy_arb == pytest.approx(target, rel=0.08)
    # the snapshot's contacts on the top-wall grains add up to the same force
    snap = e.snapshot()
    top = np.flatnonzero(snap.kind == 1)[-len(system.walls[1].x):]
    a, b = snap.contact_pairs.T
    f = snap.contact_forces[np.isin(b, top)].sum(0) - snap.contact_forces[np.isin(a, top)].sum(0)
    assert f[1] == pytest.approx(e.sample()["top_fy"], rel=1e-6, abs=1e-9)


def test_snapshot_contacts_are_consistent():
    spec = _small(lees_edwards=True)
    e = create_engine("pymunk", build_system(spec), spec.numerics)
    e.step(1500)
    snap = e.snapshot()
    a, b = snap.contact_pairs.T
    assert len(a) > snap.n_grains // 2
    assert np.all(a != b)
    # branch vectors are short (through the periodic image) and about r_a + r_b long
    dist = np.hypot(*snap.contact_branches.T)
    assert np.all(dist <= (snap.radii[a] + snap.radii[b]) * (1 + 1e-6))
    assert np.all(dist >= 0.9 * (snap.radii[a] + snap.radii[b]))
    # repulsive: the force of a on b points from a to b (friction <= mu)
    fn = np.einsum("ij,ij->i", snap.contact_forces, snap.contact_branches) / dist
    br, fo = snap.contact_branches, snap.contact_forces
    ft = np.abs(br[:, 0] * fo[:, 1] - br[:, 1] * fo[:, 0]) / dist
    assert np.all(a < b) and np.all(np.diff(a) >= 0)
    assert np.all(fn >= -1e-12 * np.abs(fn).max())
    assert np.all(ft <= 0.5 * fn * (1 + 1e-6) + 1e-12 * np.abs(fn).max())
    # grains inside the cell
    assert np.all((snap.positions[:, 0] >= 0) & (snap.positions[:, 0] < snap.box.lx))


def test_same_seed_same_run_other_seed_other_run():
    def run(seed):
        spec = _small(seed=seed)
        e = create_engine("pymunk", build_system(spec), spec.numerics)
        e.step(800)
        return e.snapshot().to_arrays()
    a, b, c = run(1), run(1), run(2)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert not np.array_equal(a["positions"], c["positions"])


@pytest.mark.parametrize("lees_edwards", [False, True])
def test_restored_engine_continues_like_a_restored_engine(lees_edwards):
    """state() -> restore is deterministic: two restores continue bit for bit alike."""
    spec = _small(lees_edwards=lees_edwards)
    e = create_engine("pymunk", build_system(spec), spec.numerics)
    e.step(700)
    st = e.state()
    e1, e2 = restore_engine("pymunk", st, spec.numerics), restore_engine("pymunk", dict(st), spec.numerics)
    e1.step(500)
    e2.step(500)
    s1, s2 = e1.snapshot().to_arrays(), e2.snapshot().to_arrays()
    for k in s1:
        assert np.array_equal(s1[k], s2[k]), k
    # and the restored state is the saved one
    assert np.array_equal(restore_engine("pymunk", st, spec.numerics).state()["dyn_pos"], st["dyn_pos"])


def test_lees_edwards_barostat_holds_the_pressure_and_the_cell_does_not_drift():
    spec = _small({"inertial_number": 0.1}, lees_edwards=True)
    system = build_system(spec)
    e = create_engine("pymunk", system, spec.numerics)
    e.step(3000)
    e.sample()
    s = [e.sample() for _ in range(200) if e.step(10) is None]
    syy = np.mean([x["sigma_yy"] for x in s])
    assert syy == pytest.approx(spec.flow.pressure, rel=0.1)
    snap = e.snapshot()                     # SI; mean peculiar velocity stays zero (no drift)
    fl = snap.kind == 0
    y = snap.positions[fl, 1] - 0.5 * snap.box.ly
    u = snap.velocities[fl, 0] - snap.box.shear_rate * y
    v_scale = snap.box.shear_rate * snap.box.ly
    assert abs(np.average(u, weights=snap.masses[fl])) < 1e-6 * v_scale
    assert abs(np.average(snap.velocities[fl, 1], weights=snap.masses[fl])) < 0.01 * v_scale
    assert 0.7 < np.mean([x["solid_fraction"] for x in s]) < 0.85


def test_mu_at_I_005_lees_edwards():
    """~500 grains, homogeneous shear at I = 0.05: mu in [0.29, 0.37] (paper: 0.343)."""
    spec = RunSpec(flow=PlaneShearSpec(n_grains=500, inertial_number=0.05, lees_edwards=True), seed=1)
    e = create_engine("pymunk", build_system(spec), spec.numerics)
    n = int(6.0 / spec.flow.shear_rate / (spec.numerics.dt_t0 * spec.flow.t0))
    e.step(n // 3)                                   # 2 strain units of start-up
    e.sample()
    s = [e.sample() for _ in range(n // 3 // 20) if e.step(40) is None]
    mu = abs(np.mean([x["sigma_xy"] for x in s])) / np.mean([x["sigma_yy"] for x in s])
    assert 0.29 <= mu <= 0.37, mu


def test_poiseuille_runs_and_walls_hold():
    spec = RunSpec(flow=PoiseuilleSpec(n_grains=300, body_force=20.0, strain=1.0), seed=2)
    system = build_system(spec)
    e = create_engine("pymunk", system, spec.numerics)
    e.step(2500)
    s = e.sample()
    assert s["vx_mean"] > 0                          # driven along +x
    snap = e.snapshot()
    fl = snap.kind == 0
    assert np.all(snap.positions[fl, 1] > snap.box.y0) and np.all(snap.positions[fl, 1] < snap.box.y0 + snap.box.ly)
    # wall grains of diameter 2 d
    assert np.mean(snap.radii[~fl]) == pytest.approx(D, rel=0.1)


def _seam_and_bulk_dv(e, snap):
    """Mean |relative normal velocity| of the contacts across a periodic seam and of the others."""
    fl = snap.kind == 0
    a, b = snap.contact_pairs.T
    ok = fl[a] & fl[b]
    a, b, br = a[ok], b[ok], snap.contact_branches[ok]
    box = snap.box
    d = snap.positions[b] - snap.positions[a]
    seam = np.linalg.norm(d - br, axis=1) > 1e-6 * box.lx
    vb = snap.velocities[b].copy()
    if box.periodic_y:               # b's image above (k = 1) or below (k = -1) moves faster
        k = np.round((br[:, 1] - d[:, 1]) / box.ly)
        vb[:, 0] += k * box.shear_rate * box.ly
        vb[:, 1] += k * e.hdot * e._L / e._T
    n = br / np.linalg.norm(br, axis=1)[:, None]
    dv = np.abs(((vb - snap.velocities[a]) * n).sum(1))
    return dv[seam].sum(), seam.sum(), dv[~seam].sum(), (~seam).sum()


@pytest.mark.parametrize("lees_edwards", [False, True])
def test_seam_contacts_are_not_hotter_than_the_bulk(lees_edwards):
    """Contacts across the periodic seams move like the bulk ones (dense flow, small I).

    A ghost solved as a separate body and folded into its grain after the step left a
    residual normal velocity at every seam contact: their mean |dv| was 25-30x the bulk's.
    """
    spec = RunSpec(flow=PlaneShearSpec(n_grains=400, inertial_number=0.02, lees_edwards=lees_edwards), seed=1)
    e = create_engine("pymunk", build_system(spec), spec.numerics)
    spu = int(1.0 / spec.flow.shear_rate / (spec.numerics.dt_t0 * spec.flow.t0))   # steps per strain
    e.step(spu)
    acc = np.zeros(4)
    for _ in range(20):
        e.step(spu // 40)
        acc += _seam_and_bulk_dv(e, e.snapshot())
    assert acc[1] > 100 and acc[3] > 2000                 # enough contacts of both kinds
    ratio = (acc[0] / acc[1]) / (acc[2] / acc[3])
    assert ratio < (3.0 if lees_edwards else 2.0), ratio


def test_direct_velocity_view_is_the_bodies_velocities(monkeypatch):
    """Fast steps read and write velocities and spins in Chipmunk's body structs
    (_map_velocities): the view agrees with pymunk for every body, a write reaches the body,
    and a wrong layout is refused."""
    from dem_reference.engines import pymunk_engine
    spec = RunSpec(flow=PlaneShearSpec(n_grains=400, inertial_number=0.05, lees_edwards=True), seed=1)
    e = create_engine("pymunk", build_system(spec), spec.numerics)
    e.step(30)
    want = np.array([(b.velocity.x, b.velocity.y, b.angular_velocity) for b in e._rbody])
    assert np.abs(want).sum() > 0
    assert np.array_equal(e._R[e._rix], want)
    b = e._rbody[e._nw]
    e._R[e._rix[e._nw]] = (1.5, -2.5, 3.5)
    assert (b.velocity.x, b.velocity.y, b.angular_velocity) == (1.5, -2.5, 3.5)
    monkeypatch.setattr(pymunk_engine, "_RAW_W", pymunk_engine._RAW_W - 1)
    with pytest.raises(RuntimeError, match="cpBody layout"):
        e._map_velocities()


def test_seam_filter_with_hash_collisions_gives_the_same_run(monkeypatch):
    """The seam impulse filters the contacts with a hash of the body ids (_hash_ids): a hash
    with collisions (its candidates then checked) gives the same trajectory, bit for bit."""
    from dem_reference.engines import pymunk_engine
    spec = RunSpec(flow=PlaneShearSpec(n_grains=400, inertial_number=0.05, lees_edwards=True), seed=1)

    def run():
        e = create_engine("pymunk", build_system(spec), spec.numerics)
        e.step(300)
        return e, e.state()
    e0, s0 = run()
    assert e0._yexact
    orig = pymunk_engine.PymunkEngine._hash_ids

    def colliding(self):
        orig(self)
        self._yexact, self._yhash = False, (6, 3)           # 8 slots for hundreds of bodies
        self._ytab = np.zeros(8, np.int8)
    monkeypatch.setattr(pymunk_engine.PymunkEngine, "_hash_ids", colliding)
    e1, s1 = run()
    assert not e1._yexact and e1._ytab.all()
    for k in ("dyn_pos", "dyn_vel", "dyn_omega", "dyn_ly", "dyn_hdot", "dyn_acc"):  # acc: the virial
        assert np.array_equal(s0[k], s1[k]), k


def test_position_view_and_raw_joints(monkeypatch):
    """Sync steps read and write every body in the view of the body structs (_map_positions):
    it agrees with pymunk's position, velocity, spin and angle, a position written in it is
    the body's (transform included), and a wrong layout is refused. The ghosts' joints
    (Chipmunk constraints without pymunk objects) are in the space exactly while their ghost
    is active, and the mass of a grain is shared among its bodies."""
    from dem_reference.engines import pymunk_engine
    from pymunk._chipmunk_cffi import lib
    spec = RunSpec(flow=PlaneShearSpec(n_grains=400, inertial_number=0.05, lees_edwards=True), seed=1)
    e = create_engine("pymunk", build_system(spec), spec.numerics)
    e.step(500)
    A = e._R[e._rix_read]
    c, v, w = e._cx, e._cvx, e._cw
    want = np.array([(b.position.x, b.position.y, b.velocity.x, b.velocity.y, b.angular_velocity)
                     for b in e._rbody])
    assert np.array_equal(A[:, [c, c + 1, v, v + 1, w]], want)
    assert np.array_equal(e._R[e._rix_rot[:, 0]], [b.angle for b in e._rbody])
    b = e._rbody[e._nw]
    e._R[e._rix_pw[e._nw]] = (2.5, 3.5, 2.5, 3.5)
    assert tuple(b.position) == (2.5, 3.5)
    assert tuple(b.local_to_world((0.0, 0.0))) == (2.5, 3.5)
    sp = e.space._space
    for k in range(len(e._g_active)):
        jj = e._g_joint[k]
        assert (jj is not None) == bool(e._g_active[k])
        for j in jj or ():
            assert lib.cpSpaceContainsConstraint(sp, j)
    for i in np.unique(e._ag):
        n = 1 + e._nimg[i] + e._ny[i]
        assert e._rbody[e._nw + i].mass == pytest.approx(e.m[i] / n, rel=1e-15)
    monkeypatch.setattr(pymunk_engine, "_RAW_T", pymunk_engine._RAW_T + 1)
    with pytest.raises(RuntimeError, match="cpBody layout"):
        e._map_velocities()
