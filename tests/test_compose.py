"""docker-compose.yml, exercised without a Docker engine: every service's command is a valid `hil` invocation, and
the services' commands run as local processes against a local router (endpoint overridden the way compose sets it)."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hil.cli import build_parser
from hil.runtime import bus as busmod
from hil.runtime import mcapio

COMPOSE = Path("docker-compose.yml")


SECURE = Path("docker-compose.secure.yml")


def _services(path=COMPOSE, override=None):
    """The services, with an override file merged as compose does (its keys replace, its maps merge)."""
    svcs = yaml.safe_load(path.read_text())["services"]
    for name, extra in (yaml.safe_load(override.read_text())["services"] if override else {}).items():
        svc = svcs[name]
        for k, v in extra.items():
            svc[k] = {**svc.get(k, {}), **v} if isinstance(v, dict) and isinstance(svc.get(k), dict) else v
    return svcs


def _subst(arg: str, env: dict) -> str:
    """Compose variable substitution: ${VAR:-default} and ${VAR}."""
    return re.sub(r"\$\{(\w+)(?::-([^}]*))?\}", lambda m: env.get(m.group(1), m.group(2) or ""), arg)


def _argv(svc: dict, env: dict) -> list[str]:
    cmd = svc["command"]
    cmd = cmd.split() if isinstance(cmd, str) else list(cmd)
    return [_subst(a, env) for a in cmd]


def test_every_service_command_is_a_valid_hil_invocation():
    svcs = _services()
    assert {"router", "recorder", "tsa", "fdne", "controller", "viewer", "emt"} <= set(svcs)
    assert svcs["router"]["image"] == svcs["emt"]["image"]     # the router's zenoh is the nodes' zenoh
    assert svcs["router"]["ports"] == ["${HIL_ROUTER_BIND:-127.0.0.1}:7447:7447"]   # the host's loopback only
    assert all(p.startswith("127.0.0.1:") for p in svcs["viewer"]["ports"])
    assert all(s["healthcheck"]["start_period"] for s in svcs.values() if "healthcheck" in s)
    assert yaml.safe_load(COMPOSE.read_text())["x-hil"]["volumes"][1].endswith(":/app/numba-cache")
    assert "ENV NUMBA_CACHE_DIR=/app/numba-cache" in Path("Dockerfile").read_text()
    parser = build_parser()
    for name, svc in svcs.items():
        argv = _argv(svc, {})
        assert argv[0] == "hil", name
        args = parser.parse_args(argv[1:])                 # raises SystemExit on a bad invocation
        assert callable(args.func), name
        if args.command == "node":
            from hil.runtime import config

            cfg = config.load(args.config)
            assert args.name in cfg["nodes"] or args.name == "recorder", name
        if name == "router":
            continue
        env = {**svc.get("environment", {}), **_services()["emt"].get("environment", {})}
        assert env.get("HIL_ZENOH_CONNECT") == "tcp/router:7447", name
    assert svcs["controller"]["environment"]["HIL_CONTROLLER"] == "${HIL_CONTROLLER:-str}"


def test_external_controller_override_disables_the_controller():
    ov = _services(Path("docker-compose.external-controller.yml"))
    assert ov["controller"]["profiles"] == ["disabled"]


def test_secure_override_gives_each_service_only_its_own_secret():
    svcs = _services(COMPOSE, SECURE)
    assert svcs["router"]["secrets"] == ["users", "acl"]
    for name, svc in svcs.items():
        if name != "router":
            assert svc["secrets"] == [name], name
            assert svc["environment"]["HIL_ZENOH_CREDENTIALS"] == f"/run/secrets/{name}", name
            assert svc["environment"]["HIL_ZENOH_CONNECT"] == "tcp/router:7447", name


@pytest.mark.integration
@pytest.mark.parametrize("secure", [False, True], ids=["plain", "secure"])
def test_compose_services_run_as_local_processes(tmp_path, secure):
    """The services' commands as local processes, the router's included; with the secure override, with the
    identities `hil secrets` writes (the command in docker-compose.secure.yml) where compose mounts them."""
    port = busmod.free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    svcs = _services(COMPOSE, SECURE if secure else None)
    rec = tmp_path / "kundur.mcap"
    sec = tmp_path / "secrets"
    if secure:
        r = subprocess.run([sys.executable, "-m", "hil", "secrets", "configs/kundur_two_area.toml", str(sec),
                            "--record", "recordings/kundur.mcap", "--view", "web"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    files = {"/run/secrets/users": sec / "users.txt", "/run/secrets/acl": sec / "acl.json5",
             **{f"/run/secrets/{n}": sec / f"{n}.cred" for n in svcs}}

    def local(a: str) -> str:   # the compose wiring, on loopback
        return str(rec) if a == "recordings/kundur.mcap" else str(files.get(a, a)).replace("tcp/0.0.0.0:7447", endpoint)

    router = subprocess.Popen([sys.executable, "-m", "hil", *map(local, _argv(svcs["router"], {})[1:])],
                              stderr=subprocess.DEVNULL)
    assert busmod.wait_listening(endpoint)
    env_vars = {"HIL_DURATION": "2", "HIL_CONTROLLER": "pi"}
    procs = {}
    try:
        for name in ("recorder", "tsa", "fdne", "controller", "emt"):
            svc = svcs[name]
            env = dict(os.environ)
            for k, v in svc.get("environment", {}).items():
                env[k] = local(_subst(v, env_vars).replace("tcp/router:7447", endpoint))
            argv = [local(a) for a in _argv(svc, env_vars)]
            procs[name] = subprocess.Popen([sys.executable, "-m", "hil", *argv[1:]], env=env,
                                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        rc = procs["emt"].wait(timeout=300)
        errs = {n: p.communicate(timeout=120)[1] for n, p in procs.items()}
        assert rc == 0, errs["emt"][-2000:]
        for n, p in procs.items():
            assert p.returncode == 0, (n, errs[n][-2000:])
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        router.terminate()
        router.wait(5)
    counts = mcapio.channel_counts(tmp_path / "kundur.mcap")
    assert counts["hil/kundur/emt/boundary"] == 2000 and counts["hil/kundur/tsa/norton"] == 2000
    assert counts["hil/kundur/controller/pitch/wt1"] == 200
    meta = mcapio.run_metadata(tmp_path / "kundur.mcap")
    assert meta["config"]["nodes"]["controller"]["controller"] == "pi"


def test_in_containers_every_node_is_a_client_of_the_router(monkeypatch):
    """Issue 28: run for real, peers in containers advertised only tcp/127.0.0.1 and the EMT never heard the others'
    liveliness ('nothing heard from controller', measured with docker-compose 1.29); as clients of the compose router
    (HIL_ZENOH_MODE=client, the config untouched) the Kundur scenario ran to a complete recording in containers, with
    the default, pi, secure and external-controller variants (tests/compose/run.sh). The router stays a router."""
    svcs = _services()
    for name, svc in svcs.items():
        if name != "router":
            assert svc["environment"]["HIL_ZENOH_MODE"] == "client", name
    assert "environment" not in svcs["router"]
    monkeypatch.setenv(busmod.ENV_MODE, "client")
    assert busmod.session_mode({"mode": "peer"}) == "client"
    assert busmod.session_mode({"mode": "peer"}, mode="router") == "router"
    assert busmod.session_mode({"mode": "peer"}, use_env=False) == "peer"
    monkeypatch.setenv(busmod.ENV_MODE, "clinet")
    with pytest.raises(ValueError, match="HIL_ZENOH_MODE='clinet': allowed 'peer' or 'client'; fix:"):
        busmod.session_mode({})


def test_the_image_base_is_a_build_argument_and_the_external_controller_variant_resolves_it_external():
    """Where Docker Hub is not reachable the base image is a build argument (HIL_BASE_IMAGE in compose); with the
    external-controller override every service resolves the controller as kind 'external' (the recorder then does
    not wait for final stats a foreign node does not send: before, that run ended 'incomplete')."""
    df = Path("Dockerfile").read_text()
    assert "ARG BASE_IMAGE=python:3.11-slim" in df and "FROM ${BASE_IMAGE}" in df
    x = yaml.safe_load(COMPOSE.read_text())
    assert x["x-build"]["args"]["BASE_IMAGE"] == "${HIL_BASE_IMAGE:-python:3.11-slim}"
    assert all(s["build"] == x["x-build"] for s in x["services"].values() if "build" in s)
    svcs = _services(override=Path("docker-compose.external-controller.yml"))
    assert svcs["controller"]["profiles"] == ["disabled"]
    for name in ("recorder", "tsa", "fdne", "emt", "viewer"):
        assert svcs[name]["environment"]["HIL_CONTROLLER"] == "external", name
        assert svcs[name]["environment"]["HIL_ZENOH_MODE"] == "client", name


def test_a_node_whose_router_is_unreachable_fails_naming_the_endpoint_and_the_fix(tmp_path):
    """Bad input (issue 28): a service started with no router at HIL_ZENOH_CONNECT ends with exit code 2 and one line
    naming the endpoint, the session mode and the fix (compose prefixes it with the service), not a traceback."""
    env = {**os.environ, "HIL_ZENOH_MODE": "client", "HIL_ZENOH_CONNECT": f"tcp/127.0.0.1:{busmod.free_tcp_port()}"}
    r = subprocess.run([sys.executable, "-m", "hil", "node", "tsa", "--config", "configs/kundur_two_area.toml"],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    assert re.search(r"hil node tsa: ERROR cannot open the bus as a client connected to tcp/127\.0\.0\.1:\d+ .*fix: "
                     r"start the router first", r.stderr), r.stderr[-2000:]
