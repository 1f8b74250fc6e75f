"""LAMMPS adapter: contact model, contact extraction conventions, Lees-Edwards shear.

Skipped when the ``lammps`` module is not installed (``pip install lammps``), except the
test of the install message. The physics run (600 grains, Lees-Edwards, I = 0.05) is
shared by several tests through a module fixture (~15 s on one core).
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dem_reference.engines import lammps_engine as le
from dem_reference.flows import System, build_system
from dem_reference.measure import block_average, layer_edges, layer_profiles, love_weber_stress
from dem_reference.params import GrainSpec, PlaneShearSpec, PoiseuilleSpec, RunSpec
from dem_reference.snapshot import FLOWING, WALL

try:
    le.load_lammps()
    HAVE_LAMMPS = True
except ImportError:
    HAVE_LAMMPS = False

needs_lammps = pytest.mark.skipif(not HAVE_LAMMPS, reason="lammps is not installed (pip install lammps)")

D, RHO, P = 1.0e-3, 2500.0, 1000.0
T0 = D * math.sqrt(RHO / P)


def two_grain_system(pos, vel, *, lx=20 * D, ly=20 * D, restitution=0.5, friction=0.5,
                     x_offset=0.0, shear_rate=0.0, radii=(0.5 * D, 0.5 * D)) -> System:
    """Two grains in a big Lees-Edwards box whose barostat is switched off (huge time)."""
    r = np.asarray(radii, float)
    return System(lx=lx, ly=ly, periodic_y=True, shear_rate=shear_rate,
                  positions=np.asarray(pos, float), velocities=np.asarray(vel, float),
                  omega=np.zeros(2), radii=r, masses=RHO * np.pi * r**2, friction=friction,
                  restitution=restitution, pressure=P, diameter=D, density=RHO, dt=1e-3 * T0,
                  barostat_time=1e12 * T0, x_offset=x_offset)


def test_missing_lammps_says_how_to_install(monkeypatch):
    monkeypatch.setattr(le, "_lammps_module", None)
    monkeypatch.setitem(sys.modules, "lammps", None)        # import lammps -> ImportError
    with pytest.raises(ImportError, match=r"pip install lammps.*\.\[lammps\]"):
        le.load_lammps()


@needs_lammps
@pytest.mark.parametrize("e", [0.5, 0.8])
def test_binary_collision_restitution(e):
    v0 = 0.05 * D / T0
    s = two_grain_system([[8 * D, 10 * D], [10 * D, 10 * D]], [[v0, 0.0], [-v0, 0.0]], restitution=e)
    eng = le.LammpsEngine(s)
    before = eng.snapshot().velocities
    for _ in range(200):                                    # until they have separated again
        eng.step(100)
        sn = eng.snapshot()
        gap = np.diff(sn.positions[:, 0])[0] - D
        if gap > 0.1 * D and sn.velocities[1, 0] > sn.velocities[0, 0]:
            break
    else:
        pytest.fail("the grains did not collide and separate")
    rel_before = before[1, 0] - before[0, 0]
    rel_after = sn.velocities[1, 0] - sn.velocities[0, 0]
    assert -rel_after / rel_before == pytest.approx(e, abs=0.01)
    assert np.sum(sn.masses * sn.velocities[:, 0]) == pytest.approx(0.0, abs=1e-12 * RHO * D**2 * v0)


def _contact(sn):
    assert len(sn.contact_pairs) == 1, f"expected one contact, got {len(sn.contact_pairs)}"
    return sn.contact_pairs[0], sn.contact_forces[0], sn.contact_branches[0]


@needs_lammps
@pytest.mark.parametrize("where", ["inside", "x-seam", "lees-edwards-seam"])
def test_contact_force_sign_and_branch(where):
    """Force a exerts on b (repulsive: along a -> b), branch a -> b through the image."""
    delta = 0.01 * D                                         # overlap
    lx = ly = 20 * D
    off = 0.0
    if where == "inside":
        pos = [[8 * D, 9 * D], [8 * D + 0.6 * (D - delta), 9 * D + 0.8 * (D - delta)]]
    elif where == "x-seam":
        pos = [[0.2 * D, 5 * D], [lx + 0.2 * D - (D - delta), 5 * D]]
    else:   # b sits just above the top seam, i.e. its image below is at the bottom
        off = 7.3 * D
        pos = [[3 * D, ly - 0.3 * D], [3 * D - off + 0.0, (D - delta) - 0.3 * D]]
    s = two_grain_system(pos, np.zeros((2, 2)), x_offset=off)
    sn = le.LammpsEngine(s).snapshot()
    (a, b), f, br = _contact(sn)
    assert sorted((a, b)) == [0, 1]
    # the branch is the shortest vector between the two images and has length D - delta
    assert np.hypot(*br) == pytest.approx(D - delta, rel=1e-9)
    pa, pb = sn.positions[a], sn.positions[b]
    dx = pb - pa
    if where == "lees-edwards-seam":
        k = np.round(dx[1] / ly)
        dx = dx - k * np.array([sn.box.x_offset, ly])
    dx[0] -= lx * np.round(dx[0] / lx)
    assert np.allclose(br, dx, atol=1e-9 * D)
    # repulsive Hooke force k_n delta along a -> b, k_n = P / kappa
    k_n = P / le.LammpsOptions().kappa
    assert np.dot(f, br) > 0
    assert np.allclose(f, k_n * delta * br / np.hypot(*br), rtol=1e-6)
    if where == "lees-edwards-seam":
        assert sn.box.x_offset == pytest.approx(off, rel=1e-12)


@needs_lammps
def test_tangential_force_is_on_b_and_opposes_sliding():
    """b slides along +x over a (a below): friction on b points along -x."""
    delta = 0.01 * D
    v = 0.01 * D / T0
    s = two_grain_system([[8 * D, 8 * D], [8 * D, 8 * D + D - delta]], [[0.0, 0.0], [v, 0.0]])
    eng = le.LammpsEngine(s)
    eng.step(5)
    (a, b), f, br = _contact(eng.snapshot())
    sign = 1.0 if (a, b) == (0, 1) else -1.0             # force on grain 1 = sign * f
    assert sign * f[0] < 0
    assert abs(f[0]) <= 0.5 * abs(f[1]) * (1 + 1e-9)      # Coulomb bound, mu = 0.5


@needs_lammps
def test_same_seed_same_run():
    spec = RunSpec(flow=PlaneShearSpec(n_grains=300, inertial_number=0.05, lees_edwards=True), seed=4)
    runs = []
    for _ in range(2):
        eng = le.LammpsEngine(build_system(spec))
        eng.step(400)
        runs.append(eng.snapshot())
        eng.close()
    assert np.array_equal(runs[0].positions, runs[1].positions)
    assert np.array_equal(runs[0].velocities, runs[1].velocities)
    assert np.array_equal(runs[0].contact_forces, runs[1].contact_forces)


@needs_lammps
def test_restore_continues_the_run():
    spec = RunSpec(flow=PlaneShearSpec(n_grains=300, inertial_number=0.05, lees_edwards=True), seed=5)
    eng = le.LammpsEngine(build_system(spec))
    eng.step(300)
    st = eng.state()
    eng.step(300)
    again = le.LammpsEngine.restore(st)
    assert again.steps == 300 and again.time == pytest.approx(300 * eng.dt)
    again.step(300)
    a, b = eng.snapshot(), again.snapshot()
    assert a.time == pytest.approx(b.time)
    assert np.allclose(a.positions, b.positions, atol=1e-9 * D)
    assert np.allclose(a.velocities, b.velocities, atol=1e-6 * D / T0)


@needs_lammps
def test_walls_and_poiseuille_snapshot():
    spec = RunSpec(flow=PoiseuilleSpec(n_grains=300, body_force=50.0), seed=1)
    s = build_system(spec)
    eng = le.LammpsEngine(s)
    eng.step(3000)
    sn = eng.snapshot()
    sm = eng.sample()
    n_wall = sum(len(w.radii) for w in s.walls)
    assert sn.n_grains == 300 + n_wall
    assert np.count_nonzero(sn.kind == WALL) == n_wall and np.all(sn.kind[:300] == FLOWING)
    # the bottom wall does not move; the top wall is rigid (one y) and stays above the grains
    bottom = sn.positions[300:300 + len(s.walls[0].radii)]
    top = sn.positions[300 + len(s.walls[0].radii):]
    assert np.allclose(bottom[:, 1], s.walls[0].y / 1.0, atol=1e-12)
    assert np.ptp(top[:, 1]) < 1e-9 * D
    assert sn.box.ly == pytest.approx(sm["gap"]) and sn.box.y0 == pytest.approx(s.walls[0].y)
    assert np.all(sn.positions[:300, 1] < top[0, 1])
    assert sm["vx_mean"] > 0                                     # driven along +x
    assert np.all(np.abs(sn.velocities[300:, 0]) < 1e-12)        # walls fixed along x


@needs_lammps
def test_bad_input():
    grain = GrainSpec()
    thin = build_system(RunSpec(flow=PlaneShearSpec(n_grains=400, inertial_number=0.05, lees_edwards=True,
                                                aspect_ratio=0.08), seed=0))
    with pytest.raises(ValueError, match="Lees-Edwards box too thin"):
        le.LammpsEngine(thin)
    s = build_system(RunSpec(flow=PlaneShearSpec(n_grains=400, inertial_number=0.05, lees_edwards=True), seed=0))
    with pytest.raises(ValueError, match="body force is not supported"):
        le.LammpsEngine(dataclasses.replace(s, body_force=(1.0, 0.0)))

    class FakeComm:                                   # checked before LAMMPS starts
        def Get_rank(self):
            return 0

        def Get_size(self):
            return 64
    with pytest.raises(ValueError, match="too many MPI ranks.*64 ranks"):
        le.LammpsEngine(s, comm=FakeComm())
    with pytest.raises(ValueError, match="kappa"):
        le.LammpsOptions(kappa=-1.0)
    with pytest.raises(TypeError, match="System"):
        le.LammpsEngine(grain)
    eng = le.LammpsEngine(s)
    with pytest.raises(ValueError, match="n must be an integer"):
        eng.step(-3)


# ----------------------------------------------------------------- steady Lees-Edwards shear
@pytest.fixture(scope="module")
def sheared():
    """600 grains at I = 0.05 (kappa 1e-3): 4 strain units to steady state, 6 measured."""
    flow = PlaneShearSpec(n_grains=600, inertial_number=0.05, lees_edwards=True)
    spec = RunSpec(flow=flow, seed=11)
    eng = le.LammpsEngine(build_system(spec))
    per = int(round(0.25 / (flow.shear_rate * eng.dt)))         # steps per 0.25 strain
    eng.step(16 * per)
    snaps, samples = [], []
    for _ in range(24):
        eng.step(per)
        snaps.append(eng.snapshot())
        samples.append(eng.sample())
    return flow, eng, snaps, samples


@needs_lammps
def test_lees_edwards_pressure_is_imposed(sheared):
    flow, eng, snaps, _ = sheared
    syy = np.array([love_weber_stress(s)[1, 1] for s in snaps])
    ba = block_average(syy)
    err = max(ba.stderr, 0.01 * flow.pressure)
    assert abs(ba.mean - flow.pressure) < 3 * err, (ba.mean, ba.stderr)


@needs_lammps
def test_lees_edwards_measured_shear_rate(sheared):
    flow, eng, snaps, samples = sheared
    prof = layer_profiles(snaps, layer_edges(0.0, snaps[0].box.ly, 2 * D))
    ok = np.isfinite(prof.v_x)
    slope = np.polyfit(prof.y[ok][1:-1], prof.v_x[ok][1:-1], 1)[0]
    assert slope == pytest.approx(flow.shear_rate, rel=0.08)   # transient bands: a few %
    # the imposed rate is exact: strain = gdot t
    assert samples[-1]["strain"] == pytest.approx(flow.shear_rate * eng.time * T0 / T0, rel=1e-12)


@needs_lammps
def test_lees_edwards_mu_at_I_005(sheared):
    flow, eng, snaps, _ = sheared
    sig = np.array([love_weber_stress(s) for s in snaps])
    mu = abs(sig[:, 0, 1].mean()) / sig[:, 1, 1].mean()
    assert 0.29 <= mu <= 0.37, mu
    # the engine's own pressure tensor agrees with Love-Weber on the snapshots
    assert abs(np.mean([s["sigma_xy"] for s in sheared[3]])) / flow.pressure == pytest.approx(mu, abs=0.05)


# ----------------------------------------------------------------- MPI
MPI_SCRIPT = r"""
import numpy as np
from mpi4py import MPI
from dem_reference.engines.lammps_engine import LammpsEngine
from dem_reference.flows import build_system
from dem_reference.params import PlaneShearSpec, RunSpec
spec = RunSpec(flow=PlaneShearSpec(n_grains=800, inertial_number=0.05, lees_edwards=True), seed=3)
eng = LammpsEngine(build_system(spec))
assert eng.size == MPI.COMM_WORLD.Get_size()
eng.step(300)
sn = eng.snapshot()
if eng.rank == 0:
    np.savez(OUT, positions=sn.positions, pairs=sn.contact_pairs, forces=sn.contact_forces)
"""


@needs_lammps
@pytest.mark.mpi
def test_mpi_two_ranks_match_serial(tmp_path):
    pytest.importorskip("mpi4py")
    script = tmp_path / "run.py"
    out = tmp_path / "two.npz"
    script.write_text(f"OUT = {str(out)!r}\n" + MPI_SCRIPT)
    mpiexec = Path(sys.executable).parent / "mpiexec"
    res = subprocess.run([str(mpiexec), "-n", "2", sys.executable, "-m", "mpi4py", str(script)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    two = np.load(out)
    eng = le.LammpsEngine(build_system(RunSpec(flow=PlaneShearSpec(n_grains=800, inertial_number=0.05,
                                                               lees_edwards=True), seed=3)))
    eng.step(300)
    one = eng.snapshot()
    assert np.allclose(one.positions, two["positions"], atol=1e-8 * D)
    key = lambda p: set(map(tuple, np.sort(p, axis=1)))       # noqa: E731
    assert key(one.contact_pairs) == key(two["pairs"])


@needs_lammps
def test_cli_runs_with_the_lammps_engine(tmp_path):
    """`dem-reference run ... --engine lammps` goes through the same run layer (metadata,
    snapshots, checkpoints, strain from the engine's own time step)."""
    import json

    from dem_reference.cli import main

    args = ["run", "plane-shear", "--lees-edwards", "--engine", "lammps", "--grains", "200",
            "--inertial-number", "0.05", "--seed", "3", "--no-progress", "--checkpoint-strain", "0.2"]
    assert main(args + ["--strain", "0.4", "--out", str(tmp_path / "a")]) == 0
    meta = json.loads((tmp_path / "a" / "metadata.json").read_text())
    assert meta["parameters"]["engine"] == "lammps" and meta["engine"]["engine"] == "lammps"
    assert meta["status"] == "completed"
    ts = np.load(tmp_path / "a" / "timeseries.npz")
    # strain integrates the imposed rate over the engine's time: strain = gdot * t exactly
    gdot = meta["derived"]["shear_rate_imposed"]
    assert ts["strain"][-1] == pytest.approx(gdot * ts["time"][-1], rel=1e-6)
    assert ts["strain"][-1] >= 0.4
    assert len(list((tmp_path / "a" / "snapshots").glob("snap_*.npz"))) >= 1


@needs_lammps
def test_snapshot_stress_matches_the_engine_pressure_tensor_after_barostat_steps():
    """A snapshot taken right at a barostat step (a multiple of barostat_steps) must carry
    the contact forces of the run itself. It did not when change_box came last and the
    contacts were re-computed by a `run 0` set-up: the Love-Weber mu of such snapshots
    was 0.04-0.29 against 0.29-0.45 from LAMMPS' own pressure tensor (I = 0.1)."""
    spec = RunSpec(flow=PlaneShearSpec(n_grains=600, inertial_number=0.1, lees_edwards=True), seed=1,
                   engine="lammps")
    e = le.LammpsEngine(build_system(spec))
    kb = e.options.barostat_steps
    per_strain = int(1 / spec.flow.shear_rate / e.dt)
    e.step(3 * per_strain - (3 * per_strain) % kb)  # past the compaction from phi = 0.55
    gaps = []
    for _ in range(6):
        e.step(kb * max(1, per_strain // (8 * kb)))
        smp = e.sample()
        s = love_weber_stress(e.snapshot())
        gaps.append(abs(s[0, 1] / s[1, 1] - smp["sigma_xy"] / smp["sigma_yy"]))
    # kinetic parts are defined slightly differently (local mean flow vs temp/deform):
    # measured mean gap 0.008 (600 grains); the broken snapshots were off by 0.1-0.4
    assert np.mean(gaps) < 0.03 and max(gaps) < 0.06, gaps
    e.close()
