"""The onboard guard's error model: the shipped table, its reading and its checks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from models.flight.calibration import SHIPPED, ErrorModel, OnboardCalibration, shipped_calibration
from terrains.errors import NoeError


def test_the_shipped_calibration_loads_and_grows_with_range() -> None:
    cal = shipped_calibration()
    assert cal.k_sigma >= 0 and 0 < cal.confidence < 1 and "calibrate_onboard.py" in cal.source
    for model in (cal.depth, cal.elevation):
        _, sigma = model.at(np.array([10.0, 80.0]))
        assert (sigma > 0).all()
    _, depth = cal.depth.at(np.array([10.0, 120.0]))
    assert depth[1] > depth[0]  # the predicted depth is worse far ahead


def test_error_model_interpolates_and_holds_its_ends() -> None:
    model = ErrorModel((10.0, 30.0), (1.0, 3.0), (2.0, 4.0))
    bias, sigma = model.at(np.array([0.0, 20.0, 99.0]))
    assert bias.tolist() == [1.0, 2.0, 3.0] and sigma.tolist() == [2.0, 3.0, 4.0]


@pytest.mark.parametrize(("args", "message"), [
    (((10.0, 5.0), (0.0, 0.0), (1.0, 1.0)), "range_m must increase"),
    (((10.0,), (0.0, 0.0), (1.0,)), "must be as long"),
    (((10.0,), (0.0,), (0.0,)), "sigma_m must be positive"),
    (((10.0,), (float("nan"),), (1.0,)), "bias_m must be finite"),
])
def test_error_model_checks_name_the_field(args, message) -> None:
    with pytest.raises(NoeError, match=message):
        ErrorModel(*args)


def test_a_calibration_round_trips_and_a_broken_file_says_so(tmp_path) -> None:
    cal = shipped_calibration()
    assert OnboardCalibration.from_json(json.loads(json.dumps(cal.to_json()))) == cal
    with pytest.raises(NoeError, match="k_sigma must be non-negative"):
        OnboardCalibration(cal.depth, cal.elevation, -1.0, 0.9)
    with pytest.raises(NoeError, match="confidence must be in"):
        OnboardCalibration(cal.depth, cal.elevation, 1.0, 1.0)
    with pytest.raises(NoeError, match="execute_m must be positive"):
        OnboardCalibration(cal.depth, cal.elevation, 1.0, 0.9, execute_m=0.0)
    broken = tmp_path / "cal.json"
    broken.write_text("{not json")
    with pytest.raises(NoeError, match="unreadable"):
        OnboardCalibration.load(broken)
    broken.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(NoeError, match="not a noe onboard calibration"):
        OnboardCalibration.load(broken)
    doc = json.loads(SHIPPED.read_text())
    del doc["depth"]["sigma_m"]
    broken.write_text(json.dumps(doc))
    with pytest.raises(NoeError, match="malformed"):
        OnboardCalibration.load(broken)


def test_a_table_that_names_no_step_was_flown_with_30_m_steps() -> None:
    """Tables written before the step was part of them (2026-12-25) were measured on 30 m steps."""
    doc = shipped_calibration().to_json()
    del doc["execute_m"]
    assert OnboardCalibration.from_json(doc).execute_m == 30.0


def test_each_shipped_pair_flies_with_its_own_calibration() -> None:
    """The paper pair has the shipped table; the fixed-wing pair its own, measured in its world's frame."""
    from models.flight import calibration_beside

    checkpoints = SHIPPED.parents[2] / "models" / "checkpoints"
    assert calibration_beside(checkpoints / "ours.pt") == shipped_calibration()
    fixed_wing = calibration_beside(checkpoints / "fixed-wing" / "ours.onnx")
    assert fixed_wing != shipped_calibration() and fixed_wing.confidence == 0.9
    # the paper vehicle's onboard guard flies the near 10 m of each plan, the fixed-wing's (0.15 rad climbs) 30 m
    assert shipped_calibration().execute_m == 10.0 and fixed_wing.execute_m == 30.0
    assert "--vehicle fixed-wing" in fixed_wing.source and "fixed-wing/ours.onnx" in fixed_wing.source
