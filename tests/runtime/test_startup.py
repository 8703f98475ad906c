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
