"""Server settings: TOML file, then flags; every bad value is a one-line NoeError naming it."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.session import ServerSettings, ZenohSettings, load_settings
from terrains.errors import NoeError


def test_defaults_bind_loopback_without_scouting() -> None:
    settings = load_settings(None)
    assert settings == ServerSettings()
    assert settings.zenoh.listen == ("tcp/127.0.0.1:7447",) and not settings.zenoh.multicast_scouting
    assert settings.http_host == "127.0.0.1" and settings.http_port == 8765


def test_toml_then_flags(tmp_path: Path) -> None:
    config = tmp_path / "noe.toml"
    config.write_text('[zenoh]\nmode = "router"\nlisten = ["tcp/127.0.0.1:9000"]\nprefix = "fleet/noe"\n'
                      '[http]\nport = 0\n[planners]\nours = "o.pt"\npolicy_workers = 3\npolicy_backend = "torch"\n'
                      'render_threads = "auto"\n')
    settings = load_settings(config, prefix="other", policy_workers=None, bc="b.pt")
    assert settings.zenoh == ZenohSettings(mode="router", listen=("tcp/127.0.0.1:9000",), prefix="other")
    assert (settings.http_port, settings.ours, settings.bc, settings.policy_workers) == (0, "o.pt", "b.pt", 3)
    assert settings.policy_backend == "torch" and load_settings(None).policy_backend == "onnx"
    assert load_settings(config, policy_backend="onnx").policy_backend == "onnx"
    assert settings.render_threads == "auto" and load_settings(None).render_threads == 0
    assert load_settings(config, render_threads=2).render_threads == 2


@pytest.mark.parametrize(("text", "overrides", "expected"), [
    ("", {"mode": "client"}, "a zenoh client needs at least one connect endpoint"),
    ("", {"prefix": "noe/*"}, "key prefix must be a plain key"),
    ("", {"listen": ("127.0.0.1:7447",)}, "zenoh endpoint must look like"),
    ("", {"render": "fast"}, "render must be subpixel, training or full"),
    ("", {"policy_backend": "tensorrt"}, "policy_backend must be onnx or torch"),
    ("", {"expert_workers": 0}, "expert_workers must be at least 1"),
    ("", {"render_threads": -1}, "render_threads must be a non-negative integer or 'auto'"),
    ("[planners]\nrender_threads = 'all'\n", {}, "render_threads must be a non-negative integer or 'auto'"),
    ("[zenoh]\nlisten = [\n", {}, "config"),
    ("[server]\nport = 1\n", {}, "unknown section [server]"),
    ("[zenoh]\nendpoint = 'x'\n", {}, "unknown key 'endpoint' in [zenoh]"),
])
def test_bad_settings(tmp_path: Path, text: str, overrides: dict, expected: str) -> None:
    config = tmp_path / "noe.toml"
    config.write_text(text)
    with pytest.raises(NoeError, match=expected.replace("[", r"\[").replace("*", r"\*")):
        load_settings(config, **overrides)
