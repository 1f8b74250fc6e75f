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
3. A triangle is jammed when its three ``|dv|`` are all below the threshold
   ``threshold_factor * <|dv|>``: the mean ``|dv|`` over all edges of the system
   (``threshold_scope="system"``) or over the edges of its horizontal layer
   (``"layer"``, with ``layer_edges``; edges belong to the layer of their midpoint,
   triangles to the layer of their centroid). ``|dv| <= rtol * max|v|`` counts as zero,
   so that a rigid body, whose ``dv`` is round-off, is jammed.
4. Clusters (``scipy.sparse.csgraph.connected_components``), by ``connectivity``:

   * ``"vertex"``: clusters of grains. Two grains are in one cluster when a chain of
     jammed triangles, consecutive ones sharing at least one grain, joins them; every
     grain of a jammed triangle is in exactly one cluster.
   * ``"edge"``: connected sets of jammed triangles that share an edge; a grain where
     two such sets touch only at that grain belongs to both.

   ``n`` is the number of distinct real grains of a cluster (images folded back),
   ``ell = sqrt(n) d`` with ``d`` the mean included diameter.

:func:`find_cluster_variants` measures several protocols and velocity fields (the measured
one and random floors) of one snapshot on one triangulation: steps 1 and 2 are done once
(step 2 once per velocity field), steps 3 and 4 per protocol, with the same results as
separate :func:`find_clusters` calls.

The measurement's free choices are the fields of :class:`ClusterProtocol`; every result
(:class:`Clusters`, :class:`ClusterStats`, :class:`ClusterProfile`) records the protocol
it was made with. Wall grains (``kind == WALL``) are excluded by default: triangles
touching one are never jammed and edges touching one do not enter the mean.

The random floor (``shuffle_seed``, :func:`shuffle_fluctuations`): the velocity
fluctuations about the mean velocity profile are permuted among the grains of each
layer, the mean profile kept; clusters measured on that field come from uncorrelated
kinematics alone.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from numbers import Real

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay

from dem_reference.measure import as_array
from dem_reference.snapshot import FLOWING, Box, Snapshot

__all__ = ["ClusterProtocol", "PAPER_HOMOGENEOUS", "PAPER_PROFILE", "CONNECTIVITIES", "THRESHOLD_SCOPES",
           "Clusters", "find_clusters", "find_cluster_variants", "shuffle_fluctuations", "snapshot_clusters",
           "snapshot_cluster_variants", "ClusterStats",
           "cluster_stats", "stack_stats",
           "ClusterProfile", "cluster_profile", "synthetic_shear"]

CONNECTIVITIES = ("vertex", "edge")
"""Allowed :attr:`ClusterProtocol.connectivity` values."""
THRESHOLD_SCOPES = ("system", "layer")
"""Allowed :attr:`ClusterProtocol.threshold_scope` values."""


@dataclass(frozen=True)
class ClusterProtocol:
    """The free choices of the jammed-cluster measurement (validated, immutable).

    The default is the paper's literal reading (Kharel & Rognon, section 2) for
    homogeneous shear: a triplet is jammed when its three relative normal velocities are
    smaller than "the average relative normal velocity between all pair of neighbouring
    grains in the full system" (``threshold_factor = 1``, ``threshold_scope =
    "system"``), and the paper counts "the number of grains in each cluster", i.e.
    clusters of grains joined through jammed triplets, so two jammed triangles sharing
    one grain are one cluster (``connectivity = "vertex"``). For the Poiseuille profiles
    ell_m(y) the paper measures "the average relative velocity for each horizontal
    layer across the flow": the same protocol with ``threshold_scope = "layer"``
    (:data:`PAPER_PROFILE`). Edge connectivity (triangles sharing an edge) is a
    stricter, rigidity-minded variant the paper does not use.

    Attributes:
        connectivity: ``"vertex"`` (clusters of grains joined through jammed triangles
            sharing a grain) or ``"edge"`` (jammed triangles sharing an edge).
        threshold_factor: A triangle is jammed when its three ``|dv|`` are below
            ``threshold_factor * <|dv|>`` [-], finite and > 0 (paper: 1).
        threshold_scope: Where ``<|dv|>`` is averaged: ``"system"`` (all included edges)
            or ``"layer"`` (the edges of the triangle's horizontal layer; needs
            ``layer_edges``).

    Raises:
        ValueError: a connectivity or scope outside the allowed values, or a threshold
            factor that is not a finite number > 0, naming the value and what is allowed.
    """

    connectivity: str = "vertex"
    threshold_factor: float = 1.0
    threshold_scope: str = "system"

    def __post_init__(self) -> None:
        if self.connectivity not in CONNECTIVITIES:
            raise ValueError(f"connectivity must be one of {CONNECTIVITIES}, got {self.connectivity!r}")
        if self.threshold_scope not in THRESHOLD_SCOPES:
            raise ValueError(f"threshold_scope must be one of {THRESHOLD_SCOPES}, got {self.threshold_scope!r}")
        f = self.threshold_factor
        if isinstance(f, bool) or not isinstance(f, Real) or not (np.isfinite(f) and f > 0):
            raise ValueError(f"threshold_factor must be a finite number > 0, got {f!r}")
        object.__setattr__(self, "threshold_factor", float(f))

    def to_dict(self) -> dict:
        """JSON-able ``{"connectivity", "threshold_factor", "threshold_scope"}``."""
        return {"connectivity": self.connectivity, "threshold_factor": self.threshold_factor,
                "threshold_scope": self.threshold_scope}

    @classmethod
    def from_dict(cls, d: dict) -> "ClusterProtocol":
        """Inverse of :meth:`to_dict` (unknown keys raise ``ValueError`` naming them)."""
        extra = set(d) - {f.name for f in fields(cls)}
        if extra:
            raise ValueError(f"unknown ClusterProtocol keys {sorted(extra)}; allowed: "
                             f"{[f.name for f in fields(cls)]}")
        return cls(**d)

    @property
    def label(self) -> str:
        """Short human-readable name, e.g. ``"vertex, 1 x mean |dv| (system)"``."""
        return f"{self.connectivity}, {self.threshold_factor:g} x mean |dv| ({self.threshold_scope})"


PAPER_HOMOGENEOUS = ClusterProtocol()
"""The paper's protocol for homogeneous shear: vertex, 1 x the system mean."""
PAPER_PROFILE = ClusterProtocol(threshold_scope="layer")
"""The paper's protocol for profiles ell_m(y): vertex, 1 x the layer mean."""



@dataclass(frozen=True)
class Clusters:
    """Triangulation, jammed triangles and clusters of one snapshot.

    K extended points (real grains then images), T triangles, E edges, C clusters,
    P (grain, cluster) memberships (with edge connectivity a grain can belong to several
    clusters that touch it only at that grain; with vertex connectivity each cluster
    grain belongs to exactly one).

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
        protocol: The :class:`ClusterProtocol` used.
        shuffle_seed: The seed of the random-floor shuffle, or None (measured velocities).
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
    protocol: ClusterProtocol = PAPER_HOMOGENEOUS
    shuffle_seed: int | None = None

    @property
    def ell(self) -> np.ndarray:
        """(C,) cluster sizes ``sqrt(n) d`` [m]."""
        return np.sqrt(self.sizes) * self.d


def _fold(pos, vel, box: Box):
    """Fold centres into the cell; crossing the Lees-Edwards seam shifts x and v_x.
    (folded pos, folded vel, the periods ``k`` removed along y: zeros when not y-periodic)."""
    pos, vel = pos.copy(), vel.copy()
    k = np.zeros(len(pos))
    if box.periodic_y:
        k = np.floor((pos[:, 1] - box.y0) / box.ly)
        pos[:, 1] -= k * box.ly
        pos[:, 0] -= k * box.x_offset
        vel[:, 0] -= k * box.shear_rate * box.ly
    if box.periodic_x:
        pos[:, 0] %= box.lx
    return pos, vel, k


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


def _profile_layers(y, box: Box, width: float) -> np.ndarray:
    """Layer edges of about ``width`` for the mean profile: the cell when y-periodic,
    else the span of ``y``."""
    lo, hi = (box.y0, box.y0 + box.ly) if box.periodic_y else (float(y.min()), float(y.max()))
    n_l = max(1, int(round((hi - lo) / width)))
    return np.linspace(lo, hi if hi > lo else lo + width, n_l + 1)


def _mean_profile(y, v, edges, box: Box):
    """Mean velocity profile at ``y``: the number-mean ``v`` of each layer placed at the
    layer's mean grain height, linear between those nodes, extrapolated linearly beyond
    the end nodes; y-periodic cells get the neighbouring periods' nodes (Lees-Edwards:
    ``+-shear_rate * ly`` along x). An affine field is reproduced exactly."""
    nl = len(edges) - 1
    lay = _layer_of(y, edges, box)
    cnt = np.bincount(lay, minlength=nl)
    ok = cnt > 0
    yn = (np.bincount(lay, y, minlength=nl) / np.maximum(cnt, 1))[ok]
    vn = np.column_stack([np.bincount(lay, v[:, k], minlength=nl) / np.maximum(cnt, 1) for k in (0, 1)])[ok]
    if box.periodic_y:
        jump = np.array([box.shear_rate * box.ly, 0.0])
        yn = np.concatenate([[yn[-1] - box.ly], yn, [yn[0] + box.ly]])
        vn = np.vstack([vn[-1] - jump, vn, vn[0] + jump])
    if len(yn) == 1:
        return np.broadcast_to(vn[0], v.shape).copy()
    j = np.clip(np.searchsorted(yn, y), 1, len(yn) - 1)
    t = (y - yn[j - 1]) / (yn[j] - yn[j - 1])
    return vn[j - 1] + t[:, None] * (vn[j] - vn[j - 1])


def shuffle_fluctuations(positions, velocities, box: Box, *, seed: int, layer_width: float,
                         included=None) -> np.ndarray:
    """The random-floor velocity field: fluctuations about the mean profile, permuted.

    With ``<v>(y)`` the mean velocity profile of the included grains and
    ``dv_i = v_i - <v>(y_i)`` the fluctuations, the result is

        ``v'_i = <v>(y_i) + dv_{pi(i)}``

    with ``pi`` a uniformly random permutation of the included grains *within each
    layer* (``np.random.default_rng(seed)``). The layers are ``round(L / layer_width)``
    equal horizontal layers spanning the cell (``L = ly``) when y-periodic, else the
    included grains' y range; ``<v>(y)`` is each layer's number-mean velocity placed at
    the layer's mean grain height, linear in between and extrapolated linearly beyond
    the end layers; y-periodic cells also use the neighbouring periods' layers
    (Lees-Edwards: their velocity shifted by ``+-shear_rate * ly`` along x). Each layer
    keeps its set of fluctuations and its mean velocity (to round-off); which grain
    carries which fluctuation, and so every correlation between neighbours, is random. (A permutation over the whole
    system would change each layer's mean by the mean of the fluctuations it receives.)
    An affine velocity field, such as exact simple shear, has no fluctuations and is
    returned unchanged. Excluded grains keep their velocities.

    Args:
        positions: (N, 2) grain centres [m] (any period; folded internally).
        velocities: (N, 2) velocities [m/s], in the same frame as ``positions``.
        box: The cell.
        seed: Seed of the permutation.
        layer_width: Profile layer height [m], > 0 (:func:`find_clusters` uses the mean
            included diameter).
        included: Optional (N,) bool, the grains taking part (default all).

    Returns:
        (N, 2) velocities [m/s] in the frame of the input.
    """
    if not isinstance(box, Box):
        raise TypeError(f"box must be a dem_reference.snapshot.Box, got {type(box).__name__}")
    pos = as_array("positions", positions, (None, 2))
    n = len(pos)
    vel = as_array("velocities", velocities, (n, 2))
    if not (np.isfinite(layer_width) and layer_width > 0):
        raise ValueError(f"layer_width must be a finite number > 0 [m], got {layer_width!r}")
    inc = np.ones(n, bool) if included is None else as_array("included", included, (n,), dtype=bool)
    fpos, fvel, k = _fold(pos, vel, box)
    sel = np.flatnonzero(inc)
    out = vel.copy()
    if len(sel) == 0:
        return out
    y, v = fpos[sel, 1], fvel[sel]
    edges = _profile_layers(y, box, layer_width)
    prof = _mean_profile(y, v, edges, box)
    lay = _layer_of(y, edges, box)
    dest = np.argsort(lay, kind="stable")
    src = np.lexsort((np.random.default_rng(seed).random(len(sel)), lay))
    new = prof.copy()
    new[dest] += (v - prof)[src]
    new[:, 0] += k[sel] * box.shear_rate * box.ly
    out[sel] = new
    return out


def _resolve_protocol(protocol, layer_edges) -> ClusterProtocol:
    if protocol is None:
        return PAPER_HOMOGENEOUS if layer_edges is None else PAPER_PROFILE
    if not isinstance(protocol, ClusterProtocol):
        raise TypeError(f"protocol must be a ClusterProtocol or None, got {type(protocol).__name__}")
    if protocol.threshold_scope == "layer" and layer_edges is None:
        raise ValueError("protocol.threshold_scope='layer' needs layer_edges (the layers of the "
                         "threshold), got None")
    if protocol.threshold_scope == "system" and layer_edges is not None:
        raise ValueError("layer_edges given but protocol.threshold_scope='system'; allowed: "
                         "layer_edges=None for 'system', or threshold_scope='layer'")
    return protocol


def _cluster_inputs(positions, velocities, radii, kind, include_walls: bool, layer_edges):
    """Checked (pos, vel, rad, included, layer_edges) of :func:`find_clusters`."""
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
    return pos, vel, rad, included, layer_edges


def _edge_normal_rates(vel, pts, real, ky, edges, box: Box) -> np.ndarray:
    """(E,) ``dv_ij = (v_j - v_i) . n_ij`` of each edge, with the images' velocities
    (Lees-Edwards: ``+ky shear_rate ly`` along x)."""
    vext = vel[real]
    vext[:, 0] += ky * box.shear_rate * box.ly
    rij = pts[edges[:, 1]] - pts[edges[:, 0]]
    return np.einsum("ij,ij->i", vext[edges[:, 1]] - vext[edges[:, 0]], rij) / np.hypot(rij[:, 0], rij[:, 1])


def _thresholds(adv, e_inc, pts, edges, tri, layer_edges, box: Box) -> np.ndarray:
    """(T,) mean ``|dv|`` (``adv``) of the included edges (``e_inc``) each triangle is compared
    with (before ``threshold_factor``): of the system (``layer_edges`` None), else of the
    triangle's layer (edges by their midpoint, triangles by their centroid; an empty layer
    gets the system mean)."""
    if layer_edges is None:
        return np.full(len(tri), adv[e_inc].mean())
    nl = len(layer_edges) - 1
    le = _layer_of(pts[edges, 1].mean(axis=1), layer_edges, box)[e_inc]
    cnt = np.bincount(le, minlength=nl)
    mean_l = np.bincount(le, adv[e_inc], minlength=nl) / np.maximum(cnt, 1)
    mean_l[cnt == 0] = adv[e_inc].mean()
    return mean_l[_layer_of(pts[tri, 1].mean(axis=1), layer_edges, box)]


def _edge_clusters(t_edges, t_grains, n: int):
    """Clusters of jammed triangles sharing an edge: (number of clusters, cluster of each
    triangle, grain and cluster of each membership), from the triangles' (J, 3) edges and
    grains; ``n`` grains."""
    J = len(t_edges)
    inc_e = t_edges.ravel()
    inc_t = np.repeat(np.arange(J), 3)
    order = np.argsort(inc_e, kind="stable")
    inc_e, inc_t = inc_e[order], inc_t[order]
    shared = np.flatnonzero(inc_e[1:] == inc_e[:-1])
    graph = coo_matrix((np.ones(len(shared)), (inc_t[shared], inc_t[shared + 1])), shape=(J, J))
    n_c, lab = connected_components(graph, directed=False)
    codes = np.unique(np.repeat(lab, 3).astype(np.int64) * n + t_grains.ravel())
    return n_c, lab, codes % n, codes // n


def _vertex_clusters(g, n: int):
    """Clusters of grains joined by chains of jammed triangles sharing a grain: (number of
    clusters, cluster of each triangle, grain and cluster of each membership), from the
    triangles' (J, 3) grains ``g``; ``n`` grains."""
    # grain graph: the three grains of a jammed triangle are joined (a path suffices)
    graph = coo_matrix((np.ones(2 * len(g)), (np.concatenate([g[:, 0], g[:, 1]]),
                                              np.concatenate([g[:, 1], g[:, 2]]))), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    m_grain = np.unique(g)
    _, m_cluster = np.unique(comp[m_grain], return_inverse=True)
    n_c = int(m_cluster.max(initial=-1)) + 1
    grain_cluster = np.full(n, -1, np.int64)
    grain_cluster[m_grain] = m_cluster
    return n_c, grain_cluster[g[:, 0]], m_grain, m_cluster


@dataclass(frozen=True)
class _Mesh:
    """The velocity-independent part of the measurement of one snapshot: inputs checked,
    centres folded, the periodic Delaunay triangulation and its unique edges."""

    box: Box
    positions: np.ndarray        # (N, 2) as given (the frame of the velocities)
    folded: np.ndarray           # (N, 2) folded into the cell
    k: np.ndarray                # (N,) periods removed along y by the fold
    included: np.ndarray
    d: float
    points: np.ndarray
    real: np.ndarray
    kx: np.ndarray
    ky: np.ndarray
    triangles: np.ndarray
    edges: np.ndarray
    triangle_edges: np.ndarray
    edge_included: np.ndarray
    triangle_included: np.ndarray


def _mesh(pos, rad, included, box: Box, margin) -> _Mesh:
    d = float(2 * rad[included].mean())
    fpos, _, k = _fold(pos, np.zeros_like(pos), box)
    margin = 4.0 * float(rad.max()) if margin is None else float(margin)
    pts, real, kx, ky, tri = _periodic_delaunay(fpos, box, margin)
    edges, tri_edges = _unique_edges(tri, real, kx, ky, len(pos))
    return _Mesh(box=box, positions=pos, folded=fpos, k=k, included=included, d=d, points=pts,
                 real=real, kx=kx, ky=ky, triangles=tri, edges=edges, triangle_edges=tri_edges,
                 edge_included=included[real[edges]].all(axis=1),
                 triangle_included=included[real[tri]].all(axis=1))


def _edge_rates(m: _Mesh, vel, shuffle_seed, rtol: float):
    """(edge dv [m/s], the round-off floor of |dv|) of one velocity field on the mesh:
    the measured velocities, or the random floor's with ``shuffle_seed``."""
    box = m.box
    if shuffle_seed is not None:
        vel = shuffle_fluctuations(m.positions, vel, box, seed=shuffle_seed, layer_width=m.d,
                                   included=m.included)
    vel = vel.copy()
    vel[:, 0] -= m.k * box.shear_rate * box.ly
    dv = _edge_normal_rates(vel, m.points, m.real, m.ky, m.edges, box)
    floor = rtol * float(np.abs(vel[m.included]).max(initial=0.0)
                         + abs(box.shear_rate) * box.ly * box.periodic_y)
    return dv, floor


def _classify(m: _Mesh, dv, floor: float, protocol: ClusterProtocol, layer_edges,
              shuffle_seed) -> Clusters:
    """Jammed triangles and clusters of one velocity field (edge rates ``dv``) by ``protocol``."""
    n = len(m.positions)
    adv = np.abs(dv)
    thr = protocol.threshold_factor * _thresholds(adv, m.edge_included, m.points, m.edges,
                                                  m.triangles, layer_edges, m.box)
    small = adv[m.triangle_edges]
    jammed = m.triangle_included & ((small < thr[:, None]) | (small <= floor)).all(axis=1)
    jt = np.flatnonzero(jammed)
    grains = m.real[m.triangles[jt]]
    if protocol.connectivity == "edge":
        n_c, t_label, m_grain, m_cluster = _edge_clusters(m.triangle_edges[jt], grains, n)
    else:
        n_c, t_label, m_grain, m_cluster = _vertex_clusters(grains, n)
    sizes = np.bincount(m_cluster, minlength=n_c)
    rank = np.empty(n_c, np.int64)                 # clusters by size, largest first
    rank[np.argsort(-sizes, kind="stable")] = np.arange(n_c)
    tri_cluster = np.full(len(m.triangles), -1, np.int64)
    if len(jt):
        tri_cluster[jt] = rank[t_label]
    return Clusters(box=m.box, positions=m.folded, included=m.included, d=m.d,
                    points=m.points, real_index=m.real, triangles=m.triangles, edges=m.edges,
                    edge_dv=dv, edge_included=m.edge_included, triangle_edges=m.triangle_edges,
                    threshold=thr, jammed=jammed, triangle_cluster=tri_cluster,
                    sizes=np.sort(sizes)[::-1].copy(), member_grain=m_grain,
                    member_cluster=rank[m_cluster], protocol=protocol, shuffle_seed=shuffle_seed)


def find_clusters(positions, velocities, radii, box: Box, kind=None, *, include_walls: bool = False,
                  layer_edges=None, shuffle_seed: int | None = None, rtol: float = 1e-9,
                  margin: float | None = None, protocol: ClusterProtocol | None = None) -> Clusters:
    """Jammed triangles and clusters of one snapshot (module docstring).

    Args:
        positions: (N, 2) grain centres [m], N >= 3.
        velocities: (N, 2) grain velocities [m/s].
        radii: (N,) radii [m], > 0.
        box: The cell (periodicity, Lees-Edwards offset and shear rate).
        kind: Optional (N,) ``FLOWING``/``WALL``; default all flowing.
        include_walls: Let wall grains take part like flowing ones.
        layer_edges: Optional (L + 1,) increasing y edges [m] of the threshold layers
            (``threshold_scope = "layer"``).
        shuffle_seed: If given, measure the random floor instead: the velocity
            fluctuations about the mean profile are first permuted among the included
            grains of each layer of one mean diameter (:func:`shuffle_fluctuations`).
        rtol: ``|dv| <= rtol * max|v|`` counts as zero (round-off of rigid motion).
        margin: Initial image margin [m]; default 2 maximum diameters (doubled as needed).
        protocol: The :class:`ClusterProtocol`. Default: the paper's,
            :data:`PAPER_HOMOGENEOUS` without ``layer_edges`` and :data:`PAPER_PROFILE`
            with them.

    Returns:
        :class:`Clusters`.

    Raises:
        ValueError: bad shapes, non-finite values, radii <= 0, fewer than 3 grains, a
            bad ``kind`` or ``layer_edges``, or ``layer_edges`` that do not match the
            protocol's threshold scope.
    """
    if not isinstance(box, Box):
        raise TypeError(f"box must be a dem_reference.snapshot.Box, got {type(box).__name__}")
    protocol = _resolve_protocol(protocol, layer_edges)
    _check_seed(shuffle_seed)
    pos, vel, rad, included, layer_edges = _cluster_inputs(positions, velocities, radii, kind,
                                                           include_walls, layer_edges)
    m = _mesh(pos, rad, included, box, margin)
    dv, floor = _edge_rates(m, vel, shuffle_seed, rtol)
    return _classify(m, dv, floor, protocol, layer_edges, shuffle_seed)


def _check_seed(seed) -> None:
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise ValueError(f"shuffle_seed must be None or an integer >= 0, got {seed!r}")


def find_cluster_variants(positions, velocities, radii, box: Box, kind=None, *, protocols,
                          layer_edges=None, shuffle_seeds=(None,), include_walls: bool = False,
                          rtol: float = 1e-9, margin: float | None = None) -> list[list[Clusters]]:
    """:func:`find_clusters` for several protocols and velocity fields of one snapshot.

    The triangulation is made once, the edge rates once per velocity field (the measured
    one, ``None``, or a random floor's seed); each protocol then only classifies the
    triangles and joins the clusters. ``out[i][j]`` equals
    ``find_clusters(..., protocol=protocols[j], shuffle_seed=shuffle_seeds[i],
    layer_edges=layer_edges if protocols[j].threshold_scope == "layer" else None)``.

    Args:
        positions, velocities, radii, box, kind, include_walls, rtol, margin: As
            :func:`find_clusters`.
        protocols: Non-empty sequence of :class:`ClusterProtocol`.
        layer_edges: (L + 1,) threshold layers [m] for the protocols of
            ``threshold_scope = "layer"`` (required if there is one, refused if none).
        shuffle_seeds: Non-empty sequence of ``None`` (measured velocities) or seeds of
            the random floor.

    Returns:
        ``list`` (one per seed) of ``list`` (one per protocol) of :class:`Clusters`.
    """
    if not isinstance(box, Box):
        raise TypeError(f"box must be a dem_reference.snapshot.Box, got {type(box).__name__}")
    protocols, seeds = list(protocols), list(shuffle_seeds)
    if not protocols or not seeds:
        raise ValueError(f"protocols and shuffle_seeds must be non-empty sequences, got "
                         f"{len(protocols)} protocol(s) and {len(seeds)} seed(s)")
    bad = [p for p in protocols if not isinstance(p, ClusterProtocol)]
    if bad:
        raise TypeError(f"protocols must be ClusterProtocol instances, got {bad!r}")
    layered = any(p.threshold_scope == "layer" for p in protocols)
    if layered and layer_edges is None:
        raise ValueError("a protocol with threshold_scope='layer' needs layer_edges, got None")
    if not layered and layer_edges is not None:
        raise ValueError("layer_edges given but no protocol has threshold_scope='layer'")
    for s in seeds:
        _check_seed(s)
    pos, vel, rad, included, layer_edges = _cluster_inputs(positions, velocities, radii, kind,
                                                           include_walls, layer_edges)
    m = _mesh(pos, rad, included, box, margin)
    out = []
    for s in seeds:
        dv, floor = _edge_rates(m, vel, s, rtol)
        out.append([_classify(m, dv, floor, p, layer_edges if p.threshold_scope == "layer" else None, s)
                    for p in protocols])
    return out


def snapshot_cluster_variants(snap: Snapshot, **kwargs) -> list[list[Clusters]]:
    """:func:`find_cluster_variants` on a :class:`~dem_reference.snapshot.Snapshot` (same keywords)."""
    return find_cluster_variants(snap.positions, snap.velocities, snap.radii, snap.box, snap.kind,
                                 **kwargs)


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
        largest_fraction: ``largest_n`` / number of included grains [-] (0 without
            clusters): the share of the system in the largest cluster.
        protocol: :attr:`ClusterProtocol.label` of the measurement, with
            ``", shuffled floor"`` appended for the random floor (the seed is
            :attr:`Clusters.shuffle_seed`).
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
    largest_fraction: float = float("nan")
    protocol: str = ""


def stack_stats(stats) -> dict[str, np.ndarray]:
    """Time series of :class:`ClusterStats` fields over snapshots, for averaging.

    Args:
        stats: Sequence of S :class:`ClusterStats` (one per snapshot).

    Returns:
        Dict field name -> (S,) array ((S, 2) for ``largest_extent``) for every numeric
        field (not ``protocol``, which must be the same for all); feed a column to
        :func:`dem_reference.measure.block_average` for the mean and its error bar.

    Raises:
        ValueError: no stats, or stats of different protocols.
    """
    stats = list(stats)
    if not stats:
        raise ValueError("stats must be a non-empty sequence of ClusterStats, got 0")
    labels = sorted({s.protocol for s in stats})
    if len(labels) > 1:
        raise ValueError(f"stats must share one protocol, got {labels}")
    return {f.name: np.array([getattr(s, f.name) for s in stats]) for f in fields(ClusterStats)
            if f.name != "protocol"}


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
    label = _label(c)
    if len(n) == 0:
        nan = float("nan")
        return ClusterStats(0, nan, nan, nan, nan, nan, nan, nan, nan, 0, np.zeros(2), frac, c.d, 0.0, label)
    ell = np.sqrt(n) * c.d
    p = c.positions[c.member_grain[c.member_cluster == 0]]
    box = c.box
    extent = np.array([_span(p[:, 0], box.lx, box.periodic_x),
                       _span(p[:, 1] - box.y0, box.ly, box.periodic_y)])
    return ClusterStats(len(n), float(n.mean()), float(n.std()), *_weighted_mean_std(n, n),
                        float(ell.mean()), float(ell.std()), *_weighted_mean_std(ell, n),
                        int(n[0]), extent, frac, c.d, float(n[0] / c.included.sum()), label)


def _label(c: Clusters) -> str:
    return c.protocol.label + ("" if c.shuffle_seed is None else ", shuffled floor")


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
        protocol: Label of the measurement (as :attr:`ClusterStats.protocol`).
    """

    y: np.ndarray
    edges: np.ndarray
    ell_m: np.ndarray
    n_m: np.ndarray
    members: np.ndarray
    protocol: str = ""


def cluster_profile(c: Clusters, edges) -> ClusterProfile:
    """``ell_m(y)``: per layer, the mean size of the cluster a layer's cluster grain is in.

    Every (grain, cluster) membership whose grain centre lies in the layer counts once,
    weighted equally: ``ell_m = sum_c m_c sqrt(n_c) d / sum_c m_c`` with ``m_c`` the
    number of grains of cluster ``c`` in the layer. Over the whole cell this is the
    grain-weighted mean of :func:`cluster_stats`. Pass ``layer_edges`` to
    :func:`find_clusters` as well for the paper's per-layer jammed criterion
    (:data:`PAPER_PROFILE`).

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
    return ClusterProfile(y=0.5 * (e[1:] + e[:-1]), edges=e, ell_m=ell_m, n_m=n_m, members=cnt,
                          protocol=_label(c))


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
