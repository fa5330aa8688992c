"""How wrong the policy's predicted terrain is, measured: the onboard guard's error model.

The onboard guard flies over the ground as the policy predicts it (:mod:`.predicted_terrain`), so
its margin is only as good as what is known of that prediction's errors. They are measured, not
assumed: ``tests/bench/calibrate_onboard.py`` flies the shipped checkpoints closed loop on seeded
pairs of terrains, compares every prediction with the true map, and writes the table this module
loads (``onboard_calibration.json`` beside it, with the command that made it):

- per source (the predicted depth, back-projected; the elevation head under each waypoint), the
  bias and the standard deviation of one view's prediction of a cell, by horizontal range from
  where the view was taken;
- ``k_sigma``, how many of the fused estimate's standard deviations the guard adds so that the true
  ground stays under its ground with probability ``confidence`` (counted on the replayed flights,
  not taken from a normal table);
- ``execute_m``, the stretch of each plan the calibration flights flew before the next: the margin
  covers stretches of that length, so a rollout under the onboard guard flies it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from terrains.errors import NoeError

CALIBRATION_FILE = "onboard_calibration.json"
SHIPPED = Path(__file__).with_name(CALIBRATION_FILE)
"""The calibration of the shipped paper checkpoints (``models/checkpoints/``), and of any pair
without its own."""
FORMAT = "noe-onboard-calibration-1"
LEGACY_EXECUTE_M = 30.0
"""The step of a table that names none: every rollout flew 30 m of each plan before 2026-12-25."""


@dataclass(frozen=True)
class ErrorModel:
    """Bias and spread of one source's predicted elevation of a cell, by range (linear between
    the knots, constant beyond the last)."""

    range_m: tuple[float, ...]
    """Horizontal ranges of the knots, increasing."""
    bias_m: tuple[float, ...]
    """Mean of (predicted - true) elevation at each knot: what the guard subtracts."""
    sigma_m: tuple[float, ...]
    """Standard deviation of that error at each knot, positive."""

    def __post_init__(self) -> None:
        n = len(self.range_m)
        if n < 1 or len(self.bias_m) != n or len(self.sigma_m) != n:
            raise NoeError(f"ErrorModel.range_m, bias_m and sigma_m must be as long, got {n}, "
                           f"{len(self.bias_m)} and {len(self.sigma_m)}")
        if not np.all(np.diff(self.range_m) > 0):
            raise NoeError(f"ErrorModel.range_m must increase, got {self.range_m!r}")
        if not all(np.isfinite(self.bias_m)):
            raise NoeError(f"ErrorModel.bias_m must be finite, got {self.bias_m!r}")
        if not all(s > 0 and np.isfinite(s) for s in self.sigma_m):
            raise NoeError(f"ErrorModel.sigma_m must be positive, got {self.sigma_m!r}")

    def at(self, range_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(bias, sigma) at each range."""
        return (np.interp(range_m, self.range_m, self.bias_m), np.interp(range_m, self.range_m, self.sigma_m))


@dataclass(frozen=True)
class OnboardCalibration:
    """The error model of one policy's predicted terrain, and the margin it calls for."""

    depth: ErrorModel
    """The predicted depth, back-projected: one view's mean over the pixels in a cell."""
    elevation: ErrorModel
    """The elevation head: one view's prediction under a waypoint."""
    k_sigma: float
    """Margin in fused standard deviations: the true ground stays under the guard's ground (the
    highest estimate + k sigma within a cell) with probability ``confidence`` on the calibration
    flights."""
    confidence: float
    """The probability ``k_sigma`` was measured for."""
    source: str = ""
    """What was measured, and the command that made the table."""
    execute_m: float = LEGACY_EXECUTE_M
    """Arc length flown of each plan before the next on the calibration flights, and so under this
    guard (the shipped pair's 10 m: its ground is trusted nearest; a vehicle that climbs at 0.15
    rad keeps 30 m, docs/vehicles.md)."""

    def __post_init__(self) -> None:
        if not (self.k_sigma >= 0 and np.isfinite(self.k_sigma)):
            raise NoeError(f"OnboardCalibration.k_sigma must be non-negative, got {self.k_sigma!r}")
        if not 0 < self.confidence < 1:
            raise NoeError(f"OnboardCalibration.confidence must be in (0, 1), got {self.confidence!r}")
        if not (self.execute_m > 0 and np.isfinite(self.execute_m)):
            raise NoeError(f"OnboardCalibration.execute_m must be positive, got {self.execute_m!r}")

    def to_json(self) -> dict[str, Any]:
        def model(m: ErrorModel) -> dict[str, list[float]]:
            return {"range_m": list(m.range_m), "bias_m": list(m.bias_m), "sigma_m": list(m.sigma_m)}

        return {"format": FORMAT, "source": self.source, "k_sigma": self.k_sigma, "confidence": self.confidence,
                "execute_m": self.execute_m, "depth": model(self.depth), "elevation": model(self.elevation)}

    @classmethod
    def from_json(cls, doc: Any, where: str = "calibration") -> OnboardCalibration:
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise NoeError(f"{where} is not a noe onboard calibration (format {FORMAT!r} expected)")
        try:
            models = {name: ErrorModel(*(tuple(float(v) for v in doc[name][key])
                                         for key in ("range_m", "bias_m", "sigma_m")))
                      for name in ("depth", "elevation")}
            return cls(models["depth"], models["elevation"], float(doc["k_sigma"]), float(doc["confidence"]),
                       str(doc.get("source", "")), float(doc.get("execute_m", LEGACY_EXECUTE_M)))
        except (KeyError, TypeError, ValueError) as exc:
            raise NoeError(f"{where} is malformed: {exc!r}") from None

    @classmethod
    def load(cls, path: str | Path) -> OnboardCalibration:
        """From a file written by ``tests/bench/calibrate_onboard.py``."""
        path = Path(path)
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise NoeError(f"onboard calibration {path} is unreadable: {exc}") from None
        return cls.from_json(doc, str(path))


@cache
def shipped_calibration() -> OnboardCalibration:
    """The calibration of the shipped checkpoints (read once)."""
    return OnboardCalibration.load(SHIPPED)


def calibration_beside(checkpoint: str | Path) -> OnboardCalibration:
    """The calibration of the pair a checkpoint belongs to: ``onboard_calibration.json`` in its
    folder (as ``models/checkpoints/fixed-wing/`` ships one), else :func:`shipped_calibration`. A
    guard's margin belongs to the policy its errors were measured on."""
    path = Path(checkpoint).parent / CALIBRATION_FILE
    return OnboardCalibration.load(path) if path.is_file() else shipped_calibration()
