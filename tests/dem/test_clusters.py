"""Jammed clusters on synthetic velocity fields with a known answer."""

from collections import defaultdict

import numpy as np
import pytest

from dem_reference.clusters import (ClusterProtocol, cluster_profile, cluster_stats, find_clusters,
                                    snapshot_clusters, stack_stats, synthetic_shear)

EDGE = ClusterProtocol(connectivity="edge")
from dem_reference.snapshot import FLOWING, WALL, Box, Snapshot


def _rot(w, rel):
    """omega x rel for a scalar (or per-grain) omega."""
    return np.asarray(w)[..., None] * np.column_stack([-rel[:, 1], rel[:, 0]])


def _core(c, mask):
    """Grains of ``mask`` that are vertices of a triangle lying wholly inside ``mask``."""
    t = c.real_index[c.triangles]
    return set(np.unique(t[mask[t].all(axis=1)]).tolist())


def _cluster_sets(c):
    return [set(c.member_grain[c.member_cluster == k].tolist()) for k in range(len(c.sizes))]


def test_rigid_patches_in_a_scrambled_rest_are_exactly_the_clusters():
    """Two disk patches move with one rigid field V + omega x r (large translation and
    rotation); the rest moves with the same field plus s_i e_x, s_i = (c_i + 2) W
    + noise, c_i in {0, 1, 2} the three-colouring of the triangular lattice, plus random
    noise along y. Every lattice triangle has one horizontal edge: between two rest
    grains |dv| = |s_i - s_j| >= 0.9 W, between patch and rest |dv| = s_q >= 1.9 W, and
    a patch-patch horizontal edge leaves two patch-rest edges with |dv| = s_q / 2 >= 0.9 W.
    The mean is below 0.9 W (checked), so no triangle touching the rest is jammed and
    patch edges are exactly rigid: the clusters are exactly the patches. (A smooth
    sheared or dilating rest cannot do this: its mismatch at the patch rim grows with
    the patch size and pushes the mean above the rest's own |dv|.) The frame of wall
    grains keeps the convex hull's slivers out.
    """
    rng = np.random.default_rng(5)
    nx, ny = 50, 40
    p, _, r, b = synthetic_shear(nx, ny, d=1.0, jitter=0.0, seed=3)
    box = Box(b.lx, b.ly, periodic_x=False, periodic_y=False)
    j, i = np.divmod(np.arange(nx * ny), nx)
    colour = (i - j // 2 - j) % 3
    kind = np.where((p[:, 0] < 1.5) | (p[:, 0] > b.lx - 1.5) | (p[:, 1] < 1.5) | (p[:, 1] > b.ly - 1.5),
                    WALL, FLOWING)
    centres = np.array([[13.0, 0.5 * b.ly], [37.0, 0.5 * b.ly]])
    dist = np.linalg.norm(p[:, None] - centres[None], axis=2)
    patch = np.where(dist.min(axis=1) <= 10.0, dist.argmin(axis=1), -1)
    w = 1.0
    v = np.array([3.0, -1.0]) + _rot(0.8, p - p.mean(axis=0))
    rest = patch < 0
    v[rest, 0] += (colour[rest] + 2) * w + rng.uniform(-0.05, 0.05, rest.sum()) * w
    v[rest, 1] += rng.uniform(-0.1, 0.1, rest.sum()) * w
    c = find_clusters(p, v, r, box, kind)
    assert c.threshold[0] < 0.9 * w  # the premise
    assert len(c.sizes) == 2
    got = sorted(_cluster_sets(c), key=min)
    want = sorted((set(np.flatnonzero(patch == k).tolist()) for k in (0, 1)), key=min)
    assert got == want
    # the criterion really depends on normal velocities: the patches' own relative
    # velocities (rotation) are far above the mean
    pe = patch[c.real_index[c.edges]]
    inner = (pe[:, 0] == pe[:, 1]) & (pe[:, 0] >= 0)
    vv = v[c.real_index[c.edges]]
    assert np.percentile(np.linalg.norm(vv[inner, 1] - vv[inner, 0], axis=1), 50) > 0.5 * w


@pytest.mark.parametrize("periodic_x", [False, True])
def test_one_rigid_body_is_one_cluster(periodic_x):
    rng = np.random.default_rng(1)
    p, _, r, b = synthetic_shear(24, 20, d=1e-3, jitter=0.2, seed=2)
    box = Box(b.lx, b.ly, periodic_x=periodic_x)
    omega = 0.0 if periodic_x else 3.0  # a rotation is not x-periodic
    v = rng.normal(0, 0.1, 2) + _rot(omega, p - p.mean(axis=0))
    c = find_clusters(p, v, r, box)
    assert c.jammed.all()
    assert c.sizes.tolist() == [len(p)]
    st = cluster_stats(c)
    assert st.n_clusters == 1 and st.largest_n == len(p) and st.n_weighted == len(p)
    assert st.ell_mean == pytest.approx(np.sqrt(len(p)) * 2 * r.mean())
    if periodic_x:
        assert st.largest_extent[0] == pytest.approx(box.lx, rel=0.05)


def test_bi_periodic_translation_is_one_cluster_spanning_the_cell():
    p, _, r, box = synthetic_shear(20, 20, d=1.0, seed=8, x_offset=3.3, shear_rate=0.0)
    c = find_clusters(p, np.tile([0.4, -0.2], (len(p), 1)), r, box)
    assert c.sizes.tolist() == [len(p)]
    assert np.allclose(cluster_stats(c).largest_extent, [box.lx, box.ly], rtol=0.08)


def test_affine_shear_jams_only_triangles_the_criterion_allows():
    """v = gdot (y - ly/2) e_x in a Lees-Edwards cell (offset and image velocity).

    Then dv_ij = gdot r_x r_y / |r| exactly, also across the seam. With m the mean |dv|,
    an edge can be below m only if min(|r_x|, |r_y|) < c = sqrt(2) m / gdot (as
    |r_x r_y| / |r| >= min / sqrt(2)): it is near-horizontal (H) or near-vertical (V).
    Two of a triangle's edges share a class, say H, and the third is their sum, so the
    triangle's y extent is < 2c. Hence every jammed triangle has
    min(x extent, y extent) < 2 sqrt(2) m / gdot, while many triangles exceed it.
    """
    gdot = 2.0
    p, _, r, box = synthetic_shear(30, 30, d=1.0, shear_rate=gdot, jitter=0.4, seed=4, x_offset=7.3)
    v = np.column_stack([gdot * (p[:, 1] - box.ly / 2), np.zeros(len(p))])
    c = find_clusters(p, v, r, box)
    assert len(c.triangles) == 2 * len(p) and len(c.edges) == 3 * len(p)  # torus: Euler
    rij = c.points[c.edges[:, 1]] - c.points[c.edges[:, 0]]
    pred = gdot * rij[:, 0] * rij[:, 1] / np.hypot(rij[:, 0], rij[:, 1])
    np.testing.assert_allclose(c.edge_dv, pred, rtol=0, atol=1e-12)
    m = c.threshold[0]
    assert m == pytest.approx(np.abs(pred).mean())
    np.testing.assert_array_equal(c.jammed, (np.abs(pred)[c.triangle_edges] < m).all(axis=1))
    pts = c.points[c.triangles]
    width = (pts.max(axis=1) - pts.min(axis=1)).min(axis=1)
    bound = 2 * np.sqrt(2) * m / gdot
    assert c.jammed.sum() > 10
    assert width[c.jammed].max() < bound
    assert (width >= bound).mean() > 0.2


def _patch_across_seam(box, centre, seed):
    """Jittered lattice; a rigid disk patch at ``centre`` (minimum image), random rest."""
    rng = np.random.default_rng(seed)
    p, _, r, _ = synthetic_shear(30, 30, d=1.0, jitter=0.1, seed=seed)
    rel = p - centre
    k = np.round(rel[:, 1] / box.ly) if box.periodic_y else np.zeros(len(p))
    rel[:, 0] -= k * box.x_offset
    rel[:, 1] -= k * box.ly
    rel[:, 0] -= np.round(rel[:, 0] / box.lx) * box.lx
    patch = np.hypot(rel[:, 0], rel[:, 1]) <= 7.0
    v = rng.normal(0, 5.0, p.shape)
    v[patch] = np.array([1.0, -0.5]) + _rot(0.7, rel[patch])
    v[:, 0] += k * box.shear_rate * box.ly  # grains reached through the seam: image velocity
    return p, v, r, patch


@pytest.mark.parametrize("seam", ["x", "lees-edwards"])
def test_patch_straddling_a_seam_is_one_cluster(seam):
    _, _, _, b = synthetic_shear(30, 30, d=1.0)
    if seam == "x":
        box, centre = Box(b.lx, b.ly, periodic_x=True), np.array([0.0, b.ly / 2])
    else:
        box = Box(b.lx, b.ly, periodic_x=True, periodic_y=True, x_offset=11.7, shear_rate=0.8)
        centre = np.array([0.0, 0.0])  # straddles both seams
    p, v, r, patch = _patch_across_seam(box, centre, seed=6)
    c = find_clusters(p, v, r, box)
    inside = patch[c.real_index[c.triangles]].all(axis=1)
    assert inside.sum() > 100
    assert c.jammed[inside].all()
    assert len(np.unique(c.triangle_cluster[inside])) == 1
    # control: without the periodic images (or the image velocity) the patch falls apart
    broken = (Box(b.lx, b.ly, periodic_x=False) if seam == "x" else
              Box(b.lx, b.ly, periodic_x=True, periodic_y=True, x_offset=11.7, shear_rate=0.0))
    c2 = find_clusters(p, v, r, broken)
    inside2 = patch[c2.real_index[c2.triangles]].all(axis=1)
    assert len(np.unique(c2.triangle_cluster[inside2 & c2.jammed])) >= 2


def test_clusters_match_a_plain_python_flood_fill():
    """Edge connectivity (the vertex flood fill is in test_cluster_protocol.py)."""
    p, v, r, box = synthetic_shear(16, 16, d=1.0, seed=11, x_offset=4.1)
    c = find_clusters(p, v, r, box, protocol=EDGE)
    by_edge = defaultdict(list)
    for t in np.flatnonzero(c.jammed):
        for e in c.triangle_edges[t]:
            by_edge[e].append(t)
    seen, sets = set(), []
    for t0 in np.flatnonzero(c.jammed):
        if t0 in seen:
            continue
        stack, grains = [t0], set()
        seen.add(t0)
        while stack:
            t = stack.pop()
            grains |= set(c.real_index[c.triangles[t]].tolist())
            for e in c.triangle_edges[t]:
                for u in by_edge[e]:
                    if u not in seen:
                        seen.add(u)
                        stack.append(u)
        sets.append(grains)
    assert sorted(map(sorted, sets)) == sorted(map(sorted, _cluster_sets(c)))
    assert sorted(c.sizes.tolist(), reverse=True) == c.sizes.tolist()
    n = c.sizes.astype(float)
    st = cluster_stats(c)
    assert st.n_weighted == pytest.approx((n**2).sum() / n.sum())
    assert st.n_mean == pytest.approx(n.mean()) and st.n_std == pytest.approx(n.std())
    assert st.ell_weighted == pytest.approx((n * np.sqrt(n)).sum() / n.sum() * c.d)


def test_layer_threshold_and_profile():
    p, v, r, box = synthetic_shear(20, 20, d=1.0, seed=12, x_offset=2.0)
    edges = np.linspace(0, box.ly, 5)
    c = find_clusters(p, v, r, box, layer_edges=edges)
    mid = np.mod(c.points[c.edges, 1].mean(axis=1), box.ly)
    cen = np.mod(c.points[c.triangles, 1].mean(axis=1), box.ly)
    for k in range(4):
        inl = (mid >= edges[k]) & (mid < edges[k + 1])
        tri = (cen >= edges[k]) & (cen < edges[k + 1])
        assert np.allclose(c.threshold[tri], np.abs(c.edge_dv[inl]).mean())
    whole = cluster_profile(c, [0, box.ly])
    st = cluster_stats(c)
    assert whole.n_m[0] == pytest.approx(st.n_weighted)
    assert whole.ell_m[0] == pytest.approx(st.ell_weighted)
    prof = cluster_profile(c, edges)
    assert prof.members.sum() == len(c.member_grain)


def test_walls_excluded_by_default():
    p, v, r, b = synthetic_shear(20, 20, d=1.0, seed=13)
    box = Box(b.lx, b.ly, periodic_x=True)
    kind = np.where((p[:, 1] < 2.0) | (p[:, 1] > b.ly - 2.0), WALL, FLOWING)
    v[kind == WALL] = 0.0  # walls move rigidly: their edges have dv = 0
    c = find_clusters(p, v, r, box, kind)
    wall_tri = (kind[c.real_index[c.triangles]] == WALL).any(axis=1)
    assert not c.jammed[wall_tri].any()
    assert c.threshold[0] == pytest.approx(np.abs(c.edge_dv[c.edge_included]).mean())
    assert not np.isin(c.member_grain, np.flatnonzero(kind == WALL)).any()
    c_all = find_clusters(p, v, r, box, kind, include_walls=True)
    assert c_all.jammed[wall_tri].any()


def test_shuffled_velocities_give_the_random_floor():
    """A rigid patch (a minority of every layer) in a random rest: shuffling the
    fluctuations within layers scatters the patch's velocity, and its cluster goes.
    Edge connectivity: vertex clusters of uncorrelated kinematics on 1,600 grains are
    already comparable to the patch."""
    rng = np.random.default_rng(5)
    p, _, r, b = synthetic_shear(40, 40, d=1.0, jitter=0.1, seed=3)
    box = Box(b.lx, b.ly, periodic_x=False)
    v = rng.normal(0, 1.0, p.shape)
    big = np.hypot(*(p - [b.lx / 2, b.ly / 2]).T) < 8
    v[big] = [0.3, 0.1]
    c = find_clusters(p, v, r, box, protocol=EDGE)
    s1, s1b, s2 = (find_clusters(p, v, r, box, shuffle_seed=k, protocol=EDGE) for k in (1, 1, 2))
    assert c.sizes[0] >= 0.9 * big.sum()
    assert s1.sizes[0] < 0.3 * c.sizes[0] and s2.sizes[0] < 0.3 * c.sizes[0]
    np.testing.assert_array_equal(s1.sizes, s1b.sizes)
    assert not np.array_equal(s1.edge_dv, s2.edge_dv)
    assert np.sort(np.abs(s1.edge_dv)).sum() > 0


def test_snapshot_wrapper_and_folding():
    p, v, r, box = synthetic_shear(12, 12, d=1.0, seed=14, x_offset=1.5, shear_rate=0.5)
    n = len(p)
    snap = Snapshot(0.0, p, v, np.zeros(n), r, np.ones(n), np.zeros(n, int), box)
    a = snapshot_clusters(snap)
    # the same grains described one period up (Lees-Edwards image) give the same answer
    p2, v2 = p.copy(), v.copy()
    p2[:5, 1] += box.ly
    p2[:5, 0] += box.x_offset
    v2[:5, 0] += box.shear_rate * box.ly
    b = find_clusters(p2, v2, r, box)
    np.testing.assert_allclose(np.sort(np.abs(a.edge_dv)), np.sort(np.abs(b.edge_dv)), atol=1e-12)
    np.testing.assert_array_equal(a.sizes, b.sizes)


@pytest.mark.parametrize("change, match", [
    (dict(positions=np.zeros((5, 3))), r"positions must have shape \(n, 2\), got \(5, 3\)"),
    (dict(velocities=np.zeros((4, 2))), r"velocities must have shape \(\d+, 2\), got \(4, 2\)"),
    (dict(radii=-1.0), r"radii must be > 0, got -1.0"),
    (dict(positions=np.zeros((0, 2)), velocities=np.zeros((0, 2)), radii=np.zeros(0)),
     "at least 3 grains.*got 0"),
    (dict(positions=np.nan), "positions must be finite, got nan"),
    (dict(layer_edges=[1.0, 0.5]), "layer_edges must be >= 2 strictly increasing"),
    (dict(kind=np.full(3, WALL)), r"kind must have shape"),
])
def test_bad_input_raises_naming_the_value(change, match):
    p, v, r, box = synthetic_shear(4, 4, d=1.0, seed=0)
    args = dict(positions=p, velocities=v, radii=r, box=box)
    for k, val in change.items():
        args[k] = np.broadcast_to(val, np.shape(args[k])).copy() if np.ndim(val) == 0 else val
    with pytest.raises(ValueError, match=match):
        find_clusters(**args)


def test_all_walls_and_bad_profile_edges_raise():
    p, v, r, box = synthetic_shear(4, 4, d=1.0, seed=0)
    with pytest.raises(ValueError, match="at least 3 included.*got 0"):
        find_clusters(p, v, r, box, np.full(len(p), WALL))
    c = find_clusters(p, v, r, box)
    with pytest.raises(ValueError, match="edges must be >= 2 strictly increasing"):
        cluster_profile(c, [0.0])
    with pytest.raises(ValueError, match="even ny"):
        synthetic_shear(4, 3)
    with pytest.raises(TypeError, match="box must be a dem_reference.snapshot.Box, got tuple"):
        find_clusters(p, v, r, (1.0, 1.0))
    with pytest.raises(ValueError, match="non-empty sequence of ClusterStats, got 0"):
        stack_stats([])


def test_stack_stats_makes_time_series():
    p, v, r, box = synthetic_shear(10, 10, d=1.0, seed=1)
    st = [cluster_stats(find_clusters(p, v, r, box, shuffle_seed=k)) for k in range(3)]
    ts = stack_stats(st)
    assert ts["n_weighted"].shape == (3,) and ts["largest_extent"].shape == (3, 2)
    assert ts["n_clusters"].tolist() == [s.n_clusters for s in st]
