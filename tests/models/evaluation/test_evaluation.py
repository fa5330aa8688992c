"""Evaluation: metrics on hand-made paths, pair sampling, and a small end-to-end ``noe evaluate``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from models.config import ExpertConfig, NoeConfig, preset
from models.config_overrides import updated
from models.evaluation.figures import PLANNER_COLOURS
from models.evaluation.metrics import (
    EvaluationPair,
    depth_metrics,
    dynamic_infeasible_share,
    is_collision_free,
    result_for,
    turn_radius,
)
from models.evaluation.runs import sample_pairs
from models.path import PlannedPath, path_metrics
from terrains import ElevationMap, NoeError, Observer, TerrainSplit, load_terrain, path_exposure
from terrains.layers import ElevationLayers


def line(a, b, n: int = 11) -> np.ndarray:
    return np.linspace(np.asarray(a, float), np.asarray(b, float), n)


def arc(radius: float, n: int = 40, z: float = 20.0) -> np.ndarray:
    t = np.linspace(0.0, np.pi, n)
    return np.stack([50 + radius * np.cos(t), 50 + radius * np.sin(t), np.full(n, z)], axis=1)


# -- metrics ---------------------------------------------------------------------------------


def test_straight_level_path_over_flat_ground(flat_terrain: ElevationMap) -> None:
    p = line([10, 50, 20], [90, 50, 20])
    m = path_metrics(p, flat_terrain)
    assert m.length_m == pytest.approx(80.0)
    assert m.mean_z_m == pytest.approx(20.0)
    assert m.mean_agl_m == pytest.approx(10.0)
    assert is_collision_free(p, flat_terrain)
    assert dynamic_infeasible_share(p, 3.0, 0.6) == 0.0


def test_path_dipping_into_a_hill_is_caught(small_terrain: ElevationMap) -> None:
    # The 30 m hill tops near (84, 84); a straight path at z = 25 passes through its flank.
    low = line([40, 84, 25], [110, 84, 25], 8)
    high = low + [0, 0, 40]
    assert path_metrics(low, small_terrain).min_clearance_m < 0
    assert not is_collision_free(low, small_terrain)
    assert is_collision_free(high, small_terrain)
    # The dip is between vertices: every vertex of this sparse path is above ground, only the
    # dense check sees the collision.
    sparse = np.array([[66, 84, 14], [102, 84, 14]], float)  # both ends ~2 m above the flanks
    vertex_agl = sparse[:, 2] - small_terrain.elevation(sparse[:, 0], sparse[:, 1])
    assert (vertex_agl > 0).all()
    assert not is_collision_free(sparse, small_terrain)


def test_no_path_is_not_collision_free(flat_terrain: ElevationMap) -> None:
    assert not is_collision_free(np.zeros((0, 3)), flat_terrain)
    assert not is_collision_free(np.array([[50.0, 50.0, 20.0]]), flat_terrain)


def test_turn_radius_of_circle_and_line() -> None:
    p = arc(5.0, 7)[:, :2]
    r = turn_radius(p[:-2], p[1:-1], p[2:])
    assert np.allclose(r, 5.0)
    s = line([0, 0, 0], [10, 0, 0], 4)[:, :2]
    assert np.isinf(turn_radius(s[:-2], s[1:-1], s[2:])).all()
    back = np.array([[0.0, 0.0], [5.0, 0.0], [1.0, 0.0]])
    assert turn_radius(back[:1], back[1:2], back[2:]) == 0.0


def test_dynamic_feasibility_limits() -> None:
    assert dynamic_infeasible_share(arc(3.5), 3.0, 0.6) == 0.0
    tight = dynamic_infeasible_share(arc(2.0), 3.0, 0.6)
    assert tight == pytest.approx(38 / 39)  # every segment but the first starts a too-tight turn
    # Straight, with one of four segments climbing at 45 degrees (over 0.6 rad).
    climb = np.array([[0, 0, 0], [10, 0, 0], [20, 0, 10], [30, 0, 10], [40, 0, 10]], float)
    assert dynamic_infeasible_share(climb, 3.0, 0.6) == pytest.approx(0.25)
    gentle = climb * [1, 1, 0.5]  # about 26.6 degrees: feasible
    assert dynamic_infeasible_share(gentle, 3.0, 0.6) == 0.0


def test_depth_metrics_over_terrain_pixels_by_hand() -> None:
    depth = np.full((4, 4), 40.0, np.float32)
    depth[0] = 1000.0  # sky at the far clip: left out
    exact = np.log(depth) / 10.0
    m = depth_metrics(exact, depth, log_depth_scale=10.0, max_depth_m=1000.0)
    assert (m.error_m, m.abs_rel, m.delta_1_25) == pytest.approx((0.0, 0.0, 1.0), abs=1e-4)
    off = exact + np.log(1.1) / 10.0  # 10 % too far everywhere, sky included
    m = depth_metrics(off, depth, log_depth_scale=10.0, max_depth_m=1000.0)
    assert (m.error_m, m.abs_rel, m.delta_1_25) == pytest.approx((4.0, 0.1, 1.0), rel=1e-4)
    # 12 terrain pixels: 6 exact, 3 at half the depth, 3 at 1.3 times it
    mixed = np.log(depth.astype(np.float64)) / 10.0
    mixed[1] += np.log(0.5) / 10.0
    mixed[2, :2] += np.log(1.3) / 10.0
    mixed[3, :1] += np.log(1.3) / 10.0
    m = depth_metrics(mixed, depth, log_depth_scale=10.0, max_depth_m=1000.0)
    # |error|: 4 x 20 m, 3 x 12 m, 5 x 0 -> 116 / 12; relative 4 x 0.5, 3 x 0.3 -> 2.9 / 12
    assert m.error_m == pytest.approx(116 / 12, rel=1e-5) and m.abs_rel == pytest.approx(2.9 / 12, rel=1e-5)
    assert m.delta_1_25 == pytest.approx(5 / 12)  # ratio 2 and 1.3 both fail the 1.25 test
    with pytest.raises(NoeError):
        depth_metrics(exact[:2], depth, log_depth_scale=10.0, max_depth_m=1000.0)
    assert np.isnan(depth_metrics(exact[:1], depth[:1], log_depth_scale=10.0, max_depth_m=1000.0).abs_rel)


def test_end_to_goal_and_length_over_straight_by_hand(flat_terrain: ElevationMap) -> None:
    pair = EvaluationPair(0, np.array([10.0, 50, 20]), np.array([70.0, 50, 20]))  # 60 m apart
    short = line([10, 50, 20], [50, 80, 12], 5)  # ends 20 m short and 30 m to the side: 50 m long
    r = result_for("ours", pair, PlannedPath("ours", True, short, np.tile([1.0, 0, 0, 0], (5, 1)), 0.0),
                   flat_terrain, ExpertConfig(), 1.0)
    assert r.end_to_goal_m == pytest.approx(np.hypot(20, 30))  # horizontal: the 8 m of z are left out
    assert r.length_over_straight == pytest.approx(np.sqrt(40**2 + 30**2 + 8**2) / 60.0)
    none = result_for("expert", pair, PlannedPath.infeasible("expert", "no"), flat_terrain, ExpertConfig(), 1.0)
    assert np.isnan(none.end_to_goal_m) and np.isnan(none.length_over_straight)


def test_result_for_infeasible_answer(flat_terrain: ElevationMap) -> None:
    pair = EvaluationPair(0, np.array([10.0, 10, 17.5]), np.array([70.0, 10, 17.5]))
    r = result_for("expert", pair, PlannedPath.infeasible("expert", "no solution"), flat_terrain,
                   ExpertConfig(), 5.0)
    assert not r.collision_free
    assert np.isnan(r.dynamic_infeasible_share)


def test_summary_counts_and_averages_over_the_right_pairs(flat_terrain: ElevationMap) -> None:
    """Three pairs: one path clear of the ground, one through it, one not answered."""
    from models.evaluation.results import summarise

    pairs = [EvaluationPair(i, np.array([10.0, 10 + 20 * i, 17.5]), np.array([70.0, 10 + 20 * i, 17.5]))
             for i in range(3)]
    clear = PlannedPath("bc", True, line([10, 10, 20], [70, 10, 20]), np.tile([1.0, 0, 0, 0], (11, 1)), 0.0)
    low = PlannedPath("bc", True, line([10, 30, 12], [50, 30, 5]), np.tile([1.0, 0, 0, 0], (11, 1)), 0.0)
    results = [result_for("bc", p, path, flat_terrain, ExpertConfig(), 7.0)
               for p, path in zip(pairs, [clear, low, PlannedPath.infeasible("bc", "none")], strict=True)]
    row = summarise(results)
    assert row["collision_free"] == 1 and row["planned"] == 2
    assert row["avg_path_length_m"] == pytest.approx((60.0 + np.hypot(40.0, 7.0)) / 2)
    assert row["avg_path_elevation_m"] == pytest.approx((20.0 + 8.5) / 2, abs=0.01)
    assert row["inference_ms_mean"] == pytest.approx(7.0) and row["inference_ms_std"] == pytest.approx(0.0)


# -- pairs -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def wide_terrain() -> ElevationMap:
    """260 m of gentle hills at 2 m: an unseen L wide enough for 50-100 m pairs."""
    x = np.arange(131) * 2.0
    X, Y = np.meshgrid(x, x)
    z = 10 + 8 * np.sin(X / 40.0) * np.cos(Y / 55.0)
    return ElevationMap(z.astype(np.float32), 2.0)


def test_pairs_stay_in_unseen_region_and_obey_distances(wide_terrain: ElevationMap) -> None:
    pairs = sample_pairs(wide_terrain, 30, seed=3)
    assert len(pairs) == 30
    split = TerrainSplit.of(wide_terrain)
    layers = ElevationLayers.build(wide_terrain, 5.0, 15.0)
    for p in pairs:
        assert 50.0 <= p.distance_m <= 100.0
        for end in (p.start, p.goal):
            assert split.unseen.contains(end[0], end[1]) and not split.train.contains(end[0], end[1])
            assert 10.0 <= end[0] <= 250.0 and 10.0 <= end[1] <= 250.0
            assert end[2] == pytest.approx(float(layers.middle(end[0], end[1])))
    assert [p.index for p in pairs] == list(range(30))


def test_pairs_are_seeded(wide_terrain: ElevationMap) -> None:
    a = sample_pairs(wide_terrain, 5, seed=1)
    b = sample_pairs(wide_terrain, 5, seed=1)
    c = sample_pairs(wide_terrain, 5, seed=2)
    assert all(np.array_equal(x.start, y.start) and np.array_equal(x.goal, y.goal) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0].start, c[0].start)


def test_observers_watch_each_pair_without_changing_the_pairs(wide_terrain: ElevationMap) -> None:
    plain = sample_pairs(wide_terrain, 4, seed=5)
    watched = sample_pairs(wide_terrain, 4, seed=5, observers=3)
    for a, b in zip(plain, watched, strict=True):
        assert np.array_equal(a.start, b.start) and np.array_equal(a.goal, b.goal) and a.observers == ()
        assert len(b.observers) == 3
        centre = 0.5 * (b.start[:2] + b.goal[:2])
        for o in b.observers:
            assert wide_terrain.contains(o.x, o.y) and o.height_m == 2.0
            assert np.hypot(o.x - centre[0], o.y - centre[1]) <= 400.0
    assert watched[0].observers == sample_pairs(wide_terrain, 4, seed=5, observers=3)[0].observers
    assert watched[0].observers != watched[1].observers


def test_flying_lower_behind_a_wall_is_seen_less() -> None:
    """A 12 m wall between the observer and the paths: 8 m above the ground they hide, 20 m up they are seen."""
    from models.evaluation.exposure_study import exposure_vs_height
    from terrains import Observer

    z = np.zeros((101, 101), np.float32)
    z[:, 40] = 12.0
    wall = ElevationMap(z, 1.0)
    pair = EvaluationPair(0, np.array([60.0, 10, 10]), np.array([60.0, 90, 10]), (Observer(10.0, 50.0),))
    results = [result_for("p", pair, PlannedPath("p", True, line([60, 10, h], [60, 90, h]), np.tile([1.0, 0, 0, 0],
                          (11, 1)), 0.0), wall, ExpertConfig(), 0.0) for h in (8.0, 9.0, 20.0, 21.0)]
    assert [r.metrics.exposure_share for r in results] == pytest.approx([0.0, 0.0, 1.0, 1.0])
    rel = exposure_vs_height(wall, {"p": results})
    assert rel["sample_pearson_r"] > 0.9 and rel["path_pearson_r"] > 0.9 and rel["paths"] == 4
    shares = {tuple(b["agl_m"]): b["seen_share"] for b in rel["seen_share_by_height"]}
    assert shares[(8.0, 10.0)] == 0.0 and shares[(20.0, 30.0)] == 1.0


def test_pairs_refuse_a_terrain_too_small(flat_terrain: ElevationMap) -> None:
    tiny = ElevationMap(np.zeros((61, 61), np.float32), 1.0)  # unseen L spans 40 m at most
    with pytest.raises(NoeError, match="pairs"):
        sample_pairs(tiny, 3, seed=0)
    with pytest.raises(NoeError):
        sample_pairs(flat_terrain, 0, seed=0)


# -- end to end ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, wide_terrain: ElevationMap):
    """The wide terrain on disk and two untrained tiny policies (32x32 cameras, narrow encoders)."""
    from models.config import PolicyConfig, preset
    from models.policy.checkpoint import save_untrained_checkpoint
    from terrains import save_terrain, terrain_id
    from terrains.camera import CameraConfig

    root = tmp_path_factory.mktemp("evaluate")
    save_terrain(wide_terrain, root / "t.tif")
    cfg = preset("lite", camera=CameraConfig(width=32, height=32),
                 policy=PolicyConfig(encoder="narrow_resnet", widths=(8, 8, 16, 16), blocks=(1, 1, 1, 1),
                                     mlp_hidden=32))
    for method in ("bc", "ours"):
        save_untrained_checkpoint(root / f"{method}.pt", cfg, method, terrain_id(wide_terrain))
    return root


@pytest.fixture(scope="module")
def evaluated_run(tiny_run):
    """``noe evaluate`` of the tiny run: 2 pairs, seed 1, 1 s of expert; its output directory."""
    import noe

    out = tiny_run / "eval"
    rc = noe.main(["evaluate", "--terrain", str(tiny_run / "t.tif"), "--policy", f"bc={tiny_run / 'bc.pt'}",
                   "--policy", f"ours={tiny_run / 'ours.pt'}", "--pairs", "2", "--seed", "1",
                   "--expert-time-s", "1", "--workers", "2", "--out", str(out)])  # experts on a local cluster
    assert rc == 0
    return out


def test_evaluate_writes_all_outputs(tiny_run, evaluated_run) -> None:
    import json

    out = evaluated_run
    doc = json.loads((out / "results.json").read_text())
    assert doc["pairs"] == 2 and list(doc["planners"]) == ["expert", "bc", "ours"]
    spec = {"avg_path_length_m", "avg_path_elevation_m", "collision_free", "inference_ms_mean",
            "inference_ms_std", "depth_error_m"}
    for name, row in doc["planners"].items():
        assert spec <= set(row), name
        assert {"avg_height_above_terrain_m", "dynamic_infeasible_share"} <= set(row)
        per_pair = doc["per_pair"][name]
        assert row["collision_free"] == sum(r["collision_free"] for r in per_pair)
        planned = [r for r in per_pair if r["feasible"]]
        assert row["planned"] == len(planned)
        assert row["avg_path_length_m"] == pytest.approx(np.mean([r["length_m"] for r in planned]))
        assert row["avg_exposure_share"] == pytest.approx(np.mean([r["exposure_share"] for r in planned]))
        assert row["avg_observers_seeing"] == pytest.approx(np.mean([r["mean_observers"] for r in planned]))
        for r in planned:  # what is seen is seen by one observer at least, and by the three at most
            assert r["exposure_share"] - 1e-9 <= r["mean_observers"] <= 3 * r["exposure_share"] + 1e-9, name
    assert all(len(p["observers"]) == 3 for p in doc["pair_list"])
    assert doc["exposure_vs_height"]["samples"] > 100 and doc["exposure_vs_height"]["paths"] >= 4
    expert_rows = doc["per_pair"]["expert"]
    assert [r["collision_free"] for r in expert_rows] == [r["feasible"] for r in expert_rows]  # verified paths
    assert doc["planners"]["expert"]["depth_error_m"] is None
    assert doc["planners"]["ours"]["depth_error_m"] > 0
    starts = {tuple(p["start"]) for p in doc["pair_list"]}
    assert len(starts) == 2
    _replan_and_compare(tiny_run, doc)
    emap = load_terrain(tiny_run / "t.tif")
    dzdy, dzdx = np.gradient(emap.elevations.astype(np.float64), emap.resolution_m)
    slope = np.degrees(np.arctan(np.hypot(dzdx, dzdy))).mean()  # how steep the evaluated terrain is
    assert doc["terrain_mean_slope_deg"] == pytest.approx(slope, abs=1e-3)
    table = (out / "results.md").read_text()
    assert f"mean slope {slope:.1f} deg" in table
    assert "| metric | paper BC | paper ours | expert | bc | ours |" in table
    assert "Ours vs BC" in table and "| Exposure: share of length seen (3 observers within 400 m) |" in table
    assert "Does flying lower hide the vehicle?" in table
    for figure, colours in (("paths_map.png", ("bc", "ours")), ("altitude_profiles.png", ("bc", "ours")),
                            ("exposure_vs_height.png", ("bc", "ours", "#888888"))):  # the bars are grey
        for colour in colours:  # each planner's paths (points, bars) drawn in its colour
            assert _pixels_of(out / figure, PLANNER_COLOURS.get(colour, colour)) > 20, (figure, colour)
    for name in ("bc", "ours"):  # the depth images: vivid colours (viridis, magma), not empty axes
        rgb = np.asarray(Image.open(out / f"depth_{name}.png").convert("RGB"), dtype=np.int16)
        assert ((rgb.max(axis=-1) - rgb.min(axis=-1)) > 80).sum() > 5000, name


def _pixels_of(png, colour: str) -> int:
    """How many pixels of a PNG are within a few levels of ``colour`` (``#rrggbb``)."""
    rgb = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
    want = np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(rgb - want).max(axis=-1) <= 10).sum())


def _replan_and_compare(run, doc) -> None:
    """Plan every pair again with each policy, outside the evaluation: the table's per-pair figures
    must be those of the plans themselves (inference and renders are deterministic on the CPU)."""
    from models.evaluation.metrics import is_collision_free
    from models.policy.inference import PolicyPlanner
    from terrains.rendering import TerrainRenderer

    emap = load_terrain(run / "t.tif")
    for name in ("bc", "ours"):
        policy = PolicyPlanner.load(run / f"{name}.pt")
        with TerrainRenderer(emap, policy.config.camera) as renderer:
            for pair, row in zip(doc["pair_list"], doc["per_pair"][name], strict=True):
                path, _, _ = policy.plan_to_goal(renderer, np.asarray(pair["start"]), np.asarray(pair["goal"]))
                metrics = path_metrics(path.positions, emap)
                assert row["length_m"] == pytest.approx(metrics.length_m, abs=1e-4), name
                assert row["mean_z_m"] == pytest.approx(metrics.mean_z_m, abs=1e-4), name
                seen = path_exposure(path.positions, emap, [Observer(*o) for o in pair["observers"]])
                assert row["exposure_share"] == pytest.approx(seen.share, abs=1e-6), name
                assert row["mean_observers"] == pytest.approx(seen.mean_observers, abs=1e-6), name
                assert row["collision_free"] == is_collision_free(path.positions, emap), name


def test_cached_expert_gives_the_full_runs_rows_without_planning(tiny_run, monkeypatch) -> None:
    import json

    import noe
    from models.evaluation import runs

    common = ["evaluate", "--terrain", str(tiny_run / "t.tif"), "--workers", "1", "--pairs", "2", "--seed", "4",
              "--expert-time-s", "1"]
    policies = ["--policy", f"bc={tiny_run / 'bc.pt'}", "--policy", f"ours={tiny_run / 'ours.pt'}"]
    cache = tiny_run / "expert_cache.json"
    assert noe.main([*common, *policies, "--out", str(tiny_run / "full"), "--expert-cache", str(cache)]) == 0
    full = json.loads((tiny_run / "full" / "results.json").read_text())

    def no_planning(*args, **kwargs):
        raise AssertionError("the expert planned although its answers were cached")

    monkeypatch.setattr(runs, "run_expert", no_planning)
    monkeypatch.setattr("models.evaluation.results.run_expert", no_planning)
    assert noe.main([*common, "--policy", f"ours={tiny_run / 'ours.pt'}", "--out", str(tiny_run / "cached"),
                     "--expert-cache", str(cache)]) == 0
    cached = json.loads((tiny_run / "cached" / "results.json").read_text())
    def untimed(row: dict) -> dict:  # a policy's inference time is measured anew on every run
        return {k: v for k, v in row.items() if not k.startswith("inference_ms")}

    assert cached["planners"]["expert"] == full["planners"]["expert"]
    assert cached["per_pair"]["expert"] == full["per_pair"]["expert"]
    assert untimed(cached["planners"]["ours"]) == untimed(full["planners"]["ours"])  # the policies-only run
    assert [untimed(r) for r in cached["per_pair"]["ours"]] == [untimed(r) for r in full["per_pair"]["ours"]]
    assert cached["pair_list"] == full["pair_list"]
    other_seed = [*common[:-4], "--seed", "5", "--expert-time-s", "1"]
    with pytest.raises(AssertionError, match="planned although"):  # other pairs: a miss, so it would plan
        noe.main([*other_seed, *policies, "--out", str(tiny_run / "miss"), "--expert-cache", str(cache)])


def test_closed_loop_replans_to_the_goal_with_every_guard(tiny_run, wide_terrain: ElevationMap) -> None:
    from models.evaluation.results import summarise, summarise_closed_loop
    from models.evaluation.runs import run_closed_loop, run_policy
    from models.policy.inference import PolicyPlanner
    from terrains.rendering import TerrainRenderer

    policy = PolicyPlanner.load(tiny_run / "ours.pt")
    # 200 m apart: twice what one plan reaches, so the goal needs several plans.
    ends = np.array([[30.0, 140.0], [230.0, 140.0]])
    z = wide_terrain.elevation(ends[:, 0], ends[:, 1]) + 10.0
    pairs = [EvaluationPair(0, np.append(ends[0], z[0]), np.append(ends[1], z[1]))]
    with TerrainRenderer(wide_terrain, policy.config.camera) as renderer:
        once = run_policy("ours", policy, renderer, wide_terrain, pairs, ExpertConfig())[0]
        loops = {guard: run_closed_loop("ours", policy, renderer, wide_terrain, pairs, ExpertConfig(), guard)[0]
                 for guard in ("none", "onboard", "map")}
    assert len(once.path.positions) == 11
    assert once.extras == {"chosen_mode": once.extras["chosen_mode"]}
    assert "reached_goal" not in summarise([once])
    for guard, result in loops.items():
        assert result.extras["guard"] == guard and result.extras["plans"] >= 3
        p = result.path.positions
        np.testing.assert_allclose(p[0], pairs[0].start)
        assert len(result.path.quaternions_wxyz) == len(p)
        if result.extras["reached_goal"]:
            np.testing.assert_allclose(p[-1, :2], pairs[0].goal[:2], atol=1e-6)
    guarded = loops["map"]
    assert guarded.extras["reached_goal"] and guarded.collision_free
    assert guarded.dynamic_infeasible_share == 0.0
    row = summarise_closed_loop([guarded])
    assert row["reached_goal"] == 1 and row["collision_free"] == 1
    assert 0.0 <= row["guard_changed_share"] <= 1.0 and row["plans_per_pair"] == guarded.extras["plans"]


def test_evaluate_writes_the_closed_loop_table(tiny_run) -> None:
    import json

    import noe

    out = tiny_run / "eval-closed"
    rc = noe.main(["evaluate", "--terrain", str(tiny_run / "t.tif"), "--policy", f"ours={tiny_run / 'ours.pt'}",
                   "--pairs", "2", "--seed", "1", "--expert-time-s", "0.5", "--guard", "none,map", "--workers", "1",
                   "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["closed_loop"]["guards"] == ["none", "map"]
    row = doc["closed_loop"]["planners"]["ours"]["map"]
    assert {"collision_free", "reached_goal", "avg_height_above_terrain_m", "dynamic_infeasible_share",
            "plans_per_pair", "guard_changed_share", "mean_height_added_m"} <= set(row)
    assert len(doc["closed_loop"]["per_pair"]["ours/none"]) == 2
    table = (out / "results.md").read_text()
    assert "## Closed loop" in table and "| ours | map |" in table and "| ours | none |" in table
    for figure in ("closed_loop_paths.png", "closed_loop_profiles.png"):
        assert (out / figure).stat().st_size > 1000, figure


def test_evaluate_flies_every_planner_with_the_gatekeeper_in_wind(tiny_run) -> None:
    import json

    import noe

    out = tiny_run / "eval-flown"
    rc = noe.main(["evaluate", "--terrain", str(tiny_run / "t.tif"), "--policy", f"ours={tiny_run / 'ours.pt'}",
                   "--pairs", "2", "--seed", "1", "--expert-time-s", "0.5", "--workers", "1", "--fly",
                   "--wind", "0.8,-0.4", "--gust-mps", "0.2", "--pose-noise-m", "0.1", "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "results.json").read_text())
    flown = doc["flown"]
    assert flown["conditions"] == {"wind_east_mps": 0.8, "wind_north_mps": -0.4, "gust_mps": 0.2, "pose_noise_m": 0.1}
    assert set(flown["planners"]) == {"ours", "expert"} and set(flown["planners"]["ours"]) == {"map", "onboard"}
    for name, by_guard in flown["planners"].items():
        for guard, row in by_guard.items():
            assert row["flights"] == 2 and row["strikes"] == 0 and row["without_backup_s"] == 0, (name, guard)
    for rows in flown["per_pair"].values():
        for row in rows:  # every flight ends at the goal or on its verified backup, never elsewhere
            assert row["reached_goal"] or row["reason"].startswith(("loitering: ", "no path to fly", "no verified")), row
    table = (out / "results.md").read_text()
    assert "## Flown" in table and "| ours | onboard |" in table and "| expert | - |" in table


@pytest.mark.parametrize("args", [["--guard", "wings"], ["--guard", "map,map"], ["--min-distance-m", "0"],
                                  ["--min-distance-m", "90", "--max-distance-m", "60"],
                                  ["--fly", "--wind", "east"], ["--fly", "--gust-mps", "-1"],
                                  ["--fly", "--wind", "4,0"], ["--fly", "--pose-noise-m", "nan"]])
def test_evaluate_refuses_bad_closed_loop_arguments(args: list[str], tiny_run, capsys) -> None:
    import noe

    rc = noe.main(["evaluate", "--terrain", str(tiny_run / "t.tif"), "--policy", f"ours={tiny_run / 'ours.pt'}",
                   *args, "--out", str(tiny_run / "bad")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("noe: error:")


def test_evaluate_flies_the_onboard_guard_with_the_calibration_it_is_given(tiny_run, evaluated_run, tmp_path) -> None:
    """``--onboard-calibration``: the closed loop's onboard guard takes that margin, and the results
    name the calibration used (the shipped one by default)."""
    import json

    import noe
    from models.flight.calibration import shipped_calibration

    shipped = shipped_calibration()
    default = json.loads((evaluated_run / "results.json").read_text())["planners"]["ours"]["onboard_calibration"]
    assert default["k_sigma"] == shipped.k_sigma  # the tiny run's folder has none of its own
    wide = shipped.to_json() | {"k_sigma": 3.0, "source": "a wide margin, for the test"}
    (tmp_path / "cal.json").write_text(json.dumps(wide))
    heights = {}
    for name, extra in (("shipped", []), ("wide", ["--onboard-calibration", str(tmp_path / "cal.json")])):
        out = tmp_path / name
        rc = noe.main(["evaluate", "--terrain", str(tiny_run / "t.tif"), "--policy", f"ours={tiny_run / 'ours.pt'}",
                       "--pairs", "2", "--seed", "1", "--expert-time-s", "0.5", "--workers", "1", "--guard", "onboard",
                       *extra, "--out", str(out)])
        assert rc == 0
        doc = json.loads((out / "results.json").read_text())
        heights[name] = doc["closed_loop"]["planners"]["ours"]["onboard"]["mean_height_added_m"]
    assert doc["planners"]["ours"]["onboard_calibration"] == {"k_sigma": 3.0, "confidence": shipped.confidence,
                                                              "execute_m": shipped.execute_m,
                                                              "source": "a wide margin, for the test"}
    assert heights["wide"] > heights["shipped"]  # 3 standard deviations lift more than the shipped margin


@pytest.mark.parametrize("content", [None, "{not json", '{"format": "something else"}'])
def test_evaluate_refuses_a_missing_or_broken_onboard_calibration(content, tiny_run, tmp_path, capsys) -> None:
    import noe

    path = tmp_path / "cal.json"
    if content is not None:
        path.write_text(content)
    rc = noe.main(["evaluate", "--terrain", str(tiny_run / "t.tif"), "--policy", f"ours={tiny_run / 'ours.pt'}",
                   "--guard", "onboard", "--onboard-calibration", str(path), "--out", str(tmp_path / "out")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("noe: error:") and "calibration" in err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("spec", ["ours", "=x.pt", "expert=x.pt", "ours=/no/such.pt"])
def test_evaluate_refuses_bad_policy_arguments(spec: str, tiny_run, capsys) -> None:
    import noe

    rc = noe.main(["evaluate", "--terrain", str(tiny_run / "t.tif"), "--policy", spec, "--out",
                   str(tiny_run / "bad")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("noe: error:")


def test_reproduce_redoes_an_evaluation_made_with_other_pairs_seed_or_budget(evaluated_run) -> None:
    from models.evaluation.reproduce import ReproduceSettings, evaluated

    same = ReproduceSettings(pairs=2, seed=1, expert_time_s=1.0)
    assert evaluated(evaluated_run, same)
    for changed in ({"pairs": 3}, {"seed": 2}, {"expert_time_s": 10.0}):
        assert not evaluated(evaluated_run, replace(same, **changed)), changed
    assert not evaluated(evaluated_run.parent / "nowhere", same)


def test_evaluate_for_the_policies_own_vehicle_is_the_evaluation_without_one(tiny_run, evaluated_run) -> None:
    """``--vehicle paper`` is the checkpoints' world at k = 1: the policies plan on the terrain itself,
    the same rows to the last digit as without ``--vehicle``."""
    import json

    import noe

    out = tiny_run / "eval-paper"
    rc = noe.main(["evaluate", "--terrain", str(tiny_run / "t.tif"), "--policy", f"bc={tiny_run / 'bc.pt'}",
                   "--policy", f"ours={tiny_run / 'ours.pt'}", "--pairs", "2", "--seed", "1", "--expert-time-s", "0.5",
                   "--workers", "1", "--vehicle", "paper", "--out", str(out)])
    assert rc == 0
    with_vehicle, without = (json.loads((d / "results.json").read_text()) for d in (out, evaluated_run))
    assert with_vehicle["pair_list"] == without["pair_list"]
    for name in ("bc", "ours"):
        for got, want in zip(with_vehicle["per_pair"][name], without["per_pair"][name], strict=True):
            assert {**got, "inference_ms": None} == {**want, "inference_ms": None}, name
        assert with_vehicle["planners"][name]["policy_scale"] == without["planners"][name]["policy_scale"] == 1.0
    assert with_vehicle["vehicle"] == without["vehicle"] == "paper"
    assert "Vehicle paper: every planner plans on this terrain with its limits." in (out / "results.md").read_text()


def test_a_scaled_copy_of_the_policies_world_is_evaluated_in_their_frame_and_judged_at_true_size(tmp_path) -> None:
    """``paper-x22`` is the shipped policies' world with every length times k. On (a corner of) the
    embedded terrain times k the pairs are the k = 1 evaluation's times k, the policies plan over the
    terrain divided by k, and their paths and every figure of the tables are the k = 1 evaluation's
    on that terrain (the embedded one, to float32 rounding) times k."""
    import json

    import noe
    from models.evaluation.runs import run_closed_loop, run_policy
    from models.policy.inference import PolicyPlanner
    from models.policy.onnx_cache import SHIPPED_CHECKPOINTS
    from models.vehicle import PAPER, expert_config_for, load_vehicle, scaled_terrain
    from terrains import default_terrain, save_terrain
    from terrains.rendering import TerrainRenderer

    vehicle = load_vehicle("paper-x22")
    k = vehicle.turn_radius_m / PAPER.turn_radius_m
    full = default_terrain()
    emap = ElevationMap(full.elevations[:401, :401], full.resolution_m)  # a 400 m corner: quicker renders
    true_size = ElevationMap(emap.elevations * np.float32(k), emap.resolution_m * k)
    save_terrain(true_size, tmp_path / "x22.npz")
    out = tmp_path / "eval"
    rc = noe.main(["evaluate", "--terrain", str(tmp_path / "x22.npz"), "--vehicle", "paper-x22",
                   "--policy", f"bc={SHIPPED_CHECKPOINTS / 'bc.pt'}", "--policy", f"ours={SHIPPED_CHECKPOINTS / 'ours.pt'}",
                   "--pairs", "2", "--min-distance-m", f"{50 * k}", "--max-distance-m", f"{100 * k}", "--guard", "map",
                   "--fly", "--expert-time-s", "0.5", "--workers", "1", "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["vehicle"] == "paper-x22" and doc["planners"]["expert"]["vehicle"] == "paper-x22"
    for name in ("bc", "ours"):
        row = doc["planners"][name]
        assert (row["vehicle"], row["policy_world"]) == ("paper-x22", "paper")
        assert row["policy_scale"] == pytest.approx(k)
        flown = doc["flown"]["planners"][name]["map"]  # at true size by the vehicle model, planned in the frame
        assert flown["flights"] == 2 and flown["strikes"] == 0 and flown["at_goal"] == 2, (name, flown)
    assert ("Vehicle paper-x22: the expert plans at true size; bc and ours in their world 'paper' scaled by 1/22.22"
            in (out / "results.md").read_text())
    pairs = [EvaluationPair(i, np.array(p["start"]), np.array(p["goal"])) for i, p in enumerate(doc["pair_list"])]
    for pair, small in zip(pairs, sample_pairs(emap, 2, 0), strict=True):  # the edge margin scales too
        np.testing.assert_allclose(np.stack([pair.start, pair.goal]), k * np.stack([small.start, small.goal]), rtol=1e-6)

    frame = scaled_terrain(true_size, k)
    in_frame = [replace(p, start=p.start / k, goal=p.goal / k) for p in pairs]
    for name in ("bc", "ours"):
        policy = PolicyPlanner.load(SHIPPED_CHECKPOINTS / f"{name}.onnx")
        world = policy.config.expert
        with TerrainRenderer(frame, policy.config.camera) as renderer:
            once = run_policy(name, policy, renderer, frame, in_frame, world)
            loops = run_closed_loop(name, policy, renderer, frame, in_frame, world, "map")
            scaled = run_policy(name, policy, renderer, true_size, pairs, expert_config_for(vehicle, world), k=k)
        for small, big in zip(once, scaled, strict=True):  # the paths themselves
            np.testing.assert_allclose(big.path.positions, k * small.path.positions, rtol=1e-9, atol=1e-6)
        for small, row in zip(once, doc["per_pair"][name], strict=True):
            assert row["chosen_mode"] == small.extras["chosen_mode"] and row["collision_free"] == small.collision_free
            assert row["dynamic_infeasible_share"] == small.dynamic_infeasible_share, name
            for key, value in (("length_m", small.metrics.length_m), ("mean_z_m", small.metrics.mean_z_m),
                               ("mean_agl_m", small.metrics.mean_agl_m), ("depth_error_m", small.depth.error_m)):
                assert row[key] == pytest.approx(k * value, rel=1e-3), (name, key)  # resampled every 0.1 m: finer at k
            assert row["depth_abs_rel"] == pytest.approx(small.depth.abs_rel, rel=1e-5)
        for small, row in zip(loops, doc["closed_loop"]["per_pair"][f"{name}/map"], strict=True):
            assert (row["reached_goal"], row["collision_free"]) == (small.extras["reached_goal"], small.collision_free)
            assert row["plans"] == small.extras["plans"] and row["dynamic_infeasible_share"] == 0.0
            for key, value in (("length_m", small.metrics.length_m), ("mean_agl_m", small.metrics.mean_agl_m)):
                assert row[key] == pytest.approx(k * value, rel=1e-3), (name, key)


def test_results_json_comes_last_so_a_failed_evaluation_leaves_none(tiny_run, tmp_path) -> None:
    """The figures cannot be written (a directory is in the way): the evaluation fails, and leaves no
    results.json that ``noe reproduce`` would take for a finished stage; nor any half-written file."""
    from models.evaluation.results import evaluate_to_dir

    out = tmp_path / "eval"
    (out / "paths_map.png").mkdir(parents=True)
    with pytest.raises(OSError):
        evaluate_to_dir(load_terrain(tiny_run / "t.tif"), {"bc": tiny_run / "bc.pt"}, out, pairs=1, seed=1,
                        expert_time_s=0.5)
    assert sorted(p.name for p in out.iterdir()) == ["paths_map.png"]


@pytest.mark.slow
def test_reproduce_runs_every_stage_then_resumes(tmp_path, wide_terrain: ElevationMap, capsys) -> None:
    """The whole pipeline at toy size on a terrain placed in the run directory, with two paths on the
    steep second terrain, then again: all skipped."""
    import json

    from models.data.dataset import training_dataset
    from models.evaluation.reproduce import STEEP_TERRAIN_SEED, ReproduceSettings, reproduce
    from terrains import generate_terrain, load_terrain, save_terrain, terrain_id

    save_terrain(wide_terrain, tmp_path / "terrain.tif")
    small = updated(preset("lite"), {"data": {"trajectories": 2, "steep_trajectories": 2},
                                     "train": {"epochs": 1, "depth_epochs": 1}})
    settings = ReproduceSettings(config=small, out=tmp_path, workers=1, pairs=2, expert_time_s=1.0, run_seed=1)
    doc = reproduce(settings)
    steep = load_terrain(tmp_path / "steep_terrain.tif")
    assert terrain_id(steep) == terrain_id(generate_terrain(STEEP_TERRAIN_SEED + 1, relief_m=140.0))
    both = training_dataset([tmp_path / "dataset", tmp_path / "steep_dataset"])
    assert len(both.terrains) == 2
    assert list(doc["planners"]) == ["expert", "bc", "ours"]
    log = json.loads((tmp_path / "reproduce.json").read_text())
    assert NoeConfig.from_dict(log["settings"]["config"]) == settings.run_config()  # the run records it whole
    assert log["stage_cpu_seconds"]["train bc and ours"] > 0  # bc and ours side by side, ours on bc's depth stage
    from models.policy.checkpoint import load_checkpoint

    bc, ours = (load_checkpoint(tmp_path / f"{m}.pt") for m in ("bc", "ours"))
    assert bc["epoch"] == ours["epoch"] == 2 and bc["history"][0] == ours["history"][0]
    assert bc["dataset_id"] == ours["dataset_id"] == both.dataset_id  # trained on both terrains' paths
    import torch  # the depth stage on every core (the collection's Dask cluster must not leave OMP_NUM_THREADS=1
    # behind), then the two joint stages on one each

    for ckpt in (bc, ours):
        assert [row["threads"] for row in ckpt["history"]] == [torch.get_num_threads(), 1]
    for name in ("bc.pt", "ours.pt", "eval/results.json", "eval/paths_map.png", "reproduce.json"):
        assert (tmp_path / name).is_file(), name
    capsys.readouterr()
    reproduce(settings)
    err = capsys.readouterr().err
    for stage in ("terrain", "collect", "steep terrain", "collect steep", "train bc and ours", "evaluate"):
        assert f"{stage}: output exists, skipped" in err
    assert json.loads((tmp_path / "reproduce.json").read_text())["stage_seconds"]["evaluate"] == 0.0


@pytest.mark.slow
def test_reproduce_for_a_vehicle_trains_in_its_world_on_true_size_country(tmp_path, wide_terrain) -> None:
    """``--vehicle fixed-wing`` at toy size: the terrains at true size (the first placed, the second the
    generated country), the data and the training in the world 22.2 times smaller, the checkpoints
    flying the fixed-wing at that k."""
    import json

    from models.data.dataset import training_dataset
    from models.evaluation.reproduce import COUNTRY, ReproduceSettings, reproduce
    from models.policy.checkpoint import load_checkpoint
    from models.vehicle import FIXED_WING, training_world, world_scale
    from terrains import save_terrain

    small = updated(preset("lite"), {"data": {"trajectories": 2, "steep_trajectories": 1},
                                     "train": {"epochs": 1, "depth_epochs": 1}})
    settings = ReproduceSettings(config=small, out=tmp_path, workers=1, pairs=2, expert_time_s=1.0,
                                 vehicle=FIXED_WING)
    k = settings.scale
    assert k == pytest.approx(66.67 / 3)
    true_size = ElevationMap(wide_terrain.elevations * np.float32(k), wide_terrain.resolution_m * k)
    save_terrain(true_size, tmp_path / "terrain.tif")
    reproduce(settings)
    second = load_terrain(tmp_path / "second_terrain.tif")
    assert second.size_m == (COUNTRY["size_m"], COUNTRY["size_m"])  # generated at true size
    data = training_dataset([tmp_path / "dataset", tmp_path / "second_dataset"])
    assert [t.resolution_m for t in data.terrains] == pytest.approx([wide_terrain.resolution_m,
                                                                      COUNTRY["resolution_m"] / k])
    for name in ("bc", "ours"):
        config = load_checkpoint(tmp_path / f"{name}.pt")["config"]
        assert (config.expert.vehicle, config.expert.vehicle_scale) == ("fixed-wing", pytest.approx(k))
        assert world_scale(training_world(config), FIXED_WING) == pytest.approx(k)
    assert json.loads((tmp_path / "reproduce.json").read_text())["settings"]["vehicle"] == "fixed-wing"


def test_the_lite_preset_collects_on_a_steep_second_terrain_unless_told_not_to() -> None:
    from models.config import DataConfig
    from models.evaluation.reproduce import ReproduceSettings

    assert ReproduceSettings().run_config().data.steep_trajectories == 600
    flat_only = updated(preset("lite"), {"data": {"steep_trajectories": 0}})
    assert ReproduceSettings(config=flat_only).run_config().data.steep_trajectories == 0
    assert ReproduceSettings(config=preset("paper")).run_config().data.steep_trajectories == 0
    seeded = ReproduceSettings(run_seed=3).run_config()
    assert seeded.train.seed == 3 and replace(seeded, train=preset("lite").train) == preset("lite")
    with pytest.raises(NoeError, match="steep_trajectories"):
        DataConfig(steep_trajectories=-1)


def test_reproduce_takes_config_and_set_and_refuses_a_bad_one_before_any_stage(tmp_path, capsys) -> None:
    import noe
    from noe import build_parser

    args = build_parser().parse_args(["reproduce", "--out", str(tmp_path / "run")])
    assert (args.workers, args.expert_time_s) == (None, 10.0)  # the machine's cores, README's Table 1 budget
    recipe = tmp_path / "recipe.toml"
    recipe.write_text("[camera]\nwidth = 100\n")
    for extra, message in ((["--set", "data.nope=1"], "unknown configuration field data.nope"),
                           (["--set", "train.epochs=-1"], "TrainConfig.epochs must be positive"),
                           (["--config", str(recipe)], "must be multiples of 32"),
                           (["--config", str(tmp_path / "missing.toml")], "cannot read configuration")):
        assert noe.main(["reproduce", "--out", str(tmp_path / "run"), *extra]) == 2, extra
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (extra, err)
    assert not (tmp_path / "run").exists()


def test_evaluate_defaults_to_every_core_and_the_table_1_budget_and_sets_the_expert_alone(tiny_run, capsys) -> None:
    import os

    import noe
    from models.cli.evaluate import evaluation_expert
    from models.evaluation.runs import machine_cores
    from models.policy.checkpoint import load_checkpoint
    from noe import build_parser

    args = build_parser().parse_args(["evaluate", "--terrain", "t.tif", "--out", "o"])
    assert (args.workers, args.expert_time_s) == (None, 10.0)
    assert machine_cores() == len(os.sched_getaffinity(0)) >= 1
    policies = {"ours": tiny_run / "ours.pt"}
    own = load_checkpoint(tiny_run / "ours.pt")["config"].expert
    assert evaluation_expert(policies, None, "torch") is None  # evaluate_to_dir takes the checkpoint's own
    changed = evaluation_expert(policies, {"algorithm": "rrtconnect"}, "torch")
    assert changed == replace(own, algorithm="rrtconnect")
    rc = noe.main(["evaluate", "--terrain", str(tiny_run / "t.tif"), "--policy", f"ours={tiny_run / 'ours.pt'}",
                   "--set", "train.epochs=3", "--out", str(tiny_run / "bad")])
    assert rc == 2
    assert "noe evaluate takes the configuration sections expert, not train" in capsys.readouterr().err
