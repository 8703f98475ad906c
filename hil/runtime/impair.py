"""Bus impairments for robustness tests, like netem but on chosen links: delay, jitter, drop, duplication and
reordering, applied where a node receives (so the recorder still sees what was sent).

Config: [bus] impair = [{link = "controller/pitch/*", delay_ms = 20, jitter_ms = 2, drop = 0.01, dup = 0.0,
reorder = 0.0, seed = 1}] -- `link` is a glob on '<node>/<signal>' of the received key; each receiving node applies
the rules that match its subscriptions. Counts per effect appear in the node's stats under `impaired`.
"""
from __future__ import annotations

import fnmatch
import heapq
import itertools
import threading
import time

import numpy as np

from hil.runtime.keys import logical_key
from hil.validate import Field, ValidationError, check_items

FIELDS = {   # one [bus] impair rule (hil/validate.py: the common checks and error shape)
    "link": Field(str, required=True, doc="the received link it acts on: '<node>/<signal>', a glob",
                  eg="controller/pitch/*"),
    "delay_ms": Field(float, 0.0, "added delay [ms]", lo=0.0, hi=10000.0),
    "jitter_ms": Field(float, 0.0, "uniform jitter on the delay [ms]", lo=0.0, hi=10000.0),
    "drop": Field(float, 0.0, "probability that a sample is dropped", lo=0.0, hi=1.0),
    "dup": Field(float, 0.0, "probability that a sample is delivered twice", lo=0.0, hi=1.0),
    "reorder": Field(float, 0.0, "probability that a sample is held back behind the next one", lo=0.0, hi=1.0),
    "seed": Field(int, 0, "seed of the rule's random draws"),
}
KEYS = set(FIELDS)


def check(rules, source: str = "<config>") -> None:
    """The [bus] impair rules of a config: a list of tables of FIELDS; ValidationError in the common shape."""
    try:
        check_items(rules, FIELDS, "impair", fill=False)
    except ValidationError as e:
        raise e.within(source, "bus") from None


class Impairment:
    """Wraps a receive callback: drops, duplicates, delays (with jitter) and reorders samples (seeded)."""

    def __init__(self, rule: dict, counts: dict, lock: threading.Lock):
        self.rule = rule
        self.rng = np.random.default_rng(int(rule.get("seed", 0)))
        self.delay_s = rule.get("delay_ms", 0.0) / 1e3
        self.jitter_s = rule.get("jitter_ms", 0.0) / 1e3
        self.counts, self.lock = counts, lock
        self._heap: list = []
        self._seq = itertools.count()
        self._cv = threading.Condition()
        self._th = None

    def _count(self, what: str) -> None:
        with self.lock:
            self.counts[what] = self.counts.get(what, 0) + 1

    def _worker(self):
        while True:
            with self._cv:
                while not self._heap or self._heap[0][0] > time.monotonic():
                    self._cv.wait(None if not self._heap else max(0.0, self._heap[0][0] - time.monotonic()))
                _, _, fn = heapq.heappop(self._heap)
            fn()

    def _later(self, delay_s: float, fn) -> None:
        if self._th is None:
            self._th = threading.Thread(target=self._worker, name="impair", daemon=True)
            self._th.start()
        with self._cv:
            heapq.heappush(self._heap, (time.monotonic() + delay_s, next(self._seq), fn))
            self._cv.notify()

    def __call__(self, deliver, *args) -> None:
        r = self.rule
        if self.rng.random() < r.get("drop", 0.0):
            self._count("dropped")
            return
        copies = 2 if self.rng.random() < r.get("dup", 0.0) else 1
        if copies == 2:
            self._count("duplicated")
        for _ in range(copies):
            d = self.delay_s + (self.rng.uniform(-self.jitter_s, self.jitter_s) if self.jitter_s else 0.0)
            if self.rng.random() < r.get("reorder", 0.0):
                d += max(self.delay_s, 0.002)   # held back behind the next sample
                self._count("reordered")
            if d <= 0:
                deliver(*args)
            else:
                self._count("delayed")
                self._later(d, lambda a=args: deliver(*a))


def matching(rules: list, run: str, keyexpr: str) -> dict | None:
    """The first rule whose link matches a subscription's key expression hil/<run>/<link>."""

    rel = logical_key(keyexpr).split(f"hil/{run}/", 1)[-1]
    for r in rules or []:
        if fnmatch.fnmatch(rel, r["link"]) or fnmatch.fnmatch(r["link"], rel):
            return r
    return None
