"""Run integrity on a busy machine (issue 14): lockstep payloads do not depend on load or on stalled processes, a
recording is complete or the run fails naming what is missing, a lost node ends a lockstep run, a router that cannot
start leaves nothing behind. Real processes, real zenoh on loopback, real MCAP files."""
import os
import re
import signal
import subprocess
import sys
import time

import msgpack
import psutil
import pytest

from hil.runtime import bus as busmod
from hil.runtime import integrity, mcapio
from tests.runtime.conftest import hil, popen_hil, wait_steps_on_bus

pytestmark = pytest.mark.integration
KUNDUR = "configs/kundur_two_area.toml"
DURATION_S = "15"     # the fault at 13 s included
PHYSICS = ("emt/boundary", "tsa/norton", "emt/turbine/wt1", "controller/pitch/wt1", "emt/wind/wt1", "fdne/status",
           "tsa/machines", "tsa/buses", "controller/telemetry/wt1")


def payloads(path) -> dict[str, list]:
    """Per physics topic, (k, t_s, body as msgpack bytes) of every message: everything but the wall clock."""
    out: dict[str, list] = {t: [] for t in PHYSICS}
    for topic, _, raw in mcapio.iter_messages(path, decode=False):
        rel = topic.split("/", 2)[2]
        if rel in out:
            m = msgpack.unpackb(raw, raw=False)
            out[rel].append((m["k"], m["t_s"], msgpack.packb(m["body"], use_bin_type=True)))
    return out


def _child(pid: int, name: str):
    for _ in range(200):
        for c in psutil.Process(pid).children(recursive=True):
            if f"node {name} " in " ".join(c.cmdline()) + " ":
                return c
        time.sleep(0.05)
    raise AssertionError(f"no child process for node {name}")


def _kundur(rec, run_id, port, *extra):
    return popen_hil("run", KUNDUR, "--duration", DURATION_S, "--record", str(rec), "--run-id", run_id,
                     "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"', *extra)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An undisturbed lockstep run: its payloads are what every disturbed run must reproduce."""
    rec = tmp_path_factory.mktemp("ref") / "ref.mcap"
    r = hil("run", KUNDUR, "--duration", DURATION_S, "--record", str(rec), "--run-id", "integrityref", timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert integrity.check(rec).ok
    p = payloads(rec)
    assert len(p["emt/boundary"]) == 15000 and len(p["emt/turbine/wt1"]) == 1500
    return p


def _assert_same(ref, path):
    got = payloads(path)
    for topic in PHYSICS:
        assert len(got[topic]) == len(ref[topic]), topic
        diff = sum(a != b for a, b in zip(got[topic], ref[topic]))
        assert diff == 0, f"{topic}: {diff} of {len(ref[topic])} messages differ from the undisturbed run"


def test_sigstopped_tsa_recorder_and_controller_change_nothing(tmp_path, run_id, reference):
    """Each of the TSA, recorder and controller stopped for 3 s (one after the other): exit 0, every message
    recorded, payloads identical to the undisturbed run with the same seed."""
    port = busmod.free_tcp_port()
    rec = tmp_path / "stopped.mcap"
    p = _kundur(rec, run_id, port)
    wait_steps_on_bus(port, run_id, 2000, timeout=300, node="emt")
    for name in ("tsa", "recorder", "controller"):
        victim = _child(p.pid, name)
        victim.send_signal(signal.SIGSTOP)
        time.sleep(3.0)
        victim.send_signal(signal.SIGCONT)
        time.sleep(0.5)
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err[-3000:]
    assert "waiting" in err                                       # it said whom it waited for
    c = integrity.check(rec)
    assert c.ok, c.problems
    _assert_same(reference, rec)


def test_two_runs_at_once_beside_cpu_bound_jobs(tmp_path, run_id, reference):
    """Two lockstep runs started together with two CPU-bound processes beside them (a campaign on a busy 2-core
    machine): both complete, both reproduce the undisturbed payloads."""
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        runs = []
        for i in range(2):
            rec = tmp_path / f"busy{i}.mcap"
            runs.append((_kundur(rec, f"{run_id}b{i}", busmod.free_tcp_port()), rec))
        for p, rec in runs:
            out, err = p.communicate(timeout=900)
            assert p.returncode == 0, err[-3000:]
    finally:
        for b in burners:
            b.kill()
    for _, rec in runs:
        c = integrity.check(rec)
        assert c.ok, c.problems
        _assert_same(reference, rec)


FIXTURE = "tests/runtime/fixture.toml"


def _fixture_run(tmp_path, run_id, kill: str, *extra):
    """A lockstep fixture run (plant clock + PI) whose node `kill` is SIGKILLed after 500 steps."""
    port = busmod.free_tcp_port()
    rec = tmp_path / "f.mcap"
    p = popen_hil("run", FIXTURE, "--duration", "30", "--record", str(rec), "--run-id", run_id,
                  "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"', *extra)
    wait_steps_on_bus(port, run_id, 500)
    _child(p.pid, kill).send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    out, err = p.communicate(timeout=120)
    return p.returncode, err, rec, time.monotonic() - t_kill


def test_sigkill_of_the_recorder_fails_the_run_naming_it(tmp_path, run_id):
    rc, err, rec, _ = _fixture_run(tmp_path, run_id, "recorder")
    assert rc == 1 and "node 'recorder' was killed by signal SIGKILL" in err, err[-2000:]
    assert "INCOMPLETE" in err and "unfinished" in err and "hil recover" in err
    r = hil("metrics", str(rec))
    assert r.returncode != 0 and "unfinished" in r.stderr and "hil recover" in r.stderr


def test_sigkill_of_the_tsa_ends_a_lockstep_run_naming_it(tmp_path, run_id):
    """The Kundur case in lockstep, its TSA killed: non-zero exit naming it within seconds; the recording is
    finished and says what it lacks."""
    port = busmod.free_tcp_port()
    rec = tmp_path / "tsa.mcap"
    p = _kundur(rec, run_id, port)
    wait_steps_on_bus(port, run_id, 1000, timeout=300, node="emt")
    _child(p.pid, "tsa").send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    out, err = p.communicate(timeout=300)
    assert p.returncode == 1 and "node 'tsa' was killed by signal SIGKILL" in err, err[-2000:]
    assert time.monotonic() - t_kill < 30.0
    simulated = float(re.search(r"\): ([0-9.]+) s of 15.0 s simulated", err).group(1))
    assert 1.0 <= simulated < 15.0                     # the summary says what was simulated, not what was configured
    c = integrity.check(rec)
    assert not c.ok and any("'tsa'" in p for p in c.problems) and any("steps" in p for p in c.problems)


def test_degraded_continuation_is_marked_not_deterministic(tmp_path, run_id):
    """run.keep_going: the lockstep run goes on without the lost node, and says from which step it is not
    deterministic (event, summary, recording) and exits non-zero."""
    rc, err, rec, _ = _fixture_run(tmp_path, run_id, "pi", "--set", "run.keep_going=true", "--duration", "3")
    assert rc == 1 and "NOT DETERMINISTIC from step" in err, err[-2000:]
    codes = [m.body["code"] for _, _, m in mcapio.iter_messages(rec, topics="*/plant/event")]
    assert "nondeterministic" in codes
    c = integrity.check(rec)
    assert not c.ok and c.verdict["nondeterministic_from_k"] >= 500


def test_a_router_that_cannot_start_leaves_nothing_behind(tmp_path, run_id):
    """The router's endpoint is taken: a clear error naming it, no process left."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        t0 = time.monotonic()
        r = hil("run", FIXTURE, "--duration", "1", "--run-id", run_id, "--set",
                f'bus.router_listen="tcp/127.0.0.1:{port}"', "--set", "run.start_timeout_s=5", timeout=120)
    assert r.returncode != 0
    assert "router" in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]
    time.sleep(0.5)
    left = [p for p in psutil.process_iter(["cmdline"]) if run_id in " ".join(p.info["cmdline"] or [])
            or f"127.0.0.1:{port}" in " ".join(p.info["cmdline"] or [])]
    assert not left, [p.info["cmdline"] for p in left]
    assert time.monotonic() - t0 < 60


def test_kill_9_of_hil_run_takes_its_router_and_nodes_with_it(tmp_path, run_id):
    port = busmod.free_tcp_port()
    p = popen_hil("run", FIXTURE, "--duration", "60", "--run-id", run_id,
                  "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"')
    wait_steps_on_bus(port, run_id, 200)
    kids = psutil.Process(p.pid).children(recursive=True)
    assert any("router" in " ".join(k.cmdline()) for k in kids)
    os.kill(p.pid, signal.SIGKILL)
    p.communicate(timeout=30)
    gone, alive = psutil.wait_procs(kids, timeout=20)
    assert not alive, [k.cmdline() for k in alive]
