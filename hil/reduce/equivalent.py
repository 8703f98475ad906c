"""The external-equivalent file (format "hil-equivalent", versions 1 and 2; docs/reduction.md) and its builder.

JSON object:
  format "hil-equivalent", version 2, metadata {case, study_area, boundary_buses, retained_buses, base_mva, f_hz,
  created_utc, software {hil, numpy, scipy, numba, python}, groups, fit errors, config},
  tsa {bus_ids (retained order: boundary first, then extra retained, then machine buses), y_red_pu {re, im},
       v0_pu {re, im}, machines [{name, members, bus, machine, exciter, governor, pss, s_pu {re, im}}],
       loads [{bus, p_mw, q_mvar, zip_p, zip_q}], study_voltages_pu {bus: {re, im}}, options {dt_s, excitation, pss[, governors]}},
  fdne [{dt_s, ports, a, b, order, err_60hz, err_band_rms, band_hz, stable, passive,
         max_pole_radius, min_re_eig_pu, passivity_added_pu, y_f0_pu {re, im}}]: a (n,), b (n+1, N, N) for the
         direct form (eq. 7), or a (S, M), b (S, M+1, N, N) for the parallel form (S sections summed; version 2).
Version 1 files (direct form only) are read as well.
Complex numbers are {"re": ..., "im": ...} with arrays of equal shape.
"""
from __future__ import annotations

import datetime
import json
import platform

import numpy as np

from .partition import ReductionError

FORMAT = "hil-equivalent"
VERSION = 2
READS = (1, 2)


class EquivalentError(ValueError):
    """The equivalent file is invalid: names the file, the key and what was expected."""


def cplx(x):
    a = np.asarray(x, dtype=complex)
    return {"re": a.real.tolist(), "im": a.imag.tolist()}


def _uncplx(d, where):
    if not isinstance(d, dict) or set(d) != {"re", "im"}:
        raise EquivalentError(f"{where}: expected a complex object {{'re': ..., 'im': ...}}")
    try:
        re, im = np.asarray(d["re"], dtype=float), np.asarray(d["im"], dtype=float)
    except (TypeError, ValueError) as e:
        raise EquivalentError(f"{where}: re/im are not numeric arrays ({e})") from e
    if re.shape != im.shape:
        raise EquivalentError(f"{where}: re shape {re.shape} != im shape {im.shape}")
    z = re + 1j * im
    if not np.all(np.isfinite(z)):
        raise EquivalentError(f"{where}: non-finite values")
    return z


class Fdne:
    """One FDNE in the agreed coefficient format (hil.reduce.fdne): dt_s, ports, and a (n,), b (n+1, N, N) (direct
    form) or a (S, M), b (S, M+1, N, N) (parallel form)."""

    def __init__(self, dt_s, ports, a, b, info=None):
        self.dt_s = float(dt_s)
        self.ports = [int(p) for p in ports]
        a = np.asarray(a, dtype=float)
        self.a = a if a.ndim == 2 else a.reshape(-1)
        self.b = np.asarray(b, dtype=float)
        self.info = dict(info or {})

    @property
    def sections(self):
        """(a (S, M), b (S, M+1, N, N)) in the parallel layout (a direct-form model is one section)."""
        from .fdne import as_sections
        return as_sections(self.a, self.b)

    @property
    def order(self) -> int:
        from .fdne import model_order
        return model_order(self.a)

    def response(self, f_hz):
        from .fdne import fdne_response
        return fdne_response(self.a, self.b, f_hz, self.dt_s)

    def emt_port_coeffs(self, port) -> dict:
        """Row `port` (a boundary bus id) in the hil.emt Port/set_fdne layout (per unit): {"a", "b" (taps 1..n),
        "b0", "b_mutual" {bus: taps}, "b0_mutual" {bus: b0}, "units": "pu"}; for the parallel form every entry has
        a leading section axis (a (S, M), b (S, M), b0 (S,))."""
        p = self.ports.index(int(port))
        if self.a.ndim == 2:
            a, b = self.sections
            out = {"a": a.tolist(), "b": b[:, 1:, p, p].tolist(), "b0": b[:, 0, p, p].tolist(), "units": "pu"}
            tap = lambda q: b[:, 1:, p, q].tolist()          # noqa: E731
            tap0 = lambda q: b[:, 0, p, q].tolist()          # noqa: E731
        else:
            out = {"a": self.a.tolist(), "b": self.b[1:, p, p].tolist(), "b0": float(self.b[0, p, p]), "units": "pu"}
            tap = lambda q: self.b[1:, p, q].tolist()        # noqa: E731
            tap0 = lambda q: float(self.b[0, p, q])          # noqa: E731
        others = [q for q in range(len(self.ports)) if q != p]
        if others:
            out["b_mutual"] = {self.ports[q]: tap(q) for q in others}
            out["b0_mutual"] = {self.ports[q]: tap0(q) for q in others}
        return out

    def to_dict(self):
        d = {"dt_s": self.dt_s, "ports": self.ports, "a": self.a.tolist(), "b": self.b.tolist()}
        d.update(self.info)
        return d

    @classmethod
    def from_dict(cls, d, where="fdne"):
        for k in ("dt_s", "ports", "a", "b"):
            if k not in d:
                raise EquivalentError(f"{where}: missing key {k!r}")
        try:
            a = np.asarray(d["a"], dtype=float)
            b = np.asarray(d["b"], dtype=float)
            dt = float(d["dt_s"])
            ports = [int(p) for p in d["ports"]]
        except (TypeError, ValueError) as e:
            raise EquivalentError(f"{where}: a, b, dt_s, ports must be numeric ({e})") from e
        N = len(ports)
        if a.ndim not in (1, 2):
            raise EquivalentError(f"{where}.a: shape {a.shape}, expected (n,) or (S, M) (parallel form)")
        want = (a.size + 1, N, N) if a.ndim == 1 else (a.shape[0], a.shape[1] + 1, N, N)
        if b.shape != want:
            raise EquivalentError(f"{where}.b: shape {b.shape}, expected "
                                  f"{'(n+1, N, N)' if a.ndim == 1 else '(S, M+1, N, N)'} = {want}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))) or not (np.isfinite(dt) and dt > 0):
            raise EquivalentError(f"{where}: coefficients and dt_s must be finite (dt_s > 0)")
        if N < 1 or len(set(ports)) != N:
            raise EquivalentError(f"{where}.ports: need >= 1 distinct bus ids, got {ports}")
        info = {k: v for k, v in d.items() if k not in ("dt_s", "ports", "a", "b")}
        return cls(dt, ports, a, b, info)


def fdne_admittance_f0(fdnes, boundary, f_hz: float) -> np.ndarray:
    """Y_fdne(f0) (N x N complex pu, rows and columns in `boundary` order) of FDNEs (objects with ports, a, b, dt_s),
    summed where they share ports. The one function both the TSA (its Norton currents I_N = i_b - Y_fdne(f0) V_b) and
    the EMT (the admittance it sends after an FDNE update) use, so the two agree bit for bit: fdne_response takes every
    model in the section layout (as_sections: the direct form and its one-section copy on the wire give the same
    arrays)."""
    from .fdne import fdne_response

    pos = {int(b): i for i, b in enumerate(boundary)}
    Y = np.zeros((len(pos), len(pos)), dtype=complex)
    for fd in fdnes:
        ix = [pos[int(p)] for p in fd.ports]
        Y[np.ix_(ix, ix)] += fdne_response(fd.a, fd.b, [float(f_hz)], float(fd.dt_s))[0]
    return Y


class Equivalent:
    """In-memory equivalent: reduced TSA model + FDNE(s) + metadata. Build with `build_equivalent`, or `load`."""

    def __init__(self, meta, retained, y_red, v0, machines, loads, v_study, tsa_options, fdnes):
        self.meta = meta
        self.retained = [int(b) for b in retained]
        self.y_red = np.asarray(y_red, dtype=complex)
        self.v0 = np.asarray(v0, dtype=complex)
        self.machines = machines
        self.loads = loads
        self.v_study = {int(k): complex(v) for k, v in v_study.items()}
        self.tsa_options = dict(tsa_options)
        self.fdnes = list(fdnes)

    boundary = property(lambda self: list(self.meta["boundary_buses"]))
    study = property(lambda self: list(self.meta["study_area"]))
    base_mva = property(lambda self: float(self.meta["base_mva"]))
    f_hz = property(lambda self: float(self.meta["f_hz"]))

    def y_fdne_f0(self) -> np.ndarray:
        """FDNE admittance at the fundamental (N x N, boundary order), summed over FDNEs (fdne_admittance_f0); the
        exact passive admittance stored at build time if there is no FDNE."""
        if not self.fdnes:
            nb = len(self.boundary)
            return np.asarray(self.meta.get("_y_passive_f0", np.zeros((nb, nb))), dtype=complex)
        return fdne_admittance_f0(self.fdnes, self.boundary, self.f_hz)

    # ------------------------------------------------------------------ file
    def to_dict(self) -> dict:
        meta = {k: v for k, v in self.meta.items() if not k.startswith("_")}
        return {
            "format": FORMAT, "version": VERSION, "metadata": meta,
            "tsa": {"bus_ids": self.retained, "y_red_pu": cplx(self.y_red), "v0_pu": cplx(self.v0),
                    "machines": [dict({k: v for k, v in m.items() if k != "s_pu"}, s_pu=cplx(m["s_pu"]))
                                 for m in self.machines],
                    "loads": [{"bus": b, "p_mw": p, "q_mvar": q, "zip_p": list(zp), "zip_q": list(zq)}
                              for b, p, q, zp, zq in self.loads],
                    "study_voltages_pu": {str(k): cplx(v) for k, v in self.v_study.items()},
                    "options": self.tsa_options},
            "fdne": [f.to_dict() for f in self.fdnes],
        }

    def save(self, path: str):
        with open(path, "w") as fh:
            json.dump(self.to_dict(), fh, indent=1)

    @classmethod
    def from_dict(cls, d: dict, where: str = "equivalent") -> "Equivalent":
        """Validate and build; anything malformed raises EquivalentError naming the file and the part."""
        try:
            return cls._from_dict(d, where)
        except EquivalentError:
            raise
        except (TypeError, ValueError, KeyError, AttributeError, IndexError) as e:
            raise EquivalentError(f"{where}: malformed equivalent ({type(e).__name__}: {e}); rebuild it with "
                                  "`hil reduce CONFIG`") from None

    @classmethod
    def _from_dict(cls, d: dict, where: str) -> "Equivalent":
        if not isinstance(d, dict):
            raise EquivalentError(f"{where}: top level must be a JSON object")
        if d.get("format") != FORMAT:
            raise EquivalentError(f"{where}: format {d.get('format')!r}, expected {FORMAT!r}")
        if d.get("version") not in READS:
            raise EquivalentError(f"{where}: version {d.get('version')!r} not supported (this reader: {READS}); "
                                  f"rebuild it with `hil reduce CONFIG`")
        for k in ("metadata", "tsa", "fdne"):
            if k not in d:
                raise EquivalentError(f"{where}: missing key {k!r}")
        meta, tsa = d["metadata"], d["tsa"]
        if not isinstance(meta, dict) or not isinstance(tsa, dict):
            raise EquivalentError(f"{where}: metadata and tsa must be objects")
        for k in ("case", "study_area", "boundary_buses", "base_mva", "f_hz"):
            if k not in meta:
                raise EquivalentError(f"{where}.metadata: missing key {k!r}")
        for k in ("bus_ids", "y_red_pu", "v0_pu", "machines", "loads", "options"):
            if k not in tsa:
                raise EquivalentError(f"{where}.tsa: missing key {k!r}")
        try:
            ids = [int(b) for b in tsa["bus_ids"]]
            bnd = [int(b) for b in meta["boundary_buses"]]
            base, f = float(meta["base_mva"]), float(meta["f_hz"])
        except (TypeError, ValueError) as e:
            raise EquivalentError(f"{where}: bus ids, base_mva, f_hz must be numeric ({e})") from e
        if not (base > 0 and f > 0):
            raise EquivalentError(f"{where}.metadata: base_mva and f_hz must be > 0")
        if len(set(ids)) != len(ids):
            raise EquivalentError(f"{where}.tsa.bus_ids: duplicates in {ids}")
        if not bnd or ids[:len(bnd)] != bnd:
            raise EquivalentError(f"{where}: tsa.bus_ids must start with the boundary buses {bnd}, got {ids}")
        Y = _uncplx(tsa["y_red_pu"], f"{where}.tsa.y_red_pu")
        if Y.shape != (len(ids), len(ids)):
            raise EquivalentError(f"{where}.tsa.y_red_pu: shape {Y.shape}, expected {(len(ids), len(ids))}")
        v0 = _uncplx(tsa["v0_pu"], f"{where}.tsa.v0_pu")
        if v0.shape != (len(ids),):
            raise EquivalentError(f"{where}.tsa.v0_pu: shape {v0.shape}, expected ({len(ids)},)")
        machines = []
        if not isinstance(tsa["machines"], list) or not tsa["machines"]:
            raise EquivalentError(f"{where}.tsa.machines: need a non-empty list")
        for i, m in enumerate(tsa["machines"]):
            w = f"{where}.tsa.machines[{i}]"
            if not isinstance(m, dict):
                raise EquivalentError(f"{w}: must be an object")
            for k in ("name", "bus", "machine", "s_pu"):
                if k not in m:
                    raise EquivalentError(f"{w}: missing key {k!r}")
            if m["bus"] not in ids[len(bnd):]:
                raise EquivalentError(f"{w}: bus {m['bus']} is not a retained non-boundary bus")
            if not isinstance(m["machine"], dict) or "h_s" not in m["machine"]:
                raise EquivalentError(f"{w}.machine: must be an object with h_s and reactances")
            mm = dict(m)
            mm["s_pu"] = complex(_uncplx(m["s_pu"], f"{w}.s_pu"))
            machines.append(mm)
        loads = []
        for i, ld in enumerate(tsa["loads"]):
            w = f"{where}.tsa.loads[{i}]"
            try:
                loads.append((int(ld["bus"]), float(ld["p_mw"]), float(ld["q_mvar"]),
                              tuple(float(x) for x in ld.get("zip_p", (1, 0, 0))),
                              tuple(float(x) for x in ld.get("zip_q", (1, 0, 0)))))
            except (KeyError, TypeError, ValueError) as e:
                raise EquivalentError(f"{w}: need bus, p_mw, q_mvar (numbers), zip_p/zip_q ({e})") from e
            if loads[-1][0] not in ids[len(bnd):]:
                raise EquivalentError(f"{w}: bus {loads[-1][0]} is not a retained non-boundary bus")
        vst = {int(k): complex(_uncplx(v, f"{where}.tsa.study_voltages_pu.{k}"))
               for k, v in tsa.get("study_voltages_pu", {}).items()}
        if not isinstance(d["fdne"], list):
            raise EquivalentError(f"{where}.fdne: must be a list")
        fdnes = [Fdne.from_dict(x, f"{where}.fdne[{i}]") for i, x in enumerate(d["fdne"])]
        for i, fd in enumerate(fdnes):
            if not set(fd.ports) <= set(bnd):
                raise EquivalentError(f"{where}.fdne[{i}].ports {fd.ports} are not boundary buses {bnd}")
        meta = dict(meta)
        return cls(meta, ids, Y, v0, machines, loads, vst, tsa["options"], fdnes)

    @classmethod
    def load(cls, path: str) -> "Equivalent":
        try:
            with open(path) as fh:
                d = json.load(fh)
        except OSError as e:
            raise EquivalentError(f"{path}: cannot read ({e})") from e
        except json.JSONDecodeError as e:
            raise EquivalentError(f"{path}: invalid JSON ({e})") from e
        return cls.from_dict(d, path)


def software_versions() -> dict:
    import numba
    import scipy
    try:
        from importlib.metadata import version
        hv = version("hil-cosim")
    except Exception:       # not installed as a distribution
        hv = "unknown"
    return {"hil": hv, "python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "numba": numba.__version__}


def now_utc() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _noop(msg):
    pass


def build_equivalent(cfg, progress=_noop, fit=True):
    """Build the equivalent from a validated ReduceConfig. Returns (Equivalent, extras) where extras holds the
    intermediate objects (case, pf, partition, coherency, reduction, passive network, FDNE fits) for reports/tests."""
    from hil.grid.case import load_case
    from hil.grid.powerflow import solve_powerflow

    from .aggregate import ExternalReduction
    from .coherency import slow_coherency
    from .fdne import FitOptions
    from .fit import identify_auto
    from .partition import PassiveExternal, partition

    progress(f"case {cfg.case}: power flow")
    from .config import case_governors

    case = case_governors(load_case(cfg.case, wind=cfg.wind), cfg)
    pf = solve_powerflow(case)
    if not pf.converged:
        raise ReductionError(f"power flow of {case.name} did not converge")
    part = partition(case, cfg.study_buses, cfg.retained_buses, cfg.boundary_order)
    progress(f"partition: study {part.study}, boundary {part.boundary}, retained {part.retained}")
    coh = slow_coherency(case, pf, n_groups=cfg.n_groups, max_groups=cfg.max_groups)
    progress(f"coherency ({coh.chosen_by}): {coh.groups}")
    red = ExternalReduction(case, pf, part, coh.groups)
    progress(f"Kron reduction: {len(part.external)} external buses -> {len(red.retained)} retained")
    vmap = dict(zip(pf.bus_ids, pf.v))
    pe = PassiveExternal(case, part, vmap, distributed=cfg.distributed_lines)
    y0 = pe.admittance(np.array([case.f_hz]))[0]
    fits = []
    if fit:
        opts = FitOptions(**cfg.fdne_options)
        fits.append(identify_auto(pe.admittance, part.boundary, opts, cfg.orders, f0_hz=case.f_hz,
                                  progress=progress))
    fdnes = []
    for ft in fits:
        fdnes.append(Fdne(ft.dt_s, ft.ports, ft.a, ft.b, {
            "order": ft.order, "err_60hz": ft.err_60hz, "err_band_rms": ft.err_band_rms,
            "band_hz": list(ft.band_hz), "stable": ft.stable, "passive": ft.passive,
            "max_pole_radius": ft.max_pole_radius, "min_re_eig_pu": ft.min_re_eig_pu,
            "passivity_added_pu": ft.passivity_added_pu, "y_f0_pu": cplx(ft.response([case.f_hz])[0])}))
    meta = {"case": case.name, "case_source": case.source, "study_area": part.study, "boundary_buses": part.boundary,
            "retained_buses": part.retained, "eliminated_buses": red.eliminated, "base_mva": case.base_mva,
            "f_hz": case.f_hz, "dt_s": cfg.fdne_options.get("dt_s", 50e-6), "created_utc": now_utc(),
            "software": software_versions(), "coherency": coh.to_dict(),
            "merged_terminal_buses": {str(k): {"to_bus": v[0], "ratio": cplx(v[1])} for k, v in red.merged_to.items()},
            "y_passive_f0_pu": cplx(y0), "config": cfg.raw, "_y_passive_f0": y0}
    machines = [dict(m, v_pu=None) for m in red.machines]
    for m in machines:
        m.pop("v_pu")
    eq = Equivalent(meta, red.retained, red.y_red, red.v0, machines, red.loads,
                    {b: vmap[b] for b in part.study}, cfg.tsa_options, fdnes)
    return eq, {"case": case, "pf": pf, "partition": part, "coherency": coh, "reduction": red, "passive": pe,
                "fits": fits}


def declared(reduce_config: str = "", equivalent: str = "") -> dict:
    """What the equivalent of a reduction config (or of an equivalent file) has at its boundary, without building it:
    the TOML and the case's topology only (milliseconds), or the file's metadata. For config checks of the nodes.

    Returns {"where": what it was read from, "case": name, "buses": the case's bus ids (None for a file),
    "base_kv": {bus: kV}, "study": study-area buses, "boundary": boundary buses (FDNE port order), "retained": the
    buses a TSA event may name (extra retained buses; for a file every retained non-boundary bus),
    "fdne_dt_s": [dt of each FDNE]}. Raises ReductionError (a ValueError) naming the file, the key and a fix."""
    import os

    from .config import ReduceConfig, case_governors

    if equivalent:
        eq = Equivalent.load(equivalent)
        nb = len(eq.boundary)
        return {"where": f"equivalent = {equivalent!r}", "case": eq.meta["case"], "buses": None, "base_kv": {},
                "study": list(eq.meta["study_area"]), "boundary": list(eq.boundary), "retained": eq.retained[nb:],
                "fdne_dt_s": [f.dt_s for f in eq.fdnes]}
    from hil.grid.case import BUILTIN, CaseError, load_case

    from .partition import partition

    cfg = ReduceConfig.load(reduce_config)
    if cfg.case not in BUILTIN and not os.path.exists(cfg.case):
        raise ReductionError(f"{reduce_config}: case = {cfg.raw['case']!r}: not a built-in case {BUILTIN} and no such "
                             f"file (relative paths: to the folder of {reduce_config}, else to the working directory); "
                             f"fix: set case to kundur, ieee39 or the path of a JSON case (format in docs/grid.md)")
    try:
        case = load_case(cfg.case, wind=cfg.wind)
    except CaseError as e:
        raise ReductionError(f"{reduce_config}: case = {cfg.raw['case']!r}: {e}") from None
    case_governors(case, cfg)
    try:
        part = partition(case, cfg.study_buses, cfg.retained_buses, cfg.boundary_order)
    except ReductionError as e:
        raise ReductionError(f"{reduce_config}: {e}") from None
    return {"where": f"reduce_config = {reduce_config!r}", "case": case.name, "buses": case.bus_ids(),
            "base_kv": {b.id: float(b.base_kv) for b in case.buses}, "study": part.study,
            "boundary": part.boundary, "retained": part.retained,
            "fdne_dt_s": [float(cfg.fdne_options.get("dt_s", 50e-6))]}
