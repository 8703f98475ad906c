"""Run integrity: is a recording complete, and did the run keep its mode's guarantees?

The recorder tracks, per key, the header `seq` of what it wrote (each publisher numbers its messages on a key 1, 2,
3, ...; zenoh delivers one publisher's messages in order), so a gap is seen exactly, with the simulated times around
it. At the end of a run every node's final stats say how many messages it published per signal; the recorder
compares, and writes the verdict into the file as the metadata record `hil.completeness` (`evaluate`). Readers
(`hil metrics`, `report`, `regress`, `replay`, the launcher) call `check` and refuse or flag a recording that is
unfinished, has gaps, misses messages or is shorter than its configured duration (`require`).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

META = "hil.completeness"
RECOVER_HINT = "`hil recover FILE` finishes an unfinished file; a recording with gaps cannot be repaired: run again"


@dataclass
class Cover:
    """What the recorder wrote of one key: the seq expected next, messages in order, gaps (seq and t_s around)."""

    first_seq: int = 0
    next_seq: int = 0
    n: int = 0
    dups: int = 0
    restarts: int = 0
    last_t_s: float = 0.0
    gaps: list = field(default_factory=list)   # [seq_from, seq_to, t_s before, t_s after]
    pending: tuple | None = None               # (seq, t_s) of a jump ahead not yet confirmed

    def add(self, seq: int, t_s: float) -> None:
        """Count one message of this key. A jump ahead counts as a gap only once the next message confirms it
        (seq + 1): a single forged message with a high seq cannot make every later genuine one a duplicate."""
        if self.next_seq == 0:                 # the first message of this key in this file
            self.first_seq = seq
        elif seq == 1 and self.next_seq > 1:   # the publisher was restarted (a node started again by hand)
            self.restarts += 1
            self.pending = None
        elif seq > self.next_seq:
            if self.pending is None or seq != self.pending[0] + 1:
                self.pending = (seq, t_s)      # held until confirmed
                return
            self.gaps.append([self.next_seq, self.pending[0] - 1, self.last_t_s, self.pending[1]])
            self.n += 1                        # the held one, now confirmed
            self.pending = None
        elif seq < self.next_seq:
            self.dups += 1
            return
        else:
            self.pending = None                # the stream went on in order: what was held was foreign
        self.next_seq = seq + 1
        self.n += 1
        self.last_t_s = t_s

    def missing(self, expected: int, continues: bool) -> int:
        """Messages of the `expected` (the publisher's count) not in this file: gaps, the tail, and (unless the
        file continues another one) the head."""
        if self.next_seq == 0:
            return 0 if continues else expected
        head = 0 if continues else self.first_seq - 1
        tail = max(0, expected - (self.next_seq - 1))
        if self.pending is not None and self.pending[0] <= expected:
            tail -= 1                          # the message held after a gap is in the file
        return head + sum(g[1] - g[0] + 1 for g in self.gaps) + tail


def _expected(final_stats: dict[str, dict], run_id: str):
    """(key, messages published on it) for every signal the nodes' final stats count; the final stats message
    itself is counted on top, taps are not (their messages are counted on their own keys)."""
    for node, st in sorted(final_stats.items()):
        for sig, n_pub in sorted((st.get("published") or {}).items()):
            if sig != "tap":
                yield f"hil/{run_id}/{node}/{sig}", int(n_pub) + (1 if sig == "stats" else 0)


def all_recorded(cover: dict[str, Cover], final_stats: dict[str, dict], run_id: str, continues: bool = False) -> bool:
    """True when every message the nodes' final stats count is in the file (the recorder's end condition)."""
    return not any(cover.get(key, Cover()).missing(n, continues) for key, n in _expected(final_stats, run_id))


def evaluate(cover: dict[str, Cover], final_stats: dict[str, dict], cfg: dict, nodes_gone: set[str],
             continues: bool = False, interrupted: bool = False) -> dict:
    """The completeness verdict of a recording (the `hil.completeness` record, as a dict of plain values).

    cover: per recorded key; final_stats: per node, the body of its final stats (with 'k', 't_s' of the message);
    cfg: the resolved config; nodes_gone: nodes whose liveliness was lost without final stats; continues: this file
    continues one whose recorder was killed (messages before its first ones are in that file)."""
    run, nodes, clock = cfg["run"], cfg["nodes"], cfg["clock"]
    rid = run["id"]
    missing: list[str] = []
    channels: dict[str, dict] = {}
    for key, expected in _expected(final_stats, rid):
        c = cover.get(key, Cover())
        lost = c.missing(expected, continues)
        channels[key] = {"expected": expected, "recorded": c.n, "missing": lost, "gaps": c.gaps[:20]}
        if lost:
            where = "; gaps at t = " + ", ".join(f"{g[2]:.3f}-{g[3]:.3f} s" for g in c.gaps[:5]) if c.gaps else ""
            missing.append(f"{key}: {lost} of {expected} not recorded{where}")
    expected_nodes = {n for n, p in nodes.items() if p["kind"] not in ("recorder", "external")}
    no_stats = sorted(expected_nodes - set(final_stats))
    for n in no_stats:
        missing.append(f"node '{n}': no final stats (it did not end normally{', its link closed' if n in nodes_gone else ''}"
                       "): what it published is unknown")
    n_steps = int(round(run["duration_s"] / run["exchange_period_s"]))
    cst = final_stats.get(clock, {})
    steps = int(cst.get("steps", 0))
    short = steps < n_steps
    if short:
        missing.append(f"the clock '{clock}' ran {steps} of {n_steps} steps ({steps * run['exchange_period_s']:.3f} "
                       f"of {run['duration_s']} s)" + (" (interrupted)" if interrupted else ""))
    timing = timing_verdict(cst, run) if cst else {}
    nondet = int(cst.get("nondeterministic_from_k", -1)) if cst else -1
    return {
        "complete": not missing, "missing": missing[:50], "n_missing": len(missing), "channels": channels,
        "clock_steps": steps, "n_steps": n_steps, "simulated_s": steps * run["exchange_period_s"],
        "duration_s": run["duration_s"], "mode": run["mode"], "nondeterministic_from_k": nondet,
        "lost_nodes": cst.get("lost", "") if cst else "", "timing": timing, "continues": continues,
    }


def timing_verdict(clock_stats: dict, run: dict) -> dict:
    """Realtime: deadline misses and stale inputs against the declared bounds (run.max_deadline_miss_pct,
    run.max_stale_pct); lockstep: stale inputs only (there should be none)."""
    steps = max(1, int(clock_stats.get("steps", 0)))
    miss_pct = 100.0 * clock_stats.get("deadline_misses", 0) / steps
    stale_pct = 100.0 * clock_stats.get("stale_inputs", 0) / steps
    out = {"deadline_miss_pct": round(miss_pct, 4), "stale_pct": round(stale_pct, 4),
           "max_deadline_miss_pct": run.get("max_deadline_miss_pct", 0.1), "max_stale_pct": run.get("max_stale_pct", 1.0)}
    if run["mode"] == "realtime":
        out["within_bounds"] = miss_pct <= out["max_deadline_miss_pct"] and stale_pct <= out["max_stale_pct"]
    else:
        out["within_bounds"] = clock_stats.get("stale_inputs", 0) == 0
    return out


def to_metadata(verdict: dict) -> dict[str, str]:
    """MCAP metadata values are strings: the verdict as one JSON document plus two plain flags."""
    return {"complete": "true" if verdict["complete"] else "false",
            "within_timing_bounds": "true" if verdict.get("timing", {}).get("within_bounds", True) else "false",
            "verdict_json": json.dumps(verdict)}


@dataclass
class Check:
    """What `check` found: ok, and the problems in words (each naming what is missing and the fix)."""

    ok: bool
    problems: list[str]
    verdict: dict | None

    def text(self) -> str:
        return "; ".join(self.problems)


def check(path) -> Check:
    """Read a recording's integrity: finished, with a `hil.completeness` record that says complete."""
    from hil.runtime import mcapio

    if not mcapio.is_finished(path):
        return Check(False, [f"{path} is unfinished (no summary: its recorder did not close it); {RECOVER_HINT}"], None)
    rec = mcapio.metadata_record(path, META)
    if rec is None:
        meta = mcapio.metadata_record(path, "hil.run") or {}
        why = "recovered after its recorder was killed" if meta.get("recovered") == "true" else \
            "written by a recorder that did not check it"
        return Check(False, [f"{path} has no completeness record ({why}): it may miss messages"], None)
    verdict = json.loads(rec.get("verdict_json", "{}"))
    problems = [f"{path}: {m}" for m in verdict.get("missing", [])]
    if verdict.get("nondeterministic_from_k", -1) >= 0:
        problems.append(f"{path}: a node was lost (lost: {verdict.get('lost_nodes')}) and the run went on "
                        f"(run.keep_going): not deterministic from step {verdict['nondeterministic_from_k']}")
    return Check(not problems, problems, verdict)


def require(path, force: bool = False, what: str = "hil") -> Check:
    """`check`, raising RecordingError on a problem unless force (then the problems are printed as warnings)."""
    import sys

    from hil.runtime.mcapio import RecordingError

    c = check(path)
    if not c.ok:
        if not force:
            raise RecordingError(f"{c.text()}; {what} refuses it (--force reads it anyway, flagged)")
        for p in c.problems:
            print(f"{what}: WARNING: {p}", file=sys.stderr)
    return c
