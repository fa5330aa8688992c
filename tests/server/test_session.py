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
    ("[planners]\nplans_per_client = 0\n", {}, "plans_per_client must be at least 1"),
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


def test_a_zenoh_config_file_is_the_base_and_what_it_sets_wins(tmp_path: Path, free_port) -> None:
    """TLS and access control from zenoh's own config: the server listens where its file says (TLS),
    a client that trusts the authority is served, one that does not cannot connect, and a denied key
    gets no reply."""
    from certificates import make_certificates

    certs = make_certificates(tmp_path)
    tls_port, tcp_port = free_port(), free_port()
    server_file, client_file = tmp_path / "server.json5", tmp_path / "client.json5"
    server_file.write_text(
        f'{{ listen: {{ endpoints: ["tls/localhost:{tls_port}"] }},  // a comment: JSON5\n'
        f'  transport: {{ link: {{ tls: {{ listen_certificate: "{certs.cert}", listen_private_key: "{certs.key}" }} }} }},\n'
        '  access_control: { enabled: true, default_permission: "allow",\n'
        '    rules: [{ id: "no-plan", messages: ["query"], flows: ["ingress"], permission: "deny", key_exprs: ["cfg/plan"] }],\n'
        '    subjects: [{ id: "anyone" }], policies: [{ rules: ["no-plan"], subjects: ["anyone"] }] } }\n')
    client_file.write_text(f'{{ transport: {{ link: {{ tls: {{ root_ca_certificate: "{certs.ca}" }} }} }} }}\n')
    server = ZenohSettings(listen=(f"tcp/127.0.0.1:{tcp_port}",), config_file=str(server_file)).open()
    try:
        queryables = [server.declare_queryable(f"cfg/{name}", lambda q: (q.reply(q.key_expr, b"ok"), q.drop()),
                                               complete=True) for name in ("health", "plan")]
        with pytest.raises(NoeError, match="cannot open the zenoh session"):  # the file's listen replaced noe's
            ZenohSettings(mode="client", listen=(), connect=(f"tcp/127.0.0.1:{tcp_port}",)).open().close()
        with pytest.raises(NoeError, match="cannot open the zenoh session"):  # no trust in the authority
            ZenohSettings(mode="client", listen=(), connect=(f"tls/localhost:{tls_port}",)).open().close()
        client = ZenohSettings(mode="client", listen=(), connect=(f"tls/localhost:{tls_port}",),
                               config_file=str(client_file)).open()
        try:
            assert [r.ok.payload.to_bytes() for r in client.get("cfg/health", timeout=5)] == [b"ok"]
            assert list(client.get("cfg/plan", timeout=2)) == []  # denied by the file's access control
        finally:
            client.close()
        for queryable in queryables:
            queryable.undeclare()
    finally:
        server.close()


@pytest.mark.parametrize(("text", "expected"), [("{ listen: ", "expected array"), ("{ nonsense: 1 }", "unknown field")])
def test_a_broken_zenoh_config_file_is_one_line(tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(text)
    with pytest.raises(NoeError, match=f"zenoh config {path}: .*{expected}") as caught:
        ZenohSettings(config_file=str(path)).open()
    assert "\n" not in str(caught.value) and ".cargo" not in str(caught.value)
    with pytest.raises(NoeError, match="No such file"):
        ZenohSettings(config_file=str(tmp_path / "missing.json5")).open()
    assert load_settings(None, config_file=str(path)).zenoh.config_file == str(path)
