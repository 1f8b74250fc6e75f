"""The cluster protocol (connectivity, threshold factor and scope) and the random floor,
on hand-built configurations with answers worked out by hand."""

import dataclasses
from collections import defaultdict

import numpy as np
import pytest

from dem_reference.clusters import (PAPER_HOMOGENEOUS, PAPER_PROFILE, ClusterProtocol, cluster_profile,
                                    cluster_stats, find_clusters, shuffle_fluctuations, stack_stats,
                                    synthetic_shear)
from dem_reference.snapshot import FLOWING, WALL, Box

VERTEX = ClusterProtocol(connectivity="vertex")
EDGE = ClusterProtocol(connectivity="edge")
OPEN = Box(10.0, 10.0, periodic_x=False, periodic_y=False)


def _sets(c):
    return sorted(sorted(c.member_grain[c.member_cluster == k].tolist()) for k in range(len(c.sizes)))


def _bowtie():
    """Square A B C D around its centre O: the Delaunay fan OAB, OBD, ODC, OCA. A, B, O
    at rest; C, D rotate rigidly about O at omega = 1. Then |dv| = 0 on OA, OB, AB, OC,
    OD, CD and |dv| = 1 on AC and BD (C moves along (-1, 1), D along (1, 1)): mean 1/4.
    Jammed: OAB and ODC, which share only the grain O."""
    p = np.array([[-1.0, 1.0], [-1.0, -1.0], [0.0, 0.0], [1.0, 1.0], [1.0, -1.0]]) + 5.0  # A B O C D
    v = np.zeros_like(p)
    rel = p[3:] - p[2]
    v[3:] = np.column_stack([-rel[:, 1], rel[:, 0]])
    return p, v, np.full(5, 0.4)


def test_triangles_sharing_one_grain_are_one_vertex_cluster_and_two_edge_clusters():
    p, v, r = _bowtie()
    cv = find_clusters(p, v, r, OPEN, protocol=VERTEX)
    ce = find_clusters(p, v, r, OPEN, protocol=EDGE)
    assert len(cv.triangles) == 4 and cv.threshold[0] == pytest.approx(0.25)
    jammed = sorted(sorted(t) for t in cv.triangles[cv.jammed].tolist())
    assert jammed == [[0, 1, 2], [2, 3, 4]]
    assert cv.sizes.tolist() == [5] and _sets(cv) == [[0, 1, 2, 3, 4]]
    assert ce.sizes.tolist() == [3, 3] and _sets(ce) == [[0, 1, 2], [2, 3, 4]]
    sv, se = cluster_stats(cv), cluster_stats(ce)
    assert (sv.n_clusters, sv.n_mean, sv.n_weighted, sv.largest_fraction) == (1, 5.0, 5.0, 1.0)
    assert (se.n_clusters, se.n_mean, se.n_weighted, se.largest_fraction) == (2, 3.0, 3.0, 0.6)
    assert sv.ell_weighted == pytest.approx(np.sqrt(5) * 0.8)
    assert se.ell_weighted == pytest.approx(np.sqrt(3) * 0.8)
    assert sv.protocol.startswith("vertex") and se.protocol.startswith("edge")


def test_triangles_sharing_an_edge_are_one_cluster_in_both_modes():
    """Rhombus P0 P1 P2 P3 at rest (triangles 012 and 013 share the edge 01), P4 = (3, 1)
    moving at (1, 1): its edges have |dv| = sqrt(2), 1.5/sqrt(4.25), 4.5/sqrt(10.25),
    all above the mean over the 8 edges (0.443), so only the rhombus jams."""
    p = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 1.5], [1.0, -1.5], [3.0, 1.0]]) + 3.0
    v = np.zeros_like(p)
    v[4] = [1.0, 1.0]
    for proto in (VERTEX, EDGE):
        c = find_clusters(p, v, np.full(5, 0.4), OPEN, protocol=proto)
        assert len(c.edges) == 8
        assert c.threshold[0] == pytest.approx((np.sqrt(2) + 1.5 / np.sqrt(4.25) + 4.5 / np.sqrt(10.25)) / 8)
        assert sorted(sorted(t) for t in c.triangles[c.jammed].tolist()) == [[0, 1, 2], [0, 1, 3]]
        assert c.sizes.tolist() == [4] and _sets(c) == [[0, 1, 2, 3]]
        assert cluster_stats(c).largest_fraction == pytest.approx(0.8)


def _reference_jammed(c, v, factor, layers=None):
    """The criterion in plain NumPy from positions and velocities (open box, no images)."""
    i, j = c.edges[:, 0], c.edges[:, 1]
    rij = c.points[j] - c.points[i]
    adv = np.abs(np.einsum("ij,ij->i", v[j] - v[i], rij)) / np.linalg.norm(rij, axis=1)
    if layers is None:
        thr = np.full(len(c.triangles), adv.mean())
    else:
        le = np.digitize(c.points[c.edges, 1].mean(axis=1), layers[1:-1])
        lt = np.digitize(c.points[c.triangles, 1].mean(axis=1), layers[1:-1])
        thr = np.array([adv[le == k].mean() for k in range(len(layers) - 1)])[lt]
    return (adv[c.triangle_edges] < factor * thr[:, None]).all(axis=1)


def _two_rate_shear():
    """Open jittered lattice, v_x continuous with slope 1 in the lower half, 4 above."""
    p, _, r, b = synthetic_shear(24, 24, d=1.0, jitter=0.25, seed=21)
    y, ym = p[:, 1], 0.5 * b.ly
    v = np.zeros_like(p)
    v[:, 0] = np.where(y < ym, y - ym, 4.0 * (y - ym))
    return p, v, r, Box(b.lx, b.ly, periodic_x=False, periodic_y=False), ym


def test_threshold_factor_changes_which_triplets_jam():
    p, v, r, box, _ = _two_rate_shear()
    jam = {}
    for f in (0.5, 1.0, 2.0):
        c = find_clusters(p, v, r, box, protocol=ClusterProtocol(threshold_factor=f))
        np.testing.assert_array_equal(c.jammed, _reference_jammed(c, v, f))
        jam[f] = c.jammed
    assert 0 < jam[0.5].sum() < jam[1.0].sum() < jam[2.0].sum()
    assert not (jam[0.5] & ~jam[1.0]).any() and not (jam[1.0] & ~jam[2.0]).any()


def test_threshold_scope_changes_which_triplets_jam():
    """The layer mean is lower than the system mean in the slow half and higher in the
    fast half: per-layer thresholds jam fewer slow and more fast triangles."""
    p, v, r, box, ym = _two_rate_shear()
    layers = np.array([0.0, ym, box.ly])
    sys_c = find_clusters(p, v, r, box, protocol=ClusterProtocol(threshold_scope="system"))
    lay_c = find_clusters(p, v, r, box, layer_edges=layers, protocol=ClusterProtocol(threshold_scope="layer"))
    np.testing.assert_array_equal(sys_c.jammed, _reference_jammed(sys_c, v, 1.0))
    np.testing.assert_array_equal(lay_c.jammed, _reference_jammed(lay_c, v, 1.0, layers))
    slow = sys_c.points[sys_c.triangles, 1].mean(axis=1) < ym
    assert lay_c.jammed[slow].sum() < sys_c.jammed[slow].sum()
    assert lay_c.jammed[~slow].sum() > sys_c.jammed[~slow].sum()
    assert lay_c.protocol == PAPER_PROFILE and sys_c.protocol == PAPER_HOMOGENEOUS


def test_default_protocol_is_the_papers():
    p, v, r, box, ym = _two_rate_shear()
    assert PAPER_HOMOGENEOUS == ClusterProtocol() == ClusterProtocol("vertex", 1.0, "system")
    assert PAPER_PROFILE == ClusterProtocol("vertex", 1.0, "layer")
    assert find_clusters(p, v, r, box).protocol == PAPER_HOMOGENEOUS
    assert find_clusters(p, v, r, box, layer_edges=[0.0, ym, box.ly]).protocol == PAPER_PROFILE


@pytest.mark.parametrize("kw, match", [
    (dict(connectivity="face"), r"connectivity must be one of \('vertex', 'edge'\), got 'face'"),
    (dict(threshold_scope="global"), r"threshold_scope must be one of \('system', 'layer'\), got 'global'"),
    (dict(threshold_factor=0.0), "threshold_factor must be a finite number > 0, got 0.0"),
    (dict(threshold_factor=float("nan")), "threshold_factor must be a finite number > 0, got nan"),
    (dict(threshold_factor="1"), "threshold_factor must be a finite number > 0, got '1'"),
    (dict(threshold_factor=True), "threshold_factor must be a finite number > 0, got True"),
])
def test_protocol_is_validated(kw, match):
    with pytest.raises(ValueError, match=match):
        ClusterProtocol(**kw)


def test_protocol_records_itself():
    proto = ClusterProtocol("edge", 1.5, "layer")
    assert proto.to_dict() == {"connectivity": "edge", "threshold_factor": 1.5, "threshold_scope": "layer"}
    assert ClusterProtocol.from_dict(proto.to_dict()) == proto
    assert proto.label == "edge, 1.5 x mean |dv| (layer)"
    with pytest.raises(ValueError, match=r"unknown ClusterProtocol keys \['scope'\]"):
        ClusterProtocol.from_dict({"scope": "layer"})
    with pytest.raises(dataclasses.FrozenInstanceError):
        proto.connectivity = "vertex"
    assert isinstance(ClusterProtocol(threshold_factor=2).threshold_factor, float)


def test_protocol_and_layer_edges_must_agree():
    p, v, r = _bowtie()
    with pytest.raises(ValueError, match="threshold_scope='layer' needs layer_edges"):
        find_clusters(p, v, r, OPEN, protocol=PAPER_PROFILE)
    with pytest.raises(ValueError, match="layer_edges given but protocol.threshold_scope='system'"):
        find_clusters(p, v, r, OPEN, layer_edges=[0.0, 10.0], protocol=PAPER_HOMOGENEOUS)
    with pytest.raises(TypeError, match="protocol must be a ClusterProtocol or None, got dict"):
        find_clusters(p, v, r, OPEN, protocol={"connectivity": "edge"})


def test_vertex_clusters_match_a_plain_python_flood_fill_over_grains():
    p, v, r, box = synthetic_shear(16, 16, d=1.0, seed=11, x_offset=4.1)
    c = find_clusters(p, v, r, box, protocol=VERTEX)
    nbr = defaultdict(set)
    for t in c.real_index[c.triangles[c.jammed]].tolist():
        for a in t:
            nbr[a] |= set(t)
    seen, sets = set(), []
    for g0 in sorted(nbr):
        if g0 in seen:
            continue
        stack, comp = [g0], {g0}
        while stack:
            for u in nbr[stack.pop()] - comp:
                comp.add(u)
                stack.append(u)
        seen |= comp
        sets.append(sorted(comp))
    assert sorted(sets) == _sets(c)
    assert len(c.member_grain) == len(set(c.member_grain.tolist()))  # each grain once
    # vertex clusters are unions of edge clusters: fewer, at least as large
    e = find_clusters(p, v, r, box, protocol=EDGE)
    np.testing.assert_array_equal(c.jammed, e.jammed)
    assert len(c.sizes) < len(e.sizes) and c.sizes[0] >= e.sizes[0]
    for ks in _sets(e):
        assert any(set(ks) <= set(s) for s in sets)
    st = cluster_stats(c)
    n = c.sizes.astype(float)
    assert st.n_mean == pytest.approx(n.mean()) and st.n_weighted == pytest.approx((n**2).sum() / n.sum())
    assert st.largest_fraction == pytest.approx(n[0] / len(p))
    prof = cluster_profile(c, [0.0, box.ly])
    assert prof.n_m[0] == pytest.approx(st.n_weighted) and prof.protocol == st.protocol


def test_stack_stats_refuses_mixed_protocols():
    p, v, r, box = synthetic_shear(10, 10, d=1.0, seed=1)
    st = [cluster_stats(find_clusters(p, v, r, box, protocol=pr)) for pr in (VERTEX, EDGE)]
    with pytest.raises(ValueError, match="stats must share one protocol, got"):
        stack_stats(st)
    floor = [cluster_stats(find_clusters(p, v, r, box, shuffle_seed=k)) for k in range(2)]
    assert floor[0].protocol == "vertex, 1 x mean |dv| (system), shuffled floor"
    assert stack_stats(floor)["largest_fraction"].shape == (2,)


def _layer_means(pos, vel, box, width):
    """Number-mean velocity of round(ly / width) equal layers of a y-periodic cell."""
    y = np.mod(pos[:, 1] - box.y0, box.ly)
    n_l = int(round(box.ly / width))
    lay = np.minimum((y / (box.ly / n_l)).astype(int), n_l - 1)
    return np.array([vel[lay == k].mean(axis=0) for k in range(n_l)]), lay


def test_shuffle_keeps_the_mean_profile_and_reassigns_the_fluctuations():
    """Lees-Edwards shear plus fluctuations correlated along x (dv_y = s sin(2 pi x / lx)):
    each layer's mean velocity is kept to round-off, the fluctuations move to other
    grains and lose their correlation between neighbours."""
    p, v, r, box = synthetic_shear(40, 40, d=1.0, noise=0.2, seed=31, x_offset=13.0, shear_rate=2.0)
    v[:, 1] += 3.0 * np.sin(2 * np.pi * p[:, 0] / box.lx)
    d = 2 * r.mean()
    s = shuffle_fluctuations(p, v, box, seed=4, layer_width=d)
    m0, lay = _layer_means(p, v, box, d)
    m1, _ = _layer_means(p, s, box, d)
    assert len(m0) == 35  # ly = 40 sqrt(3)/2
    np.testing.assert_allclose(m1, m0, rtol=0, atol=1e-12 * np.abs(v).max())
    assert (np.linalg.norm(s - v, axis=1) > 1e-3).mean() > 0.9
    # a global permutation of the fluctuations would move each layer's mean
    g = v.copy()
    g[np.random.default_rng(4).permutation(len(v))] = v
    assert np.abs(_layer_means(p, g, box, d)[0] - m0).max() > 1e-2
    # neighbours along a layer: their dv_y were correlated, now they are not
    order = np.lexsort((p[:, 0], lay))
    same = lay[order][1:] == lay[order][:-1]

    def corr(w):
        a, b = w[order][:-1][same, 1], w[order][1:][same, 1]
        return np.corrcoef(a, b)[0, 1]
    assert corr(v) > 0.9 and abs(corr(s)) < 0.1
    np.testing.assert_array_equal(s, shuffle_fluctuations(p, v, box, seed=4, layer_width=d))
    assert not np.array_equal(s, shuffle_fluctuations(p, v, box, seed=5, layer_width=d))


def test_shuffle_of_an_affine_field_changes_nothing():
    """Exact Lees-Edwards shear has no fluctuations, also across the seam and for grains
    given one period up (image position and velocity): the floor field is the field."""
    p, _, r, box = synthetic_shear(30, 30, d=1.0, jitter=0.3, seed=8, x_offset=5.0, shear_rate=1.5)
    v = np.column_stack([1.5 * (p[:, 1] - box.ly / 2) + 0.7, np.full(len(p), -0.2)])
    p[:7, 1] += box.ly
    p[:7, 0] += box.x_offset
    v[:7, 0] += box.shear_rate * box.ly
    s = shuffle_fluctuations(p, v, box, seed=1, layer_width=1.0)
    np.testing.assert_allclose(s, v, rtol=0, atol=1e-12 * np.abs(v).max())
    a = find_clusters(p, v, r, box)
    b = find_clusters(p, v, r, box, shuffle_seed=1)
    np.testing.assert_array_equal(a.jammed, b.jammed)
    assert b.shuffle_seed == 1 and a.shuffle_seed is None


def test_shuffle_leaves_walls_alone_and_validates():
    p, v, r, b = synthetic_shear(20, 20, d=1.0, seed=13)
    box = Box(b.lx, b.ly, periodic_x=True)
    wall = (p[:, 1] < 2.0) | (p[:, 1] > b.ly - 2.0)
    s = shuffle_fluctuations(p, v, box, seed=2, layer_width=1.0, included=~wall)
    np.testing.assert_array_equal(s[wall], v[wall])
    assert not np.allclose(s[~wall], v[~wall])
    kind = np.where(wall, WALL, FLOWING)
    c = find_clusters(p, v, r, box, kind, shuffle_seed=2, protocol=EDGE)
    assert not np.isin(c.member_grain, np.flatnonzero(wall)).any()
    with pytest.raises(ValueError, match="layer_width must be a finite number > 0 \\[m\\], got 0"):
        shuffle_fluctuations(p, v, box, seed=2, layer_width=0)
    with pytest.raises(ValueError, match=r"velocities must have shape \(400, 2\), got \(3, 2\)"):
        shuffle_fluctuations(p, v[:3], box, seed=2, layer_width=1.0)
