"""Kinematically jammed clusters from a Delaunay triangulation (paper section 2).

Pipeline of :func:`find_clusters`, on plain arrays:

1. Delaunay triangulation (``scipy.spatial.Delaunay``) of the grain centres plus
   periodic images in a margin around the cell: x images where ``periodic_x``; y images
   where ``periodic_y``, the image above (``y + ly``) shifted by ``+x_offset`` along x
   and moving ``+shear_rate * ly`` faster along x (Lees-Edwards). Each periodic triangle
   is kept once (the copy whose vertex of smallest grain index is a real grain), each
   periodic edge once; the margin is doubled until every kept circumdisk lies inside the
   imaged region, so the result is the true periodic Delaunay triangulation.
2. Per edge ``(i, j)``: ``dv_ij = (v_j - v_i) . n_ij``, ``n_ij`` the unit vector from i
   to j, with image positions and image velocities.
3. A triangle is jammed when its three ``|dv|`` are all below the threshold: the mean
   ``|dv|`` over all edges of the system (default) or over the edges of its horizontal
   layer (``layer_edges`` given; edges belong to the layer of their midpoint, triangles
   to the layer of their centroid). ``|dv| <= rtol * max|v|`` counts as zero, so that a
   rigid body, whose ``dv`` is round-off, is jammed.
4. Clusters are connected sets of jammed triangles that share an edge
   (``scipy.sparse.csgraph.connected_components``); ``n`` is the number of distinct real
   grains (images folded back), ``ell = sqrt(n) d``.

Wall grains (``kind == WALL``) are excluded by default: triangles touching one are never
jammed and edges touching one do not enter the mean.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay

from dem_reference.measure import as_array
from dem_reference.snapshot import FLOWING, Box, Snapshot

__all__ = ["Clusters", "find_clusters", "snapshot_clusters", "ClusterStats", "cluster_stats", "stack_stats",
           "ClusterProfile", "cluster_profile", "synthetic_shear"]


@dataclass(frozen=True)
class Clusters:
    """Triangulation, jammed triangles and clusters of one snapshot.

    K extended points (real grains then images), T triangles, E edges, C clusters,
    P (grain, cluster) memberships (a grain can belong to several clusters that touch it
    only at that grain).

    Attributes:
        box: The cell.
        positions: (N, 2) real grain centres folded into the cell [m].
        included: (N,) bool, grains taking part (not walls, unless included).
        d: Mean diameter of the included grains [m] (the ``d`` in ``ell = sqrt(n) d``).
        points: (K, 2) extended positions [m]; ``points[:N]`` are the real grains.
        real_index: (K,) real grain of each extended point.
        triangles: (T, 3) indices into ``points``, each periodic triangle once.
        edges: (E, 2) indices into ``points``, each periodic edge once.
        edge_dv: (E,) relative normal velocity ``(v_j - v_i) . n_ij`` [m/s].
        edge_included: (E,) bool, both ends included (these make the mean).
        triangle_edges: (T, 3) indices into ``edges``.
        threshold: (T,) the mean ``|dv|`` each triangle was compared with [m/s].
        jammed: (T,) bool.
        triangle_cluster: (T,) cluster of each triangle, -1 when not jammed.
        sizes: (C,) grains per cluster, largest first (cluster 0 is the largest).
        member_grain: (P,) grain of each membership.
        member_cluster: (P,) cluster of each membership.
    """

    box: Box
    positions: np.ndarray
    included: np.ndarray
    d: float
    points: np.ndarray
    real_index: np.ndarray
    triangles: np.ndarray
    edges: np.ndarray
    edge_dv: np.ndarray
    edge_included: np.ndarray
    triangle_edges: np.ndarray
    threshold: np.ndarray
    jammed: np.ndarray
    triangle_cluster: np.ndarray
    sizes: np.ndarray
    member_grain: np.ndarray
    member_cluster: np.ndarray

    @property
    def ell(self) -> np.ndarray:
        """(C,) cluster sizes ``sqrt(n) d`` [m]."""
        return np.sqrt(self.sizes) * self.d


def _fold(pos, vel, box: Box):
    """Fold centres into the cell; crossing the Lees-Edwards seam shifts x and v_x."""
    pos, vel = pos.copy(), vel.copy()
    if box.periodic_y:
        k = np.floor((pos[:, 1] - box.y0) / box.ly)
        pos[:, 1] -= k * box.ly
        pos[:, 0] -= k * box.x_offset
        vel[:, 0] -= k * box.shear_rate * box.ly
    if box.periodic_x:
        pos[:, 0] %= box.lx
    return pos, vel


def _images(pos, box: Box, margin: float):
    """Real points then images within ``margin`` of the cell: (points, real, kx, ky)."""
    n = len(pos)
    idx, kxs, kys = [np.arange(n)], [np.zeros(n, np.int64)], [np.zeros(n, np.int64)]
    my = int(np.ceil(margin / box.ly)) if box.periodic_y else 0
    mx = int(np.ceil(margin / box.lx)) + 1 if box.periodic_x else 0
    lo_x, hi_x = -margin, box.lx + margin
    lo_y, hi_y = box.y0 - margin, box.y0 + box.ly + margin
    for ky in range(-my, my + 1):
        y = pos[:, 1] + ky * box.ly
        oky = (y >= lo_y) & (y < hi_y)
        xs = pos[:, 0] + ky * box.x_offset
        base = -np.floor(xs / box.lx).astype(np.int64) if box.periodic_x else np.zeros(n, np.int64)
        for j in range(-mx, mx + 1):
            if ky == 0 and j == 0:
                continue
            kx = base + j
            x = xs + kx * box.lx
            ok = oky & (x >= lo_x) & (x < hi_x) & ((kx != 0) | (ky != 0))
            idx.append(np.flatnonzero(ok))
            kxs.append(kx[ok])
            kys.append(np.full(ok.sum(), ky, np.int64))
    real, kx, ky = (np.concatenate(a) for a in (idx, kxs, kys))
    pts = pos[real] + np.column_stack([kx * box.lx + ky * box.x_offset, ky * box.ly])
    return pts, real, kx, ky


def _periodic_delaunay(pos, box: Box, margin: float):
    """Extended points and the kept (canonical) triangles; see the module docstring."""
    for _ in range(6):
        pts, real, kx, ky = _images(pos, box, margin)
        tri = Delaunay(pts).simplices
        r = real[tri]
        first = np.argmin(r, axis=1)
        v0 = tri[np.arange(len(tri)), first]
        tri = tri[(kx[v0] == 0) & (ky[v0] == 0)]
        a, b, c = (pts[tri[:, k]] for k in range(3))
        ab, ac = b - a, c - a
        den = 2.0 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
        with np.errstate(divide="ignore", invalid="ignore"):
            ux = (ac[:, 1] * (ab ** 2).sum(1) - ab[:, 1] * (ac ** 2).sum(1)) / den
            uy = (ab[:, 0] * (ac ** 2).sum(1) - ac[:, 0] * (ab ** 2).sum(1)) / den
        cc, rad = a + np.column_stack([ux, uy]), np.hypot(ux, uy)
        # only the part of a circumdisk inside the points' band can hold a missing image
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        ok = np.ones(len(tri), bool)
        for ax, per, a0, a1 in ((0, box.periodic_x, 0.0, box.lx), (1, box.periodic_y, box.y0, box.y0 + box.ly)):
            if per:
                o = 1 - ax
                gap = np.clip(np.maximum(lo[o] - cc[:, o], cc[:, o] - hi[o]), 0, None)
                half = np.sqrt(np.clip(rad**2 - gap**2, 0, None))
                ok &= (cc[:, ax] - half >= a0 - margin) & (cc[:, ax] + half <= a1 + margin)
        if ok.all() or not (box.periodic_x or box.periodic_y):
            return pts, real, kx, ky, tri
        margin *= 2.0
    raise RuntimeError(f"periodic Delaunay did not close: a circumdisk is still wider than the "
                       f"image margin {margin:.3g} m (box {box.lx:.3g} x {box.ly:.3g} m); too few grains?")


def _unique_edges(tri, real, kx, ky, n):
    """Each periodic edge once: (edges (E, 2) into points, triangle_edges (T, 3))."""
    a = tri.ravel()
    b = np.roll(tri, -1, axis=1).ravel()
    ra, rb = real[a], real[b]
    dkx, dky = kx[b] - kx[a], ky[b] - ky[a]
    swap = (ra > rb) | ((ra == rb) & ((dkx < 0) | ((dkx == 0) & (dky < 0))))
    lo, hi = np.where(swap, rb, ra), np.where(swap, ra, rb)
    dkx, dky = np.where(swap, -dkx, dkx), np.where(swap, -dky, dky)
    ox, oy = int(np.abs(dkx).max(initial=0)), int(np.abs(dky).max(initial=0))
    key = ((lo * np.int64(n) + hi) * (2 * ox + 1) + dkx + ox) * (2 * oy + 1) + dky + oy
    _, first, inv = np.unique(key, return_index=True, return_inverse=True)
    return np.column_stack([a[first], b[first]]), inv.reshape(-1, 3)


def _layer_of(y, edges, box: Box):
    if box.periodic_y:
        y = box.y0 + np.mod(y - box.y0, box.ly)
    return np.clip(np.searchsorted(edges, y, side="right") - 1, 0, len(edges) - 2)


def find_clusters(positions, velocities, radii, box: Box, kind=None, *, include_walls: bool = False,
                  layer_edges=None, shuffle_seed: int | None = None, rtol: float = 1e-9,
                  margin: float | None = None) -> Clusters:
    """Jammed triangles and clusters of one snapshot (module docstring).

    Args:
        positions: (N, 2) grain centres [m], N >= 3.
        velocities: (N, 2) grain velocities [m/s].
        radii: (N,) radii [m], > 0.
        box: The cell (periodicity, Lees-Edwards offset and shear rate).
        kind: Optional (N,) ``FLOWING``/``WALL``; default all flowing.
        include_walls: Let wall grains take part like flowing ones.
        layer_edges: Optional (L + 1,) increasing y edges [m]: compare each triangle
            with the mean ``|dv|`` of its layer instead of the whole system.
        shuffle_seed: If given, first permute the velocities randomly among the included
            grains (``np.random.default_rng(shuffle_seed)``): the random-floor baseline.
        rtol: ``|dv| <= rtol * max|v|`` counts as zero (round-off of rigid motion).
        margin: Initial image margin [m]; default 2 maximum diameters (doubled as needed).

    Returns:
        :class:`Clusters`.

    Raises:
        ValueError: bad shapes, non-finite values, radii <= 0, fewer than 3 grains, a
            bad ``kind`` or ``layer_edges``.
    """
    if not isinstance(box, Box):
        raise TypeError(f"box must be a dem_reference.snapshot.Box, got {type(box).__name__}")
    pos = as_array("positions", positions, (None, 2))
    n = len(pos)
    if n < 3:
        raise ValueError(f"positions must hold at least 3 grains for a triangulation, got {n}")
    vel = as_array("velocities", velocities, (n, 2))
    rad = as_array("radii", radii, (n,), positive=True)
    kind = np.full(n, FLOWING) if kind is None else as_array("kind", kind, (n,), dtype=np.int64)
    included = np.ones(n, bool) if include_walls else kind == FLOWING
    if included.sum() < 3:
        raise ValueError(f"need at least 3 included (non-wall) grains, got {included.sum()}")
    if layer_edges is not None:
        layer_edges = as_array("layer_edges", layer_edges, (None,))
        if len(layer_edges) < 2 or np.any(np.diff(layer_edges) <= 0):
            raise ValueError(f"layer_edges must be >= 2 strictly increasing values [m], got {layer_edges!r}")
    if shuffle_seed is not None:
        sel = np.flatnonzero(included)
        vel = vel.copy()
        vel[sel] = vel[np.random.default_rng(shuffle_seed).permutation(sel)]
    pos, vel = _fold(pos, vel, box)
    margin = 4.0 * float(rad.max()) if margin is None else float(margin)
    pts, real, kx, ky, tri = _periodic_delaunay(pos, box, margin)
    edges, tri_edges = _unique_edges(tri, real, kx, ky, n)

    vext = vel[real]
    vext[:, 0] += ky * box.shear_rate * box.ly
    rij = pts[edges[:, 1]] - pts[edges[:, 0]]
    dv = np.einsum("ij,ij->i", vext[edges[:, 1]] - vext[edges[:, 0]], rij) / np.hypot(rij[:, 0], rij[:, 1])
    adv = np.abs(dv)
    e_inc = included[real[edges]].all(axis=1)
    t_inc = included[real[tri]].all(axis=1)
    if layer_edges is None:
        thr = np.full(len(tri), adv[e_inc].mean())
    else:
        nl = len(layer_edges) - 1
        le = _layer_of(pts[edges, 1].mean(axis=1), layer_edges, box)[e_inc]
        cnt = np.bincount(le, minlength=nl)
        mean_l = np.bincount(le, adv[e_inc], minlength=nl) / np.maximum(cnt, 1)
        mean_l[cnt == 0] = adv[e_inc].mean()
        thr = mean_l[_layer_of(pts[tri, 1].mean(axis=1), layer_edges, box)]
    floor = rtol * float(np.abs(vel[included]).max(initial=0.0) + abs(box.shear_rate) * box.ly * box.periodic_y)
    small = adv[tri_edges]
    jammed = t_inc & ((small < thr[:, None]) | (small <= floor)).all(axis=1)

    jt = np.flatnonzero(jammed)
    inc_e = tri_edges[jt].ravel()
    inc_t = np.repeat(np.arange(len(jt)), 3)
    order = np.argsort(inc_e, kind="stable")
    inc_e, inc_t = inc_e[order], inc_t[order]
    shared = np.flatnonzero(inc_e[1:] == inc_e[:-1])
    graph = coo_matrix((np.ones(len(shared)), (inc_t[shared], inc_t[shared + 1])), shape=(len(jt), len(jt)))
    n_c, lab = connected_components(graph, directed=False)
    codes = np.unique(np.repeat(lab, 3).astype(np.int64) * n + real[tri[jt]].ravel())
    m_cluster, m_grain = codes // n, codes % n
    sizes = np.bincount(m_cluster, minlength=n_c)
    rank = np.empty(n_c, np.int64)
    rank[np.argsort(-sizes, kind="stable")] = np.arange(n_c)
    tri_cluster = np.full(len(tri), -1, np.int64)
    tri_cluster[jt] = rank[lab]
    return Clusters(box=box, positions=pos, included=included, d=float(2 * rad[included].mean()),
                    points=pts, real_index=real, triangles=tri, edges=edges, edge_dv=dv,
                    edge_included=e_inc, triangle_edges=tri_edges, threshold=thr, jammed=jammed,
                    triangle_cluster=tri_cluster, sizes=np.sort(sizes)[::-1].copy(),
                    member_grain=m_grain, member_cluster=rank[m_cluster])


def snapshot_clusters(snap: Snapshot, **kwargs) -> Clusters:
    """:func:`find_clusters` on a :class:`~dem_reference.snapshot.Snapshot` (same keywords)."""
    return find_clusters(snap.positions, snap.velocities, snap.radii, snap.box, snap.kind, **kwargs)


@dataclass(frozen=True)
class ClusterStats:
    """Per-snapshot cluster statistics (see :func:`cluster_stats`).

    ``n`` in grains, ``ell = sqrt(n) d`` in m. *Number* averages count every cluster once
    (lone triangles dominate); *grain-weighted* averages weight a cluster by its ``n``,
    i.e. they describe the cluster a random cluster grain belongs to
    (``n_weighted = sum n^2 / sum n``). All NaN/0 when there is no cluster.

    Attributes:
        n_clusters: Number of clusters.
        n_mean, n_std: Number average and standard deviation of ``n`` [grains].
        n_weighted, n_weighted_std: Grain-weighted mean ``sum n^2 / sum n`` and the
            grain-weighted standard deviation ``sqrt(sum n (n - n_w)^2 / sum n)`` [grains].
        ell_mean, ell_std: Number average and std of ``ell`` [m].
        ell_weighted, ell_weighted_std: Grain-weighted mean and std of ``ell`` [m].
        largest_n: Grains in the largest cluster.
        largest_extent: (2,) x and y span of the largest cluster's grain centres [m]
            (periodic directions: the cell length minus the widest empty gap, so a
            cluster spanning the cell has the cell length).
        jammed_fraction: Jammed triangles / included triangles [-].
        d: Diameter used [m].
    """

    n_clusters: int
    n_mean: float
    n_std: float
    n_weighted: float
    n_weighted_std: float
    ell_mean: float
    ell_std: float
    ell_weighted: float
    ell_weighted_std: float
    largest_n: int
    largest_extent: np.ndarray
    jammed_fraction: float
    d: float


def stack_stats(stats) -> dict[str, np.ndarray]:
    """Time series of :class:`ClusterStats` fields over snapshots, for averaging.

    Args:
        stats: Sequence of S :class:`ClusterStats` (one per snapshot).

    Returns:
        Dict field name -> (S,) array ((S, 2) for ``largest_extent``); feed a column to
        :func:`dem_reference.measure.block_average` for the mean and its error bar.
    """
    stats = list(stats)
    if not stats:
        raise ValueError("stats must be a non-empty sequence of ClusterStats, got 0")
    return {f.name: np.array([getattr(s, f.name) for s in stats]) for f in fields(ClusterStats)}


def _span(x, length: float, periodic: bool) -> float:
    if not periodic:
        return float(x.max() - x.min())
    s = np.sort(np.mod(x, length))
    gaps = np.append(np.diff(s), s[0] + length - s[-1])
    return float(length - gaps.max())


def _weighted_mean_std(x, w):
    m = np.sum(w * x) / np.sum(w)
    return float(m), float(np.sqrt(np.sum(w * (x - m) ** 2) / np.sum(w)))


def cluster_stats(c: Clusters) -> ClusterStats:
    """Number- and grain-weighted cluster statistics of one snapshot.

    Args:
        c: Result of :func:`find_clusters`.

    Returns:
        :class:`ClusterStats`.
    """
    n = c.sizes.astype(float)
    t_inc = c.included[c.real_index[c.triangles]].all(axis=1)
    frac = float(c.jammed.sum() / max(t_inc.sum(), 1))
    if len(n) == 0:
        nan = float("nan")
        return ClusterStats(0, nan, nan, nan, nan, nan, nan, nan, nan, 0, np.zeros(2), frac, c.d)
    ell = np.sqrt(n) * c.d
    p = c.positions[c.member_grain[c.member_cluster == 0]]
    box = c.box
    extent = np.array([_span(p[:, 0], box.lx, box.periodic_x),
                       _span(p[:, 1] - box.y0, box.ly, box.periodic_y)])
    return ClusterStats(len(n), float(n.mean()), float(n.std()), *_weighted_mean_std(n, n),
                        float(ell.mean()), float(ell.std()), *_weighted_mean_std(ell, n),
                        int(n[0]), extent, frac, c.d)


@dataclass(frozen=True)
class ClusterProfile:
    """Layer profile of cluster size (see :func:`cluster_profile`).

    Attributes:
        y: (L,) layer centres [m].
        edges: (L + 1,) layer edges [m].
        ell_m: (L,) grain-weighted mean ``ell = sqrt(n) d`` of the clusters that the
            cluster grains of the layer belong to [m] (NaN for a layer with none).
        n_m: (L,) the same average of ``n`` [grains].
        members: (L,) number of (grain, cluster) memberships in the layer.
    """

    y: np.ndarray
    edges: np.ndarray
    ell_m: np.ndarray
    n_m: np.ndarray
    members: np.ndarray


def cluster_profile(c: Clusters, edges) -> ClusterProfile:
    """``ell_m(y)``: per layer, the mean size of the cluster a layer's cluster grain is in.

    Every (grain, cluster) membership whose grain centre lies in the layer counts once,
    weighted equally: ``ell_m = sum_c m_c sqrt(n_c) d / sum_c m_c`` with ``m_c`` the
    number of grains of cluster ``c`` in the layer. Over the whole cell this is the
    grain-weighted mean of :func:`cluster_stats`. Pass ``layer_edges`` to
    :func:`find_clusters` as well for the paper's per-layer jammed criterion.

    Args:
        c: Result of :func:`find_clusters`.
        edges: (L + 1,) increasing layer edges [m].

    Returns:
        :class:`ClusterProfile`.
    """
    e = as_array("edges", edges, (None,))
    if len(e) < 2 or np.any(np.diff(e) <= 0):
        raise ValueError(f"edges must be >= 2 strictly increasing values [m], got {e!r}")
    layer = _layer_of(c.positions[c.member_grain, 1], e, c.box)
    n = c.sizes[c.member_cluster].astype(float)
    cnt = np.bincount(layer, minlength=len(e) - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        n_m = np.bincount(layer, n, minlength=len(e) - 1) / cnt
        ell_m = np.bincount(layer, np.sqrt(n) * c.d, minlength=len(e) - 1) / cnt
    return ClusterProfile(y=0.5 * (e[1:] + e[:-1]), edges=e, ell_m=ell_m, n_m=n_m, members=cnt)


def synthetic_shear(nx: int, ny: int, *, d: float = 1e-3, shear_rate: float = 1.0,
                    noise: float = 0.3, jitter: float = 0.1, seed: int = 0,
                    x_offset: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, Box]:
    """Seeded test system: a jittered triangular lattice under noisy simple shear.

    Bi-periodic Lees-Edwards cell of ``nx`` x ``ny`` lattice sites (``ny`` even),
    spacing ``d``; velocities ``shear_rate (y - y_mid) e_x`` plus Gaussian noise of
    standard deviation ``noise * shear_rate * d`` per component.

    Args:
        nx, ny: Lattice sites along x and y.
        d: Lattice spacing and mean diameter [m].
        shear_rate: Imposed shear rate [1/s] (also the box's Lees-Edwards rate).
        noise: Velocity noise in units of ``shear_rate * d``.
        jitter: Position noise, uniform in ``+-jitter * d`` per component.
        seed: Seed of ``np.random.default_rng``.
        x_offset: Lees-Edwards offset of the cell [m].

    Returns:
        positions (N, 2) [m], velocities (N, 2) [m/s], radii (N,) [m], box.
    """
    if ny % 2 or nx < 2 or ny < 2:
        raise ValueError(f"need nx >= 2 and an even ny >= 2, got nx={nx!r}, ny={ny!r}")
    rng = np.random.default_rng(seed)
    j, i = np.divmod(np.arange(nx * ny), nx)
    h = d * np.sqrt(3) / 2
    pos = np.column_stack([(i + 0.5 * (j % 2) + 0.25) * d, (j + 0.5) * h])
    pos += rng.uniform(-jitter * d, jitter * d, pos.shape)
    box = Box(lx=nx * d, ly=ny * h, periodic_x=True, periodic_y=True, x_offset=x_offset % (nx * d),
              shear_rate=shear_rate)
    pos[:, 0] %= box.lx
    vel = np.zeros_like(pos)
    vel[:, 0] = shear_rate * (pos[:, 1] - box.ly / 2)
    vel += rng.normal(0.0, noise * abs(shear_rate) * d, vel.shape)
    radii = 0.5 * d * rng.uniform(0.8, 1.2, len(pos))
    return pos, vel, radii, box
