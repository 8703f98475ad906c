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
