import os
import subprocess
import sys


FIXTURE = "tests/runtime/fixture.toml"


def hil(*args, timeout=120, env=None, **kw):
    """Run the real `hil` CLI in a subprocess (as a user would)."""
    e = dict(os.environ)
    e.pop("HIL_ZENOH_CONNECT", None)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=timeout, env=e, **kw)


def popen_hil(*args, env=None):
    e = dict(os.environ)
    e.pop("HIL_ZENOH_CONNECT", None)
    e.update(env or {})
    return subprocess.Popen([sys.executable, "-m", "hil", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=e)


def wait_steps_on_bus(port, run_id, n, timeout=120.0, node="plant"):
    """Wait until the clock node's stats on the run's bus report at least n steps (the run is really going)."""
    import time

    from hil.runtime import bus as busmod

    assert busmod.wait_listening(f"tcp/127.0.0.1:{port}", timeout)
    b = busmod.Bus(run_id, "probe", {"connect": [f"tcp/127.0.0.1:{port}"]}, mode="client")
    steps = [0]
    b.subscribe(f"hil/{run_id}/{node}/stats", lambda k, m, r: steps.__setitem__(0, m.body["steps"]), expect_type="stats")
    t_end = time.monotonic() + timeout
    while steps[0] < n and time.monotonic() < t_end:
        time.sleep(0.02)
    b.close()
    assert steps[0] >= n, f"the run did not reach {n} steps within {timeout} s"
