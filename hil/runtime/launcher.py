"""`hil run`: start the embedded router and every node as its own OS process, supervise, summarise.

Order: router, recorder, the other nodes, the clock node last (it waits for everyone's liveliness token anyway).
A node that dies ends the run: the launcher names it, prints its last error lines and exits non-zero.
Ctrl-C (SIGINT) or SIGTERM stops the nodes first and the recorder last, so the recording is complete.
"""
from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from hil.runtime import bus as busmod

STOP_GRACE_S = 10.0


class NodeProcess:
    """One child process with its stderr kept (last lines in memory, all of it in a log file)."""

    def __init__(self, name: str, argv: list[str], log_dir: Path, env: dict, echo: bool):
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self.tail: collections.deque[str] = collections.deque(maxlen=30)
        self.proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                                     start_new_session=True, text=True, bufsize=1)
        self._echo = echo
        self._th = threading.Thread(target=self._pump, daemon=True)
        self._th.start()

    def _pump(self) -> None:
        with open(self.log_path, "w") as f:
            for line in self.proc.stderr:
                f.write(line)
                f.flush()
                self.tail.append(line.rstrip())
                if self._echo or " ERROR " in line or " WARNING " in line or line.startswith("Traceback"):
                    sys.stderr.write(f"[{self.name}] {line}")

    def last_error(self) -> str:
        lines = [ln for ln in self.tail if ln.strip()]
        for ln in reversed(lines):
            if "Error" in ln or "error" in ln:
                return ln.strip()
        return lines[-1].strip() if lines else "(no output)"

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None


def _describe_rc(rc: int) -> str:
    if rc < 0:
        try:
            return f"was killed by signal {signal.Signals(-rc).name}"
        except ValueError:
            return f"was killed by signal {-rc}"
    return f"exited with code {rc}"


class Launcher:
    def __init__(self, cfg: dict, echo: bool = False, progress: bool = True):
        self.cfg = cfg
        self.echo = echo
        self.progress = progress
        self.procs: dict[str, NodeProcess] = {}
        self.router: NodeProcess | None = None
        self.final_stats: dict[str, dict] = {}
        self.last_stats: dict[str, dict] = {}
        self.interrupted = False
        self.died: dict[str, int] = {}
        self.log_dir = Path(tempfile.mkdtemp(prefix=f"hil-{cfg['run']['id']}-"))

    def _env(self) -> dict:
        env = dict(os.environ)
        cwd = os.getcwd()
        env["PYTHONPATH"] = cwd + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env.setdefault("PYTHONUNBUFFERED", "1")
        return env

    def _start_router(self, env: dict) -> None:
        listen = self.cfg["bus"]["router_listen"]
        host_port = listen.split("/", 1)[-1]
        host, port = host_port.rsplit(":", 1)
        if port == "0":
            listen = f"tcp/{host}:{busmod.free_tcp_port(host)}"
        env.pop(busmod.ENV_CONNECT, None)
        argv = [sys.executable, "-m", "hil", "router", "--listen", listen]
        if self.cfg["bus"]["users_file"]:
            argv += ["--users", self.cfg["bus"]["users_file"]]
        if self.cfg["bus"]["acl_file"]:
            argv += ["--acl", self.cfg["bus"]["acl_file"]]
        if self.cfg["bus"]["lowlatency"]:
            argv += ["--lowlatency"]
        self.router = NodeProcess("router", argv, self.log_dir, env, self.echo)
        self.cfg["bus"]["connect"] = [listen]
        if not busmod.wait_listening(listen, 20.0) or self.router.proc.poll() is not None:
            raise RuntimeError(f"embedded router {_describe_rc(self.router.proc.returncode)}: {self.router.last_error()}")

    def _on_stats(self, key, msg, recv_ns):
        node = key.split("/")[2]
        self.last_stats[node] = msg.body | {"t_s": msg.t_s, "k": msg.k}
        if msg.body["final"]:
            self.final_stats[node] = msg.body

    def _prebuild_equivalents(self) -> None:
        """Build (or find in the cache) the external equivalents the nodes will load, before starting them: a first
        build takes from seconds to minutes, longer than the nodes' start timeout (run.start_timeout_s)."""
        from nodes import equivalent_cache
        for name, spec in self.cfg["nodes"].items():
            if "reduce_config" not in spec or spec.get("equivalent"):
                continue
            full = {k: v.default for k, v in equivalent_cache.PARAMS.items()} | spec
            if not equivalent_cache.cache_path(full).exists():
                print(f"hil run: building the external equivalent for node '{name}' from {full['reduce_config']} "
                      f"(once; cached in {full['cache_dir']})", file=sys.stderr)
                equivalent_cache.load(full, lambda m: print(f"  {m}", file=sys.stderr))

    def run(self) -> int:
        env = self._env()
        self._prebuild_equivalents()
        if not busmod.connect_endpoints(self.cfg["bus"]):
            self._start_router(env)
        try:
            failed, t_start = self._run_nodes(env)
        finally:
            if self.router is not None:
                self.router.signal(signal.SIGINT)
                if self.router.wait(3.0) is None:
                    self.router.signal(signal.SIGKILL)
        self.wall_s = time.monotonic() - t_start
        self.failed = failed
        self.print_summary(failed)
        if failed:
            return 1
        return 130 if self.interrupted else 0

    def _run_nodes(self, env: dict):
        cfg_path = self.log_dir / "resolved.json"
        cfg_path.write_text(json.dumps({k: self.cfg[k] for k in ("run", "bus", "nodes", "meta")}, indent=1))
        run_id = self.cfg["run"]["id"]
        self.session = busmod.Bus(run_id, "launcher", self.cfg["bus"], mode="client")
        self.session.subscribe(f"hil/{run_id}/*/stats", self._on_stats, expect_type="stats")
        clock_name = self.cfg["clock"]
        order = sorted(self.cfg["nodes"], key=lambda n: (n == clock_name, self.cfg["nodes"][n]["kind"] != "recorder"))
        old_int = signal.signal(signal.SIGINT, self._on_interrupt)
        old_term = signal.signal(signal.SIGTERM, self._on_interrupt)
        t_start = time.monotonic()
        failed: tuple[str, int] | None = None
        try:
            from hil.runtime import registry

            for name in order:
                if registry.resolve(self.cfg["nodes"][name]["kind"]).EXTERNAL:
                    hint = self.cfg["nodes"][name].get("hint") or "your own process"
                    print(f"hil run: waiting for external node '{name}' ({hint}) on run '{run_id}', bus "
                          f"{', '.join(busmod.connect_endpoints(self.cfg['bus']))}; it must declare "
                          f"hil/{run_id}/alive/{name} within {self.cfg['run']['start_timeout_s']} s", file=sys.stderr)
                    continue
                argv = [sys.executable, "-m", "hil", "node", name, "--config", str(cfg_path)]
                self.procs[name] = NodeProcess(name, argv, self.log_dir, env, self.echo)
            failed = self._supervise(clock_name, t_start)
        finally:
            self._stop_all()
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
            time.sleep(0.1)
            self.session.close()
        return failed, t_start

    def _on_interrupt(self, signum, frame):
        self.interrupted = True

    def _supervise(self, clock_name: str, t_start: float):
        n_steps = int(round(self.cfg["run"]["duration_s"] / self.cfg["run"]["exchange_period_s"]))
        next_progress = time.monotonic() + 5.0
        while True:
            if self.interrupted:
                return None
            for name, p in self.procs.items():
                rc = p.proc.poll()
                if rc is not None and rc != 0 and not (self.interrupted and rc in (-2, 130)):
                    if self.cfg["run"]["keep_going"] and name != clock_name:
                        if name not in self.died:
                            self.died[name] = rc
                            print(f"hil run: node '{name}' {_describe_rc(rc)}; going on (run.keep_going)",
                                  file=sys.stderr)
                        continue
                    return name, rc
            clock = self.procs[clock_name].proc.poll()
            if clock == 0:
                rest = self._wait_rest()
                if rest is None and self.died:
                    return next(iter(self.died.items()))
                return rest
            if self.progress and time.monotonic() >= next_progress:
                next_progress += 5.0
                st = self.last_stats.get(clock_name)
                if st:
                    wall = time.monotonic() - t_start
                    print(f"  t = {st['t_s']:8.2f} s of {self.cfg['run']['duration_s']:.2f} s "
                          f"({100.0 * st['steps'] / max(1, n_steps):5.1f} %, {st['t_s'] / max(wall, 1e-9):5.2f}x wall)",
                          file=sys.stderr)
            time.sleep(0.05)

    def _wait_rest(self):
        deadline = time.monotonic() + STOP_GRACE_S + 5.0
        while time.monotonic() < deadline:
            pending = [n for n, p in self.procs.items() if p.proc.poll() is None]
            for n, p in self.procs.items():
                rc = p.proc.poll()
                if rc not in (None, 0) and n not in self.died:
                    return n, rc
            if not pending:
                return None
            time.sleep(0.05)
        return None  # stragglers are stopped by _stop_all

    def _stop_all(self) -> None:
        """SIGINT the nodes, then the recorder (so it records their last words), escalating if they hang."""
        recorders = [n for n in self.procs if self.cfg["nodes"][n]["kind"] == "recorder"]
        for group in ([n for n in self.procs if n not in recorders], recorders):
            for n in group:
                self.procs[n].signal(signal.SIGINT)
            deadline = time.monotonic() + STOP_GRACE_S
            for n in group:
                if self.procs[n].wait(max(0.1, deadline - time.monotonic())) is None:
                    self.procs[n].signal(signal.SIGTERM)
                    if self.procs[n].wait(2.0) is None:
                        self.procs[n].signal(signal.SIGKILL)
                        self.procs[n].wait(2.0)

    def summary(self) -> dict:
        failed = getattr(self, "failed", None)
        rec = self.cfg["run"]["record"]
        return {
            "run_id": self.cfg["run"]["id"], "mode": self.cfg["run"]["mode"], "duration_s": self.cfg["run"]["duration_s"],
            "wall_s": round(getattr(self, "wall_s", 0.0), 3),
            "failed_node": failed[0] if failed else None,
            "failed_error": (self.procs[failed[0]].last_error() if failed and failed[0] in self.procs else None),
            "recording": rec or None, "logs": str(self.log_dir),
            "nodes": {n: self.final_stats.get(n) or self.last_stats.get(n) for n in self.procs},
        }

    def print_summary(self, failed=None) -> None:
        out = sys.stderr
        if failed:
            name, rc = failed
            print(f"hil run: node '{name}' {_describe_rc(rc)}: {self.procs[name].last_error()}", file=out)
            print(f"  full log: {self.procs[name].log_path}", file=out)
        print(f"run '{self.cfg['run']['id']}' ({self.cfg['run']['mode']}): {self.cfg['run']['duration_s']} s simulated "
              f"in {getattr(self, 'wall_s', 0.0):.2f} s wall" + (" (interrupted)" if self.interrupted else ""), file=out)
        hdr = (f"  {'node':<12}{'steps':>9}{'comp p50/p99/max us':>24}{'lat p50/p99 us':>17}"
               f"{'late p99 us':>12}{'misses':>8}{'stale':>7}  rejected")
        print(hdr, file=out)
        for n in self.procs:
            st = self.final_stats.get(n) or self.last_stats.get(n)
            if not st:
                print(f"  {n:<12} (no stats received)", file=out)
                continue
            rej = ", ".join(f"{r} {c}" for r, c in st["rejected"].items()) or "0"
            print(f"  {n:<12}{st['steps']:>9}{st['compute_us_p50']:>9.1f}/{st['compute_us_p99']:.1f}/"
                  f"{st['compute_us_max']:<6.0f}{st['latency_us_p50']:>8.0f}/{st['latency_us_p99']:<8.0f}"
                  f"{st['lateness_us_p99']:>12.0f}{st['deadline_misses']:>8}{st['stale_inputs']:>7}  {rej}", file=out)
        if self.cfg["run"]["record"]:
            print(f"  recording: {self.cfg['run']['record']}", file=out)
        print(f"  logs: {self.log_dir}", file=out)


def launch(cfg: dict, echo: bool = False, json_summary: bool = False) -> int:
    la = Launcher(cfg, echo=echo)
    try:
        rc = la.run()
    except RuntimeError as e:
        print(f"hil run: {e}", file=sys.stderr)
        return 1
    if json_summary:
        print(json.dumps(la.summary(), default=str))
    return rc
