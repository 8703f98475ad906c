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


def _services(path=COMPOSE):
    return yaml.safe_load(path.read_text())["services"]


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
    assert svcs["router"]["image"].startswith("eclipse/zenoh")
    parser = build_parser()
    for name, svc in svcs.items():
        if name == "router":
            continue
        argv = _argv(svc, {})
        assert argv[0] == "hil", name
        args = parser.parse_args(argv[1:])                 # raises SystemExit on a bad invocation
        assert callable(args.func), name
        if args.command == "node":
            from hil.runtime import config

            cfg = config.load(args.config)
            assert args.name in cfg["nodes"] or args.name == "recorder", name
        env = {**svc.get("environment", {}), **_services()["emt"].get("environment", {})}
        assert env.get("HIL_ZENOH_CONNECT") == "tcp/router:7447", name
    assert svcs["controller"]["environment"]["HIL_CONTROLLER"] == "${HIL_CONTROLLER:-str}"


def test_external_controller_override_disables_the_controller():
    ov = _services(Path("docker-compose.external-controller.yml"))
    assert ov["controller"]["profiles"] == ["disabled"]


@pytest.mark.integration
def test_compose_services_run_as_local_processes(tmp_path):
    port = busmod.free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([sys.executable, "-m", "hil", "router", "--listen", endpoint], stderr=subprocess.DEVNULL)
    assert busmod.wait_listening(endpoint)
    svcs = _services()
    env_vars = {"HIL_DURATION": "2", "HIL_CONTROLLER": "pi"}
    procs = {}
    try:
        for name in ("recorder", "tsa", "fdne", "controller", "emt"):
            svc = svcs[name]
            env = dict(os.environ)
            for k, v in svc.get("environment", {}).items():
                env[k] = _subst(v, env_vars).replace("tcp/router:7447", endpoint)   # the compose wiring, on loopback
            argv = _argv(svc, env_vars)
            rec = tmp_path / "kundur.mcap"
            argv = [str(rec) if a == "recordings/kundur.mcap" else a for a in argv]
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
