"""The plant's side of the wire: a controller whose ``step`` is a packet exchange in real
time (``exo hil``), the faults it can inject, and the figures of a run.

:class:`WireController` has the members of :class:`~exo.sim.protocol.Controller`, so the
simulator's own loop (:func:`exo.sim.simulator.simulate`, the Python engine) steps the plant
with it unchanged.  Its ``step(obs)`` at control step ``k``:

1. waits until the tick ``t0 + k h`` (wall clock), reading every torque packet that comes
   back meanwhile;
2. returns the torque to apply over ``[t_k, t_k + h)``: the newest answer received so far
   (normally the answer to packet ``k − 1``: one step of delay, the wire's own; a late or
   lost answer leaves the previous one applied, a real extra delay);
3. sends sensor packet ``k`` (θ_R, θ̇_R, T_int as sensed, the target T_intd, the body and
   the control step) unless a fault says otherwise.

The plant's own watchdog mirrors the server's: no answer for more than
``watchdog_periods`` steps ramps the applied torque linearly to zero over
``ramp_periods`` (a dead controller process must not leave a torque on).  The world's
``actuation.delay_steps`` is set to 0 for a HIL run: the wire is the delay.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from exo.config.registry import make_controller
from exo.config.schema import World
from exo.core.errors import ExoError
from exo.core.machine import cpu_model
from exo.export.serve import ServerOptions, ServerProcess, build_server, busy_loop, write_sources
from exo.export.server_c import DEFAULT_RAMP_PERIODS, DEFAULT_WATCHDOG_PERIODS
from exo.export.wire import (
    COLD,
    RESET,
    SENSOR_SIZE,
    STATUS,
    VERSION,
    WATCHDOG,
    Transport,
    UdpTransport,
    WireError,
    pack_sensor,
    sensor_from_vector,
    unpack_torque,
)
from exo.net.policy import NumpyPolicy
from exo.nmpc.kernels import Kernels, kernels_for
from exo.pipeline.load import ExoConfig, validate
from exo.sim.case import configured_case
from exo.sim.simulator import RunResult, simulate

FAULT_KINDS = ("drop", "burst", "malformed", "stale", "version", "kill")
"""``drop@K`` (sensor packet K not sent), ``burst@K:N`` (N packets from K not sent),
``malformed@K`` (packet K sent truncated), ``stale@K`` (after packet K, packet K − 5
re-sent), ``version@K`` (packet K sent as protocol version 2), ``kill@K:N`` (the server
killed at step K, restarted N steps later)."""

STALE_BACK = 5
MAX_READS_PER_STEP = 10_000
"""A bound on the packets read while waiting for one tick (a flood cannot hang the plant)."""


@dataclass(frozen=True)
class Faults:
    """What goes wrong on purpose, by control step (:data:`FAULT_KINDS`)."""

    drop: tuple[int, ...] = ()
    burst: tuple[tuple[int, int], ...] = ()
    malformed: tuple[int, ...] = ()
    stale: tuple[int, ...] = ()
    version: tuple[int, ...] = ()
    kill: tuple[tuple[int, int], ...] = ()

    @classmethod
    def parse(cls, specs: list[str] | tuple[str, ...]) -> Faults:
        """``["drop@100", "burst@200:50", "kill@500:20", ...]`` (one line naming the
        kinds on a bad one)."""
        got: dict[str, list] = {k: [] for k in FAULT_KINDS}
        for spec in specs:
            kind, _, at = spec.partition("@")
            try:
                if kind in ("burst", "kill"):
                    a, _, b = at.partition(":")
                    k, n = int(a), int(b)
                    if k < 0 or n < 1:
                        raise ValueError
                    got[kind].append((k, n))
                elif kind in FAULT_KINDS:
                    k = int(at)
                    if k < 0:
                        raise ValueError
                    got[kind].append(k)
                else:
                    raise ValueError
            except ValueError:
                raise ExoError(f"fault: {spec!r} is none of drop@K, burst@K:N, malformed@K, "
                               "stale@K, version@K, kill@K:N (K a step ≥ 0, N ≥ 1)",
                               argument="fault") from None
        return cls(**{k: tuple(v) for k, v in got.items()})

    def specs(self) -> list[str]:
        out = [f"drop@{k}" for k in self.drop] + [f"burst@{k}:{n}" for k, n in self.burst]
        out += [f"malformed@{k}" for k in self.malformed] + [f"stale@{k}" for k in self.stale]
        out += [f"version@{k}" for k in self.version] + [f"kill@{k}:{n}" for k, n in self.kill]
        return out

    def withheld(self, k: int) -> bool:
        return k in self.drop or any(a <= k < a + n for a, n in self.burst)


@dataclass
class WireRecord:
    """Per control step, what went over the wire (arrays over the run's steps)."""

    sent_at: np.ndarray  # wall time the sensor packet left, s (NaN: not sent)
    reply_at: np.ndarray  # wall time its answer was read, s (NaN: none)
    served: np.ndarray  # (n, 3) the answer's T_R, N·m (NaN: none)
    status: np.ndarray  # the answer's status flags (-1: none)
    step_ns: np.ndarray  # the controller step alone, ns, the server's clock (-1: none)
    applied_seq: np.ndarray  # the sequence number whose answer is applied at step k (-1: none)
    applied_status: np.ndarray  # its flags (plant watchdog: -2)
    tick_lag: np.ndarray  # how late the plant reached its tick, s


class WireController:
    """The served controller, seen from the plant (module docstring)."""

    name = "hybrid"
    last_parts = None
    kernels = None

    def __init__(self, transport: Transport, period: float, faults: Faults | None = None,
                 server=None, watchdog_periods: int = DEFAULT_WATCHDOG_PERIODS,
                 ramp_periods: int = DEFAULT_RAMP_PERIODS, lead: float = 0.05):
        self.tr, self.h = transport, float(period)
        self.faults = faults or Faults()
        self.server = server  # a ServerProcess, for the kill fault
        self.watchdog_periods, self.ramp_periods = watchdog_periods, ramp_periods
        self.lead = lead  # s before the first tick (the server settles)
        self.last_solve = None
        self.rec: WireRecord | None = None

    # --- the Controller protocol -------------------------------------------------------
    def reset(self, case) -> None:
        n = case.n_steps
        nan3 = np.full((n, 3), np.nan)
        self.rec = WireRecord(np.full(n, np.nan), np.full(n, np.nan), nan3, np.full(n, -1, np.int32),
                              np.full(n, -1, np.int64), np.full(n, -1, np.int64),
                              np.full(n, -1, np.int32), np.full(n, np.nan))
        self.n = n
        self.k = 0
        self.t0 = time.perf_counter() + self.lead
        self.cur = np.zeros(3)  # the torque applied now
        self.cur_seq, self.cur_status = -1, -1
        self.last_reply_k = 0  # the step of the newest accepted answer (plant watchdog)
        self.hold = np.zeros(3)
        self.history: list[bytes] = []
        self.counts = {"bad_replies": 0, "stale_replies": 0, "watchdog_packets": 0,
                       "plant_watchdog_steps": 0, "kills": 0, "restarts": 0}
        self.server_counters: list[dict] = []
        """The counters the answers carried, one entry per server process (or reset)."""
        self._restart_at: int | None = None

    def step(self, obs) -> np.ndarray:
        k, r = self.k, self.rec
        tick = self.t0 + k * self.h
        self._drain(tick)
        r.tick_lag[k] = time.perf_counter() - tick
        self._faults_at(k)
        # the plant's watchdog: no answer for too long ramps what it applies to zero
        silent = k - self.last_reply_k
        if k > 0 and silent > self.watchdog_periods:
            j = silent - self.watchdog_periods
            if j == 1:  # the ramp starts from what is applied now
                self.hold = self.cur.copy()
            f = 0.0 if j >= self.ramp_periods else 1.0 - j / self.ramp_periods
            self.cur = self.hold * f
            self.cur_status = -2
            self.counts["plant_watchdog_steps"] += 1
        r.applied_seq[k], r.applied_status[k] = self.cur_seq, self.cur_status
        u = self.cur.copy()
        self._send(k, obs)
        self.k += 1
        return u

    def run_meta(self) -> dict:
        return {"served": True}

    # --- the wire ------------------------------------------------------------------------
    def _send(self, k: int, obs) -> None:
        f = self.faults
        data = pack_sensor(sensor_from_vector(k, obs.t, obs.vector, RESET if k == 0 else 0))
        self.history.append(data)
        if f.withheld(k):
            return
        if k in f.malformed:
            data = data[: SENSOR_SIZE // 2]
        elif k in f.version:
            data = pack_sensor(sensor_from_vector(k, obs.t, obs.vector), version=VERSION + 1)
        self.rec.sent_at[k] = time.perf_counter()
        self.tr.send(data)
        if k in f.stale and k >= STALE_BACK:
            self.tr.send(self.history[k - STALE_BACK])

    def _faults_at(self, k: int) -> None:
        for at, down in self.faults.kill:
            if k == at and self.server is not None:
                self.server.kill()
                self.counts["kills"] += 1
                self._restart_at = k + down
        if self._restart_at is not None and k >= self._restart_at:
            self.server.start(wait=False)  # its answers resume when it is up
            self.counts["restarts"] += 1
            self._restart_at = None

    def _drain(self, until: float) -> None:
        """Read answers until the wall time ``until`` (everything queued, at least)."""
        for _ in range(MAX_READS_PER_STEP):
            wait = until - time.perf_counter()
            data = self.tr.recv(wait if wait > 0 else 0.0)
            if data is None:
                if wait <= 0:
                    return
                continue
            self._accept(data, time.perf_counter())

    def _accept(self, data: bytes, at: float) -> None:
        try:
            p = unpack_torque(data)
        except WireError:
            self.counts["bad_replies"] += 1
            return
        if p.has(COLD) or not self.server_counters:  # a fresh server process (or run)
            self.server_counters.append({})
        self.server_counters[-1].update(malformed=p.n_malformed, version=p.n_version,
                                        stale=p.n_stale, watchdog_periods=p.n_watchdog)
        if p.has(WATCHDOG):  # the server's ramp: applied as it comes
            self.counts["watchdog_packets"] += 1
            self.cur, self.cur_status = np.array(p.T_R, float), p.status
            self.last_reply_k = self.k
            return
        if not 0 <= p.seq < self.n or p.seq <= self.cur_seq:
            self.counts["stale_replies"] += 1
            return
        r = self.rec
        r.reply_at[p.seq], r.served[p.seq] = at, p.T_R
        r.status[p.seq], r.step_ns[p.seq] = p.status, p.step_ns
        self.cur, self.cur_seq, self.cur_status = np.array(p.T_R, float), p.seq, p.status
        self.last_reply_k = self.k

    def finish(self) -> None:
        """After the run: the last answer's wait (one period), then the tick is over."""
        self._drain(self.t0 + self.n * self.h)


def _flags(status: np.ndarray, flag: int) -> np.ndarray:
    return (status >= 0) & ((status & flag) != 0)


def wire_series(rec: WireRecord, applied: np.ndarray, k: int, h: float) -> dict[str, np.ndarray]:
    """The run's wire series over its ``k`` steps (run.h5's ``/robot``): ``rtt`` (s),
    ``deadline_miss`` (the answer to packet k not applied at step k + 1), ``effective_delay``
    (steps between the packet whose answer is applied and now), ``served`` (an answer
    came), ``status``, ``served_step_ns``, ``T_served`` and ``T_applied`` (what the plant
    applied, before the actuator's lag)."""
    rtt = rec.reply_at[:k] - rec.sent_at[:k]
    aseq = rec.applied_seq[:k]
    nxt = np.append(aseq[1:], -1)  # applied at step k + 1
    miss = nxt < np.arange(k)
    miss[-1] = np.isnan(rec.reply_at[k - 1]) if k else False  # the last: answered within h
    delay = np.where(aseq >= 0, np.arange(k) - aseq, -1)
    out = {"rtt": rtt, "deadline_miss": miss, "effective_delay": delay.astype(np.int64),
           "served": ~np.isnan(rec.reply_at[:k]), "status": rec.status[:k],
           "served_step_ns": rec.step_ns[:k], "T_served": rec.served[:k],
           "T_wire_applied": np.asarray(applied)[:k], "tick_lag": rec.tick_lag[:k]}
    for name, flag in STATUS.items():
        out[f"flag_{name}"] = _flags(rec.status[:k], flag)
    return out


def percentiles(x: np.ndarray) -> dict:
    """median, p99, p99.9 and max of the finite values of ``x`` (µs when given in µs)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not len(x):
        return {"n": 0}
    return {"n": len(x), "median": float(np.median(x)), "p99": float(np.percentile(x, 99)),
            "p99_9": float(np.percentile(x, 99.9)), "max": float(np.max(x))}


def wire_figures(s: dict[str, np.ndarray]) -> dict:
    """summary.json's ``wire`` block from :func:`wire_series`'s series."""
    n = len(s["rtt"])
    return {"steps": n, "rtt_us": percentiles(s["rtt"] * 1e6),
            "controller_step_us": percentiles(np.where(s["served_step_ns"] >= 0,
                                                       s["served_step_ns"] / 1e3, np.nan)),
            "deadline_misses": int(np.sum(s["deadline_miss"])),
            "answers_missing": int(np.sum(~s["served"])),
            "effective_delay_steps": {str(d): int(c) for d, c in zip(
                *np.unique(s["effective_delay"], return_counts=True), strict=True)},
            "plant_late_ticks": int(np.sum(s["tick_lag"] > 0.5e-3)),
            "tick_lag_us": percentiles(s["tick_lag"] * 1e6)}


@dataclass
class PingResult:
    """A fixed-rate exchange without a plant (:func:`ping`)."""

    rtt: np.ndarray
    step_ns: np.ndarray
    misses: int
    sent: int
    extra: dict = field(default_factory=dict)


def ping(transport: Transport, rate_hz: float, seconds: float, vec: np.ndarray) -> PingResult:
    """Send the observation ``vec`` at ``rate_hz`` for ``seconds`` (sequence numbers
    rising) and time every answer; a miss is an answer not back within its period."""
    h = 1.0 / rate_hz
    n = max(1, round(seconds * rate_hz))
    rtt = np.full(n, np.nan)
    step_ns = np.full(n, -1, np.int64)
    sent = np.full(n, np.nan)
    late = np.zeros(n, bool)
    t0 = time.perf_counter() + 0.02
    for k in range(n + 1):  # bounded: n periods and one to collect the last answer
        tick = t0 + k * h
        for _ in range(MAX_READS_PER_STEP):
            wait = tick - time.perf_counter()
            data = transport.recv(wait if wait > 0 else 0.0)
            if data is None:
                if wait <= 0:
                    break
                continue
            at = time.perf_counter()
            try:
                p = unpack_torque(data)
            except WireError:
                continue
            if 0 <= p.seq < n and np.isnan(rtt[p.seq]):
                rtt[p.seq], step_ns[p.seq] = at - sent[p.seq], p.step_ns
                late[p.seq] = at > t0 + (p.seq + 1) * h
        if k < n:
            sent[k] = time.perf_counter()
            transport.send(pack_sensor(sensor_from_vector(k, k * h, vec, RESET if k == 0 else 0)))
    return PingResult(rtt, step_ns, int(np.sum(np.isnan(rtt) | late)), n)


def with_delay(cfg: ExoConfig, delay_steps: int) -> ExoConfig:
    """``cfg`` in its world (the ideal one, ``World()``, when it has none) with the loop
    delay set to ``delay_steps``: 0 for a HIL run (the wire is the delay), 1 for the
    simulated run it is compared with."""
    tree = cfg.model_dump(mode="json")
    tree["world"] = tree["world"] or World().model_dump(mode="json")
    tree["world"]["actuation"]["delay_steps"] = int(delay_steps)
    return validate(tree)


def check_rates(cfg: ExoConfig) -> None:
    """The export's K_I is per control step of ``evaluation.control_step``: the HIL case
    must run at that step."""
    if cfg.simulate.control_step != cfg.evaluation.control_step:
        raise ExoError(f"simulate.control_step: {cfg.simulate.control_step:g} s, but the exported "
                       f"controller runs at evaluation.control_step = "
                       f"{cfg.evaluation.control_step:g} s; set both alike",
                       argument="control-step")


@dataclass
class ServedRun:
    """A HIL run: the closed loop (its series with the wire's added), the human alone,
    and the wire's figures (:func:`wire_figures` plus both sides' counters)."""

    run: RunResult
    alone: RunResult
    wire: dict


def run_served(cfg: ExoConfig, exe: Path, faults: Faults | None = None,
               options: ServerOptions | None = None, kernels: Kernels | None = None) -> ServedRun:
    """The ``simulate:`` case of ``cfg`` in real time against the compiled server ``exe``
    (started here on a free loopback port, stopped at the end).

    In the run's series ``T_R`` is the served torque for step k (the answer to packet k,
    the controller's command, held where none came: what ``exo simulate`` records as
    T_R), ``T_wire_applied`` what the plant applied, and :func:`wire_series`'s series; the
    ``step_time`` is the server's controller step alone."""
    faults = faults or Faults()
    options = options or ServerOptions()
    hcfg = with_delay(cfg, 0)
    case = configured_case(hcfg, hcfg.simulate)
    kernels = kernels or kernels_for(hcfg)
    alone = simulate(case, None, kernels)
    server = ServerProcess(Path(exe), options)
    server.start()
    tr = UdpTransport(server.port)
    try:
        ctl = WireController(tr, case.control_step, faults, server=server,
                             watchdog_periods=options.watchdog_periods or DEFAULT_WATCHDOG_PERIODS,
                             ramp_periods=options.ramp_periods or DEFAULT_RAMP_PERIODS)
        run = simulate(case, ctl, kernels, engine="python")
        ctl.finish()
    finally:
        tr.close()
        counters = server.stop()
    k = run.n_steps
    s = run.series
    wire = wire_series(ctl.rec, s["T_R"], k, case.control_step)
    cmd = np.empty_like(wire["T_served"])
    last = np.zeros(3)
    for i in range(k):
        row = wire["T_served"][i]
        last = row if np.all(np.isfinite(row)) else last
        cmd[i] = last
    s.update(wire)
    s["T_R"] = cmd
    s["step_time"] = np.where(wire["served_step_ns"] >= 0, wire["served_step_ns"] * 1e-9, np.nan)
    fig = wire_figures(wire)
    fig.update(server=counters, plant=ctl.counts, faults=faults.specs(), starts=server.starts,
               server_counters_seen=ctl.server_counters, rate_hz=1.0 / case.control_step,
               cpu=cpu_model())
    run.controller = "hybrid (served)"
    return ServedRun(run, alone, fig)


def simulated_reference(cfg: ExoConfig, policy: NumpyPolicy, input_set: str,
                        kernels: Kernels | None = None) -> RunResult:
    """``exo simulate``'s run of the hybrid on ``cfg``'s case with ``delay_steps: 1`` (the
    same world otherwise; the compiled loop when it can, as ``exo simulate``)."""
    c1 = with_delay(cfg, 1)
    kernels = kernels or kernels_for(c1)
    ctl = make_controller("hybrid", c1, kernels, policy, input_set)
    return simulate(configured_case(c1, c1.simulate), ctl, kernels)


def against(reference: dict[str, np.ndarray], served: dict[str, np.ndarray]) -> dict:
    """T_R of a HIL run against the simulated reference's: steps equal to the bit, max
    |ΔT_R|, the first step that differs and the first deadline miss or missing answer
    (after it the two runs see different states)."""
    ref, got = reference["T_R"], served["T_R"]
    n = min(len(ref), len(got))
    same = np.all(got[:n] == ref[:n], axis=1)
    misses = np.flatnonzero(served["deadline_miss"][:n] | ~served["served"][:n])
    return {"steps": n, "bit_equal_steps": int(same.sum()),
            "max_abs_diff_Nm": float(np.max(np.abs(got[:n] - ref[:n]))) if n else 0.0,
            "first_differing_step": int(np.flatnonzero(~same)[0]) if not same.all() else None,
            "first_deadline_miss": int(misses[0]) if len(misses) else None}


def serve_figures(cfg: ExoConfig, policy: NumpyPolicy, meta: dict, seconds: float = 60.0,
                  rates: tuple[float, ...] = (500.0, 1000.0), load: tuple[bool, ...] = (False, True),
                  kernels: Kernels | None = None) -> dict:
    """``exo bench --only serve``: ``policy`` exported in float64 with its server, compiled,
    and for each rate and load (``True``: a busy-loop process on one core beside it) a
    fixed-rate exchange of ``seconds`` (:func:`ping`): the round trip's and the controller
    step's median, p99, p99.9 and max (µs) and the deadline misses (an answer not back
    within its period); then the HIL run of ``cfg``'s case against
    :func:`simulated_reference` (``delay_steps: 1``)."""
    out: dict = {"cpu": cpu_model(), "seconds": seconds, "runs": []}
    lo, hi = policy.input_scaler.lo, policy.input_scaler.hi
    mid = (lo + hi) / 2
    vec = np.zeros(18)
    vec[0:12] = mid[0:12]
    vec[15:18] = (75.0, 1.75, cfg.evaluation.control_step)
    with tempfile.TemporaryDirectory(prefix="exo-serve-bench-") as tmp:
        write_sources(Path(tmp) / "src", policy, meta, cfg, "bench", "float64")
        exe = build_server(Path(tmp) / "src", Path(tmp) / "exo_server")
        for loaded in load:
            for rate in rates:
                busy = busy_loop(seconds + 10) if loaded else None
                try:
                    opts = ServerOptions(rate_hz=rate, max_seconds=seconds + 60)
                    with ServerProcess(exe, opts) as srv:
                        tr = UdpTransport(srv.port)
                        try:
                            res = ping(tr, rate, seconds, vec)
                        finally:
                            tr.close()
                        counters = srv.stop()
                finally:
                    if busy is not None:
                        busy.kill()
                        busy.wait(timeout=5)
                steps = np.where(res.step_ns >= 0, res.step_ns / 1e3, np.nan)
                out["runs"].append({"rate_hz": rate, "load": loaded, "sent": res.sent,
                                    "deadline_misses": res.misses,
                                    "rtt_us": percentiles(res.rtt * 1e6),
                                    "controller_step_us": percentiles(steps),
                                    "server": {k: v for k, v in counters.items() if k != "stderr"}})
        served = run_served(cfg, exe, kernels=kernels)
    ref = simulated_reference(cfg, policy, meta["input_set"], kernels)
    out["hil"] = {"wire": served.wire, "against_simulate": against(ref.series, served.run.series)}
    return out
