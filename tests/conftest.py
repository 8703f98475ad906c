import importlib
import os

import pytest

#: set to 1 to let the oracle tests skip where an oracle is missing (never in CI: `.ci/run` installs them all)
ALLOW_MISSING_ORACLES = "HIL_ALLOW_MISSING_ORACLES"


def require_oracle(module: str):
    """Import a test oracle (an independent tool in pyproject's `test` extra: dpsimpy, andes, pandapower, skrf, ...).

    A missing oracle fails the test, naming the fix, so that a reference test never passes by skipping; it skips
    only where the user set HIL_ALLOW_MISSING_ORACLES=1 explicitly."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        err = e
    msg = f"test oracle {module!r} cannot be imported ({err}); fix: python -m pip install -e '.[test]'"
    if os.environ.get(ALLOW_MISSING_ORACLES) == "1":
        pytest.skip(f"{msg} (skipped: {ALLOW_MISSING_ORACLES}=1)")
    pytest.fail(f"{msg} (or set {ALLOW_MISSING_ORACLES}=1 to skip the tests that need it)", pytrace=False)


@pytest.fixture
def run_id(request):
    """A run id unique to the test, so concurrent runs never share key expressions."""
    return "t" + str(abs(hash(request.node.nodeid)) % 10**8) + str(os.getpid())
