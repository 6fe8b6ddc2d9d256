"""Shared generators for the fuzz tests: MAVLink frames with a correct CRC (CRC_EXTRA from
pymavlink's dialect) around random or field-aware payloads, and a TCP proxy that splices such
frames into a live MAVLink stream."""

from __future__ import annotations

import contextlib
import math
import random
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as dialect

from swarm_service.mavlink import telemetry as tm

#: Message ids the agent's MAVLink side decodes into typed telemetry.
DECODED_IDS = (
    tm.MSG_ID_HEARTBEAT,
    tm.MSG_ID_SYS_STATUS,
    tm.MSG_ID_PARAM_VALUE,
    tm.MSG_ID_ATTITUDE,
    tm.MSG_ID_LOCAL_POSITION_NED,
    tm.MSG_ID_COMMAND_ACK,
    tm.MSG_ID_AUTOPILOT_VERSION,
    tm.MSG_ID_EKF_STATUS_REPORT,
    tm.MSG_ID_STATUSTEXT,
)
#: Float fields that the decoders read (a NaN/inf in any of them must drop the message).
DECODED_FLOATS: dict[int, tuple[str, ...]] = {
    tm.MSG_ID_LOCAL_POSITION_NED: ("x", "y", "z", "vx", "vy", "vz"),
    tm.MSG_ID_ATTITUDE: ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    tm.MSG_ID_PARAM_VALUE: ("param_value",),
    tm.MSG_ID_EKF_STATUS_REPORT: ("velocity_variance", "pos_horiz_variance",
                                  "pos_vert_variance", "compass_variance",
                                  "terrain_alt_variance"),
}  # fmt: skip

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}
NASTY_FLOATS = (math.nan, -math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 0.0, -0.0)


def crc_frame(msgid: int, payload: bytes, *, sysid: int = 1, compid: int = 1, seq: int = 0,
              v1: bool = False, crc_ok: bool = True) -> bytes:
    """A MAVLink 1 or 2 frame with a correct CRC (CRC_EXTRA included) around ``payload``,
    which is cut to the message's length (and never empty)."""
    extra = dialect.mavlink_map[msgid].crc_extra if msgid in dialect.mavlink_map else 0
    size = dialect.mavlink_map[msgid].unpacker.size if msgid in dialect.mavlink_map else 255
    payload = payload[:size] or b"\x00"
    if v1:
        header = struct.pack("<BBBBBB", 0xFE, len(payload), seq & 0xFF, sysid, compid,
                             msgid & 0xFF)
    else:
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, sysid, compid,
                             msgid & 0xFFFF, msgid >> 16)
    crc = dialect.x25crc(header[1:] + payload + bytes((extra,))).crc
    if not crc_ok:
        crc ^= 0x5A5A
    return header + payload + struct.pack("<H", crc)


def random_float(rng: random.Random, nasty_p: float) -> float:
    """A float32-representable value: NaN/inf/extremes with probability ``nasty_p``, else a
    plausible number or an arbitrary bit pattern."""
    if rng.random() < nasty_p:
        return rng.choice(NASTY_FLOATS)
    if rng.random() < 0.5:
        return float(struct.unpack("<f", struct.pack("<f", rng.uniform(-100.0, 100.0)))[0])
    return float(struct.unpack("<f", rng.randbytes(4))[0])


def random_message(msgid: int, rng: random.Random, *, nasty_p: float = 0.2,
                   **fixed: Any) -> Any:
    """A pymavlink message of ``msgid`` with random, type-correct field values (NaN, inf and
    extremes in floats with probability ``nasty_p`` each); ``fixed`` overrides fields
    (e.g. ``target_system=1``)."""
    cls = dialect.mavlink_map[msgid]
    values: list[Any] = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if name in fixed:
            values.append(fixed[name])
        elif ftype == "char":
            values.append(rng.randbytes(rng.randrange(max(length, 1) + 1)))
        elif ftype in ("float", "double"):
            vals = [random_float(rng, nasty_p) for _ in range(max(length, 1))]
            values.append(vals if length else vals[0])
        else:
            lo, hi = _INT_RANGES[ftype]
            ints = [rng.choice((lo, hi, 0, rng.randint(lo, hi))) for _ in range(max(length, 1))]
            values.append(ints if length else ints[0])
    return cls(*values)


def pack(msg: Any, *, sysid: int = 1, compid: int = 1, seq: int = 0, v1: bool = False) -> bytes:
    mav = dialect.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq & 0xFF
    return bytes(msg.pack(mav, force_mavlink1=v1))


def has_nonfinite_decoded_float(msg: Any) -> bool:
    return any(not math.isfinite(float(getattr(msg, f)))
               for f in DECODED_FLOATS.get(msg.get_msgId(), ()))


class SplicingProxy:
    """TCP proxy client ⇄ upstream (e.g. agent ⇄ sitl-mock) that splices bytes from
    ``inject()`` into the upstream→client direction, between whole received chunks, while
    ``enabled`` is set.  ``inject`` is called about every ``period_s``."""

    def __init__(self, upstream_port: int, inject: Callable[[], bytes],
                 period_s: float = 0.02, listen_port: int = 0) -> None:
        self._upstream = ("127.0.0.1", upstream_port)
        self._inject = inject
        self._period_s = period_s
        self._listener = socket.create_server(("127.0.0.1", listen_port))
        self._listener.setblocking(False)
        self.port: int = self._listener.getsockname()[1]
        self.enabled = threading.Event()
        self._stop = threading.Event()
        self.injected_bytes = 0
        self.injected_chunks = 0
        self.forwarded_bytes = 0
        self.connections = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run_guarded, name="splicing-proxy",
                                        daemon=True)

    def __enter__(self) -> SplicingProxy:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._listener.close()

    def _run_guarded(self) -> None:
        try:
            self._run()
        except BaseException as e:  # surfaced by the test through .error
            self.error = e

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._listener, selectors.EVENT_READ)
        pair: tuple[socket.socket, socket.socket] | None = None
        last = time.monotonic()
        while not self._stop.is_set():
            for key, _ in sel.select(timeout=self._period_s / 2):
                sock = key.fileobj
                assert isinstance(sock, socket.socket)
                if sock is self._listener:
                    client, _ = self._listener.accept()
                    upstream = socket.create_connection(self._upstream, timeout=2.0)
                    if pair is not None:
                        self._close(sel, pair)
                    pair = (client, upstream)
                    for s in pair:
                        s.setblocking(True)
                        s.settimeout(2.0)
                        sel.register(s, selectors.EVENT_READ)
                    self.connections += 1
                    continue
                if pair is None:
                    continue
                other = pair[1] if sock is pair[0] else pair[0]
                try:
                    data = sock.recv(65536)
                except OSError:
                    data = b""
                if not data:
                    self._close(sel, pair)
                    pair = None
                    continue
                with contextlib.suppress(OSError):
                    other.sendall(data)
                    self.forwarded_bytes += len(data)
            now = time.monotonic()
            if pair is not None and self.enabled.is_set() and now - last >= self._period_s:
                last = now
                junk = self._inject()
                with contextlib.suppress(OSError):
                    pair[0].sendall(junk)
                    self.injected_bytes += len(junk)
                    self.injected_chunks += 1
        if pair is not None:
            self._close(sel, pair)
        sel.close()

    @staticmethod
    def _close(sel: selectors.BaseSelector, pair: tuple[socket.socket, socket.socket]) -> None:
        for s in pair:
            with contextlib.suppress(KeyError, ValueError):
                sel.unregister(s)
            s.close()


@pytest.fixture
def server() -> Iterator[Any]:
    """In-process sitl_mock servers on a thread (tests/mock/conftest.py's factory)."""
    from tests.mock.conftest import ServerFactory

    f = ServerFactory()
    yield f
    f.stop_all()
