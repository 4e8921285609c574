"""The exported controller over the wire: the protocol's bytes, the C server (built with
-Werror, bit-equal to the exported function), the real-time plant against it
(``exo hil``'s loop, equal to ``exo simulate`` with one step of delay) and each fault.

Timings are measured and printed, never asserted (the goals are ``exo bench --only
serve``'s); a run here is one 1.5 s squat in real time."""

from __future__ import annotations

import ctypes
import struct
import time

import numpy as np
import pytest
from conftest import SMOKE

from exo.config.names import INPUT_SETS
from exo.core.errors import ExoError
from exo.export import wire
from exo.export.export_check import compile_shared
from exo.export.hil import Faults, against, run_served, simulated_reference
from exo.export.serve import ServerOptions, ServerProcess, build_server
from exo.native.cbuild import find_compiler
from exo.net.network import build_mlp, column_names, save_model
from exo.net.policy import load_policy
from exo.nmpc.kernels import kernels_for
from exo.pipeline.load import load_config
from stages import export

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler (gcc)")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A random network of the smoke config's shape (outputs within ±1 N·m, its input
    envelope wide enough that the guard never fires), exported in float64 with its server,
    and the server built."""
    import torch

    torch.manual_seed(0)
    cfg = load_config(SMOKE)
    tmp = tmp_path_factory.mktemp("serve")
    fields = INPUT_SETS[cfg.dnn.inputs]
    cols = column_names(fields)
    lo = [0.0] * 3 + [-10.0] * 3 + [-400.0] * 6
    hi = [3.2] * 3 + [10.0] * 3 + [400.0] * 6
    net = build_mlp(len(cols), list(cfg.dnn.hidden), 3)
    meta = {"hidden": list(cfg.dnn.hidden), "input_set": cfg.dnn.inputs, "inputs": cols,
            "outputs": ["T_R[ankle]", "T_R[knee]", "T_R[hip]"],
            "input_scaler": {"lo": lo, "hi": hi},
            "output_scaler": {"lo": [-1.0] * 3, "hi": [1.0] * 3}}
    save_model(tmp / "model", net, meta)
    folder, m = export.run(cfg, model=tmp / "model", precision="float64", fmt="c",
                           with_server=True, out=tmp / "export")
    t0 = time.perf_counter()
    exe = build_server(folder, tmp / "build" / "exo_server")
    print(f"server built in {time.perf_counter() - t0:.2f} s")
    return {"cfg": cfg, "model": tmp / "model", "export": folder, "exe": exe, "tmp": tmp,
            "manifest": m}


# --- the protocol ------------------------------------------------------------------------

SAMPLE = wire.SensorPacket(seq=123456789, t=0.5, theta_r=(1.0, -2.5, 0.125),
                           dtheta_r=(3.0, 4.0, 5.0), T_int=(-6.0, 7.0, 8.0),
                           T_intd=(9.5, -10.0, 11.0), mass=75.0, height=1.75,
                           control_step=0.002, flags=wire.RESET)


def _le(fmt: str, *v) -> bytes:
    return struct.pack("<" + fmt, *v)


def test_sensor_packet_bytes_against_a_hand_written_layout():
    """docs/deploy.md's byte table, written out by hand: offsets 0 magic, 4 version, 6 flags,
    8 seq, 12 t, 20 θ_R, 44 θ̇_R, 68 T_int, 92 T_intd, 116 mass, 124 height, 132 step; 140."""
    p = SAMPLE
    hand = (b"EXOS" + _le("H", 1) + _le("H", 1) + _le("I", 123456789) + _le("d", 0.5)
            + b"".join(_le("d", x) for x in (*p.theta_r, *p.dtheta_r, *p.T_int, *p.T_intd))
            + _le("d", 75.0) + _le("d", 1.75) + _le("d", 0.002))
    assert len(hand) == wire.SENSOR_SIZE == 140
    assert wire.pack_sensor(p) == hand
    off = wire.offsets(wire.SENSOR_FIELDS)
    assert (off["seq"], off["t"], off["theta_r"], off["T_intd"], off["control_step"]) == (
        8, 12, 20, 92, 132)
    assert wire.unpack_sensor(hand) == p


def test_torque_packet_bytes_against_a_hand_written_layout():
    p = wire.TorquePacket(seq=42, t=0.25, T_R=(1.5, -2.0, 3.25), status=wire.IN_ENVELOPE | wire.COLD,
                          step_ns=1234, n_malformed=1, n_version=2, n_stale=3, n_watchdog=4)
    hand = (b"EXOT" + _le("H", 1) + _le("H", 0b10001) + _le("I", 42) + _le("d", 0.25)
            + _le("ddd", 1.5, -2.0, 3.25) + _le("IIIII", 1234, 1, 2, 3, 4))
    assert len(hand) == wire.TORQUE_SIZE == 64
    assert wire.pack_torque(p) == hand
    assert wire.unpack_torque(hand) == p


def test_a_version_mismatch_is_refused_in_one_line(served):
    bad = bytearray(wire.pack_torque(wire.TorquePacket(1, 0.0, (0.0, 0.0, 0.0), 0)))
    bad[4:6] = _le("H", 2)
    with pytest.raises(ExoError) as e:
        wire.unpack_torque(bytes(bad))
    assert "\n" not in e.value.message and "version 2" in e.value.message
    with pytest.raises(ExoError, match="malformed"):
        wire.unpack_sensor(wire.pack_sensor(SAMPLE)[:-1])
    # the server: no answer to a version-2 packet, one line on stderr, counted
    with ServerProcess(served["exe"], ServerOptions(max_seconds=30)) as srv:
        tr = wire.UdpTransport(srv.port)
        tr.send(wire.pack_sensor(SAMPLE, version=2))
        assert tr.recv(0.2) is None
        tr.send(wire.pack_sensor(SAMPLE))
        ans = wire.unpack_torque(tr.recv(2.0))
        tr.close()
        out = srv.stop()
    assert ans.n_version == 1 and ans.seq == SAMPLE.seq
    assert out["version"] == 1 and len(out["stderr"]) == 1 and "version 2" in out["stderr"][0]


def test_the_server_main_compiles_with_werror_and_runs_the_protocol_test(served):
    """The fixture built it with -std=c99 -Wall -Wextra -Werror -O2; its self test writes
    the sample packet with the C side's own writers, byte for byte Python's."""
    import subprocess

    p = subprocess.run([str(served["exe"]), "--selftest"], capture_output=True, text=True,
                       timeout=10)
    assert p.returncode == 0 and "selftest ok" in p.stdout
    assert p.stdout.split()[0] == wire.pack_sensor(SAMPLE).hex()
    bad = subprocess.run([str(served["exe"]), "--rate-hz", "0"], capture_output=True, text=True,
                         timeout=10)
    assert bad.returncode == 2 and "--rate-hz" in bad.stderr


def test_served_torques_equal_the_exported_function_bit_for_bit(served):
    """The same 300 inputs through the server (over UDP, one at a time) and through the
    exported exo_hybrid_step called directly: every T_R bit-equal (both are the same C,
    float64, and the wire carries doubles)."""
    folder = served["export"]
    lib_path = served["tmp"] / "libexo_hybrid.so"
    compile_shared(folder, lib_path)
    lib = ctypes.CDLL(str(lib_path))
    state = (ctypes.c_double * 6)()
    lib.exo_hybrid_init(state)
    rng = np.random.default_rng(1)
    n = 300
    x = np.column_stack([rng.uniform(1.0, 2.0, (n, 3)), rng.uniform(-1, 1, (n, 3)),
                         rng.uniform(-50, 50, (n, 3)), rng.uniform(-50, 50, (n, 3))])
    direct = np.zeros((n, 3))
    xin, out = (ctypes.c_double * 12)(), (ctypes.c_double * 3)()
    for k in range(n):
        xin[:] = x[k].tolist()
        lib.exo_hybrid_step(state, xin, out)
        direct[k] = out[:]
    got = np.zeros((n, 3))
    flags = []
    with ServerProcess(served["exe"], ServerOptions(max_seconds=60)) as srv:
        tr = wire.UdpTransport(srv.port)
        for k in range(n):
            p = wire.SensorPacket(k, k * 0.002, *(tuple(x[k, i:i + 3]) for i in (0, 3, 6, 9)),
                                  75.0, 1.75, 0.002, wire.RESET if k == 0 else 0)
            tr.send(wire.pack_sensor(p))
            data = tr.recv(2.0)
            while data is not None and wire.unpack_torque(data).has(wire.WATCHDOG):
                data = tr.recv(2.0)  # a slow step of this loop may let the watchdog speak
            a = wire.unpack_torque(data)
            assert a.seq == k
            got[k], _ = a.T_R, flags.append(a.status)
        tr.close()
    assert np.array_equal(got.view(np.uint64), direct.view(np.uint64))
    assert flags[0] & wire.COLD and all(f & wire.IN_ENVELOPE for f in flags)


# --- the real-time plant -----------------------------------------------------------------

def _report(name, w):
    print(f"{name}: rtt µs {w['rtt_us']}, step µs {w['controller_step_us'].get('median')}, "
          f"misses {w['deadline_misses']}, delay {w['effective_delay_steps']}")


def test_hil_without_faults_equals_simulate_with_one_step_delay(served):
    """Up to the first late answer the HIL run's T_R is exo simulate's with
    ``delay_steps: 1`` to the bit (after one, the plant saw another torque: a real delay)."""
    cfg = served["cfg"]
    kernels = kernels_for(cfg)
    r = run_served(cfg, served["exe"], kernels=kernels)
    _report("quiet", r.wire)
    assert r.run.outcome == "ok" and r.wire["answers_missing"] == 0
    policy, meta = load_policy(served["model"], cfg)
    ref = simulated_reference(cfg, policy, meta["input_set"], kernels)
    a = against(ref.series, r.run.series)
    print("against simulate:", a)
    assert a["steps"] == r.run.n_steps == ref.n_steps
    if a["first_deadline_miss"] is None:
        assert a["bit_equal_steps"] == a["steps"]
    else:  # the state departs two steps after a late answer, not before
        assert a["first_differing_step"] is None or a["first_differing_step"] >= a["first_deadline_miss"] + 2


def test_each_fault_is_handled_as_documented(served):
    """One run, the faults far apart: a dropped packet (held), a burst of 50 (the server's
    watchdog ramps to zero), a malformed, a stale and a version-2 packet (rejected and
    counted), the server killed and restarted 20 steps later (the plant's watchdog, then
    the new process answers, cold)."""
    cfg = served["cfg"]
    faults = Faults.parse(["drop@100", "burst@200:50", "malformed@330", "stale@360",
                           "version@390", "kill@450:20"])
    r = run_served(cfg, served["exe"], faults, kernels=kernels_for(cfg))
    _report("faults", r.wire)
    s, w = r.run.series, r.wire
    assert r.run.outcome == "ok" and r.run.n_steps == 750  # neither side crashed
    aseq = s["effective_delay"]
    applied_seq = np.arange(len(aseq)) - aseq
    # a dropped packet: no answer, never applied, the previous torque held one step more
    assert not s["served"][100] and 100 not in applied_seq
    assert s["effective_delay"][101] >= 2
    # the burst: the server's watchdog ramps (flagged packets), the torque reaches zero,
    # and control resumes after it
    assert not s["served"][200:250].any()
    applied = s["T_wire_applied"]
    assert np.all(applied[242:250] == 0.0), applied[235:252]
    assert w["plant"]["watchdog_packets"] >= 20
    assert s["served"][252:320].all()
    # malformed, stale and version packets: rejected and counted by the first server
    first = w["server_counters_seen"][0]
    assert (first["malformed"], first["stale"], first["version"]) == (1, 1, 1)
    assert not s["served"][330] and not s["served"][390] and s["served"][360]
    # killed and restarted: the plant's own watchdog, then the new process answers cold
    assert w["plant"]["kills"] == 1 and w["starts"] == 2
    assert not s["served"][451:465].any() and w["plant"]["plant_watchdog_steps"] > 0
    resumed = np.flatnonzero(s["served"][470:]) + 470
    assert len(resumed) > 200 and s["flag_cold"][resumed[0]]
    assert np.all(np.isfinite(s["T_R"]))
