"""Shared fixtures: the Kundur equivalent (built once per session from configs/reduce/kundur.toml)."""
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CONFIGS = os.path.join(ROOT, "configs", "reduce")


@pytest.fixture(scope="session")
def kundur_built():
    from hil.reduce.config import ReduceConfig
    from hil.reduce.equivalent import build_equivalent
    cfg = ReduceConfig.load(os.path.join(CONFIGS, "kundur.toml"))
    eq, extras = build_equivalent(cfg)
    return cfg, eq, extras


@pytest.fixture(scope="session")
def ieee39_built():
    from hil.reduce.config import ReduceConfig
    from hil.reduce.equivalent import build_equivalent
    cfg = ReduceConfig.load(os.path.join(CONFIGS, "ieee39.toml"))
    eq, extras = build_equivalent(cfg)
    return cfg, eq, extras
