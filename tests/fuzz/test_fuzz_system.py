"""System fuzz (issue #6 item 3): a real sitl-mock, a real ``swarm agent`` leader and follower
over Zenoh on loopback, and while they fly

(a) the follower's MAVLink input (through a TCP proxy in this test) gets random bytes, torn
    and concatenated frames, bad CRCs, unknown ids and CRC-valid frames with random payloads
    (MAVLink 1 and 2, CRC_EXTRA right) for every id the agent decodes, including its own
    autopilot's sysid with NaN/inf positions and with finite positions beyond 100 km or speeds
    beyond 300 m/s;
(b) both agents' Zenoh keys get garbage, wrong versions, NaN/inf, oversize vectors, replayed
    and out-of-order sequence numbers, another agent's id and unknown senders.

Asserted: both agents keep >= 90 % of their nominal tick rate during the fuzz (from their
Zenoh telemetry: ticks over the sender's clock), stay healthy and in NOMINAL failsafe, count
what they dropped, print no traceback, land and exit 0 on SIGTERM, and the follower's learned
gain store is intact.

Frames that are *valid* and from the autopilot's own sysid (a forged position or heartbeat)
and *valid* payloads from a member with a fresh sequence number are not injected: without
MAVLink signing / Zenoh authentication nothing can tell them from the real thing, and both
are covered by those features' own tests.
"""

from __future__ import annotations

import math
import random
import signal
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swarm_service.agent.gainstore import GainStore
from swarm_service.agent.runlog import read_records
from swarm_service.bus import BusConfig, SwarmWatcher, parse_endpoints
from swarm_service.bus.codec import MAGIC, Telemetry, encode

from .conftest import (  # type: ignore[import-not-found]
    DECODED_FLOATS,
    DECODED_IDS,
    SplicingProxy,
    crc_frame,
    pack,
    random_message,
)

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]

FOLLOWER_SYSID = 2
NOMINAL_HZ = 20.0  # write_config's default period_s = 0.05
FUZZ_S = 12.0
_HEADER = struct.Struct("<4sBBBBQdI")


def _system() -> Any:
    from tests.system import conftest as system  # real-process helpers of tests/system

    return system


# ------------------------------------------------------------------ MAVLink garbage


class MavlinkGarbage:
    """Blobs for the proxy to splice toward the follower; counts the NaN/inf frames that
    carry the follower's own sysid (each one must be dropped as non-finite)."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.nan_frames = 0
        self.implausible_frames = 0
        self.crc_valid_frames = 0
        self._seq = 0
        genuine = [
            pack(random_message(0, self.rng, nasty_p=0.0), sysid=FOLLOWER_SYSID),
            pack(random_message(32, self.rng, nasty_p=0.0), sysid=FOLLOWER_SYSID),
            pack(random_message(253, self.rng, nasty_p=0.0), sysid=FOLLOWER_SYSID),
        ]
        self._genuine = genuine
        self._foreign = [s for s in range(256) if s != FOLLOWER_SYSID]

    def __call__(self) -> bytes:
        rng = self.rng
        out: list[bytes] = []
        for _ in range(rng.randrange(2, 6)):
            self._seq += 1
            kind = rng.randrange(8)
            if kind == 0:  # line noise with start markers
                b = bytearray(rng.randbytes(rng.randrange(1, 200)))
                for _ in range(rng.randrange(4)):
                    b[rng.randrange(len(b))] = rng.choice((0xFD, 0xFE))
                out.append(bytes(b))
            elif kind == 1:  # torn frames, concatenated
                out.append(b"".join(f[: rng.randrange(1, len(f) - 2)]
                                    for f in rng.choices(self._genuine, k=2)))
            elif kind == 2:  # CRC-valid random payloads, decoded ids, a foreign sysid
                mid = rng.choice(DECODED_IDS)
                out.append(crc_frame(mid, rng.randbytes(rng.randrange(1, 256)),
                                     sysid=rng.choice(self._foreign),
                                     compid=rng.randrange(256), seq=self._seq,
                                     v1=rng.random() < 0.4))
                self.crc_valid_frames += 1
            elif kind == 3:  # own sysid, a decoded float forced to NaN/inf: must be dropped
                mid = rng.choice(sorted(DECODED_FLOATS))
                bad = {rng.choice(DECODED_FLOATS[mid]): rng.choice((math.nan, math.inf,
                                                                   -math.inf))}
                msg = random_message(mid, rng, nasty_p=0.2, **bad)
                out.append(pack(msg, sysid=FOLLOWER_SYSID, compid=1, seq=self._seq,
                                v1=rng.random() < 0.4))
                self.nan_frames += 1
                self.crc_valid_frames += 1
            elif kind == 4:  # own sysid, random payloads of ids that do not steer the loop
                mid = rng.choice((1, 30, 148, 193, 253, 22))
                out.append(crc_frame(mid, rng.randbytes(rng.randrange(1, 256)),
                                     sysid=FOLLOWER_SYSID, compid=1, seq=self._seq,
                                     v1=rng.random() < 0.4))
                self.crc_valid_frames += 1
            elif kind == 5:  # bad CRC on the position id, and ids the dialect does not know
                out.append(crc_frame(32, rng.randbytes(28), sysid=FOLLOWER_SYSID,
                                     crc_ok=False))
                out.append(b"\xfd\x05\x00\x00\x01\x02\x01" + rng.randbytes(3) + b"\x00" * 7)
            elif kind == 7:  # own sysid, a position or speed no vehicle has (finite junk)
                field = rng.choice(("x", "y", "z", "vx", "vy", "vz"))
                big = 10.0 ** rng.uniform(5.2 if field in "xyz" else 2.6, 38.0)
                msg = random_message(32, rng, nasty_p=0.0, **{field: rng.choice((-1, 1)) * big})
                out.append(pack(msg, sysid=FOLLOWER_SYSID, compid=1, seq=self._seq))
                self.implausible_frames += 1
                self.crc_valid_frames += 1
            else:  # any dialect id, random payload (reaches pymavlink's unpacker)
                mid = rng.choice(sorted(dialect_ids()))
                out.append(crc_frame(mid, rng.randbytes(rng.randrange(1, 256)),
                                     sysid=rng.choice(self._foreign),
                                     compid=rng.randrange(256), seq=self._seq))
                self.crc_valid_frames += 1
        return b"".join(out)


def dialect_ids() -> list[int]:
    from pymavlink.dialects.v20 import ardupilotmega as dialect

    return sorted(dialect.mavlink_map)


# ------------------------------------------------------------------ Zenoh garbage


def _raw(sender: bytes, seq: int, *, version: int = 1, kind: int = 1, body: bytes = b"",
         sent_at_s: float = 1.0) -> bytes:
    return _HEADER.pack(MAGIC, version, kind, len(sender), 0, seq, sent_at_s,
                        len(body)) + sender + body


def _state_body(q: int = 2, floats: tuple[float, ...] | None = None) -> bytes:
    vals = floats if floats is not None else (2.0, 0.0) + (1.0,) * q
    return struct.pack(f"<BBHdd{len(vals) - 2}d", 0, q, 0, *vals)


class ZenohFuzzer:
    """Publishes hostile payloads on the agents' keys from a plain zenoh peer."""

    def __init__(self, endpoints: list[str], seed: int) -> None:
        import json

        import zenoh

        zc = zenoh.Config()
        for k, v in {"mode": "peer", "scouting/multicast/enabled": False,
                     "listen/endpoints": [], "connect/endpoints": endpoints}.items():
            zc.insert_json5(k, json.dumps(v))
        self.session = zenoh.open(zc)
        self.rng = random.Random(seed)
        self.captured: list[bytes] = []
        self._cap_lock = threading.Lock()

        def capture(sample: Any) -> None:
            with self._cap_lock:
                self.captured.append(sample.payload.to_bytes())
                del self.captured[:-200]

        self._sub = self.session.declare_subscriber("swarm/t/leader/state", capture)
        self._pubs: dict[str, Any] = {}
        self.sent: dict[str, int] = {}
        """Samples sent per key."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def publisher(self, key: str) -> Any:
        import zenoh

        pub = self._pubs.get(key)
        if pub is None:
            pub = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 10.0
            while not pub.matching_status.matching:
                assert time.monotonic() < deadline, f"no subscriber matched {key}"
                time.sleep(0.01)
            self._pubs[key] = pub
        return pub

    def put(self, key: str, payload: bytes) -> None:
        self.publisher(key).put(payload)
        self.sent[key] = self.sent.get(key, 0) + 1

    def round(self, i: int) -> None:
        rng = self.rng
        lead, f1, cmd = "swarm/t/leader/state", "swarm/t/f1/state", "swarm/t/f1/cmd"
        lcmd = "swarm/t/leader/cmd"
        seq = int(time.time() * 1e6) + 10**9  # far ahead: only rules other than seq may drop
        nan = rng.choice((math.nan, math.inf, -math.inf))
        items = [
            (lead, rng.randbytes(rng.randrange(0, 120))),                       # malformed
            (lead, _raw(b"leader", seq, body=_state_body())[: rng.randrange(1, 40)]),
            (lead, _raw(b"leader", seq, version=rng.choice((0, 2, 255)),
                        body=_state_body())),                                   # bad_version
            (lead, _raw(b"leader", seq, body=_state_body(floats=(nan, 0.0, 1.0, 1.0)))),
            (lead, _raw(b"leader", seq, body=_state_body(floats=(2.0, 0.0, 1.0, nan)))),
            (lead, _raw(b"leader", seq, sent_at_s=nan, body=_state_body())),   # non_finite
            (lead, _raw(b"leader", seq, body=_state_body(q=200, floats=(2.0, 0.0, 1.0)))),
            (lead, _raw(b"leader", seq, kind=2, body=b'{"a":1}')),              # wrong_kind
            (lead, _raw(b"mallory", seq, body=_state_body())),                  # unknown
            (lead, _raw(b"f1", seq, body=_state_body())),                       # own id at f1
            (f1, _raw(b"leader", seq, body=_state_body())),                     # mismatch
            (cmd, rng.randbytes(rng.randrange(0, 80))),
            (cmd, _raw(b"operator", seq, kind=4, body=b'{"command":"land","args":[]}')),
            (cmd, _raw(b"operator", seq, kind=4, body=b'{"command":"fly-away","args":{}}')),
            (cmd, _raw(b"mallory", seq, kind=4, body=b'{"command":"land","args":{}}')),
            (cmd, _raw(b"operator", seq, kind=4, body=b'{"command":"land","args":{"x":NaN}}')),
            (lcmd, rng.randbytes(rng.randrange(0, 80))),
            (lcmd, _raw(b"mallory", seq, kind=4, body=b'{"command":"land","args":{}}')),
            (lcmd, _raw(b"operator", seq, kind=4, body=b'{"command":"fly-away","args":{}}')),
        ]
        with self._cap_lock:
            old = list(self.captured)
        if len(old) >= 2:  # replays of genuine leader samples: duplicate / out of order at f1
            items.append((lead, old[-1]))
            items.append((lead, rng.choice(old[:-1])))
        if i % 40 == 0:  # an oversize payload now and then (64 KiB + 6 kB)
            items.append((lead, b"\x00" * 70_000))
        if i % 10 == 0:  # a large, well-formed telemetry payload on a state key
            items.append((lead, encode(Telemetry({"v": [1.0] * 5000}), sender="leader",
                                       seq=seq, sent_at_s=1.0)))
        for key, payload in items:
            self.put(key, payload)

    def start(self, period_s: float) -> None:
        def run() -> None:
            try:
                i = 0
                while not self._stop.is_set():
                    self.round(i)
                    i += 1
                    self._stop.wait(period_s)
            except BaseException as e:  # surfaced by the test
                self.error = e

        self._thread = threading.Thread(target=run, name="zenoh-fuzzer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10)

    def close(self) -> None:
        self.stop()
        self._pubs.clear()
        self.session.close()


# ------------------------------------------------------------------ the test


def _telemetry(w: SwarmWatcher, aid: str) -> tuple[float, dict[str, Any]] | None:
    got = w.latest_telemetry(aid)
    if got is None:
        return None
    msg, _age = got
    return msg.sent_at_s, dict(msg.body.fields)


def _wait_telemetry(w: SwarmWatcher, aid: str, pred: Any, timeout_s: float,
                    procs: dict[str, Any], logs: Path) -> tuple[float, dict[str, Any]]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for name, p in procs.items():
            assert p.poll() is None, (logs / f"{name}.log").read_text()[-3000:]
        t = _telemetry(w, aid)
        if t is not None and pred(t[1]):
            return t
        time.sleep(0.1)
    raise AssertionError(f"{aid}: telemetry condition not met; last {_telemetry(w, aid)}; "
                         + (logs / f"{aid}.log").read_text()[-2000:])


def _wait_listening(port: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                break
        except OSError:
            assert time.monotonic() < deadline, f"port {port} never opened"
            time.sleep(0.1)
    time.sleep(0.3)  # the mock serves one client per instance: let it drop this probe


def _seed_gain_store(cfg_path: Path) -> list[float]:
    """Store a learned-looking gain for f1 (between K0 and the Riccati gain) before it starts."""
    from swarm_service import config
    from swarm_service.agent.runner import build_problem, initial_gain
    from swarm_service.control.riccati import dare

    cfg = config.load(cfg_path)
    pr = build_problem(cfg)
    K0 = initial_gain(pr)
    K_star = dare(*pr.discrete, pr.Qd, pr.Rd).K
    K = (0.5 * (K0 + K_star)).ravel().tolist()
    GainStore(Path(cfg.state_dir) / "f1", "f1").save({"K": K, "kind": "rls"})
    return K


def test_agents_under_mavlink_and_zenoh_fuzz_keep_rate_count_drops_and_keep_their_gain(
    tmp_path: Path,
) -> None:
    system = _system()
    procs = system.Procs()
    base = system.free_port_block(2)
    zp = system.free_ports(2)
    cfg_path = system.write_config(tmp_path / "swarm.toml", base, zp, n_followers=1)
    seeded_K = _seed_gain_store(cfg_path)
    garbage = MavlinkGarbage(seed=11)
    fuzzer: ZenohFuzzer | None = None
    endpoints = [f"tcp/127.0.0.1:{p}" for p in zp]
    try:
        with SplicingProxy(base + 10, garbage, period_s=0.02) as proxy:
            procs.start("mock", [*system.MOCK, "--instances", "2", "--base-port", str(base),
                                 "--ready-delay", "1", "--seed", "4", "--quiet"],
                        tmp_path / "mock.log")
            _wait_listening(base + 10)  # the proxy connects upstream when f1 connects to it
            agents = {
                "leader": procs.start("leader", [*system.SWARM, "agent", "--config",
                                                 str(cfg_path), "--id", "leader", "--log",
                                                 str(tmp_path / "leader.jsonl")],
                                      tmp_path / "leader.log"),
                "f1": procs.start("f1", [*system.SWARM, "agent", "--config", str(cfg_path),
                                         "--id", "f1", "--mavlink",
                                         f"tcp:127.0.0.1:{proxy.port}", "--log",
                                         str(tmp_path / "f1.jsonl")], tmp_path / "f1.log"),
            }
            bus_cfg = BusConfig(connect=tuple(parse_endpoints(endpoints)))
            with SwarmWatcher(bus_cfg, swarm="t", members=["leader", "f1"]) as w:
                # airborne, healthy and flying the loop for a few seconds first
                for aid in agents:
                    _wait_telemetry(w, aid, lambda f: f["healthy"] and f["ticks"] > 60, 90.0,
                                    agents, tmp_path)
                before = {aid: _telemetry(w, aid) for aid in agents}  # drop counts
                fuzzer = ZenohFuzzer(endpoints, seed=12)
                fuzzer.round(0)  # declares every publisher and waits for its subscribers
                time.sleep(0.5)
                start = {aid: _telemetry(w, aid) for aid in agents}
                proxy.enabled.set()
                fuzzer.start(period_s=0.025)
                samples: dict[str, list[tuple[float, dict[str, Any]]]] = {a: [] for a in agents}
                t_end = time.monotonic() + FUZZ_S
                while time.monotonic() < t_end:
                    for aid in agents:
                        assert agents[aid].poll() is None, (tmp_path / f"{aid}.log").read_text()
                        t = _telemetry(w, aid)
                        if t is not None and (not samples[aid] or t[0] > samples[aid][-1][0]):
                            samples[aid].append(t)
                    time.sleep(0.1)
                proxy.enabled.clear()
                fuzzer.stop()
                assert fuzzer.error is None and proxy.error is None, (fuzzer.error, proxy.error)
                time.sleep(1.5)  # let the last injected bytes and samples be counted
                end = {aid: _telemetry(w, aid) for aid in agents}
            # each agent subscribes to the states it reads (f1: the leader's) and its own
            # command key; what goes to f1's own state key reaches no one
            sent_to_f1 = sum(n for k, n in fuzzer.sent.items()
                             if k in ("swarm/t/leader/state", "swarm/t/f1/cmd"))
            sent_to_leader = fuzzer.sent.get("swarm/t/leader/cmd", 0)
            fuzzer.close()
            fuzzer = None

            report: dict[str, Any] = {}
            for aid in agents:
                s0, s1, b0 = start[aid], end[aid], before[aid]
                assert s0 is not None and s1 is not None and b0 is not None
                assert len(samples[aid]) >= FUZZ_S * 2, (aid, len(samples[aid]))
                during = [f for _, f in samples[aid]]
                last = samples[aid][-1]
                fuzz_rate = (last[1]["ticks"] - s0[1]["ticks"]) / (last[0] - s0[0])
                rates = [f["tick_rate_hz"] for f in during]
                report[aid] = dict(
                    rate_hz=round(fuzz_rate, 2), min_window_rate_hz=round(min(rates), 2),
                    bus_dropped=s1[1]["bus_dropped"] - b0[1]["bus_dropped"],
                    mavlink_dropped=s1[1]["mavlink_dropped"] - s0[1]["mavlink_dropped"],
                    skipped=s1[1]["skipped"] - s0[1]["skipped"],
                    overruns=s1[1]["overruns"] - s0[1]["overruns"], samples=len(during))
                assert fuzz_rate >= 0.9 * NOMINAL_HZ, (aid, report[aid])
                assert all(f["healthy"] for f in during), aid
                assert all(f["failsafe"] == "NOMINAL" for f in during), aid
                assert s1[1]["healthy"]
            mav0, mav1 = start["f1"][1]["mavlink_rx"], end["f1"][1]["mavlink_rx"]
            mav = {k: mav1[k] - mav0[k] for k in mav1}
            report["f1_mavlink_rx"] = {k: v for k, v in mav.items() if v}
            report["injected"] = dict(bytes=proxy.injected_bytes, chunks=proxy.injected_chunks,
                                      crc_valid_frames=garbage.crc_valid_frames,
                                      nan_frames=garbage.nan_frames,
                                      implausible_frames=garbage.implausible_frames,
                                      zenoh_to_f1=sent_to_f1,
                                      zenoh_to_leader=sent_to_leader)
            print(report)
            # every NaN/inf frame from the vehicle's own sysid was dropped, the rest counted
            assert mav["rejected_nonfinite"] >= garbage.nan_frames > 100, report
            # ... and every finite but impossible position from it (100 km, 300 m/s bounds)
            assert mav["rejected_implausible"] >= garbage.implausible_frames > 100, report
            assert report["f1"]["mavlink_dropped"] > garbage.nan_frames, report
            assert mav["bytes_discarded"] > 10_000 and mav["foreign_frames"] > 100, report
            # the genuine position stream kept coming through the noise
            assert all(f["position_age_s"] < 0.3 for _, f in samples["f1"]), report
            # every hostile Zenoh sample was dropped (BLOCK publishers: nothing is lost)
            assert report["f1"]["bus_dropped"] >= sent_to_f1, report
            assert report["leader"]["bus_dropped"] >= sent_to_leader, report

            for p in agents.values():
                p.send_signal(signal.SIGTERM)
            for aid, p in agents.items():
                assert p.wait(90) == 0, (tmp_path / f"{aid}.log").read_text()[-3000:]
    finally:
        if fuzzer is not None:
            fuzzer.close()
        procs.stop_all()

    for aid in ("leader", "f1"):
        text = (tmp_path / f"{aid}.log").read_text()
        assert "Traceback" not in text, text[-3000:]
        recs = read_records(tmp_path / f"{aid}.jsonl")
        assert {"start", "telemetry", "land", "stop"} <= {r["type"] for r in recs}, aid
        land = next(r for r in recs if r["type"] == "land")
        assert land["reason"] == "SIGTERM", land  # no garbage command landed anyone
    # the learned gain survived: the store holds the resumed gain or a newer accepted one
    recs = read_records(tmp_path / "f1.jsonl")
    resume = next(r for r in recs if r["type"] == "resume")
    np.testing.assert_allclose(resume["K"], seeded_K, rtol=1e-12)
    accepted = [r for r in recs if r["type"] == "gain" and r["accepted"]]
    store = GainStore(tmp_path / "state" / "f1", "f1")
    stored = store.load()
    assert stored is not None and store.rejected_files == []
    K = np.array(stored.payload["K"], dtype=float)
    assert np.all(np.isfinite(K))
    expected = accepted[-1]["new_K"] if accepted else seeded_K
    np.testing.assert_allclose(K.ravel(), np.ravel(expected), rtol=1e-12)
    assert stored.generation == 1 + len(accepted)
    # ... and it is the gain the loop was flying with at its last telemetry record
    last_tel = max(i for i, r in enumerate(recs) if r["type"] == "telemetry")
    in_use = [r["new_K"] for r in recs[:last_tel] if r["type"] == "gain" and r["accepted"]]
    np.testing.assert_allclose(recs[last_tel]["K"], np.ravel(in_use[-1] if in_use else seeded_K),
                               rtol=1e-12)
