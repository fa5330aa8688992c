"""The console's pure pieces: path thinning, the comparison table, picking, images for the GUI."""

from __future__ import annotations

import numpy as np
import pytest

from console.flight_panel import aircraft_mesh, altitude_profile_image
from console.paths import (
    INFEASIBLE_COLOR,
    PLANNER_COLORS,
    comparison_markdown,
    feasible_cell,
    legend_markdown,
    polyline_segments,
    repairs_cell,
)
from console.picking import StartGoal, describe, pair_camera
from console.policy_panel import depth_pair_image, enlarged, lighter, modes_markdown
from console.terrain_panel import in_rects, overview_camera
from server.messages import ExposureReply, PlanRepairs, PlanReply


def reply(planner: str, **extra) -> PlanReply:
    fields = dict(request_id="r1", planner=planner, feasible=True, waypoints=[[0, 0, 10], [10, 0, 11], [20, 0, 12]],
                  length_m=20.05, mean_z_m=11.04, min_clearance_m=4.96, planning_time_s=1.234, mean_agl_m=6.51)
    fields.update(extra)
    return PlanReply(**fields)


def test_polyline_segments_join_consecutive_points():
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]], dtype=float)
    segments = polyline_segments(points)
    assert segments.shape == (3, 2, 3)
    np.testing.assert_array_equal(segments[:, 1][:-1], segments[:, 0][1:])
    np.testing.assert_array_equal(segments[0, 0], points[0])
    np.testing.assert_array_equal(segments[-1, 1], points[-1])


def test_polyline_segments_thins_long_paths_but_keeps_both_ends():
    points = np.cumsum(np.ones((10_000, 3)), axis=0)
    segments = polyline_segments(points, max_segments=100)
    assert len(segments) <= 100
    np.testing.assert_array_equal(segments[0, 0], points[0])
    np.testing.assert_array_equal(segments[-1, 1], points[-1])


def test_polyline_of_one_point_is_a_degenerate_segment():
    assert polyline_segments(np.array([[1.0, 2.0, 3.0]])).shape == (1, 2, 3)


def test_comparison_table_shows_the_servers_numbers_in_planner_order():
    repairs = PlanRepairs(4, 3, 5, 0, 0, 1, 1.25, 4.0, 0.0)
    table = comparison_markdown({"ours": reply("ours", guard="map", repairs=repairs),
                                 "expert": reply("expert", feasible=False, mean_agl_m=None,
                                                 reason="no path between the layers found within 10 s")},
                                pending=("bc",), progress={"bc": "plan 3, 120 m to go…"})
    lines = table.splitlines()
    assert lines[2].startswith(f"| Expert (RRT*) | {feasible_cell(reply('x', feasible=False))} | – | – | 20.1 | 11.0 | – "
                               "| 5.0 | 1.23 |")
    assert lines[3].startswith("| BC | plan 3, 120 m to go…")
    assert lines[4] == "| Ours | yes | map | 3 of 4, +1.2 m | 20.1 | 11.0 | 6.5 | 5.0 | 1.23 |"
    assert f'<span style="color:{INFEASIBLE_COLOR}">**Expert (RRT*)**: no path between the layers' in table


def test_infeasible_is_red_and_repairs_say_what_changed():
    assert INFEASIBLE_COLOR in feasible_cell(reply("bc", feasible=False)) and "no" in feasible_cell(
        reply("bc", feasible=False))
    assert feasible_cell(reply("bc")) == "yes"
    assert repairs_cell(reply("bc")) == "–"
    assert repairs_cell(reply("bc", repairs=PlanRepairs(3, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0))) == "none of 3"
    lifted = PlanRepairs(3, 2, 1, 0, 0, 0, 0.5, 2.0, 0.0)
    assert repairs_cell(reply("bc", repairs=lifted)) == "2 of 3, +0.5 m"


def test_comparison_table_adds_what_the_observers_see_when_a_reply_measured_it():
    table = comparison_markdown({"expert": reply("expert", exposure=ExposureReply(0.256, 1.04)),
                                 "bc": reply("bc", exposure=ExposureReply(None, None))}, pending=("ours",))
    lines = table.splitlines()
    assert lines[0].endswith("| time | seen |")
    assert lines[2] == "| Expert (RRT*) | yes | – | – | 20.1 | 11.0 | 6.5 | 5.0 | 1.23 | 26 % (1.0) |"
    assert lines[3].endswith("| 1.23 | – |") and lines[4] == "| Ours | planning… | | | | | | | | |"
    assert "share of length the observers see" in table
    assert "seen" not in comparison_markdown({"bc": reply("bc")})


def test_comparison_table_without_plans_says_what_to_do():
    assert "click a start" in comparison_markdown({})


def test_legend_names_each_planner_in_its_colour():
    legend = legend_markdown(["expert", "ours"])
    r, g, b = PLANNER_COLORS["ours"]
    assert f"rgb({r},{g},{b})" in legend and "Expert" in legend and "BC" not in legend


def test_start_goal_clicks_alternate_and_a_third_click_starts_a_new_pair():
    picks = StartGoal()
    a, b, c = (np.array([i, i, 0.0]) for i in (1.0, 2.0, 3.0))
    assert picks.pick(a) == "start" and picks.pair() is None
    assert "click the terrain" in describe(picks)
    assert picks.pick(b) == "goal"
    start, goal = picks.pair()
    np.testing.assert_array_equal(start, a)
    np.testing.assert_array_equal(goal, b)
    assert "Distance 1.4 m" in describe(picks)
    assert picks.pick(c) == "start" and picks.pair() is None
    picks.reset()
    assert picks.start is None and picks.goal is None


def test_depth_pair_puts_truth_left_and_prediction_right_on_one_scale():
    truth = np.full((8, 16), 10.0, dtype=np.float32)
    predicted = np.full((8, 16), 90.0, dtype=np.float32)
    image = depth_pair_image(truth, predicted, 100.0)
    assert image.dtype == np.uint8 and image.shape[0] == 8 and image.shape[1] > 32
    assert not np.array_equal(image[0, 0], image[0, -1])
    np.testing.assert_array_equal(depth_pair_image(truth, truth, 100.0)[:, :16], image[:, :16])


def test_modes_table_marks_the_chosen_mode():
    text = modes_markdown(reply("ours", mode_costs=[0.5, 0.125, 0.75], chosen_mode=1, render_ms=40.0, inference_ms=9.5))
    assert "| 1 | **0.125** | flown |" in text
    assert "| 0 | 0.500 |  |" in text
    assert "inference 9.5 ms" in text
    assert modes_markdown(reply("expert")) == "No modes in this reply."


def test_enlarged_repeats_pixels_to_the_display_width():
    image = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    big = enlarged(image, 256)
    assert big.shape == (2 * 86, 3 * 86, 3)
    np.testing.assert_array_equal(big[::86, ::86], image)
    assert enlarged(np.zeros((4, 300, 3)), 256).shape == (4, 300, 3)


def test_lighter_moves_towards_white():
    assert lighter((0, 100, 255), 0.5) == (127, 177, 255)


def test_altitude_profile_is_an_rgb_image(small_terrain):
    positions = np.array([[10.0, 10.0, 20.0], [40.0, 40.0, 25.0], [80.0, 60.0, 30.0]])
    image = altitude_profile_image(positions, small_terrain, "vehicle v1")
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert image.std() > 10


def test_aircraft_mesh_points_along_body_x():
    vertices, faces = aircraft_mesh()
    assert faces.max() < len(vertices)
    assert vertices[:, 0].argmax() == 0 and vertices[0, 0] > 0


def test_in_rects_covers_an_l_shaped_region():
    points = np.array([[10.0, 10.0], [70.0, 10.0], [10.0, 70.0], [70.0, 70.0], [130.0, 10.0]])
    unseen = [[60.0, 0.0, 120.0, 120.0], [0.0, 60.0, 60.0, 120.0]]
    np.testing.assert_array_equal(in_rects(points, unseen), [False, True, True, True, False])
    np.testing.assert_array_equal(in_rects(points, [[0.0, 0.0, 60.0, 60.0]]), [True, False, False, False, False])


def test_overview_camera_looks_at_the_map_centre(small_terrain):
    position, look_at = overview_camera(small_terrain)
    np.testing.assert_allclose(look_at[:2], [60.0, 60.0])
    assert position[2] > small_terrain.z_max
    assert pytest.approx(look_at[2]) == small_terrain.z_mean


def test_pair_camera_frames_both_ends_from_the_south_west():
    start, goal = np.array([100.0, 100.0, 10.0]), np.array([200.0, 100.0, 20.0])
    position, look_at = pair_camera(start, goal)
    np.testing.assert_allclose(look_at, [150.0, 100.0, 15.0])
    assert position[0] < look_at[0] and position[1] < look_at[1] and position[2] > look_at[2]
    assert np.linalg.norm(position - look_at) > np.linalg.norm(goal - start)


def test_the_flight_panel_keeps_a_bounded_number_of_vehicles_and_poses():
    from console.flight_panel import MAX_TRACK_POSES, MAX_VEHICLES, Track, record_pose
    from server.messages import VehiclePose

    def pose(vid: str, seq: int, done: bool = False) -> VehiclePose:
        return VehiclePose(vid, seq, seq * 0.05, [float(seq), 0.0, 10.0], [1.0, 0.0, 0.0, 0.0], done=done)

    tracks: dict[str, Track] = {}
    for seq in range(3 * MAX_TRACK_POSES):
        assert record_pose(tracks, pose("long", seq)) == []
    kept = np.array(tracks["long"].positions)
    assert len(kept) <= MAX_TRACK_POSES
    assert kept[0, 0] == 0.0 and kept[-1, 0] == 3 * MAX_TRACK_POSES - 1  # still the whole flight
    record_pose(tracks, pose("finished", 0, done=True))
    dropped = [vid for i in range(MAX_VEHICLES + 3) for vid in record_pose(tracks, pose(f"v{i}", 0))]
    assert len(tracks) == MAX_VEHICLES
    assert dropped[:2] == ["finished", "long"]  # a finished vehicle goes first, then the one seen first


def test_the_flight_panel_keeps_the_backup_and_marks_each_intervention():
    from console.flight_panel import Track, record_pose
    from server.messages import BackupLoiter, VehiclePose

    loiter = BackupLoiter(10.0, 20.0, 30.0, 4.0)
    tracks: dict[str, Track] = {}
    record_pose(tracks, VehiclePose("v", 0, 0.0, [0.0, 0.0, 30.0], [1.0, 0, 0, 0], backup=loiter))
    record_pose(tracks, VehiclePose("v", 1, 0.1, [1.0, 0.0, 30.0], [1.0, 0, 0, 0], backup=loiter, interventions=2))
    track = tracks["v"]
    assert track.backup == loiter and [p.tolist() for p in track.interventions] == [[1.0, 0.0, 30.0]] * 2
    record_pose(tracks, VehiclePose("v", 2, 0.2, [1.0, 0.0, 30.0], [1.0, 0, 0, 0], done=True,
                                    reason="loitering: no verified loiter", backup=loiter, interventions=2))
    assert track.backup == loiter  # it ends on its backup: keep drawing it
    record_pose(tracks, VehiclePose("w", 0, 0.0, [0.0, 0.0, 30.0], [1.0, 0, 0, 0], backup=loiter))
    record_pose(tracks, VehiclePose("w", 1, 0.0, [0.0, 0.0, 30.0], [1.0, 0, 0, 0], done=True, reason="reached goal"))
    assert tracks["w"].backup is None and tracks["w"].interventions == []


def test_a_terrain_reply_is_inflated_no_further_than_its_declared_shape(small_terrain):
    import base64
    import zlib

    from console.terrain_panel import received_terrain
    from server.messages import TerrainReply
    from terrains.errors import NoeError

    reply = TerrainReply.of(small_terrain, "t", [], [])
    np.testing.assert_array_equal(received_terrain(reply).elevations, small_terrain.elevations)
    bomb = base64.b64encode(zlib.compress(bytes(400_000_000), 9)).decode()  # 400 MB of zeros in about 400 kB
    for shape, data, message in (([64, 64], bomb, "not the 64 x 64 grid it declares"),
                                 ([100_000, 100_000], bomb, "not a grid of at most"),
                                 ([64], bomb, "not a grid"),
                                 (list(small_terrain.shape), reply.elevations_zlib_b64[:-8] + "AAAAAAAA", "not"),
                                 (list(small_terrain.shape), "%%%", "not readable")):
        hostile = TerrainReply("t", 1.0, shape, data, [], [])
        with pytest.raises(NoeError, match=message):
            received_terrain(hostile)


def test_the_browser_gets_a_decimated_mesh_of_a_ten_kilometre_map_in_true_metres():
    """10 km at 5 m (4 million nodes, 8 million cells' triangles): the page gets at most
    ``MAX_BROWSER_FACES`` triangles spanning the whole map in metres, exact at the nodes it keeps."""
    from console.terrain_panel import MAX_BROWSER_FACES
    from terrains import ElevationMap, terrain_mesh

    x = np.arange(2001) * 5.0
    X, Y = np.meshgrid(x, x)
    emap = ElevationMap((300 * (1 + np.sin(X / 2300.0) * np.cos(Y / 3100.0))).astype(np.float32), 5.0)
    mesh = terrain_mesh(emap, max_faces=MAX_BROWSER_FACES)
    vertices = np.asarray(mesh.vertices)
    assert 0.8 * MAX_BROWSER_FACES < len(mesh.faces) <= MAX_BROWSER_FACES
    np.testing.assert_allclose([vertices[:, 0].min(), vertices[:, 1].min()], [0.0, 0.0])
    np.testing.assert_allclose([vertices[:, 0].max(), vertices[:, 1].max()], [10_000.0, 10_000.0])
    rows, cols = np.rint(vertices[:, 1] / 5.0).astype(int), np.rint(vertices[:, 0] / 5.0).astype(int)
    np.testing.assert_allclose(vertices[:, 2], emap.elevations[rows, cols], atol=1e-3)
