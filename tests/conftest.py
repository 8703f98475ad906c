import os

import pytest


@pytest.fixture
def run_id(request):
    """A run id unique to the test, so concurrent runs never share key expressions."""
    return "t" + str(abs(hash(request.node.nodeid)) % 10**8) + str(os.getpid())
