"""`hil run`: start the embedded router and every node as its own OS process, supervise, summarise.

Order: router, recorder, the other nodes, the clock node last (it waits for everyone's liveliness token anyway).
A node that dies ends the run: the launcher names it, prints its last error lines and exits non-zero.
Ctrl-C (SIGINT) or SIGTERM stops the nodes first and the recorder last, so the recording is complete.
"""
from __future__ import annotations

import collections
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from hil.runtime import bus as busmod

STOP_GRACE_S = 10.0      # nodes (not the recorder) asked to stop get this long before SIGTERM, then SIGKILL
ROUTER_START_S = 20.0    # the embedded router must listen within this
RECORDER_STALL_S = 30.0  # a recorder that writes nothing for this long while asked to finish is stopped
CPU_SAMPLE_S = 0.5       # CPU time of the run's processes sampled this often while the clock steps (bench figures)


class NodeProcess:
    """One child process with its stderr kept (last lines in memory, all of it in a log file)."""

    def __init__(self, name: str, argv: list[str], log_dir: Path, env: dict, echo: bool):
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self.tail: collections.deque[str] = collections.deque(maxlen=30)
        self.proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                                     start_new_session=True, text=True, bufsize=1, preexec_fn=_die_with_parent)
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


def _port_free(host: str, port: int) -> bool:
    import socket

    with socket.socket() as sk:
        try:
            sk.bind((host, port))
            return True
        except OSError:
            return False


def _process_cpu_s(pid: int) -> float | None:
    """CPU time [s] of a process, user + system of all its threads, those already ended included (the kernel's
    per-process figures, in 10 ms ticks); None when the process is gone."""
    import psutil

    try:
        t = psutil.Process(pid).cpu_times()
        return t.user + t.system
    except psutil.Error:
        return None


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the launcher dies (a `kill -9` of `hil run` takes its router and
    nodes with it; SIGTERM lets a recorder finish its file)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _describe_rc(rc: int | None) -> str:
    if rc is None:
        return "is still running"
    if rc < 0:
        try:
            return f"was killed by signal {signal.Signals(-rc).name}"
        except ValueError:
            return f"was killed by signal {-rc}"
    return f"exited with code {rc}"


class Launcher:
    def __init__(self, cfg: dict, echo: bool = False, progress: bool = True, keep_secrets: bool = False):
        self.cfg = cfg
        self.echo = echo
        self.progress = progress
        self.keep_secrets = keep_secrets   # with authentication: leave the run's identities in its log folder
        self.procs: dict[str, NodeProcess] = {}
        self.router: NodeProcess | None = None
        self.final_stats: dict[str, dict] = {}
        self.last_stats: dict[str, dict] = {}
        self.interrupted = False
        self.died: dict[str, int] = {}
        self._cpu0 = self._cpu1 = None          # (clock steps, {process: CPU s}): first and last full sample
        self.events: dict[tuple[str, str], list] = {}   # warnings and errors of the nodes (_on_event)
        self.phases: dict[str, tuple[str, float]] = {}   # start-up: node -> (its last 'starting' event, when)
        self.was_ready: set[str] = set()                 # nodes whose stats said ready or run
        self.start_causes_seen: list[str] = []           # start_causes of a failed clock, when it failed
        self._cpu_at = -1e9
        n_steps = round(cfg["run"]["duration_s"] / cfg["run"]["exchange_period_s"])
        self._cpu_from_step = max(1, min(round(1.0 / cfg["run"]["exchange_period_s"]), n_steps // 10))
        self.log_dir = Path(tempfile.mkdtemp(prefix=f"hil-{cfg['run']['id']}-"))
        self.secrets: Path | None = None   # with authentication: the private folder of identities (_prepare_secrets)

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
            # a run with external nodes (your own controller) listens where they are told to connect by default
            # (docs/protocol.md 5: tcp/127.0.0.1:7447), if that port is free; otherwise any free port, printed
            fixed = busmod.DEFAULT_ROUTER_PORT if self._external_nodes() and _port_free(host,
                                                                                     busmod.DEFAULT_ROUTER_PORT) else 0
            listen = f"tcp/{host}:{fixed or busmod.free_tcp_port(host)}"
        env.pop(busmod.ENV_CONNECT, None)
        argv = [sys.executable, "-m", "hil", "router", "--listen", listen]
        if self.secrets is not None:
            argv += ["--users", str(self.secrets / "users.txt"), "--acl", str(self.secrets / "acl.json5")]
        if self.cfg["bus"]["lowlatency"]:
            argv += ["--lowlatency"]
        argv += ["--lease-ms", str(self.cfg["bus"]["lease_ms"])]
        self.router = NodeProcess("router", argv, self.log_dir, env, self.echo)
        self.cfg["bus"]["connect"] = [listen]
        (self.log_dir / "endpoint").write_text(listen + "\n")   # where other processes reach this run's bus
        t_end = time.monotonic() + ROUTER_START_S
        while not busmod.wait_listening(listen, 0.5):
            rc = self.router.proc.poll()
            if rc is not None or time.monotonic() > t_end:
                why = (f"{_describe_rc(rc)}: {self.router.last_error()}" if rc is not None else
                       f"did not listen on {listen} within {ROUTER_START_S:.0f} s")
                raise RuntimeError(f"the embedded zenoh router {why}; its log: {self.router.log_path}; fix: pick a "
                                   "free endpoint with --set bus.router_listen=\"tcp/127.0.0.1:0\", or run one and "
                                   f"point the run at it ([bus] connect or {busmod.ENV_CONNECT})")

    def _creds_hint(self, name: str) -> str:
        from hil.runtime import security

        return "" if self.secrets is None else f"{security.ENV_CREDENTIALS}={self.secrets / (name + '.cred')} "

    def _external_nodes(self) -> list[str]:
        """Nodes of the run that the launcher does not start (someone else's process takes the name)."""
        from hil.runtime import registry

        return [n for n, p in self.cfg["nodes"].items() if registry.resolve(p["kind"]).EXTERNAL]

    def _on_event(self, key, msg, recv_ns):
        """Warnings and errors of the nodes (a lost node, the EMT's safety pitch taking over and handing back, a
        fallback), tallied for the summary: {(node, code): [count, first t_s, first text]}."""
        node = key.split("/")[2]
        if node not in self.cfg["nodes"] or msg.src != node:
            return
        if msg.body["code"] == "starting":     # what a node's start-up is doing (NodeBase.starting)
            self.phases[node] = (msg.body["text"], time.monotonic())
        if msg.body["level"] not in ("warning", "error"):
            return
        e = self.events.setdefault((node, msg.body["code"]), [0, msg.t_s, msg.body["text"]])
        e[0] += 1

    def _on_stats(self, key, msg, recv_ns):
        node = key.split("/")[2]
        if node not in self.cfg["nodes"] or msg.src != node:   # another process's word about a node is not taken
            return
        self.last_stats[node] = msg.body | {"t_s": msg.t_s, "k": msg.k}
        if msg.body["state"] in ("ready", "run"):
            self.was_ready.add(node)
        if msg.body["final"]:
            self.final_stats[node] = msg.body
        if node == self.cfg["clock"] and msg.body["steps"] >= self._cpu_from_step:
            now = time.monotonic()
            if now - self._cpu_at >= CPU_SAMPLE_S:   # psutil on every process costs the launcher ~1 ms
                self._cpu_at = now
                self._sample_cpu(msg.body["steps"])

    def _sample_cpu(self, steps: int) -> None:
        """CPU time (user + system, every thread) of each process of the run, sampled on the clock's stats messages
        at most every CPU_SAMPLE_S while it steps, from its step _cpu_from_step on (1 s simulated, or a tenth of a
        shorter run: the first exchanges load the JIT caches of the nodes' kernels). `cpu_us_per_exchange` is the difference
        between the first sample and the last one in which every process was still there, over the steps between:
        start-up and wind-down are left out. A figure far steadier than wall time on a shared machine."""
        procs = dict(self.procs) | ({"router": self.router} if self.router is not None else {})
        snap = {}
        for name, p in procs.items():
            cpu = _process_cpu_s(p.proc.pid)
            if cpu is not None:   # None: gone already
                snap[name] = cpu
        snap["launcher"] = _process_cpu_s(os.getpid())
        # the physics share: each node's CPU time in its physics object's calls so far (its latest stats, <= 0.1 s old)
        phys = {n: st["physics_us_total"] for n, st in self.last_stats.items()
                if self.cfg["nodes"].get(n, {}).get("kind") not in ("recorder", "viewer") and "physics_us_total" in st}
        if self._cpu0 is None:
            self._cpu0 = (steps, snap, phys)
        elif steps > self._cpu0[0] and set(self._cpu0[1]) <= set(snap):
            self._cpu1 = (steps, snap, phys)

    def _per_exchange(self, i: int, scale: float) -> dict[str, float]:
        if self._cpu0 is None or self._cpu1 is None:
            return {}
        a, b, n = self._cpu0[i], self._cpu1[i], self._cpu1[0] - self._cpu0[0]
        return {name: round(scale * (b[name] - a[name]) / n, 1) for name in a if name in b}

    @property
    def cpu_us_per_exchange(self) -> dict[str, float]:
        """{process: CPU us per exchange} over the sampled window ({} before two samples)."""
        return self._per_exchange(1, 1e6)

    @property
    def physics_us_per_exchange(self) -> dict[str, float]:
        """{node: CPU us per exchange in its physics calls} over the same window."""
        return self._per_exchange(2, 1.0)

    def _prebuild_equivalents(self) -> None:
        """Build (or find in the cache) the external equivalents the nodes will load, before starting them: a first
        build takes from seconds to minutes, longer than the nodes' start timeout (run.start_timeout_s)."""
        from hil.nodes import equivalent_cache
        for name, spec in self.cfg["nodes"].items():
            if "reduce_config" not in spec or spec.get("equivalent"):
                continue
            full = {k: v.default for k, v in equivalent_cache.PARAMS.items()} | spec
            if not equivalent_cache.cache_path(full).exists():
                print(f"hil run: building the external equivalent for node '{name}' from {full['reduce_config']} "
                      f"(once; cached in {full['cache_dir']})", file=sys.stderr)
                equivalent_cache.load(full, lambda m: print(f"  {m}", file=sys.stderr))

    def _prepare_secrets(self) -> None:
        """With authentication: one identity per node (its own credentials file, nothing else), the router's
        dictionary and the access control list generated from the config (or the user's), in a private folder of
        the log directory (docs/security.md)."""
        from hil.runtime import security

        bus = self.cfg["bus"]
        self.secrets = None
        if not security.auth_on(bus):
            return
        names = security.identities(self.cfg)
        if bus["users_file"]:
            passwords = security.read_users(bus["users_file"])
            missing = [n for n in names if n not in passwords]
            if missing:
                raise RuntimeError(f"[bus] users_file = {bus['users_file']}: no password for {', '.join(missing)}; "
                                   "fix: `hil secrets CONFIG DIR` writes one for every identity of the config")
        elif busmod.connect_endpoints(bus):
            raise RuntimeError("[bus] auth = true with a router of yours ([bus] connect): it needs the passwords; fix: "
                               "`hil secrets CONFIG DIR`, start it with `hil router --users DIR/users.txt --acl "
                               "DIR/acl.json5`, and run with --set bus.users_file=\"DIR/users.txt\"")
        else:
            passwords = security.new_passwords(names)
        from hil.runtime.acl import acl as make_acl

        acl = None if bus["acl_file"] else make_acl(self.cfg)
        self.secrets = security.write_secrets(self.log_dir / "secrets", {n: passwords[n] for n in names}, acl)
        if bus["acl_file"]:
            shutil.copyfile(bus["acl_file"], self.secrets / "acl.json5")

    def _node_env(self, env: dict, name: str) -> dict:
        """A node's environment: its own credentials file only (with authentication)."""
        from hil.runtime import security

        if self.secrets is None:
            return env
        env = {k: v for k, v in env.items() if k not in (security.ENV_USER, security.ENV_PASSWORD)}
        env[security.ENV_CREDENTIALS] = str(self.secrets / f"{name}.cred")
        return env

    def run(self) -> int:
        from hil.runtime import security

        env = self._env()
        self._prebuild_equivalents()
        self._prepare_secrets()
        t_start = time.monotonic()
        try:
            if not busmod.connect_endpoints(self.cfg["bus"]):
                self._start_router(env)
            b = self.cfg["bus"]
            for w in security.warnings(b, [*busmod.connect_endpoints(b), *b["listen"]]):
                print(f"hil run: WARNING {w}", file=sys.stderr)
            failed, t_start = self._run_nodes(env)
        finally:
            if self.router is not None:
                self.router.signal(signal.SIGINT)
                if self.router.wait(3.0) is None:
                    self.router.signal(signal.SIGKILL)
                    self.router.wait(2.0)
            self._remove_secrets()
        self.wall_s = time.monotonic() - t_start
        self.failed = failed
        self.recording_check = self._check_recording()
        self.print_summary(failed)
        if failed or (self.recording_check is not None and not self.recording_check.ok and not self.interrupted):
            return 1
        return 130 if self.interrupted else 0

    def _remove_secrets(self) -> None:
        """With authentication, the run's identities (passwords of every node) go when its processes have ended
        (issue 29, item 9: they stayed in the log folder, readable by the user's every process), unless
        --keep-secrets."""
        if self.secrets is None or self.keep_secrets:
            return
        for n in self.procs.values():
            if n.wait(0.0) is None:       # a node still running (an interrupted run): it keeps its file for now
                return
        shutil.rmtree(self.secrets, ignore_errors=True)

    def _check_recording(self):
        """The recording's completeness (hil.runtime.integrity), None without a recording."""
        path = self.cfg["run"]["record"]
        if not path:
            return None
        from hil.runtime import integrity

        try:
            return integrity.check(path)
        except Exception as e:   # an unreadable file is a failed recording, not a launcher crash
            return integrity.Check(False, [f"{path}: cannot be read ({type(e).__name__}: {e})"], None)

    def _run_nodes(self, env: dict):
        cfg_path = self.log_dir / "resolved.json"
        cfg_path.write_text(json.dumps({k: self.cfg[k] for k in ("run", "bus", "nodes", "meta")}, indent=1))
        run_id = self.cfg["run"]["id"]
        try:
            own = {} if self.secrets is None else {"_credentials_file": str(self.secrets / "launcher.cred")}
            self.session = busmod.Bus(run_id, "launcher", {**self.cfg["bus"], **own}, mode="client")
        except Exception as e:   # zenoh.ZError: nothing answers at the endpoint (or the router just died)
            eps = ", ".join(busmod.connect_endpoints(self.cfg["bus"]))
            why = ""
            if self.router is not None:
                self.router.wait(1.0)
                why = f" (the embedded router {_describe_rc(self.router.proc.poll())}: {self.router.last_error()})"
            raise RuntimeError(f"cannot open a zenoh session on {eps}{why}: {e}; fix: a free endpoint for the "
                               "embedded router (--set bus.router_listen=\"tcp/127.0.0.1:0\"), or a running router "
                               f"at [bus] connect / {busmod.ENV_CONNECT}") from None
        self.session.subscribe(f"hil/{run_id}/*/stats", self._on_stats, expect_type="stats")
        self.session.subscribe(f"hil/{run_id}/*/event", self._on_event, expect_type="event")
        clock_name = self.cfg["clock"]
        order = sorted(self.cfg["nodes"], key=lambda n: (n == clock_name, self.cfg["nodes"][n]["kind"] != "recorder"))
        old_int = signal.signal(signal.SIGINT, self._on_interrupt)
        old_term = signal.signal(signal.SIGTERM, self._on_interrupt)
        t_start = time.monotonic()
        failed: tuple[str, int] | None = None
        try:
            from hil.runtime import registry

            recorders_up = False
            for name in order:   # recorders first: nothing is published before they listen (nodes wait too)
                if not recorders_up and not self._is_recorder(name):
                    recorders_up = True
                    if self._recorders():
                        self.session.wait_alive(set(self._recorders()), self.cfg["run"]["start_timeout_s"])
                if registry.resolve(self.cfg["nodes"][name]["kind"]).EXTERNAL:
                    hint = self.cfg["nodes"][name].get("hint") or "your own process"
                    eps = ", ".join(busmod.connect_endpoints(self.cfg["bus"]))
                    print(f"hil run: waiting for external node '{name}' ({hint}) on run '{run_id}', bus "
                          f"{eps}; it must declare hil/{run_id}/alive/{name} within "
                          f"{self.cfg['run']['start_timeout_s']} s; e.g. {busmod.ENV_CONNECT}={eps.split(',')[0]} "
                          f"{self._creds_hint(name)}python nodes/controller_template.py --run {run_id} (the "
                          f"endpoint is also in {self.log_dir / 'endpoint'})", file=sys.stderr)
                    continue
                argv = [sys.executable, "-m", "hil", "node", name, "--config", str(cfg_path)]
                self.procs[name] = NodeProcess(name, argv, self.log_dir, self._node_env(env, name), self.echo)
            failed = self._supervise(clock_name, t_start)
        finally:
            self._stop_all()
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
            time.sleep(0.1)
            self.session.close()
        return failed, t_start

    def _proc_state(self, name: str) -> str:
        """' (its process is stopped)' when a node's process is stopped (SIGSTOP, a debugger), else ''."""
        p = self.procs.get(name)
        try:
            state = open(f"/proc/{p.proc.pid}/stat").read().rsplit(")", 1)[1].split()[0] if p else ""
        except OSError:
            return ""
        return " (its process is stopped)" if state in ("T", "t") else ""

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
                    self.start_causes_seen = self.start_causes(name)   # before the others are stopped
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
                if not st or (st["steps"] == 0 and st["state"] != "run"):
                    print(f"  starting ({time.monotonic() - t_start:.0f} s): {self._starting_line()}", file=sys.stderr)
                elif st:
                    wall = time.monotonic() - t_start
                    wait = (f"; waiting {st['waiting_s']:.1f} s for {st['waiting_for']}"
                            f"{self._proc_state(st['waiting_for'].split('/', 1)[0])}" if st.get("waiting_s", 0) >= 1.0 else "")
                    print(f"  t = {st['t_s']:8.2f} s of {self.cfg['run']['duration_s']:.2f} s "
                          f"({100.0 * st['steps'] / max(1, n_steps):5.1f} %, {st['t_s'] / max(wall, 1e-9):5.2f}x wall"
                          f"{wait})", file=sys.stderr)
            time.sleep(0.05)

    def _start_state(self, name: str) -> str:
        """What a node is doing at start-up: 'ready', or its last phase and how its process is."""
        st = self.last_stats.get(name) or {}
        if name in self.was_ready and name != self.cfg["clock"]:
            return "ready"
        text, at = self.phases.get(name, ("", 0.0))
        said = f"{text}, {time.monotonic() - at:.0f} s ago" if text else ("no phase said yet" if st else
                                                                          "nothing heard from it yet")
        p = self.procs.get(name)
        proc = ("not started by hil run" if p is None else "its process is alive" if p.proc.poll() is None else
                f"its process {_describe_rc(p.proc.poll())}")
        return f"{said}; {proc}{self._proc_state(name)}"

    def _starting_line(self) -> str:
        """The progress line before the clock steps: the nodes not ready yet and what they are doing."""
        clock = self.cfg["clock"]
        waiting = [f"{n} ({self._start_state(n)})" for n, p in self.cfg["nodes"].items()
                   if n != clock and p.get("required", True) and self._start_state(n) != "ready"]
        line = "waiting for " + ", ".join(waiting) if waiting else "every node is ready"
        return line + (f"; {clock}: {self._start_state(clock)}" if clock in self.phases else "")

    def start_causes(self, name: str) -> list[str]:
        """The clock timed out waiting for nodes at start-up (its error names run.start_timeout_s): what each node
        that was not ready was doing, and whether its process is alive."""
        if name != self.cfg["clock"]:
            return []
        self.procs[name]._th.join(2.0)   # its last lines read (it has exited)
        if "run.start_timeout_s" not in self.procs[name].last_error():
            return []
        return [f"node '{n}': {self._start_state(n)}" for n in self.cfg["nodes"]
                if n != name and self._start_state(n) != "ready"]

    def _wait_rest(self):
        """The clock ended normally: the other nodes end on its stop; the recorder ends once it has recorded what
        they published (it can take a while on a loaded machine: waited for as long as it makes progress)."""
        deadline = time.monotonic() + STOP_GRACE_S + 5.0
        while time.monotonic() < deadline:
            pending = [n for n, p in self.procs.items() if p.proc.poll() is None and not self._is_recorder(n)]
            for n, p in self.procs.items():
                rc = p.proc.poll()
                if rc not in (None, 0) and n not in self.died:
                    return n, rc
            if not pending:
                break
            time.sleep(0.05)
        for n in self._recorders():
            rc = self._wait_recorder(n, signal_first=False)
            if rc not in (None, 0) and n not in self.died:
                return n, rc
        return None  # stragglers are stopped by _stop_all

    def _is_recorder(self, name: str) -> bool:
        return self.cfg["nodes"][name]["kind"] == "recorder"

    def _recorders(self) -> list[str]:
        return [n for n in self.procs if self._is_recorder(n)]

    def _wait_recorder(self, name: str, signal_first: bool) -> int | None:
        """Wait for a recorder to end, however long, while it writes (its stats count messages); SIGINT it after
        RECORDER_STALL_S without progress (it then writes what it has and says what is missing); SIGKILL only if
        it still makes no progress after that."""
        p = self.procs[name]
        if signal_first:
            p.signal(signal.SIGINT)
        asked = signal_first
        last, t_last = None, time.monotonic()
        while p.proc.poll() is None:
            st = self.last_stats.get(name, {})
            mark = (st.get("steps"), st.get("state"))
            now = time.monotonic()
            if mark != last:
                last, t_last = mark, now
            elif now - t_last > RECORDER_STALL_S:
                if not asked:
                    print(f"hil run: recorder '{name}' made no progress for {RECORDER_STALL_S:.0f} s; asking it to "
                          "finish its file", file=sys.stderr)
                    p.signal(signal.SIGINT)
                    asked, t_last = True, now
                else:
                    print(f"hil run: recorder '{name}' is stuck; killing it (its file stays readable: "
                          "`hil recover`)", file=sys.stderr)
                    p.signal(signal.SIGKILL)
                    p.wait(5.0)
                    break
            time.sleep(0.1)
        return p.proc.poll()

    def _stop_all(self) -> None:
        """SIGINT the nodes, then the recorder (so it records their last words), escalating if they hang; the
        recorder is given as long as it makes progress."""
        nodes = [n for n in self.procs if not self._is_recorder(n)]
        for n in nodes:
            self.procs[n].signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE_S
        for n in nodes:
            if self.procs[n].wait(max(0.1, deadline - time.monotonic())) is None:
                self.procs[n].signal(signal.SIGTERM)
                if self.procs[n].wait(2.0) is None:
                    self.procs[n].signal(signal.SIGKILL)
                    self.procs[n].wait(2.0)
        for n in self._recorders():
            if self.procs[n].proc.poll() is None:
                self._wait_recorder(n, signal_first=True)

    def summary(self) -> dict:
        failed = getattr(self, "failed", None)
        rec = self.cfg["run"]["record"]
        return {
            "run_id": self.cfg["run"]["id"], "mode": self.cfg["run"]["mode"], "duration_s": self.cfg["run"]["duration_s"],
            "simulated_s": round(self.simulated_s(), 6),
            "recording_complete": (self.recording_check.ok if getattr(self, "recording_check", None) else None),
            "recording_problems": (self.recording_check.problems if getattr(self, "recording_check", None) else []),
            "wall_s": round(getattr(self, "wall_s", 0.0), 3),
            "failed_node": failed[0] if failed else None,
            "failed_error": (self.procs[failed[0]].last_error() if failed and failed[0] in self.procs else None),
            "recording": rec or None, "logs": str(self.log_dir),
            "nodes": {n: self.final_stats.get(n) or self.last_stats.get(n) for n in self.procs},
            "events": {f"{n}/{c}": e[0] for (n, c), e in self.events.items()},
            "cpu_us_per_exchange": self.cpu_us_per_exchange, "physics_us_per_exchange": self.physics_us_per_exchange,
            "cpu_exchanges": self._cpu1[0] - self._cpu0[0] if self._cpu1 else 0,
        }

    def simulated_s(self) -> float:
        """Simulated time the clock reached (its steps), not the configured duration."""
        st = self.final_stats.get(self.cfg["clock"]) or self.last_stats.get(self.cfg["clock"]) or {}
        return st.get("steps", 0) * self.cfg["run"]["exchange_period_s"]

    def query_causes(self, name: str) -> list[str]:
        """A node that failed for want of a query answer ("no answer from the TSA node's queryable"): the failures to
        answer it that the other nodes logged (hil.runtime.bus serve: "handler: serving <signal>: <error>")."""
        if "queryable" not in self.procs[name].last_error():
            return []
        causes = []
        for n, p in self.procs.items():
            try:
                lines = p.log_path.read_text(errors="replace").splitlines()
            except OSError:
                continue
            hits = [ln.split(" (handler: ", 1)[1].rsplit(");", 1)[0] for ln in lines if " (handler: serving " in ln]
            causes += [f"node '{n}' could not answer: {h}" for h in dict.fromkeys(hits)]
        return causes

    def print_summary(self, failed=None) -> None:
        out = sys.stderr
        run = self.cfg["run"]
        if failed:
            name, rc = failed
            print(f"hil run: node '{name}' {_describe_rc(rc)}: {self.procs[name].last_error()}", file=out)
            for cause in self.query_causes(name) + self.start_causes_seen:
                print(f"  cause: {cause}", file=out)
            print(f"  full log: {self.procs[name].log_path}", file=out)
        print(f"run '{run['id']}' ({run['mode']}): {self.simulated_s():.3f} s of {run['duration_s']} s simulated "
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
        if self.events:   # what went wrong during the run, once per kind: count, first time, first text
            print("  warnings and errors of the nodes:", file=out)
            for (n, c), (count, t_s, text) in sorted(self.events.items(), key=lambda x: x[1][1]):
                print(f"    {n} {c} x{count}, first at t = {t_s:.3f} s: {text}", file=out)
        cst = self.final_stats.get(self.cfg["clock"]) or {}
        if cst.get("nondeterministic_from_k", -1) >= 0:
            print(f"  NOT DETERMINISTIC from step {cst['nondeterministic_from_k']}: node(s) {cst.get('lost')} lost, "
                  "the run went on (run.keep_going)", file=out)
        if cst:
            from hil.runtime import integrity

            tv = integrity.timing_verdict(cst, run)
            if not tv["within_bounds"]:
                print(f"  OUTSIDE ITS TIMING BOUNDS: {tv['deadline_miss_pct']:.3f} % deadline misses (bound "
                      f"{tv['max_deadline_miss_pct']} %), {tv['stale_pct']:.3f} % stale inputs (bound "
                      f"{tv['max_stale_pct']} %)", file=out)
        chk = getattr(self, "recording_check", None)
        if chk is not None:
            if chk.ok:
                counts = sum(c["recorded"] for c in chk.verdict["channels"].values())
                print(f"  recording: {run['record']} (complete: {counts} messages of {len(chk.verdict['channels'])} "
                      "counted channels)", file=out)
            else:
                print(f"  recording: {run['record']} is INCOMPLETE:", file=out)
                for p in chk.problems[:10]:
                    print(f"    - {p}", file=out)
        print(f"  logs: {self.log_dir}", file=out)


def launch(cfg: dict, echo: bool = False, json_summary: bool = False, keep_secrets: bool = False) -> int:
    la = Launcher(cfg, echo=echo, keep_secrets=keep_secrets)
    try:
        rc = la.run()
    except RuntimeError as e:
        print(f"hil run: {e}", file=sys.stderr)
        return 1
    if json_summary:
        print(json.dumps(la.summary(), default=str))
    return rc
