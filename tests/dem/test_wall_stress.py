"""Layer stress next to rough walls: a balanced contact network gives the wall traction
in every layer (the layers through the wall grains and those cut by a wall's centre line
included), and a real walled run's layer pressure is the wall's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dem_reference import runs
from dem_reference.measure import block_average, layer_edges, layer_profiles, layer_stress, love_weber_stress
from dem_reference.params import Numerics, PlaneShearSpec, RunSpec
from dem_reference.snapshot import FLOWING, WALL, Box, Snapshot

D = 1e-3
BUNDLED = Path(__file__).resolve().parents[2] / "dem_reference" / "data" / "v1" / "pois_H20_g25"


def _wall_sides(snap):
    w = snap.kind == WALL
    bottom = w & (snap.positions[:, 1] < snap.box.y0 + snap.box.ly / 2)
    return bottom, w & ~bottom


def wall_force(snap, side):
    """(2,) force [N] the grains exert on the wall grains ``side`` (a mask)."""
    pr, f = snap.contact_pairs, snap.contact_forces
    return f[side[pr[:, 1]]].sum(0) - f[side[pr[:, 0]]].sum(0)


def balanced(snap, load, seed=0):
    """The snapshot at rest with a random contact network in which every flowing grain is
    in force balance and the grains exert ``load`` [N] on the bottom wall (no torque
    balance: only sigma_xy and sigma_yy, the traction on horizontal planes, are fixed).
    Branches are the centre differences (an engine's can differ by ~1e-5 d: the centres
    at the solve)."""
    pr, m, fl = snap.contact_pairs, len(snap.contact_pairs), np.flatnonzero(snap.kind == FLOWING)
    row = np.full(snap.n_grains, -1)
    row[fl] = np.arange(len(fl))
    bottom, _ = _wall_sides(snap)
    a = np.zeros((2 * len(fl) + 2, 2 * m))
    for c, (i, j) in enumerate(pr):       # f_c: the force i exerts on j
        for k in range(2):
            for g, sgn in ((j, 1.0), (i, -1.0)):
                if row[g] >= 0:
                    a[2 * row[g] + k, 2 * c + k] += sgn
                if bottom[g]:
                    a[-2 + k, 2 * c + k] += sgn
    b = np.zeros(len(a))
    b[-2:] = load
    f0 = np.random.default_rng(seed).normal(size=2 * m) * np.abs(load).max() / 10
    f = f0 + np.linalg.lstsq(a, b - a @ f0, rcond=None)[0]
    assert np.abs(a @ f - b).max() < 1e-12 * np.abs(load).max()
    br = snap.positions[pr[:, 1]] - snap.positions[pr[:, 0]]
    br[:, 0] -= snap.box.lx * np.round(br[:, 0] / snap.box.lx)
    return Snapshot(0.0, snap.positions, 0 * snap.velocities, 0 * snap.omega, snap.radii, snap.masses,
                    snap.kind, snap.box, pr, f.reshape(m, 2), br)


def hand_built(nx=8, rows=6):
    """Walls of touching 2d grains, flowing d grains nested in the hollows between them
    and on their tops, a column stack above; contacts between near neighbours."""
    lx, rw, rf = 2 * D * nx, D, 0.5 * D
    hollow = np.sqrt((rw + rf) ** 2 - rw**2)
    xs, ys, rs, kind = [], [], [], []

    def add(x, y, r, k):
        xs.extend(np.atleast_1d(x) % lx)
        ys.extend(np.broadcast_to(y, np.shape(np.atleast_1d(x))))
        rs.extend(np.full(np.size(x), r))
        kind.extend(np.full(np.size(x), k))
    i = np.arange(nx)
    add(2 * D * i, 0.0, rw, WALL)
    add(2 * D * i + D, hollow, rf, FLOWING)                   # nested: centre below rw + rf
    add(2 * D * i, rw + rf, rf, FLOWING)
    for j in range(rows):
        add(D * np.arange(2 * nx) + 0.1 * D * (j % 2), rw + rf + (1.0 + 0.98 * j) * D, rf, FLOWING)
    top = max(ys) + rf + rw - 0.05 * D
    add(2 * D * i + 0.5 * D, top, rw, WALL)
    pos, r, kind = np.column_stack([xs, ys]), np.array(rs), np.array(kind)
    ia, ib = np.triu_indices(len(r), 1)
    br = pos[ib] - pos[ia]
    br[:, 0] -= lx * np.round(br[:, 0] / lx)
    near = (np.hypot(*br.T) < 1.05 * (r[ia] + r[ib])) & ~((kind[ia] == WALL) & (kind[ib] == WALL))
    n = len(r)
    return Snapshot(0.0, pos, np.zeros((n, 2)), np.zeros(n), r, np.pi * r**2, kind,
                    Box(lx=lx, ly=top, y0=0.0), np.column_stack([ia[near], ib[near]]),
                    np.zeros((near.sum(), 2)), br[near])


def _geometries():
    yield "hand-built", hand_built()
    if BUNDLED.is_dir():
        yield "bundled Poiseuille snapshot", runs.load_snapshot(runs.snapshot_paths(BUNDLED)[-1])[0]


@pytest.mark.parametrize("name, geometry", list(_geometries()))
def test_balanced_network_gives_the_wall_traction_in_every_layer(name, geometry):
    p, s_xy = 1000.0, -300.0      # sigma_yy = P and sigma_xy = S on every plane between the walls
    b = geometry.box
    snap = balanced(geometry, np.array([-s_xy * b.lx, -p * b.lx]))
    for e in (layer_edges(b.y0, b.y0 + b.ly, D),           # the first layer lies inside the wall grains
              layer_edges(b.y0, b.y0 + b.ly, D / 4),
              np.linspace(b.y0 - 0.3 * D, b.y0 + b.ly + 0.3 * D, 23)):   # layers cut by the centre lines
        sig = layer_stress(snap, e)
        np.testing.assert_allclose(sig[:, 1, 1], p, rtol=1e-9, err_msg=name)
        np.testing.assert_allclose(sig[:, 0, 1], s_xy, rtol=1e-9, err_msg=name)
    # a layer wholly beyond a wall's centre line has no stress; a band through it is its inside part
    out = layer_stress(snap, [b.y0 - 2 * D, b.y0 - D, b.y0 + D])
    assert np.all(np.isnan(out[0])) and out[1, 1, 1] == pytest.approx(p, rel=1e-9)
    band = love_weber_stress(snap, (b.y0 - 2 * D, b.y0 + 0.5 * b.ly), bin_width=D)
    np.testing.assert_allclose(band[[1, 0], [1, 1]], [p, s_xy], rtol=1e-9)
    prof = layer_profiles([snap, snap], np.linspace(b.y0 - 0.3 * D, b.y0 + b.ly + 0.3 * D, 23))
    np.testing.assert_allclose(prof.pressure, p, rtol=1e-9)


@pytest.fixture(scope="module")
def walled_run(tmp_path_factory):
    """Plane shear between walls of 2d grains (as in the Poiseuille runs), ~100 snapshots."""
    flow = PlaneShearSpec(n_grains=300, inertial_number=0.05, strain=5.0, wall_diameter_ratio=2.0)
    spec = RunSpec(flow=flow, numerics=Numerics(snapshot_strain=0.04, checkpoint_strain=5.0), seed=11)
    out = runs.run(spec, tmp_path_factory.mktemp("walled") / "run")
    snaps = [runs.load_snapshot(p)[0] for p in runs.snapshot_paths(out)]
    return flow, snaps[len(snaps) // 4:]


def test_walled_run_layer_pressure_is_the_wall_traction(walled_run):
    flow, snaps = walled_run
    # per snapshot, a thin layer on the bottom centre line carries the wall force (to the
    # ~1e-5 d by which the engine's branches end off the centre line: the centres at the solve)
    for s in snaps:
        bottom, _ = _wall_sides(s)
        thin = layer_stress(s, [s.box.y0, s.box.y0 + 0.1 * D])[0]
        np.testing.assert_allclose(thin[:, 1] * s.box.lx, -wall_force(s, bottom), atol=2e-3 * flow.pressure * s.box.lx)
    # fixed edges through the mean gap: the top layer is cut by the moving top wall's centre
    # line; its stress is still the top wall's traction (paired per snapshot, no bias)
    e = layer_edges(np.mean([s.box.y0 for s in snaps]), np.mean([s.box.y0 + s.box.ly for s in snaps]), D)
    sig = np.array([layer_stress(s, e) for s in snaps]) / flow.pressure
    top = np.array([wall_force(s, _wall_sides(s)[1])[1] / (flow.pressure * s.box.lx) for s in snaps])
    bot = np.array([-wall_force(s, _wall_sides(s)[0])[1] / (flow.pressure * s.box.lx) for s in snaps])
    for diff in (sig[:, -1, 1, 1] - top, sig[:, 0, 1, 1] - bot):
        ba = block_average(diff)
        assert abs(ba.mean) < 3 * ba.stderr + 0.005, (ba.mean, ba.stderr)
    # and the time-averaged layer pressure is P (the momentum balance) in every layer, up
    # to the walls, within its error bar (hard contacts: one step's impulses, ~100 % noise
    # per snapshot, correlated across the layers; the run is deterministic)
    for layer in range(sig.shape[1]):
        x = sig[:, layer, 1, 1]
        err = block_average(x).stderr
        assert abs(x.mean() - 1.0) < 4 * err, (layer, x.mean(), err)
