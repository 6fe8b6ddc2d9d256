"""How many simulated vehicles one ``sitl-mock`` process keeps in real time at 20 Hz telemetry.

For each N: start ``sitl-mock --instances N`` (speedup 1) as a subprocess, connect one TCP
client per vehicle, ask for LOCAL_POSITION_NED, ATTITUDE and GLOBAL_POSITION_INT at 20 Hz
(plus SYS_STATUS and SYSTEM_TIME at 2 Hz), arm, take off and stream velocity setpoints at 20 Hz,
then measure for ``--seconds``:

* sim/wall: progress of each vehicle's time_boot_ms over wall time (1.00 = real time);
* rx rate: LOCAL_POSITION_NED received per vehicle per second (20 expected);
* server CPU: the mock process's CPU time over wall time (1.00 = one core).

A vehicle count "keeps real time" when every vehicle has sim/wall ≥ 0.98 and rx ≥ 19 Hz.
Prints a table and one JSON line. Usage: ``python bench/bench_mock.py [--counts 1,5,10,20,40]``.
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass

from pymavlink.dialects.v20 import ardupilotmega as apm

RATE_HZ = 20.0


@dataclass
class Row:
    vehicles: int
    sim_over_wall_min: float
    sim_over_wall_mean: float
    rx_hz_min: float
    rx_hz_mean: float
    server_cpu: float
    real_time: bool


def _free_base(n: int) -> int:
    for _ in range(100):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + 10 * n > 65535:
            continue
        try:
            for i in range(n):
                with socket.socket() as t:
                    t.bind(("127.0.0.1", base + 10 * i))
            return base
        except OSError:
            continue
    raise RuntimeError("no free port block")


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _Client:
    def __init__(self, port: int, sysid: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.sock.setblocking(False)
        self.sysid = sysid
        self.tx = apm.MAVLink(None, 255, 190)
        self.rx = apm.MAVLink(None)
        self.rx.robust_parsing = True
        self.n_pos = 0
        self.boot_ms: list[tuple[float, int]] = []

    def send(self, msg: object) -> None:
        self.sock.sendall(bytes(msg.pack(self.tx)))  # type: ignore[attr-defined]

    def command(self, cmd: int, *p: float) -> None:
        q = [float(x) for x in p] + [0.0] * (7 - len(p))
        self.send(apm.MAVLink_command_long_message(self.sysid, 1, cmd, 0, *q))

    def on_readable(self, now: float) -> None:
        try:
            data = self.sock.recv(65536)
        except BlockingIOError:
            return
        for m in self.rx.parse_buffer(data) or []:
            t = m.get_type()
            if t == "LOCAL_POSITION_NED":
                self.n_pos += 1
            elif t == "SYSTEM_TIME":
                self.boot_ms.append((now, m.time_boot_ms))


def measure(n: int, seconds: float) -> Row:
    base = _free_base(n)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_mock",
            "--instances",
            str(n),
            "--base-port",
            str(base),
            "--ready-delay",
            "0",
            "-q",
        ],
    )
    clients: list[_Client] = []
    sel = selectors.DefaultSelector()
    try:
        for i in range(n):
            end = time.monotonic() + 10
            while True:
                try:
                    c = _Client(base + 10 * i, 1 + i)
                    break
                except OSError:
                    if time.monotonic() > end:
                        raise
                    time.sleep(0.05)
            clients.append(c)
            sel.register(c.sock, selectors.EVENT_READ, c)
        for c in clients:
            c.send(apm.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # switch the link to MAVLink 2
            for mid in (
                apm.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                apm.MAVLINK_MSG_ID_ATTITUDE,
                apm.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            ):
                c.command(apm.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / RATE_HZ)
            for mid in (apm.MAVLINK_MSG_ID_SYS_STATUS, apm.MAVLINK_MSG_ID_SYSTEM_TIME):
                c.command(apm.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 5e5)
            c.command(apm.MAV_CMD_DO_SET_MODE, 1, 4)
            c.command(apm.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            c.command(apm.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)

        def pump(duration: float, count: bool) -> None:
            end = time.monotonic() + duration
            next_sp = time.monotonic()
            while (now := time.monotonic()) < end:
                if now >= next_sp:
                    next_sp += 1.0 / RATE_HZ
                    for c in clients:  # velocity-hold setpoints at 20 Hz, like an agent
                        c.send(
                            apm.MAVLink_set_position_target_local_ned_message(
                                0, c.sysid, 1, 1, 3527, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
                            )
                        )
                for key, _ in sel.select(timeout=max(0.0, min(next_sp, end) - time.monotonic())):
                    key.data.on_readable(time.monotonic())
            if not count:
                for c in clients:
                    c.n_pos = 0
                    c.boot_ms.clear()

        pump(3.0, count=False)  # take off and settle
        cpu0, w0 = _cpu_seconds(proc.pid), time.monotonic()
        pump(seconds, count=True)
        cpu = (_cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - w0)
        ratios, rates = [], []
        for c in clients:
            # fewer than two distinct samples in the window (a starved mock on a loaded
            # machine): that vehicle was not kept in real time, not a division by zero
            (ta, ma), (tb, mb) = (c.boot_ms[0], c.boot_ms[-1]) if c.boot_ms else ((0.0, 0),) * 2
            ratios.append((mb - ma) / 1000.0 / (tb - ta) if tb > ta else 0.0)
            rates.append(c.n_pos / seconds)
        rt = min(ratios) >= 0.98 and min(rates) >= 0.95 * RATE_HZ
        return Row(n, min(ratios), sum(ratios) / n, min(rates), sum(rates) / n, cpu, rt)
    finally:
        for c in clients:
            c.sock.close()
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--counts", default="1,5,10,20,40", help="vehicle counts to try")
    ap.add_argument("--seconds", type=float, default=10.0, help="measurement window per count")
    ap.add_argument("--json", action="store_true", help="print only the JSON document")
    a = ap.parse_args()
    rows = [measure(int(n), a.seconds) for n in a.counts.split(",")]
    best = max((r.vehicles for r in rows if r.real_time), default=0)
    doc = {"bench": "sitl_mock_real_time", "telemetry_hz": RATE_HZ,
           "max_real_time_vehicles_tried": best, "rows": [asdict(r) for r in rows]}
    if a.json:
        print(json.dumps(doc))
        return 0
    print(
        f"{'vehicles':>8} {'sim/wall min':>12} {'mean':>6} {'rx Hz min':>9} {'mean':>6} "
        f"{'server CPU':>10} {'real time':>9}"
    )
    for r in rows:
        print(
            f"{r.vehicles:>8} {r.sim_over_wall_min:>12.3f} {r.sim_over_wall_mean:>6.3f} "
            f"{r.rx_hz_min:>9.1f} {r.rx_hz_mean:>6.1f} {r.server_cpu:>10.2f} "
            f"{'yes' if r.real_time else 'NO':>9}"
        )
    print(json.dumps(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
