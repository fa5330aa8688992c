"""docker/ without Docker: the compose files parse and name only what exists, the Dockerfile's
COPY sources are in the repository and not ignored, its layers come in a cache-friendly order, and
the entrypoint's roles match the images.

``test_entrypoint.py`` runs the entrypoint and the router outside a container with the compose
files' settings; ``test_stack.py`` (``make docker-test``) builds the images and runs the stack.
"""

from __future__ import annotations

import fnmatch
import json
import os
import re
import shlex
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
NOE_SERVICES = ("server", "console", "scheduler", "worker")
ZENOH_SERVICES = ("server", "console")
"""The planning server and console are zenoh clients of the router; the Dask cluster is not."""


def interpolate(text: str, env: dict[str, str]) -> str:
    """Compose's ``${VAR}`` / ``${VAR:-default}`` substitution (the subset compose.yaml uses)."""
    def sub(match: re.Match[str]) -> str:
        name, default = match.group(1), match.group(3)
        value = env.get(name)
        return value if value else (default or "")
    return re.sub(r"\$\{([A-Z0-9_]+)(:-([^}]*))?\}", sub, text)


def load_compose(env: dict[str, str] | None = None, name: str = "compose.yaml") -> dict:
    return yaml.safe_load(interpolate((DOCKER / name).read_text(), env or {}))


def merged_compose(env: dict[str, str] | None = None) -> dict:
    """compose.yaml with compose.local.yaml over it, merged as compose merges override files."""
    def merge(base: dict, over: dict) -> dict:
        out = dict(base)
        for key, value in over.items():
            # compose replaces a healthcheck's test and a command outright, and merges mappings
            if isinstance(value, dict) and isinstance(out.get(key), dict):
                out[key] = merge(out[key], value)
            else:
                out[key] = value
        return out
    return merge(load_compose(env), load_compose(env, "compose.local.yaml"))


def dockerfile_instructions() -> list[tuple[str, str]]:
    """(instruction, arguments) pairs with continuation lines joined and comments dropped."""
    text = re.sub(r"\\\n", " ", (DOCKER / "Dockerfile").read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def stages() -> dict[str, list[tuple[str, str]]]:
    """The Dockerfile's instructions by stage name."""
    result: dict[str, list[tuple[str, str]]] = {}
    current: list[tuple[str, str]] = []
    for word, rest in dockerfile_instructions():
        if word == "FROM":
            current = []
            result[rest.split()[-1]] = current
        current.append((word, rest))
    return result


def healthcheck_command(stage: str) -> list[str]:
    """The ``CMD [...]`` of a stage's HEALTHCHECK, as an argv."""
    (args,) = [rest for word, rest in stages()[stage] if word == "HEALTHCHECK"]
    return json.loads(args[args.index("CMD") + 3:].strip())


def entrypoint_roles() -> set[str]:
    text = (DOCKER / "entrypoint.sh").read_text()
    return set(re.findall(r"^  ([a-z]+)\)$", text, flags=re.M))


def test_compose_parses_with_every_noe_service_built_from_this_repository() -> None:
    compose = load_compose()
    assert set(compose["services"]) == {"router", *NOE_SERVICES}
    targets = set(stages())
    for name in NOE_SERVICES:
        build = compose["services"][name]["build"]
        assert (DOCKER / build["context"]).resolve() == ROOT
        assert (ROOT / build["dockerfile"]).is_file()
        assert build["target"] in targets, f"{name}: no stage {build['target']} in the Dockerfile"


def test_router_is_the_official_zenoh_image_listening_where_the_services_connect() -> None:
    compose = load_compose()
    router = compose["services"]["router"]
    assert router["image"].startswith("eclipse/zenoh:")
    assert "tcp/[::]:7447" in router["command"]
    for name in ZENOH_SERVICES:
        env = compose["services"][name]["environment"]
        assert env["NOE_ZENOH_CONNECT"] == "tcp/router:7447"
        assert env["NOE_ZENOH_MODE"] == "client"
        assert compose["services"][name]["depends_on"]["router"] == {"condition": "service_healthy"}


def test_local_override_builds_every_image_on_the_local_base_and_the_router_from_our_dockerfile() -> None:
    compose = merged_compose()
    router = compose["services"]["router"]
    assert router["build"]["target"] == "router" and router["build"]["target"] in stages()
    assert router["image"].startswith("noe-router:")
    assert router["command"] == load_compose()["services"]["router"]["command"], "one command for both routers"
    assert router["healthcheck"]["test"][-2:] == ["--check", "tcp/127.0.0.1:7447"]
    for name in ("router", *NOE_SERVICES):
        assert compose["services"][name]["build"]["args"]["PYTHON_IMAGE"] == "noe-base:bookworm"
        assert compose["services"][name]["build"]["dockerfile"] == "docker/Dockerfile"
    (base,) = re.findall(r'^BASE_IMAGE="([^"]+)"', (DOCKER / "stack.sh").read_text(), flags=re.M)
    assert base == "noe-base:bookworm", "stack.sh makes the base the override names"


def test_every_service_runs_as_non_root_under_an_init_with_a_health_check() -> None:
    for compose in (load_compose(), merged_compose()):
        for name, service in compose["services"].items():
            assert service["init"] is True, name
            assert service.get("user") not in ("root", "0", "0:0"), name
        assert compose["services"]["router"]["user"] not in (None, "root", "0", "0:0")
        assert compose["services"]["router"]["healthcheck"]["test"][0] == "CMD"
        assert compose["services"]["scheduler"]["healthcheck"]["test"][0] == "CMD"
        assert compose["services"]["worker"]["depends_on"]["scheduler"] == {"condition": "service_healthy"}
    by_stage = stages()
    for stage in ("server", "console", "scheduler", "worker", "router"):
        users = [rest for word, rest in _lineage(by_stage, stage) if word == "USER"]
        assert users and users[-1] not in ("root", "0"), stage
    for stage in ("server", "console", "router"):
        assert any(word == "HEALTHCHECK" for word, _ in by_stage[stage]), stage


def _lineage(by_stage: dict[str, list[tuple[str, str]]], stage: str) -> list[tuple[str, str]]:
    """A stage's instructions after those of the stages it is built FROM."""
    instructions = by_stage[stage]
    parent = instructions[0][1].split()[0]
    return (_lineage(by_stage, parent) if parent in by_stage else []) + instructions


def test_environment_variables_configure_compose() -> None:
    default = load_compose()
    custom = load_compose({"NOE_SERVERS": "5", "NOE_PREFIX": "fleet", "NOE_PUBLISH_HOST": "0.0.0.0"})
    assert int(default["services"]["server"]["deploy"]["replicas"]) == 2
    assert int(custom["services"]["server"]["deploy"]["replicas"]) == 5
    assert custom["services"]["console"]["environment"]["NOE_PREFIX"] == "fleet"
    assert default["services"]["console"]["ports"] == ["127.0.0.1:8080:8080"]
    assert custom["services"]["console"]["ports"] == ["0.0.0.0:8080:8080"]
    names = {name for file in ("compose.yaml", "compose.local.yaml")
             for name in re.findall(r"\$\{([A-Z0-9_]+)", (DOCKER / file).read_text())}
    documented = set(re.findall(r"^([A-Z0-9_]+)=", (DOCKER / "env.example").read_text(), flags=re.M))
    assert names == documented, "every compose variable is documented in docker/env.example"


def test_compose_commands_are_roles_of_the_entrypoint_and_targets_default_to_them() -> None:
    compose = load_compose()
    roles = entrypoint_roles()
    assert {"serve", "console", "scheduler", "worker"} <= roles
    by_stage = stages()
    for name in NOE_SERVICES:
        service = compose["services"][name]
        assert service["command"][0] in roles
        (cmd,) = [rest for word, rest in by_stage[service["build"]["target"]] if word == "CMD"]
        assert json.loads(cmd) == service["command"]


def test_dask_workers_connect_to_the_scheduler_service_and_run_one_task_per_process() -> None:
    compose = load_compose({"NOE_WORKER_PROCESSES": "4"})
    scheduler, worker = compose["services"]["scheduler"], compose["services"]["worker"]
    assert scheduler["profiles"] == worker["profiles"] == ["collect"]
    assert worker["environment"]["NOE_SCHEDULER"] == f"tcp://scheduler:{scheduler['environment']['NOE_SCHEDULER_PORT']}"
    assert int(worker["environment"]["NOE_WORKER_PROCESSES"]) == 4
    assert scheduler["ports"] == ["127.0.0.1:8786:8786"]
    text = (DOCKER / "entrypoint.sh").read_text()
    assert "exec dask worker " in text and "--nthreads 1" in text and "exec dask scheduler " in text
    assert "noe cluster" not in text, "the zenoh collection queue is gone"


def test_dockerfile_copy_sources_exist_and_are_not_dockerignored() -> None:
    ignored = [p.strip() for p in (ROOT / ".dockerignore").read_text().splitlines()
               if p.strip() and not p.startswith("#")]
    copies = [shlex.split(rest) for word, rest in dockerfile_instructions() if word == "COPY"]
    sources = [src for args in copies if not args[0].startswith("--from") for src in args[:-1]]
    assert {"pyproject.toml", "noe.py", "terrains", "models", "server", "console"} <= set(sources)
    for src in sources:
        assert (ROOT / src).exists(), f"COPY source {src} is missing"
        assert not any(fnmatch.fnmatch(src, pattern) for pattern in ignored), f"{src} is dockerignored"


def test_image_bakes_in_the_default_terrain_and_the_checkpoints_as_package_data() -> None:
    from fnmatch import fnmatch

    import tomllib

    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "data/*" in package_data["terrains"] and "checkpoints/*" in package_data["models"]
    shipped = [p.relative_to(ROOT / "models").as_posix() for p in (ROOT / "models" / "checkpoints").rglob("*")
               if p.is_file()]
    left_out = [f for f in shipped  # a glob's * stops at a folder, as setuptools reads it
                if not any(fnmatch(f, g) and f.count("/") == g.count("/") for g in package_data["models"])]
    assert not left_out, f"shipped checkpoint files the wheel leaves out: {left_out}"
    (build,) = [rest for word, rest in stages()["wheel"] if word == "RUN"]
    assert re.search(r"pip wheel (--\S+ )*--wheel-dir /wheels \.$", build), "a regular wheel of the package"
    (install,) = [rest for word, rest in stages()["noe"] if word == "RUN" and "from=wheel" in rest]
    assert "pip install --no-deps /tmp/wheels/*.whl" in install
    assert list((ROOT / "terrains" / "data").glob("*.npz")), "the default terrain is shipped"


def test_mesa_only_where_the_role_renders() -> None:
    gl = stages()["runtime-gl"]
    assert gl[0][1] == "runtime AS runtime-gl"
    assert "MUJOCO_GL=egl" in " ".join(rest for word, rest in gl if word == "ENV")
    apt = " ".join(rest for word, rest in gl if word == "RUN")
    for package in ("libegl1", "libgl1-mesa-dri"):
        assert package in apt
    assert not any("apt-get" in rest for word, rest in stages()["runtime"] if word == "RUN")
    compose = load_compose()
    runtimes = {name: compose["services"][name]["build"].get("args", {}).get("NOE_RUNTIME", "runtime-gl")
                for name in NOE_SERVICES}
    assert runtimes == {"server": "runtime-gl", "console": "runtime", "scheduler": "runtime", "worker": "runtime-gl"}
    assert ("ARG", "NOE_RUNTIME=runtime-gl") in dockerfile_instructions() and stages()["noe"][0][1] == "${NOE_RUNTIME} AS noe"
    for stage in ("runtime", "router", "requirements", "wheel"):
        assert stages()[stage][0][1].split()[0] == "${PYTHON_IMAGE}"
    (arg,) = [rest for word, rest in dockerfile_instructions() if word == "ARG" and "PYTHON_IMAGE" in rest]
    assert arg == "PYTHON_IMAGE=python:3.11-slim"


def test_each_image_installs_the_extras_of_its_role() -> None:
    sys.path.insert(0, str(DOCKER))
    try:
        from requirements import requirements
    finally:
        sys.path.remove(str(DOCKER))
    compose = load_compose()
    names = {}
    for name in NOE_SERVICES:
        extras = compose["services"][name]["build"]["args"]["NOE_EXTRAS"]
        names[name] = {re.split(r"[<>=\[ ;]", r)[0] for r in requirements(ROOT / "pyproject.toml", [e for e in extras.split(",") if e])}
    assert "viser" in names["console"] and not {"torch", "onnxruntime", "torchvision"} & names["console"]
    assert "onnxruntime" in names["server"] and not {"torch", "torchvision", "viser"} & names["server"]
    assert not {"torch", "onnxruntime", "viser"} & (names["worker"] | names["scheduler"])
    assert "dask" in names["worker"] and "dask" in names["scheduler"]
    everything = {re.split(r"[<>=\[ ;]", r)[0] for r in requirements(ROOT / "pyproject.toml", ["all"])}
    assert {"torch", "onnxruntime", "viser", "numpy"} <= everything, "all = serve + console + train, expanded"
    with pytest.raises(SystemExit, match="no extra 'gpu'"):
        requirements(ROOT / "pyproject.toml", ["gpu"])


def test_dependencies_are_installed_before_the_package() -> None:
    """Cache-friendly order: the source is copied only in the wheel stage; a code change rebuilds
    the wheel and the one layer that installs it, never the dependency layer."""
    noe = stages()["noe"]
    deps = [i for i, (word, rest) in enumerate(noe) if word == "RUN" and "pip install --no-index" in rest and "-r" in rest]
    package = [i for i, (word, rest) in enumerate(noe) if word == "RUN" and "from=wheel" in rest]
    assert len(deps) == 1 and len(package) == 1 and deps[0] < package[0]
    assert "--mount=type=cache,target=/var/cache/noe-wheels" in noe[deps[0]][1], "wheels kept in a cache mount"
    before = [rest for word, rest in noe[:deps[0]] if word == "COPY"]
    assert before == ["--from=requirements /requirements.txt /tmp/requirements.txt"], \
        f"only the dependency list may be copied before the deps are installed: {before}"
    assert [rest for word, rest in stages()["requirements"] if word == "COPY"] == ["pyproject.toml docker/requirements.py /tmp/"]
    assert not any(word == "COPY" and not rest.startswith("--from") and "docker/" not in rest for word, rest in noe), \
        "no source in the noe images' layers"


def test_zenoh_version_is_one_for_the_official_router_the_local_router_and_the_python_package() -> None:
    (official,) = re.findall(r"eclipse/zenoh:\$\{ZENOH_VERSION:-([0-9.]+)\}", (DOCKER / "compose.yaml").read_text())
    local = merged_compose()["services"]["router"]["build"]["args"]["ZENOH_VERSION"]
    (dockerfile,) = [rest for word, rest in dockerfile_instructions() if word == "ARG" and "ZENOH_VERSION" in rest]
    from importlib.metadata import version
    assert official == local == dockerfile.split("=")[1] == version("eclipse-zenoh")


@pytest.mark.parametrize("stage", ["server", "console"])
def test_healthchecks_are_python_gets_on_the_configured_port_that_know_the_token(stage: str) -> None:
    argv = healthcheck_command(stage)
    assert argv[:2] == ["python", "-c"]
    assert {"server": "urllib.request.urlopen", "console": "http.client.HTTPConnection"}[stage] in argv[2]
    port_var = {"server": "NOE_HTTP_PORT", "console": "NOE_CONSOLE_PORT"}[stage]
    assert port_var in argv[2] and "NOE_TOKEN_FILE" in argv[2]
    if stage == "server":
        assert "/healthz" in argv[2] and "'Authorization': 'Bearer '" in argv[2]
        assert "health.get('router_connected') is False" in argv[2]


def test_entrypoint_is_posix_sh_and_the_scripts_are_executable() -> None:
    assert (DOCKER / "entrypoint.sh").read_text().startswith("#!/bin/sh\n")
    for script in ("entrypoint.sh", "stack.sh"):
        assert os.access(DOCKER / script, os.X_OK), script


def test_every_container_is_hardened_and_bounded() -> None:
    """No capabilities, no privilege gain, a read-only root with tmpfs for what must be written, and
    memory and process limits, in compose.yaml and with the local override over it."""
    for compose in (load_compose(), merged_compose()):
        for name, service in compose["services"].items():
            assert service["cap_drop"] == ["ALL"], name
            assert "no-new-privileges:true" in service["security_opt"], name
            assert service["read_only"] is True, name
            assert service["pids_limit"] > 0 and re.fullmatch(r"\d+[mg]", service["mem_limit"]), name
            if name in NOE_SERVICES:
                mounts = {entry.split(":")[0] for entry in service["tmpfs"]}
                assert mounts == {"/tmp", "/home/noe"}, name
    assert load_compose({"NOE_SERVER_MEMORY": "3g"})["services"]["server"]["mem_limit"] == "3g"


def test_the_scheduler_has_its_own_network_and_publish_host_on_loopback() -> None:
    default = load_compose()
    opened = load_compose({"NOE_PUBLISH_HOST": "0.0.0.0"})
    for compose in (default, opened):
        assert compose["services"]["scheduler"]["ports"] == ["127.0.0.1:8786:8786"], "NOE_PUBLISH_HOST opens it"
        assert compose["services"]["scheduler"]["networks"] == compose["services"]["worker"]["networks"] == ["dask"]
        for name in ("router", "server", "console"):
            assert "dask" not in compose["services"][name].get("networks", ["default"]), name
    assert opened["services"]["server"]["ports"][0].startswith("0.0.0.0:")
    chosen = load_compose({"NOE_SCHEDULER_PUBLISH_HOST": "10.0.0.5"})
    assert chosen["services"]["scheduler"]["ports"] == ["10.0.0.5:8786:8786"]
    assert set(default["networks"]) == {"dask"}


def test_access_and_tls_variables_reach_the_roles_that_use_them() -> None:
    env = {"NOE_TOKEN_FILE": "/run/secrets/noe_token", "NOE_ZENOH_CONFIG": "/run/zenoh.json5",
           "NOE_ALLOW_ORIGIN": "https://app.example.org", "NOE_DASK_TLS_CERT": "/run/node.pem",
           "NOE_SCHEDULER": "tls://scheduler:8786"}
    services = load_compose(env)["services"]
    for name in ("server", "console"):
        assert services[name]["environment"]["NOE_TOKEN_FILE"] == "/run/secrets/noe_token", name
        assert services[name]["environment"]["NOE_ZENOH_CONFIG"] == "/run/zenoh.json5", name
    assert services["server"]["environment"]["NOE_ALLOW_ORIGIN"] == "https://app.example.org"
    for name in ("scheduler", "worker"):
        assert services[name]["environment"]["NOE_DASK_TLS_CERT"] == "/run/node.pem", name
    assert services["worker"]["environment"]["NOE_SCHEDULER"] == "tls://scheduler:8786"
    assert "cluster_security(a)" in services["scheduler"]["healthcheck"]["test"][-1]
