"""The console on a real place: lon/lat of picks, the CRS and a scale bar in the terrain panel, missions."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from console.picking import StartGoal, describe
from console.terrain_panel import place_markdown, received_terrain, scale_length_m
from server.messages import GoalPoint, PlanRequest, StartPose, TerrainReply
from terrains import ElevationMap, GeoReference


@pytest.fixture(scope="module")
def placed(small_terrain: ElevationMap) -> ElevationMap:
    return ElevationMap(small_terrain.elevations, small_terrain.resolution_m,
                        GeoReference("EPSG:32633", (500_000.0, 4_980_000.0), vertical_datum="EGM96"))


def test_the_received_terrain_keeps_its_place(placed: ElevationMap, small_terrain: ElevationMap) -> None:
    emap = received_terrain(TerrainReply.of(placed, "t", [], []))
    assert emap.geo == placed.geo and emap.elevations.tobytes() == placed.elevations.tobytes()
    assert received_terrain(TerrainReply.of(small_terrain, "t", [], [])).geo is None


def test_picks_read_out_in_lat_lon(placed: ElevationMap) -> None:
    picks = StartGoal()
    picks.pick(np.array([20.0, 30.0, 5.0]))
    lon, lat = placed.geo.to_lonlat(20.0, 30.0)
    assert f"{float(lat):.6f} N, {float(lon):.6f} E" in describe(picks, placed.geo)
    assert " N, " not in describe(picks)


def test_terrain_panel_text_and_scale_bar(placed: ElevationMap, small_terrain: ElevationMap) -> None:
    assert [scale_length_m(s) for s in (120.0, 820.0, 30_872.0, 9.0)] == [20.0, 100.0, 5000.0, 1.0]
    text = place_markdown(placed)
    assert "CRS EPSG:32633 (WGS 84 / UTM zone 33N), heights above EGM96" in text and "Scale bar" in text
    w, s, e, n = placed.geo.bounds_lonlat(placed.size_m)
    assert f"lon {w:.5f} to {e:.5f}, lat {s:.5f} to {n:.5f}" in text
    assert "No geo-reference" in place_markdown(small_terrain)


def test_mission_file_comes_from_the_server(placed: ElevationMap, listening) -> None:
    from console.mission_panel import mission_file
    from server.client import NoeClient
    from server.service import PlanningService
    from server.session import ZenohSettings
    from server.zenoh_transport import ZenohServer
    from terrains.errors import NoeError

    with PlanningService(placed) as service:
        server, endpoint = listening(lambda e: ZenohServer(service, ZenohSettings(listen=(e,), prefix="noemission")))
        try:
            with NoeClient(endpoint, prefix="noemission") as client:
                reply = client.plan(PlanRequest("expert", StartPose(20.0, 20.0), GoalPoint(100.0, 95.0), timeout_s=2.0))
                assert reply.feasible, reply.reason
                name, content = mission_file(client, reply, "qgc", "terrain")
                assert name == "noe-expert-mission.plan" and b'"fileType": "Plan"' in content
                # the same path 8 m lower leaves the 5-15 m band: the server refuses, the panel shows why
                under = msgspec.structs.replace(reply, waypoints=[[w[0], w[1], w[2] - 8.0] for w in reply.waypoints])
                with pytest.raises(NoeError, match="cannot be flown in the band"):
                    mission_file(client, under, "wpl", "amsl")
        finally:
            server.close()
