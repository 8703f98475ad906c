"""Fixed-rate wall-clock pacing with absolute deadlines (sleep-until, no busy spin), and real-time tweaks.

Step k's deadline is t0 + k * period: sleeping to an absolute deadline never accumulates drift, and a late step
does not shift the ones after it.
"""
from __future__ import annotations

import ctypes
import os
import time

PR_SET_TIMERSLACK = 29


def lower_timer_slack(ns: int = 1000) -> bool:
    """Lower this thread's timer slack (default 50 us on Linux) so sleeps wake closer to the deadline."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def try_sched_fifo(priority: int = 10, all_threads: bool = False) -> bool:
    """Ask for SCHED_FIFO on the calling thread (all_threads: on every thread of the process, zenoh's receiving and
    transmitting threads included, which are on the exchange path too); False (and no change) where not permitted."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")] if all_threads else [0]
    except OSError:
        tids = [0]
    ok = False
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            ok = True
        except (PermissionError, OSError, AttributeError):
            if tid == 0 or not ok:
                return False
    return ok


class Pacer:
    """Paces steps to absolute deadlines t0 + k * period_s; reports how late each wake-up was."""

    def __init__(self, period_s: float):
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_ns = int(round(period_s * 1e9))
        self.t0_ns = 0

    def start(self, delay_s: float = 0.0) -> None:
        self.t0_ns = time.monotonic_ns() + int(delay_s * 1e9)

    def deadline_ns(self, k: int) -> int:
        return self.t0_ns + k * self.period_ns

    def wait(self, k: int) -> int:
        """Sleep until step k's deadline; return the lateness of the wake-up in ns (>= 0)."""
        target = self.deadline_ns(k)
        now = time.monotonic_ns()
        while now < target:
            time.sleep((target - now) / 1e9)
            now = time.monotonic_ns()
        return now - target
