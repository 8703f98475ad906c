"""Property-based fuzzing of the loaders (hypothesis): the scenario config and the equivalent file give a clear
error (ConfigError / EquivalentError naming where), never a traceback of another kind."""
import copy
import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.runtime import config
from hil.runtime.config import ConfigError

values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=10),
    lambda ch: st.lists(ch, max_size=3) | st.dictionaries(st.text(max_size=8), ch, max_size=3), max_leaves=8)


def _paths(d, prefix=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d[:3]):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


def _mutate(d, path, value, delete):
    d = copy.deepcopy(d)
    node = d
    for p in path[:-1]:
        node = node[p]
    if delete and isinstance(node, dict):
        node.pop(path[-1], None)
    else:
        node[path[-1]] = value
    return d


BASE = config.read_file("tests/runtime/turbine_fixture.toml")
BASE_PATHS = list(_paths(BASE))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(BASE_PATHS), values, st.booleans())
def test_config_mutations_fail_clearly(path, value, delete):
    raw = _mutate(BASE, path, value, delete)
    try:
        config.validate(raw, "fuzz.toml")
    except ConfigError as e:
        assert "fuzz.toml" in str(e)


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(st.text(max_size=8), values, max_size=4))
def test_random_config_documents_fail_clearly(raw):
    try:
        config.validate(raw, "fuzz.toml")
    except ConfigError as e:
        assert "fuzz.toml" in str(e)


@pytest.fixture(scope="module")
def equivalent_dict():
    from hil.reduce.config import ReduceConfig
    from hil.reduce.equivalent import build_equivalent

    eq, _ = build_equivalent(ReduceConfig.load("configs/reduce/kundur.toml"), fit=True)
    return json.loads(json.dumps(eq.to_dict()))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_equivalent_file_mutations_fail_clearly(equivalent_dict, data):
    from hil.reduce.equivalent import Equivalent, EquivalentError
    from hil.reduce.partition import ReductionError

    paths = list(_paths(equivalent_dict))
    path = data.draw(st.sampled_from(paths))
    raw = _mutate(equivalent_dict, path, data.draw(values), data.draw(st.booleans()))
    try:
        Equivalent.from_dict(raw, "fuzz.json")
    except (EquivalentError, ReductionError) as e:
        assert str(e)
