"""Shared fixtures: small real terrains, so each test runs in seconds on 2 cores."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
