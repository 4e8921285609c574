"""The wire protocol between a plant and the served controller (docs/deploy.md, "The wire").

Two fixed-size, little-endian packets, each starting with a magic and the protocol version:

* the **sensor packet** (plant → controller, :data:`SENSOR_SIZE` bytes): sequence number,
  time stamp, θ_R, θ̇_R, T_int, the target T_intd and the person's mass, height and the
  control step (the inputs every exported input set draws from);
* the **torque packet** (controller → plant, :data:`TORQUE_SIZE` bytes): the sequence number
  it answers, the echoed time stamp, T_R, status flags and the server's counters.

The byte layout is :data:`SENSOR_FIELDS` / :data:`TORQUE_FIELDS`, written once: the
``struct`` formats here and the C server's offsets (:mod:`exo.export.server_c`) are derived from
them.  A packet of another size or magic is malformed; of another version, refused with one
line naming both versions.  The transport is behind :class:`Transport` (UDP on loopback:
:class:`UdpTransport`), so shared memory or a fieldbus adapter is another class.
"""

from __future__ import annotations

import select
import socket
import struct
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from exo.core.errors import ExoError

VERSION = 1
"""The protocol's version; bumped whenever a packet's layout or a flag's meaning changes."""

SENSOR_MAGIC = b"EXOS"
TORQUE_MAGIC = b"EXOT"
LOOPBACK = "127.0.0.1"

SENSOR_FIELDS: tuple[tuple[str, str, int, str], ...] = (
    ("magic", "4s", 1, "b\"EXOS\""),
    ("version", "H", 1, "protocol version (1)"),
    ("flags", "H", 1, "bit 0 RESET (a run starts: the controller re-initialised), "
                      "bit 1 STOP (the server exits)"),
    ("seq", "I", 1, "sequence number, +1 per control step"),
    ("t", "d", 1, "the sample's time stamp, s"),
    ("theta_r", "d", 3, "robot joint angles θ_R, rad (ankle, knee, hip)"),
    ("dtheta_r", "d", 3, "robot joint velocities θ̇_R, rad/s"),
    ("T_int", "d", 3, "measured interaction torque T_int, N·m"),
    ("T_intd", "d", 3, "desired interaction torque T_intd, N·m (the sender's human model)"),
    ("mass", "d", 1, "the person's body mass, kg"),
    ("height", "d", 1, "the person's height, m"),
    ("control_step", "d", 1, "the control step, s"),
)
"""The sensor packet: ``(name, struct code, count, meaning)`` in wire order."""

TORQUE_FIELDS: tuple[tuple[str, str, int, str], ...] = (
    ("magic", "4s", 1, "b\"EXOT\""),
    ("version", "H", 1, "protocol version (1)"),
    ("status", "H", 1, "flags: see STATUS"),
    ("seq", "I", 1, "the sensor packet's sequence number this answers"),
    ("t", "d", 1, "that packet's time stamp, echoed, s"),
    ("T_R", "d", 3, "robot joint torque T_R, N·m"),
    ("step_ns", "I", 1, "the controller step alone, ns (the server's clock)"),
    ("n_malformed", "I", 1, "packets rejected since start: wrong size or magic"),
    ("n_version", "I", 1, "packets rejected since start: another protocol version"),
    ("n_stale", "I", 1, "packets rejected since start: sequence number not newer"),
    ("n_watchdog", "I", 1, "periods the watchdog has been ramping or holding zero"),
)
"""The torque packet: ``(name, struct code, count, meaning)`` in wire order."""

# sensor flags
RESET = 1 << 0
STOP = 1 << 1
# torque status flags
IN_ENVELOPE = 1 << 0
"""Every network input within the training envelope widened by the guard's margin."""
FALLBACK = 1 << 1
"""The guard fired: the previous output held (the server's fallback), the integral held."""
SATURATED = 1 << 2
"""Some joint's |T_R| at the PI law's saturation."""
WATCHDOG = 1 << 3
"""No sensor packet for more than the watchdog's periods: T_R ramping to zero (or zero)."""
COLD = 1 << 4
"""The first answer since the server started or a RESET: the controller's state is fresh."""
STATUS = {"in_envelope": IN_ENVELOPE, "fallback": FALLBACK, "saturated": SATURATED,
          "watchdog": WATCHDOG, "cold": COLD}


def _format(fields) -> str:
    return "<" + "".join(f"{n}{c}" if n > 1 else c for _, c, n, _ in fields)


SENSOR_FORMAT = _format(SENSOR_FIELDS)
TORQUE_FORMAT = _format(TORQUE_FIELDS)
SENSOR_SIZE = struct.calcsize(SENSOR_FORMAT)
TORQUE_SIZE = struct.calcsize(TORQUE_FORMAT)
_SENSOR = struct.Struct(SENSOR_FORMAT)
_TORQUE = struct.Struct(TORQUE_FORMAT)


def offsets(fields) -> dict[str, int]:
    """Each field's byte offset in its packet (the byte table of docs/deploy.md)."""
    out, at = {}, 0
    for name, code, n, _ in fields:
        out[name] = at
        at += struct.calcsize("<" + code) * n
    return out


class WireError(ExoError):
    """A packet that is not one of this protocol's (size, magic, version): one line."""


@dataclass(frozen=True)
class SensorPacket:
    """What the plant sends each control step (SI units, joints ankle/knee/hip)."""

    seq: int
    t: float
    theta_r: tuple[float, float, float]
    dtheta_r: tuple[float, float, float]
    T_int: tuple[float, float, float]
    T_intd: tuple[float, float, float]
    mass: float
    height: float
    control_step: float
    flags: int = 0


@dataclass(frozen=True)
class TorquePacket:
    """What the controller answers."""

    seq: int
    t: float
    T_R: tuple[float, float, float]
    status: int
    step_ns: int = 0
    n_malformed: int = 0
    n_version: int = 0
    n_stale: int = 0
    n_watchdog: int = 0
    version: int = VERSION

    def has(self, flag: int) -> bool:
        return bool(self.status & flag)


def pack_sensor(p: SensorPacket, version: int = VERSION) -> bytes:
    return _SENSOR.pack(SENSOR_MAGIC, version, p.flags, p.seq & 0xFFFFFFFF, p.t, *p.theta_r,
                        *p.dtheta_r, *p.T_int, *p.T_intd, p.mass, p.height, p.control_step)


def sensor_from_vector(seq: int, t: float, vec: np.ndarray, flags: int = 0) -> SensorPacket:
    """The packet of an observation vector (:data:`exo.native.layout.OBS`: θ_R, θ̇_R, T_int,
    T_intd, T_R_prev, mass, height, control step); T_R_prev stays at home (the server
    uses its own last output, as the simulated controller does)."""
    v = [float(x) for x in vec]
    return SensorPacket(seq, float(t), tuple(v[0:3]), tuple(v[3:6]), tuple(v[6:9]),
                        tuple(v[9:12]), v[15], v[16], v[17], flags)


def _check(data: bytes, magic: bytes, size: int, what: str) -> None:
    if len(data) != size or data[:4] != magic:
        raise WireError(f"{what} packet: malformed ({len(data)} bytes, magic {data[:4]!r}; "
                        f"expected {size} bytes starting {magic!r})")
    version = struct.unpack_from("<H", data, 4)[0]
    if version != VERSION:
        raise WireError(f"{what} packet: protocol version {version}, this side speaks "
                        f"{VERSION}; refused (rebuild both sides from one exo)")


def unpack_sensor(data: bytes) -> SensorPacket:
    _check(data, SENSOR_MAGIC, SENSOR_SIZE, "sensor")
    v = _SENSOR.unpack(data)
    return SensorPacket(v[3], v[4], v[5:8], v[8:11], v[11:14], v[14:17], v[17], v[18], v[19],
                        v[2])


def pack_torque(p: TorquePacket) -> bytes:
    return _TORQUE.pack(TORQUE_MAGIC, p.version, p.status, p.seq & 0xFFFFFFFF, p.t, *p.T_R,
                        p.step_ns, p.n_malformed, p.n_version, p.n_stale, p.n_watchdog)


def unpack_torque(data: bytes) -> TorquePacket:
    _check(data, TORQUE_MAGIC, TORQUE_SIZE, "torque")
    v = _TORQUE.unpack(data)
    return TorquePacket(v[3], v[4], v[5:8], v[2], *v[8:13], version=v[1])


class Transport(Protocol):
    """A datagram link to the other side: whole packets, no ordering or delivery promise."""

    def send(self, data: bytes) -> None: ...

    def recv(self, timeout: float) -> bytes | None:
        """The next packet, or None after ``timeout`` seconds (0: do not wait)."""
        ...

    def close(self) -> None: ...


class UdpTransport:
    """UDP on loopback: the plant's side (an ephemeral local port, the server's port).
    A send to a port nobody listens on (the server restarting) is not an error here."""

    def __init__(self, port: int, host: str = LOOPBACK):
        if host != LOOPBACK:
            raise ExoError(f"host: only the loopback address {LOOPBACK} is used (got {host!r})")
        self.peer = (host, int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.setblocking(False)
        self.send_errors = 0

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.peer)
        except OSError:  # ECONNREFUSED from an earlier ICMP: the server is not up
            self.send_errors += 1

    def recv(self, timeout: float) -> bytes | None:
        if timeout > 0:
            ready, _, _ = select.select([self.sock], [], [], timeout)
            if not ready:
                return None
        try:
            return self.sock.recv(2048)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # ECONNREFUSED surfaced on the socket: nothing to read
            return None

    def close(self) -> None:
        self.sock.close()
