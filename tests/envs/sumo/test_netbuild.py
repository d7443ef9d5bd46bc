import multiprocessing as mp

import pytest

from envs.sumo import netbuild
from envs.sumo.netbuild import NET_FILE, build_network
from envs.sumo.netmap import net_index
from scenarios.sumo_params import NETWORKS_DIR, available_networks
from envs.scene import MapElementType

NETWORKS = ["highway_merge", "intersection4", "roundabout", "urban_grid"]


def test_networks_are_sources_only():
    assert set(NETWORKS) <= set(available_networks())
    for name in NETWORKS:
        assert not list((NETWORKS_DIR / name).glob("*.net.xml")), "generated nets must not live in the source tree"


@pytest.mark.parametrize("name", NETWORKS)
def test_builds_then_comes_from_cache(name, tmp_path, monkeypatch):
    first = build_network(name, cache_dir=tmp_path)
    assert first.built_now and first.net_file.exists() and first.net_file.name == NET_FILE
    assert first.net_file.parent == tmp_path / first.content_hash
    mtime = first.net_file.stat().st_mtime_ns

    def no_subprocess(*args, **kwargs):
        raise AssertionError("netconvert must not run again")

    monkeypatch.setattr(netbuild.subprocess, "run", no_subprocess)
    second = build_network(name, cache_dir=tmp_path)
    assert not second.built_now and second.net_file == first.net_file
    assert second.net_file.stat().st_mtime_ns == mtime
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]


def test_hash_follows_the_sources(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for f in (NETWORKS_DIR / "highway_merge").iterdir():
        (src / f.name).write_bytes(f.read_bytes())
    a = build_network(src, cache_dir=tmp_path / "cache")
    edges = src / "merge.edg.xml"
    edges.write_text(edges.read_text().replace('speed="22.0"', 'speed="20.0"'))
    b = build_network(src, cache_dir=tmp_path / "cache")
    assert a.content_hash != b.content_hash and b.built_now


def test_env_var_sets_the_cache_root(tmp_path, monkeypatch):
    monkeypatch.setenv("SPARSEAD_CACHE_DIR", str(tmp_path))
    assert netbuild.cache_root() == tmp_path / "sumo"


def test_broken_source_reports_the_tool_error(tmp_path):
    src = tmp_path / "broken"
    src.mkdir()
    (src / "a.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/></nodes>')
    (src / "a.edg.xml").write_text('<edges><edge id="e" from="a" to="missing"/></edges>')
    with pytest.raises(netbuild.NetworkBuildError, match="netconvert failed"):
        build_network(src, cache_dir=tmp_path / "cache")
    assert not list((tmp_path / "cache").glob("*/" + NET_FILE))


def _build_in_worker(cache_dir):
    return str(build_network("roundabout", cache_dir=cache_dir).net_file)


def test_parallel_builds_agree(tmp_path):
    ctx = mp.get_context("spawn")
    with ctx.Pool(3) as pool:
        paths = pool.map(_build_in_worker, [str(tmp_path)] * 3)
    assert len(set(paths)) == 1
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == [paths[0].split("/")[-2]]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]


@pytest.mark.parametrize("name", NETWORKS)
def test_static_map_is_complete(name):
    idx = net_index(str(build_network(name).net_file))
    m = idx.static_map()
    centre_ids = {p.element_id for p in m.centerlines()}
    assert centre_ids == set(idx.lanes)
    assert any(i.startswith(":") for i in centre_ids), "junction internal lanes are part of the map"
    for p in m.centerlines():
        info = idx.lanes[p.element_id]
        assert p.lane_width_m == pytest.approx(info.width_m) and p.lane_width_m > 2.5
        assert p.speed_limit_mps > 0
        assert p.road_id == info.edge_id
        assert len(p.points_xy_m) >= 2
    types = {p.element_type for p in m.polylines}
    assert {MapElementType.DIVIDER, MapElementType.BOUNDARY} <= types
    assert m.drivable_area.is_valid and m.drivable_area.area > 1000.0
    import shapely

    for p in m.centerlines():  # every centerline lies on the drivable area
        mid = p.points_xy_m[len(p.points_xy_m) // 2]
        assert m.drivable_area.buffer(0.01).contains(shapely.Point(mid)), p.element_id
