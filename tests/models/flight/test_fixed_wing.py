"""The fixed-wing model and its autopilot: limits held, paths tracked, wind seeded and bounded."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.config import ExpertConfig
from models.flight.fixed_wing import (
    AircraftState,
    Airframe,
    FixedWing,
    PathTracker,
    Wind,
    WindError,
    fly_path,
    noisy_pose,
)

AIRFRAME = Airframe.of(ExpertConfig())


def line(length_m: float = 100.0, z: float = 10.0, slope: float = 0.0) -> np.ndarray:
    s = np.linspace(0.0, length_m, int(length_m / 0.15) + 1)
    return np.column_stack([s, np.zeros_like(s), z + slope * s])


def circle(radius_m: float, turns: float = 2.0, z: float = 10.0) -> np.ndarray:
    a = np.linspace(0.0, turns * 2 * math.pi, int(turns * 2 * math.pi * radius_m / 0.15))
    return np.column_stack([radius_m * np.sin(a), radius_m * (1 - np.cos(a)), np.full_like(a, z)])


def test_bank_limit_makes_the_turn_radius_the_tightest_turn() -> None:
    v, r = AIRFRAME.airspeed_mps, AIRFRAME.turn_radius_m
    assert v**2 / (9.81 * math.tan(AIRFRAME.max_bank_rad)) == pytest.approx(r)


def test_straight_line_is_tracked_in_still_air() -> None:
    track = fly_path(FixedWing(AIRFRAME), line(), AircraftState(np.array([0.0, 2.0, 10.0]), 0.0))
    assert track.reached_end
    assert track.cross_track_m[0] == 0.0 and track.cross_track_m[1] == pytest.approx(2.0, abs=0.1)
    assert track.cross_track_m[-20:-1].max() < 0.05  # converged onto the line (the last step overshoots the end)


def test_a_circle_wider_than_the_turn_radius_is_tracked_and_the_bank_limit_holds() -> None:
    model = FixedWing(AIRFRAME)
    state = AircraftState(np.array([0.0, 0.0, 10.0]), 0.0)
    tracker = PathTracker(circle(1.5 * AIRFRAME.turn_radius_m))
    errors, banks = [], []
    for _ in range(400):
        error, ended = model.step(state, tracker, 0.05)
        errors.append(error)
        banks.append(abs(state.bank_rad))
        if ended:
            break
    assert max(banks) <= AIRFRAME.max_bank_rad + 1e-12
    assert np.percentile(errors, 95) < 0.5


def test_the_climb_limit_holds_on_a_path_too_steep_to_follow() -> None:
    model = FixedWing(AIRFRAME)
    state = AircraftState(np.array([0.0, 0.0, 10.0]), 0.0)
    tracker = PathTracker(line(slope=2.0))  # 63 degrees: far past the 0.6 rad limit
    gammas = []
    for _ in range(200):
        model.step(state, tracker, 0.05)
        gammas.append(state.flight_path_rad)
    assert max(gammas) <= AIRFRAME.max_climb_rad + 1e-12
    assert max(gammas) > 0.99 * AIRFRAME.max_climb_rad  # it climbs as steeply as it may


def test_crosswind_is_flown_with_a_crab_and_the_path_still_tracked() -> None:
    wind = Wind(north_mps=1.0)
    track = fly_path(FixedWing(AIRFRAME, wind), line(150.0), AircraftState(np.array([0.0, 0.0, 10.0]), 0.0))
    assert track.reached_end
    assert track.cross_track_m[len(track.cross_track_m) // 2:].max() < 0.3
    crab = track.headings_rad[-1]
    assert crab == pytest.approx(-math.asin(1.0 / AIRFRAME.airspeed_mps), abs=0.03)  # nose into the wind


def test_turbulence_is_seeded() -> None:
    def fly(seed: int) -> np.ndarray:
        model = FixedWing(AIRFRAME, Wind(0.5, 0.0, 0.4, seed=seed))
        return fly_path(model, line(), AircraftState(np.array([0.0, 0.0, 10.0]), 0.0)).positions

    assert np.array_equal(fly(3), fly(3))
    assert not np.array_equal(fly(3), fly(4))


@pytest.mark.parametrize("wind, message", [
    (dict(gust_mps=-0.1), "gust_mps must be non-negative"),
    (dict(east_mps=math.nan), "east_mps must be a finite number"),
    (dict(length_scale_m=0.0), "length_scale_m must be positive"),
])
def test_bad_wind_is_a_one_line_error(wind: dict, message: str) -> None:
    with pytest.raises(WindError, match=message):
        Wind(**wind)


def test_wind_past_what_the_vehicle_can_fly_is_refused() -> None:
    with pytest.raises(WindError, match="past 60% of the airspeed"):
        FixedWing(AIRFRAME, Wind(east_mps=0.9 * AIRFRAME.airspeed_mps))
    FixedWing(AIRFRAME, Wind(east_mps=0.3 * AIRFRAME.airspeed_mps, gust_mps=0.1 * AIRFRAME.airspeed_mps))


def test_pose_noise() -> None:
    rng = np.random.default_rng(0)
    p = np.array([1.0, 2.0, 3.0])
    assert np.array_equal(noisy_pose(p, 0.0, rng), p)
    samples = np.array([noisy_pose(p, 0.5, rng) for _ in range(2000)])
    assert samples.std(axis=0) == pytest.approx([0.5, 0.5, 0.5], rel=0.1)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(WindError, match="pose_noise_m"):
            noisy_pose(p, bad, rng)
