import json
import multiprocessing as mp

import numpy as np

import pytest

from envs.sumo import netbuild
from envs.sumo.netbuild import NET_FILE, build_network
from envs.sumo.netmap import net_index
from scenarios.sumo_params import NETWORKS_DIR, available_networks
from envs.scene import MapElementType

NETWORKS = ["highway_merge", "intersection4", "roundabout", "urban_grid", "urban_crossing", "kerb_street",
            "permissive_cross"]
REAL_MAPS = ["berlin_adlershof", "a10_motorway", "spreewaldring_osm"]  # from the eclipse-sumo package

# A street of three OpenStreetMap nodes in Berlin, about 140 m west to east, two-way, and a side road.
TINY_OSM = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6" generator="test">
  <bounds minlat="52.4300" minlon="13.5000" maxlat="52.4320" maxlon="13.5030"/>
  <node id="1" lat="52.4310" lon="13.5000"/>
  <node id="2" lat="52.4310" lon="13.5010"/>
  <node id="3" lat="52.4310" lon="13.5020"/>
  <node id="4" lat="52.4318" lon="13.5010"/>
  <way id="10"><nd ref="1"/><nd ref="2"/><nd ref="3"/><tag k="highway" v="secondary"/><tag k="lanes" v="2"/></way>
  <way id="11"><nd ref="2"/><nd ref="4"/><tag k="highway" v="residential"/></way>
</osm>
"""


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


def test_osm_import_of_a_tiny_snippet(tmp_path):
    """An `.osm` source goes through our `netconvert --osm-files` with our options: the ways become
    two-way edges with their lanes, moved to the origin, and the map the backend reads has them."""
    src = tmp_path / "tiny_osm"
    src.mkdir()
    (src / "street.osm").write_text(TINY_OSM)
    built = build_network(src, cache_dir=tmp_path / "cache")
    idx = net_index(str(built.net_file))
    assert {"10#0", "-10#0", "10#1", "-10#1", "11", "-11"} <= set(idx.edge_lanes)
    assert len(idx.edge_lanes["10#0"]) == 1  # OSM's lanes=2 on a two-way road: one per direction
    xy = np.concatenate([info.shape_xy_m for info in idx.lanes.values()])
    assert xy.min() > -5.0 and xy.max() < 200.0  # UTM (about 400 km, 5.8e6 m) moved to the origin
    length = sum(np.linalg.norm(np.diff(idx.lanes[l].shape_xy_m, axis=0), axis=1).sum()
                 for e in ("10#0", "10#1") for l in idx.edge_lanes[e])
    assert length == pytest.approx(136.0, abs=15.0)  # 0.002 degrees of longitude at 52.43 N, less the junctions
    m = idx.static_map()
    assert m.drivable_area.area > 500.0
    assert "netconvert" in json.loads((built.net_file.parent / "build.json").read_text())["commands"][0][0]


def test_a_network_of_the_sumo_package_is_used_from_it_and_hashed_by_its_content(tmp_path, monkeypatch):
    """`netconvert.args` alone, `${SUMO_HOME}` expanded: the input is the package's file, and the build's
    hash follows that file's bytes (a changed input is a new network), not only the args' text."""
    src = tmp_path / "pkg"
    src.mkdir()
    net_copy = tmp_path / "copy.net.xml"
    net_copy.write_bytes(build_network("highway_merge").net_file.read_bytes())
    (src / "netconvert.args").write_text(f"--sumo-net-file {net_copy}  # a built network, rebuilt\n")
    first = build_network(src, cache_dir=tmp_path / "cache")
    assert first.built_now
    net_copy.write_text(net_copy.read_text().replace('speed="22.00"', 'speed="21.00"'))
    assert netbuild.content_hash(src) != first.content_hash
    (src / "netconvert.args").write_text("--sumo-net-file ${SUMO_HOME}/tools/game/A10KW/osm.net.xml\n")
    assert netbuild.netconvert_args(src) == ["--sumo-net-file", str(netbuild.sumo_home() / "tools/game/A10KW/osm.net.xml")]


def test_options_the_source_names_replace_ours():
    merged = netbuild._merge_options(["--a", "1", "--flag", "--b=2", "--c", "3"], ["--c", "4", "--b", "5"])
    assert merged == ["--a", "1", "--flag", "--c", "4", "--b", "5"]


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


@pytest.mark.parametrize("name", NETWORKS + REAL_MAPS)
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

    drivable = m.drivable_area.buffer(0.01)
    shapely.prepare(drivable)
    for p in m.centerlines():  # every centerline lies on the drivable area
        mid = p.points_xy_m[len(p.points_xy_m) // 2]
        assert drivable.contains(shapely.Point(mid)), p.element_id


def test_crossings_sidewalks_and_bike_lanes_on_the_urban_street():
    """Crossings are CROSSING outlines (MapTR's ped_crossing: the closed outline of the surface); sidewalks
    and bike lanes are no lanes of the map, and the right boundary of the street runs between the bike lane
    and the first car lane."""
    import shapely

    idx = net_index(str(build_network("urban_crossing").net_file))
    m = idx.static_map()
    crossings = [p for p in m.polylines if p.element_type == MapElementType.CROSSING]
    assert {p.element_id for p in crossings} == {":Z_c0_0", ":J_c0_0", ":J_c1_0", ":J_c2_0", ":J_c3_0"}
    for p in crossings:
        assert np.allclose(p.points_xy_m[0], p.points_xy_m[-1])  # closed
        centre, width = idx.crossings[p.element_id]
        assert width == pytest.approx(4.0)
        # the outline is the crossing's surface: as long as its centreline and 4 m wide
        surface = shapely.Polygon(p.points_xy_m)
        assert surface.area == pytest.approx(4.0 * shapely.LineString(centre).length, rel=1e-6)
    zebra = next(p for p in crossings if p.element_id == ":Z_c0_0")
    assert np.abs(zebra.points_xy_m[:, 0]).max() < 6.0  # across the street at x = 0
    assert idx.edge_lane_count["W_Z"] == 3 and [idx.lanes[l].index for l in idx.edge_lanes["W_Z"]] == [2]
    assert idx.car_lane("W_Z", 2) == "W_Z_2" and idx.car_lane("W_Z", 1) is None and idx.car_lane("W_Z", 0) is None
    assert not any(l.endswith(("_0", "_1")) and not l.startswith(":") for l in idx.lanes if l.startswith(("W_Z", "Z_J")))
    right = next(p for p in m.polylines if p.element_id == "W_Z#boundary_right")
    lane = idx.lanes["W_Z_2"]
    # W_Z runs west to east; its right boundary lies half a lane (1.6 m) right of its car lane
    assert np.allclose(right.points_xy_m[:, 1], lane.shape_xy_m[0, 1] - 0.5 * lane.width_m, atol=1e-6)
    # the bike lane's centre (1.5 m lane, beside the car lane) is off the drivable area
    bike_y = lane.shape_xy_m[0, 1] - 0.5 * lane.width_m - 0.75
    assert not m.drivable_area.contains(shapely.Point(-100.0, bike_y))
    assert m.drivable_area.contains(shapely.Point(-100.0, lane.shape_xy_m[0, 1]))
