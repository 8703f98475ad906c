"""Test nodes (not a product feature) for start-up and query errors: a PI node that takes `start_delay_s` to build
while saying what it does, and TSA / FDNE nodes whose served model raises."""
from __future__ import annotations

import time

from hil.runtime.config import Spec
from hil.nodes.fdne import FdneNode
from hil.nodes.tsa import TsaNode
from tests.runtime.fixture import PiNode


class SlowPiNode(PiNode):
    """The fixture's PI node, slow to build: it sleeps start_delay_s in steps of 0.5 s, saying each (as a node
    compiling its kernels would)."""

    PARAMS = {**PiNode.PARAMS, "start_delay_s": Spec(float, 0.0, "sleep this long while building", lo=0.0, hi=600.0)}

    def __init__(self, name, params, ctx):
        super().__init__(name, params, ctx)
        t_end = time.monotonic() + params["start_delay_s"]
        while (left := t_end - time.monotonic()) > 0:
            self.starting(f"slow start-up, {left:.1f} s to go")
            time.sleep(min(0.5, left))


class BrokenInitialTsa(TsaNode):
    """A TSA node whose initial Norton currents (queryable tsa/initial) cannot be computed."""

    def setup(self, rt):
        def _fail():
            raise ValueError("the initial Norton currents are not finite (test)")

        rt.bus.serve("initial", "norton_initial", _fail)


class BrokenModelFdne(FdneNode):
    """An FDNE node whose model (queryable fdne/model) cannot be served."""

    def setup(self, rt):
        def _fail():
            raise RuntimeError("the FDNE model file is unreadable (test)")

        rt.bus.serve("model", "fdne_model", _fail)
