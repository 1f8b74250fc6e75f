"""DEM run directories (``dem_reference``) -> the data classes of the calibration chain.

The arrays are measured and written by :mod:`dem_reference.export` (``calibration.json``,
a derived file of each run next to ``summary.json``); this module only reads them.
:func:`load_run` reads ``summary.json`` + ``calibration.json`` (so a packed bundle
without most snapshots is enough) into :class:`PlaneShearData` or
:class:`PoiseuilleData`; when they are missing it computes them in memory: loading
never writes into a run directory.

:func:`load_runs` reads a set of runs for a calibration and refuses (``ValueError``
naming the runs) a path given twice, the same run under two names (same seed and
parameters in ``metadata.json``), runs that are not completed, plane-shear runs with
walls mixed with Lees-Edwards ones, and grain parameters that differ.

Measurements: those of the run's ``summary.json`` (:mod:`dem_reference.analyze`: band
``mu``, ``I``, ``P``, the grain-weighted cluster size ``ell_w``, the layer profiles) and
``calibration.json`` (:mod:`dem_reference.export`: the number-mean cluster size ``ell_n``,
the shuffled-velocity floor, the wall surfaces, wall shear rates and slips, the solid
fraction ``phi``), all over the steady snapshots, with one-sigma errors by one rule
(:func:`dem_reference.measure.mean_and_stderr`). The solver's domain lies between the
two wall surfaces: ``y0 = y_bottom``, ``H = y_top - y_bottom``; ``rho phi g H/2`` is the
wall shear stress the body force on all grains must balance, ``P`` the imposed wall
pressure (also the measured mean ``sigma_yy`` of the interior layers, ``P_measured``).
The Poiseuille profiles are the 1-d layers of ``summary.json`` whose centres lie at least
``d/2`` inside the surfaces: ``v_x`` (error from the per-snapshot layer means), ``mu``,
``P``, ``phi``, ``I`` and ``ell_m`` (per-layer jammed criterion).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from dem_reference.export import CALIBRATION_FILE, measure, summary_of

__all__ = ["ClusterMeasure", "PlaneShearData", "PoiseuilleData", "load_run", "load_runs",
           "plane_shear_arrays", "check_same_grains", "check_run_set", "common_variants",
           "CALIBRATION_FILE", "RECORDED"]

RECORDED = "recorded"
"""Variant key of a run without per-variant statistics (``calibration.json`` version 1):
the cluster sizes its ``summary.json`` recorded, with the protocol it names (or none)."""
UNRECORDED_LABEL = ("not recorded (a dataset older than the protocol record: edge "
                    "connectivity, system threshold)")


@dataclass(frozen=True)
class ClusterMeasure:
    """One cluster-protocol variant of a plane-shear run (sizes in m, over the steady
    snapshots; one-sigma errors).

    Attributes:
        key: Variant key (``"vertex"``, ``"edge"``, or :data:`RECORDED`).
        label: The protocol in words (``dem_reference.clusters.ClusterProtocol.label``).
        ell_w, ell_w_err: Grain-weighted mean size.
        ell_n, ell_n_err: Number-mean size.
        floor_w, floor_w_err: Grain-weighted size with shuffled velocity fluctuations.
        largest_n, largest_n_err: Grains in the largest cluster.
        largest_fraction: Share of the grains in the largest cluster [-].
    """

    key: str
    label: str
    ell_w: float
    ell_w_err: float
    ell_n: float
    ell_n_err: float
    floor_w: float
    floor_w_err: float
    largest_n: float
    largest_n_err: float
    largest_fraction: float


_MEASURES = tuple(f.name for f in fields(ClusterMeasure) if f.name not in ("key", "label"))


# ----------------------------------------------------------------------------- data classes
@dataclass(frozen=True)
class PlaneShearData:
    """A plane-shear run as calibration data (SI; sizes in m).

    Attributes:
        name: Run name (directory name).
        path: Run directory.
        grain: Grain parameters of the run (dict of dem_reference.params.Grain).
        n_grains: Flowing grains.
        lees_edwards: Bi-periodic homogeneous shear.
        d, rho: Mean diameter [m], density [kg/m^2].
        mu, mu_err, I, I_err, P, P_err: Band stress ratio, inertial number, pressure [N/m].
        clusters: Every measured cluster variant, key -> :class:`ClusterMeasure`.
        variant: Key of the variant :attr:`cluster` gives (:meth:`with_variant`); None:
            :data:`DEFAULT_VARIANT` if the run has it, else its first.
        steady: Whether the analysis detected the steady state (None: not known).
    """

    name: str
    path: Path
    grain: dict
    n_grains: int
    lees_edwards: bool
    d: float
    rho: float
    mu: float
    mu_err: float
    I: float
    I_err: float
    P: float
    P_err: float
    clusters: dict
    variant: str | None = None
    steady: bool | None = None
    kind = "plane-shear"

    def __post_init__(self) -> None:
        if not self.clusters:
            raise ValueError(f"run {self.name!r}: clusters must hold at least one variant")
        if self.variant is None:
            object.__setattr__(self, "variant", _default_variant(self.clusters))
        elif self.variant not in self.clusters:
            raise ValueError(f"run {self.name!r} has no cluster variant {self.variant!r}; it "
                             f"has {sorted(self.clusters)}")

    @property
    def cluster(self) -> ClusterMeasure:
        """The cluster statistics of the run's variant."""
        return self.clusters[self.variant]

    def with_variant(self, key: str) -> "PlaneShearData":
        """The same run with :attr:`cluster` of variant ``key``.

        Raises:
            ValueError: a variant the run does not have, naming those it has.
        """
        return replace(self, variant=key)


@dataclass(frozen=True)
class PoiseuilleData:
    """A Poiseuille run as calibration data (SI).

    Attributes:
        name, path, grain, n_grains, d, rho: As in :class:`PlaneShearData`.
        g: Body force per unit mass [m/s^2].
        y_bottom, y_top: Wall surfaces [m]; ``H = y_top - y_bottom`` [m].
        y: (n,) layer centres between the surfaces [m].
        v, v_err: (n,) velocity v_x and its error [m/s].
        mu, P_profile, phi_profile, I_profile, ell_m: (n,) layer profiles
            (``ell_m`` [m], NaN where a layer had no cluster grain).
        wall_rates, wall_rates_err: (2,) |dv_x/dy| at the bottom and top walls [1/s].
        slip, slip_err: (2,) v_x at the bottom and top surfaces [m/s].
        phi: Mean solid fraction of the gap [-].
        P: Imposed wall pressure [N/m]; P_measured the interior mean sigma_yy.
        wall_window: Distance from a surface of the grains of the wall fit [m].
        variant: Key of the cluster variant of ``ell_m``.
        ell_m_variants: Every measured variant, key -> (label, ell_m (n,) [m]).
        steady: As in :class:`PlaneShearData`.
    """

    name: str
    path: Path
    grain: dict
    n_grains: int
    d: float
    rho: float
    g: float
    y_bottom: float
    y_top: float
    y: np.ndarray
    v: np.ndarray
    v_err: np.ndarray
    mu: np.ndarray
    P_profile: np.ndarray
    phi_profile: np.ndarray
    I_profile: np.ndarray
    ell_m: np.ndarray
    wall_rates: np.ndarray
    wall_rates_err: np.ndarray
    slip: np.ndarray
    slip_err: np.ndarray
    phi: float
    P: float
    P_measured: float
    wall_window: float
    extra: dict = field(default_factory=dict)
    variant: str = RECORDED
    ell_m_variants: dict = field(default_factory=dict)
    steady: bool | None = None
    kind = "poiseuille"

    def __post_init__(self) -> None:
        if not self.ell_m_variants:     # data built by hand: its ell_m is the one variant
            object.__setattr__(self, "ell_m_variants", {self.variant: ("given", self.ell_m)})

    def with_variant(self, key: str) -> "PoiseuilleData":
        """The same run with the ``ell_m`` profile of variant ``key`` (ValueError if absent)."""
        if key not in self.ell_m_variants:
            raise ValueError(f"run {self.name!r} has no cluster variant {key!r}; it has "
                             f"{sorted(self.ell_m_variants)}")
        return replace(self, variant=key, ell_m=self.ell_m_variants[key][1])

    @property
    def H(self) -> float:
        """Wall-to-wall distance seen by the solver [m]."""
        return self.y_top - self.y_bottom


# ----------------------------------------------------------------------------- loading
def _num(v) -> float:
    return float("nan") if v is None else float(v)


def load_run(run_dir, *, extract_missing: bool = True):
    """Load a run (or a packed run) into :class:`PlaneShearData` / :class:`PoiseuilleData`.

    Args:
        run_dir: Run directory with ``metadata.json``; ``summary.json`` and
            ``calibration.json`` are computed in memory when missing (needs the
            snapshots); nothing is written into the run directory.
        extract_missing: Compute the missing files (otherwise ValueError).

    Raises:
        ValueError: not a run directory, a broken run, or files missing (the message
            names the run).
    """
    from dem_reference.runs import RunError, load_spec

    run_dir = Path(run_dir)
    try:
        spec = load_spec(run_dir)
    except RunError as exc:
        raise ValueError(f"run {run_dir.name!r}: {exc}") from exc
    cal_path, sum_path = run_dir / CALIBRATION_FILE, run_dir / "summary.json"
    if not cal_path.is_file() or not sum_path.is_file():
        if not extract_missing:
            raise ValueError(f"run {run_dir.name!r} ({run_dir!s}) has no {CALIBRATION_FILE}; "
                             f"call dem_reference.export.extract on it")
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")         # unfinished runs: refused by load_runs
            s = summary_of(run_dir)
        c = measure(run_dir, s)
    else:
        s = json.loads(sum_path.read_text())
        c = json.loads(cal_path.read_text())
    flow = spec.flow
    grain = {k: getattr(flow.grain, k) for k in ("diameter", "density", "friction", "restitution",
                                                  "polydispersity")}
    d, rho = flow.grain.diameter, flow.grain.density
    common = dict(name=run_dir.name, path=run_dir, grain=grain, n_grains=flow.n_grains, d=d, rho=rho,
                  steady=bool(s.get("steady_state", {}).get("detected")))
    if flow.kind == "plane-shear":
        st = _summary_stats(s)
        variants = _plane_variants(s, c, d, flow.n_grains)
        return PlaneShearData(**common, lees_edwards=bool(flow.lees_edwards),
                              mu=st("mu")[0], mu_err=st("mu")[1], I=st("inertial_number")[0],
                              I_err=st("inertial_number")[1], P=st("pressure")[0],
                              P_err=st("pressure")[1], clusters=variants)
    return _poiseuille(common, flow, s, c, d)


DEFAULT_VARIANT = "vertex"
"""The variant a run loads with when it has it: the paper's literal reading (clusters of
grains joined through jammed triplets); else its first (:data:`RECORDED` for version 1)."""


def _default_variant(variants: dict) -> str:
    return DEFAULT_VARIANT if DEFAULT_VARIANT in variants else next(iter(variants))


def _summary_stats(s: dict):
    return lambda k: (_num(s[k]["mean"]), _num(s[k]["stderr"]))


def _pair(x) -> tuple[float, float]:
    """``[mean, stderr]`` (None as NaN) -> two floats."""
    return _num(x[0]), _num(x[1])


def _recorded_label(rec) -> str:
    """The label of the protocol a summary records (``{"label": ...}``), else
    :data:`UNRECORDED_LABEL`."""
    return rec.get("label", UNRECORDED_LABEL) if isinstance(rec, dict) else UNRECORDED_LABEL


def _plane_variants(s: dict, c: dict, d: float, n_grains: int) -> dict:
    """key -> :class:`ClusterMeasure` of a plane-shear run: every variant of a version-2
    ``calibration.json``, else (version 1), from the summary and the version-1 keys,
    :data:`RECORDED`."""
    out = {}
    for key, e in (c.get("cluster_variants") or {}).items():
        m, f = e["mean"], e["floor_mean"]
        out[key] = ClusterMeasure(key, e.get("label", key), *_pair(m["ell_weighted"]), *_pair(m["ell_mean"]),
                                  *_pair(f["ell_weighted"]), *_pair(m["largest_n"]),
                                  _pair(m["largest_fraction"])[0])
    if out:                  # the summary's sizes are one of these variants
        return out
    st = _summary_stats(s)
    label = _recorded_label(s.get("cluster_protocol"))
    big = st("largest_cluster_n")
    out[RECORDED] = ClusterMeasure(
        RECORDED, label, st("cluster_ell_weighted_over_d")[0] * d, st("cluster_ell_weighted_over_d")[1] * d,
        _num(c["ell_number_mean"]), _num(c["ell_number_mean_err"]),
        _num(c["shuffled_floor_ell_weighted"]), _num(c["shuffled_floor_ell_weighted_err"]),
        *big, big[0] / n_grains)
    return out


def _profile_variants(s: dict, c: dict, y: np.ndarray) -> dict:
    """key -> (label, ell_m at the summary's layers y [m]) of a Poiseuille run: every
    variant of ``cluster_profiles``, else :data:`RECORDED` (the summary's profile)."""
    out = {}
    for key, e in (c.get("cluster_profiles") or {}).items():
        ye, ell = (np.array([np.nan if v is None else v for v in e[k]], float) for k in ("y", "ell_m"))
        if ye.shape != y.shape or not np.allclose(ye, y, rtol=0, atol=1e-9 * max(np.ptp(y), 1e-300)):
            ok = np.isfinite(ell)
            ell = np.interp(y, ye[ok], ell[ok], left=np.nan, right=np.nan) if ok.sum() >= 2 else np.full_like(y, np.nan)
        out[key] = (e.get("label", key), ell)
    if out:
        return out
    label = _recorded_label(s["profiles"].get("ell_m_protocol"))
    ell = s["profiles"].get("ell_m")
    out[RECORDED] = (label, np.full_like(y, np.nan) if not ell else
                     np.array([np.nan if v is None else v for v in ell], float))
    return out


def _poiseuille(common: dict, flow, s: dict, c: dict, d: float) -> "PoiseuilleData":
    pr = {k: np.array([np.nan if v is None else v for v in (s["profiles"][k] or [])], float)
          for k in ("y", "v_x", "mu", "pressure", "solid_fraction", "inertial_number")}
    verr = np.array([np.nan if v is None else v for v in c["v_x_err"]], float)
    yb, yt = float(c["y_bottom"]), float(c["y_top"])
    inside = (pr["y"] >= yb + 0.5 * d) & (pr["y"] <= yt - 0.5 * d) & np.isfinite(pr["v_x"])
    interior = inside & (pr["y"] >= yb + d) & (pr["y"] <= yt - d)
    variants = {k: (lab, ell[inside]) for k, (lab, ell) in _profile_variants(s, c, pr["y"]).items()}
    run = PoiseuilleData(**common, g=float(flow.body_force), y_bottom=yb, y_top=yt,
                         y=pr["y"][inside], v=pr["v_x"][inside], v_err=verr[inside],
                         mu=pr["mu"][inside], P_profile=pr["pressure"][inside],
                         phi_profile=pr["solid_fraction"][inside],
                         I_profile=pr["inertial_number"][inside], ell_m=variants[_default_variant(variants)][1],
                         wall_rates=np.array(c["wall_rates"], float),
                         wall_rates_err=np.array([_num(v) for v in c["wall_rates_err"]]),
                         slip=np.array(c["slip"], float), slip_err=np.array([_num(v) for v in c["slip_err"]]),
                         phi=float(c["phi"]), P=float(flow.pressure),
                         P_measured=float(np.nanmean(pr["pressure"][interior])),
                         wall_window=float(c["wall_window"]),
                         extra={"y_bottom_std": c.get("y_bottom_std"), "y_top_std": c.get("y_top_std")},
                         variant=_default_variant(variants), ell_m_variants=variants)
    return run


def common_variants(runs: Sequence) -> list[str]:
    """The cluster variants every run has (plane shear: ``clusters``; Poiseuille:
    ``ell_m_variants``), the default first."""
    sets = [set(r.clusters if r.kind == "plane-shear" else r.ell_m_variants) for r in runs]
    keys = set.intersection(*sets) if sets else set()
    return sorted(keys, key=lambda k: (k != DEFAULT_VARIANT, k == RECORDED, k))


def check_same_grains(runs: Sequence) -> None:
    """Raise ValueError naming the runs when runs of different grain parameters are mixed."""
    groups: dict = {}
    for r in runs:
        groups.setdefault(tuple(sorted(r.grain.items())), []).append(r.name)
    if len(groups) > 1:
        desc = "; ".join(f"{dict(k)}: {v}" for k, v in groups.items())
        raise ValueError(f"runs with different grain parameters cannot be calibrated together: {desc}")


def _check_walled_among_le(walled: list, le: list) -> None:
    """Raise ValueError naming the runs when walled plane-shear runs are among Lees-Edwards ones."""
    if walled and le:
        raise ValueError(f"plane-shear runs with walls {walled} among Lees-Edwards runs {le}: the "
                         "mu(I) and cluster fits take homogeneous (Lees-Edwards) shear only; leave "
                         "the walled runs out")


def check_run_set(runs: Sequence) -> None:
    """Raise ValueError naming the runs when loaded runs cannot be calibrated together:
    plane-shear runs with walls among Lees-Edwards ones, or different grain parameters."""
    plane = [r for r in runs if r.kind == "plane-shear"]
    walled = [r.name for r in plane if not r.lees_edwards]
    le = [r.name for r in plane if r.lees_edwards]
    _check_walled_among_le(walled, le)
    check_same_grains(runs)


def _check_metadata_set(paths: list[Path]) -> None:
    """Checks on the runs' metadata before anything is loaded (see :func:`load_runs`)."""
    from dem_reference.runs import RunError, load_metadata
    metas = {}
    for p in paths:
        try:
            metas[p] = load_metadata(p)
        except RunError as exc:
            raise ValueError(f"run {p.name!r}: {exc}") from exc
    unfinished = [f"{p.name} (status {m.get('status')!r})" for p, m in metas.items()
                  if m.get("status") != "completed"]
    if unfinished:
        raise ValueError(f"runs not completed cannot be calibrated on (resume them to the end "
                         f"first): {', '.join(unfinished)}")
    same: dict = {}
    for p, m in metas.items():
        key = json.dumps({"seed": m.get("seed"), "parameters": m["parameters"]}, sort_keys=True)
        same.setdefault(key, []).append(p)
    dups = [v for v in same.values() if len(v) > 1]
    if dups:
        desc = "; ".join(" and ".join(f"{p.name!r} ({p})" for p in v) for v in dups)
        raise ValueError(f"the same run given under different names (same seed and parameters in "
                         f"metadata.json): {desc}")
    kinds = {p: (m["parameters"].get("flow") or {}) for p, m in metas.items()}
    walled = [p.name for p, f in kinds.items() if f.get("kind") == "plane-shear" and not f.get("lees_edwards")]
    le = [p.name for p, f in kinds.items() if f.get("kind") == "plane-shear" and f.get("lees_edwards")]
    _check_walled_among_le(walled, le)


def load_runs(paths: Sequence) -> list:
    """:func:`load_run` on each path of a calibration's run set; nothing is written.

    Raises:
        ValueError: a path given twice, the same run under two names (same seed and
            parameters), a run not completed, walled plane-shear runs among Lees-Edwards
            ones, or different grain parameters (the message names the runs).
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("no runs given")
    seen = [p.resolve() for p in paths]
    dup = sorted({str(p) for p in paths if seen.count(p.resolve()) > 1})
    if dup:
        raise ValueError(f"runs given more than once: {dup}")
    _check_metadata_set(paths)
    runs = [load_run(p) for p in paths]
    check_run_set(runs)
    return runs


def plane_shear_arrays(runs: Sequence, min_runs: int = 3, purpose: str = "the mu(I) fit") -> dict:
    """Arrays over plane-shear runs, sorted by I (dict of (n,) arrays + ``names``).

    Raises:
        ValueError: a run is not plane shear, fewer than ``min_runs`` runs, or grain
            parameters differ (the message names the runs).
    """
    wrong = [f"{r.name} ({r.kind})" for r in runs if r.kind != "plane-shear"]
    if wrong:
        raise ValueError(f"{purpose} needs plane-shear runs; got runs of another kind: {wrong}")
    if len(runs) < min_runs:
        raise ValueError(f"{purpose} needs at least {min_runs} plane-shear runs, got {len(runs)}: "
                         f"{[r.name for r in runs]}")
    check_same_grains(runs)
    runs = sorted(runs, key=lambda r: r.I)
    out = {k: np.array([getattr(r, k) for r in runs], float)
           for k in ("I", "I_err", "mu", "mu_err", "P", "P_err", "n_grains")}
    out |= {k: np.array([getattr(r.cluster, k) for r in runs], float) for k in _MEASURES}
    out["names"] = [r.name for r in runs]
    return out
