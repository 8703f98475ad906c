"""Issue 17 items 1 and 6: start-up waits for a node that is still starting as long as it says so (and shows what it
does), a node that never comes up is named with run.start_timeout_s, the summary counts only the simulated time
that ran; a queryable that fails answers with its cause, which reaches the user. Real processes, zenoh on
loopback."""
import pytest

from hil.runtime import bus as busmod
from tests.runtime.conftest import FIXTURE, hil

pytestmark = pytest.mark.integration
SLOW = "tests.runtime.startup_nodes:SlowPiNode"


def _port_args():
    return ["--set", f'bus.router_listen="tcp/127.0.0.1:{busmod.free_tcp_port()}"', "--set", "run.sched_fifo=false"]


def test_a_node_slower_to_start_than_the_start_timeout_is_waited_for(run_id):
    """The PI node takes 6 s to build, saying so; the clock's start timeout is 2 s: the run still completes."""
    r = hil("run", FIXTURE, "--duration", "0.5", "--run-id", run_id, "--set", f'nodes.pi.kind="{SLOW}"',
            "--set", "nodes.pi.start_delay_s=6.0", "--set", "run.start_timeout_s=2.0", *_port_args(), timeout=180)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "0.500 s of 0.5 s simulated" in r.stderr
    assert "starting (" in r.stderr and "waiting for pi (" in r.stderr     # the progress line names whom it waits for


def test_a_node_that_never_comes_up_is_named_with_the_setting(run_id):
    """An external node nobody starts: the clock gives up after run.start_timeout_s naming it and the setting; the
    summary says nothing was simulated."""
    r = hil("run", FIXTURE, "--duration", "1.0", "--run-id", run_id, "--set", 'nodes.ghost={kind="external"}',
            "--set", "run.start_timeout_s=2.0", *_port_args(), timeout=120)
    assert r.returncode == 1, r.stderr[-3000:]
    err = r.stderr
    assert "waiting for node(s) ghost" in err and "nothing heard from 'ghost'" in err, err[-3000:]
    assert "--set run.start_timeout_s=120" in err
    assert "cause: node 'ghost': nothing heard from it yet; not started by hil run" in err
    assert "0.000 s of 1.0 s simulated" in err


def test_a_failing_queryable_answers_with_its_error():
    """Bus.serve answers an exception with an error reply; Bus.query raises it with the serving node's text."""
    b = busmod.Bus("qerr", "tsa", {"multicast_scouting": False})
    try:
        b.serve("initial", "norton_initial", lambda: 1 / 0)
        with pytest.raises(busmod.QueryError, match=r"node 'tsa' could not answer tsa/initial: ZeroDivisionError"):
            b.query("tsa", "initial", "norton_initial", timeout_s=5.0)
        assert b.rejects.counts == {"handler": 1}
        assert b.query("nobody", "initial", "norton_initial", timeout_s=0.3) == []   # no answer: nothing raised
    finally:
        b.close()


def test_the_emt_node_says_why_the_tsa_could_not_answer(run_id):
    """Kundur with a TSA whose initial Norton currents fail: the EMT ends at start with the TSA's cause, at once
    (not after a 30 s 'no answer')."""
    r = hil("run", "configs/kundur_two_area.toml", "--duration", "1.0", "--run-id", run_id,
            "--set", 'nodes.tsa.kind="tests.runtime.startup_nodes:BrokenInitialTsa"', *_port_args(), timeout=300)
    assert r.returncode == 1
    assert ("node 'emt' exited with code 2" in r.stderr and "node 'tsa' could not answer tsa/initial: ValueError: "
            "the initial Norton currents are not finite (test)" in r.stderr), r.stderr[-3000:]
    assert "no answer from" not in r.stderr


def test_a_node_that_stops_while_starting_is_named_with_its_phase(run_id):
    """The PI node says it is starting, then its process is stopped (SIGSTOP): the clock gives up
    run.start_timeout_s after its last word, naming its phase; the launcher adds that its process is alive but
    stopped."""
    import signal
    import time

    import psutil

    from hil.runtime import messages  # noqa: F401  (registers the event type)
    from tests.runtime.conftest import popen_hil

    port = busmod.free_tcp_port()
    p = popen_hil("run", FIXTURE, "--duration", "1.0", "--run-id", run_id, "--set", f'nodes.pi.kind="{SLOW}"',
                  "--set", "nodes.pi.start_delay_s=600", "--set", "run.start_timeout_s=2.0",
                  "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"', "--set", "run.sched_fifo=false")
    try:
        assert busmod.wait_listening(f"tcp/127.0.0.1:{port}", 60)
        probe = busmod.Bus(run_id, "probe", {"connect": [f"tcp/127.0.0.1:{port}"]}, mode="client")
        said = []
        probe.subscribe(f"hil/{run_id}/pi/event", lambda k, m, r: said.append(m.body["code"]), expect_type="event")
        assert not probe.wait_alive({"plant"}, 120)     # the clock waits for the others from here on
        n0, t_end = len(said), time.monotonic() + 60
        while said.count("starting") < n0 + 2 and time.monotonic() < t_end:   # the clock hears the PI say it
            time.sleep(0.05)
        probe.close()
        assert said.count("starting") >= n0 + 2
        pi = next(c for c in psutil.Process(p.pid).children(recursive=True) if " node pi " in " ".join(c.cmdline()))
        pi.send_signal(signal.SIGSTOP)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1, err[-3000:]
    assert "waiting for node(s) pi" in err and "'pi' was starting (slow start-up" in err, err[-3000:]
    assert "cause: node 'pi': slow start-up" in err and "its process is alive (its process is stopped)" in err
    assert "0.000 s of 1.0 s simulated" in err
