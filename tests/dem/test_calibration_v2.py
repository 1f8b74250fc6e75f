"""calibration.json version 2: per-snapshot statistics of every cluster protocol variant
(and their random floor), the ``dataset extract`` command and the v2 bundle."""

from __future__ import annotations

import json
import os
import time
import warnings

import numpy as np
import pytest

from dem_reference import dataset, export, runs
from dem_reference.analyze import SUMMARY_PROTOCOL, analyze, threshold_layers
from dem_reference.clusters import (PAPER_HOMOGENEOUS, ClusterProtocol, cluster_profile, cluster_stats,
                                    find_cluster_variants, find_clusters, snapshot_clusters,
                                    synthetic_shear)
from dem_reference.measure import mean_and_stderr
from dem_reference.params import Numerics, PlaneShearSpec, PoiseuilleSpec, RunSpec
from dem_reference.snapshot import FLOWING, Box, Snapshot

LE = RunSpec(flow=PlaneShearSpec(n_grains=150, inertial_number=0.1, strain=0.5, lees_edwards=True),
             numerics=Numerics(snapshot_strain=0.05, checkpoint_strain=0.25), seed=5)
POIS = RunSpec(flow=PoiseuilleSpec(n_grains=120, body_force=40.0, strain=0.3, max_time_t0=300.0),
               numerics=Numerics(snapshot_strain=0.05, checkpoint_strain=0.15), seed=3)


def _snapshot(pos, vel, rad, box) -> Snapshot:
    n = len(rad)
    return Snapshot(time=0.0, positions=pos, velocities=vel, omega=np.zeros(n), radii=rad,
                    masses=np.ones(n), kind=np.full(n, FLOWING), box=box)


def _synthetic(k):
    return _snapshot(*synthetic_shear(24, 20, d=1e-3, noise=0.4, seed=40 + k, x_offset=3e-3 * k))


def _bowtie():
    """Square A B C D around its centre O, A B O at rest, C D rotating rigidly about O:
    jammed triangles OAB and ODC share only the grain O (see test_cluster_protocol)."""
    p = np.array([[-1.0, 1.0], [-1.0, -1.0], [0.0, 0.0], [1.0, 1.0], [1.0, -1.0]]) + 5.0
    v = np.zeros_like(p)
    rel = p[3:] - p[2]
    v[3:] = np.column_stack([-rel[:, 1], rel[:, 0]])
    return _snapshot(p, v, np.full(5, 0.4), Box(10.0, 10.0, periodic_x=False, periodic_y=False))


def _same(a, b):
    np.testing.assert_array_equal(a.jammed, b.jammed)
    np.testing.assert_array_equal(a.sizes, b.sizes)
    np.testing.assert_array_equal(a.member_grain, b.member_grain)
    np.testing.assert_array_equal(a.member_cluster, b.member_cluster)
    np.testing.assert_array_equal(a.threshold, b.threshold)
    assert a.protocol == b.protocol and a.shuffle_seed == b.shuffle_seed


@pytest.mark.parametrize("seed", [None, 3])
def test_variants_share_the_triangulation_and_equal_find_clusters(seed):
    p, v, r, box = synthetic_shear(20, 16, d=1.0, noise=0.5, seed=2, x_offset=4.0)
    edges = np.linspace(0.0, box.ly, 5)
    protos = [ClusterProtocol("vertex"), ClusterProtocol("edge", 0.8), ClusterProtocol("edge", 1.0, "layer")]
    (row,) = find_cluster_variants(p, v, r, box, protocols=protos, layer_edges=edges, shuffle_seeds=[seed])
    for proto, got in zip(protos, row):
        ref = find_clusters(p, v, r, box, protocol=proto, shuffle_seed=seed,
                            layer_edges=edges if proto.threshold_scope == "layer" else None)
        _same(got, ref)


def test_variants_refuse_bad_input():
    p, v, r, box = synthetic_shear(6, 6, d=1.0)
    with pytest.raises(ValueError, match="needs layer_edges"):
        find_cluster_variants(p, v, r, box, protocols=[ClusterProtocol(threshold_scope="layer")])
    with pytest.raises(ValueError, match="no protocol has threshold_scope='layer'"):
        find_cluster_variants(p, v, r, box, protocols=[PAPER_HOMOGENEOUS], layer_edges=[0.0, 1.0])
    with pytest.raises(ValueError, match="non-empty"):
        find_cluster_variants(p, v, r, box, protocols=[])
    with pytest.raises(ValueError, match="shuffle_seed must be None or an integer >= 0, got 1.5"):
        find_cluster_variants(p, v, r, box, protocols=[PAPER_HOMOGENEOUS], shuffle_seeds=[1.5])
    with pytest.raises(TypeError, match="ClusterProtocol"):
        find_cluster_variants(p, v, r, box, protocols=["vertex"])


def test_per_snapshot_statistics_equal_find_clusters_and_cluster_stats():
    snaps = [_synthetic(k) for k in range(3)]
    d = 2 * snaps[0].radii.mean()
    edges = np.linspace(0.0, snaps[0].box.ly, 6)
    stats, prof = export.cluster_series(snaps, d, profile_edges=edges)
    for key, proto in export.VARIANTS.items():
        for k, s in enumerate(snaps):
            for field, seed in (("measured", None), ("floor", k)):
                ref = cluster_stats(snapshot_clusters(s, protocol=proto, shuffle_seed=seed))
                for f in export.VARIANT_FIELDS:
                    assert stats[field, key][f][k] == pytest.approx(getattr(ref, f), nan_ok=True), (key, f)
                pp = export.PROFILE_VARIANTS[key]
                c = snapshot_clusters(s, protocol=pp, shuffle_seed=seed, layer_edges=threshold_layers(s, d))
                np.testing.assert_allclose(prof[field, key][k], cluster_profile(c, edges).ell_m)
    # the variants measure different things on these snapshots
    assert stats["measured", "vertex"]["ell_weighted"] != stats["measured", "edge"]["ell_weighted"]


def test_vertex_and_edge_differ_on_two_triangles_sharing_a_grain():
    stats, _ = export.cluster_series([_bowtie()] * 2, 0.8)
    v, e = stats["measured", "vertex"], stats["measured", "edge"]
    assert v["n_clusters"] == [1, 1] and v["largest_n"] == [5, 5] and v["largest_fraction"] == [1.0, 1.0]
    assert e["n_clusters"] == [2, 2] and e["largest_n"] == [3, 3] and e["largest_fraction"] == [0.6, 0.6]


def test_floor_is_reproducible_with_its_seed_and_keeps_the_mean_profile():
    snaps = [_synthetic(k) for k in range(3)]
    d = 2 * snaps[0].radii.mean()
    a, _ = export.cluster_series(snaps, d)
    b, _ = export.cluster_series(snaps, d)
    assert a == b
    # snapshot k's floor uses seed k: swapping the snapshots swaps the seeds, not the result
    c, _ = export.cluster_series(snaps[::-1], d)
    assert c["floor", "vertex"]["ell_weighted"] != a["floor", "vertex"]["ell_weighted"][::-1]
    # the floor differs from the measurement, and the mean profile is the shuffle's
    from dem_reference.clusters import shuffle_fluctuations
    s = snaps[1]
    w = shuffle_fluctuations(s.positions, s.velocities, s.box, seed=1, layer_width=d)
    n_l = int(round(s.box.ly / d))             # the shuffle's layers: round(ly / d) equal ones
    lay = np.minimum((s.positions[:, 1] / (s.box.ly / n_l)).astype(int), n_l - 1)
    for k in np.unique(lay):
        np.testing.assert_allclose(w[lay == k].mean(0), s.velocities[lay == k].mean(0), atol=1e-12)
    assert a["floor", "vertex"]["ell_weighted"] != a["measured", "vertex"]["ell_weighted"]


@pytest.fixture(scope="module")
def le_run(tmp_path_factory):
    d = runs.run(LE, tmp_path_factory.mktemp("le") / "ps")
    analyze(d, plots=False)
    return d


@pytest.fixture(scope="module")
def pois_run(tmp_path_factory):
    d = runs.run(POIS, tmp_path_factory.mktemp("pois") / "pois")
    analyze(d, plots=False)
    return d


def test_version_1_keys_keep_their_value(le_run):
    out = export.measure(le_run)
    summary = json.loads((le_run / "summary.json").read_text())
    start = summary["steady_state"]["start_strain"]
    snaps = [runs.load_snapshot(p) for p in runs.snapshot_paths(le_run)]
    steady = [s for s, strain in snaps if strain >= start - 1e-12]
    # version 1's own computation (default protocol; floor seed = steady index)
    ell_n = [cluster_stats(snapshot_clusters(s)).ell_mean for s in steady]
    floor = [cluster_stats(snapshot_clusters(s, shuffle_seed=k)).ell_weighted for k, s in enumerate(steady)]
    assert out["version"] == 2 and out["n_snapshots"] == len(steady)
    assert out["ell_number_mean"] == pytest.approx(mean_and_stderr(ell_n)[0], rel=1e-12)
    assert out["ell_number_mean_err"] == pytest.approx(mean_and_stderr(ell_n)[1], rel=1e-12)
    assert out["shuffled_floor_ell_weighted"] == pytest.approx(mean_and_stderr(floor)[0], rel=1e-12)
    assert out["strains"] == [pytest.approx(t) for s, t in snaps if t >= start - 1e-12]
    v = out["cluster_variants"]["vertex"]
    assert v["protocol"] == PAPER_HOMOGENEOUS.to_dict() == SUMMARY_PROTOCOL.to_dict()
    assert v["mean"]["ell_weighted"][0] * 1e3 == pytest.approx(summary["cluster_ell_weighted_over_d"]["mean"])
    assert out["cluster_variants"]["edge"]["label"] == "edge, 1 x mean |dv| (system)"
    assert set(out["variants_definition"]) >= {"vertex", "edge"}
    for key in ("per_snapshot", "floor_per_snapshot"):
        assert all(len(x) == len(steady) for x in v[key].values())
    assert set(v["mean"]) == set(export.VARIANT_FIELDS) and len(v["floor_mean"]["largest_n"]) == 2
    from dem_reference.analyze import format_summary
    assert ("protocol       clusters: vertex, 1 x mean |dv| (system); ell_m(y): vertex, 1 x mean "
            "|dv| (layer)") in format_summary(summary)
    assert summary["largest_cluster_fraction"]["mean"] == pytest.approx(v["mean"]["largest_fraction"][0])


def test_poiseuille_profiles_per_variant(pois_run):
    out = export.measure(pois_run)
    summary = json.loads((pois_run / "summary.json").read_text())
    y = summary["profiles"]["y"]
    S = out["n_snapshots"]
    for key, proto in export.PROFILE_VARIANTS.items():
        p = out["cluster_profiles"][key]
        assert p["protocol"] == proto.to_dict() and proto.threshold_scope == "layer"
        assert p["y"] == pytest.approx(y)
        assert np.shape(p["ell_m_per_snapshot"]) == (S, len(y))
        assert len(p["ell_m"]) == len(p["floor_ell_m_err"]) == len(y)
    # the summary's ell_m is the vertex profile's (same protocol, same layers)
    a = np.array(summary["profiles"]["ell_m"], float)
    with warnings.catch_warnings():                 # layers without any cluster grain
        warnings.simplefilter("ignore", RuntimeWarning)
        b = np.nanmean(np.array(out["cluster_profiles"]["vertex"]["ell_m_per_snapshot"], float), axis=0)
    ok = np.isfinite(a)
    np.testing.assert_allclose(a[ok], b[ok], rtol=1e-9)
    assert summary["profiles"]["ell_m_protocol"]["protocol"] == export.PROFILE_VARIANTS["vertex"].to_dict()
    assert summary["cluster_protocol"]["protocol"] == export.VARIANTS["vertex"].to_dict()
    assert summary["cluster_protocol"]["label"] == "vertex, 1 x mean |dv| (system)"
    assert "cluster_variants" in out and "wall_rates" in out


def _copy_run(src, dst):
    import shutil
    shutil.copytree(src, dst)
    return dst


def test_extract_skips_incomplete_and_running_runs(le_run, tmp_path):
    root = tmp_path / "runs"
    done = _copy_run(le_run, root / "done")
    killed = _copy_run(le_run, root / "killed")
    busy = _copy_run(le_run, root / "busy")
    post = _copy_run(le_run, root / "post")
    m = json.loads((killed / "metadata.json").read_text())
    m["status"] = "running"
    (killed / "metadata.json").write_text(json.dumps(m))
    t = time.time()
    os.utime(busy / "metadata.json", (t - 100, t - 100))
    os.utime(busy / "checkpoint.npz", (t, t))
    (post / "provenance.json").write_text("{}")
    os.utime(post / "provenance.json", (t - 100, t - 100))
    for d in (killed, busy, post):
        (d / "calibration.json").write_text("old")
    res = dataset.extract_runs(root, progress=lambda line: None)
    assert res["done"] == "extracted"
    assert res["killed"] == "skipped: not completed (status 'running')"
    assert res["busy"].startswith("skipped: running: checkpoint.npz is newer")
    assert res["post"].startswith("skipped: the dataset runner has not finished its analysis")
    for d in (killed, busy, post):
        assert (d / "calibration.json").read_text() == "old"
    assert json.loads((done / "calibration.json").read_text())["version"] == 2
    with pytest.raises(ValueError, match=r"--only \['nope'\]: no such run directory"):
        dataset.extract_runs(root, only="nope")
    assert dataset.main(["extract", str(root), "--only", "done"]) == 0


def test_pack_keeps_the_variants_and_stays_under_its_budget(le_run, pois_run, tmp_path, monkeypatch):
    root = tmp_path / "runs"
    _copy_run(le_run, root / "ps")
    _copy_run(pois_run, root / "pois")
    assert set(dataset.extract_runs(root, progress=lambda line: None).values()) == {"extracted"}
    rows = {r["name"]: r for r in dataset.variant_table(root)}
    cal = json.loads((root / "ps" / "calibration.json").read_text())
    assert rows["ps"]["edge"]["largest_fraction"] == cal["cluster_variants"]["edge"]["mean"]["largest_fraction"]
    assert rows["ps"]["vertex"]["ell_w_d"][0] == pytest.approx(
        cal["cluster_variants"]["vertex"]["mean"]["ell_weighted"][0] / 1e-3)
    assert rows["pois"]["what"] == "g = 40" and "vertex: ell_w/d" in dataset.format_variant_table(rows.values())
    lines = []
    out = dataset.pack(root, tmp_path / "bundle", progress=lines.append)
    index = json.loads((out / "dataset.json").read_text())
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file() and p.name != "dataset.json")
    assert index["size_bytes"] == size < dataset.PACK_BUDGET_MB * 1e6
    assert lines and "MB (budget 40 MB)" in lines[0]
    for name in ("ps", "pois"):
        cal = json.loads((out / name / "calibration.json").read_text())
        assert cal == json.loads((root / name / "calibration.json").read_text())
        assert set(cal["cluster_variants"]) == {"vertex", "edge"}
        assert len(cal["cluster_variants"]["edge"]["floor_per_snapshot"]["largest_fraction"]) == cal["n_snapshots"]
        assert len(list((out / name / "snapshots").glob("*.npz"))) == 2
        assert (out / name / "summary.json").is_file() and (out / name / "metadata.json").is_file()
    assert "cluster_profiles" in json.loads((out / "pois" / "calibration.json").read_text())
    # above the budget: refused, nothing written
    with pytest.raises(ValueError, match=r"the bundle would be .* MB, above the budget of 0.01 MB"):
        dataset.pack(root, tmp_path / "small", budget_mb=0.01)
    assert not (tmp_path / "small").exists() and not list(tmp_path.glob(".tmp-*"))
    # a campaign still running: --partial bundles the completed runs of the table, lists the rest
    from types import SimpleNamespace
    table = tuple(SimpleNamespace(name=n) for n in ("ps", "pois", "later"))
    monkeypatch.setitem(dataset.TABLES, "t", table)
    with pytest.raises(ValueError, match=r"lacks completed runs of the 't' table .*\['later'\]"):
        dataset.pack(root, tmp_path / "part", table="t")
    part = dataset.pack(root, tmp_path / "part", table="t", partial=True, progress=lambda line: None)
    index = json.loads((part / "dataset.json").read_text())
    assert index["missing_runs"] == ["later"] and {r["name"] for r in index["runs"]} == {"ps", "pois"}
    (part / "README.md").write_text("provenance")     # kept by a re-pack
    dataset.pack(root, part, table="t", partial=True, progress=lambda line: None)
    assert (part / "README.md").read_text() == "provenance"
    # a version-1 calibration.json is refused, naming the command that re-makes it
    cal = json.loads((root / "ps" / "calibration.json").read_text())
    (root / "ps" / "calibration.json").write_text(json.dumps({**cal, "version": 1}))
    with pytest.raises(ValueError, match="version 1 without per-snapshot cluster variants"):
        dataset.pack(root, tmp_path / "old")
    with pytest.raises(ValueError, match="n_snapshots must be an integer >= 0, got -1"):
        dataset.pack(root, tmp_path / "neg", n_snapshots=-1)
