"""Publish-to-receive latency of a consensus state sample between two zenoh sessions over TCP
loopback (peer mode, multicast off), through the real AgentBus path: encode, zenoh put,
zenoh callback thread, decode + validation, latest-value table.

The receive instant is the moment the sample was stored in the receiver's latest-value table
(the receiver's injected clock is ``time.perf_counter``, and ``latest()`` returns the age, so
``stored_at = now - age``).  Also prints the codec's per-sample encode and decode cost.

    python bench/bench_consensus.py [--samples 2000] [--rate-hz 200]

Prints one JSON line, then a readable table.
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import sys
import time

from swarm_service.bus import AgentBus, BusConfig, Role, State, decode, encode, parse_endpoint


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pct(sorted_xs: list[float], p: float) -> float:
    i = min(len(sorted_xs) - 1, max(0, round(p / 100.0 * (len(sorted_xs) - 1))))
    return sorted_xs[i]


def _codec_cost_us(n: int = 20000) -> tuple[float, float]:
    st = State(Role.FOLLOWER, (2.0, 0.1), 1, 2.0, 0.1)
    t0 = time.perf_counter()
    for i in range(n):
        data = encode(st, sender="f1", seq=i, sent_at_s=1.0)
    t1 = time.perf_counter()
    for _ in range(n):
        decode(data)
    t2 = time.perf_counter()
    return (t1 - t0) / n * 1e6, (t2 - t1) / n * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--rate-hz", type=float, default=200.0)
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--json", action="store_true", help="print only the JSON document")
    args = ap.parse_args(argv)

    port = _free_port()
    members = ["lead", "f1"]
    rx_cfg = BusConfig(listen=(parse_endpoint(f"tcp/127.0.0.1:{port}"),))
    tx_cfg = BusConfig(listen=(), connect=(parse_endpoint(f"tcp/127.0.0.1:{port}"),))
    latencies: list[float] = []
    lost = 0
    period = 1.0 / args.rate_hz
    with (
        AgentBus(rx_cfg, swarm="bench", agent_id="f1", members=members,
                 clock=time.perf_counter) as rx,
        AgentBus(tx_cfg, swarm="bench", agent_id="lead", members=members) as tx,
    ):  # fmt: skip
        state = State(Role.LEADER, (2.0, 0.0), 0, 2.0, 0.0)
        # Discovery: publish until the receiver holds one sample.
        deadline = time.monotonic() + 10.0
        while rx.latest("lead") is None:
            if time.monotonic() > deadline:
                print("receiver never matched the publisher", file=sys.stderr)
                return 1
            tx.publish_state(state)
            rx.wait_for(lambda: rx.latest("lead") is not None, 0.05)
        next_t = time.perf_counter()
        for i in range(args.warmup + args.samples):
            next_t += period
            t_send = time.perf_counter()
            seq = tx.publish_state(state)
            got = rx.wait_for(
                lambda s=seq: (e := rx.latest("lead")) is not None and e[0].seq >= s, 1.0
            )
            if i >= args.warmup:
                entry = rx.latest("lead")
                now = time.perf_counter()
                if got and entry is not None and entry[0].seq == seq:
                    latencies.append((now - entry[1]) - t_send)
                else:
                    lost += 1
            sleep = next_t - time.perf_counter()
            if sleep > 0:
                time.sleep(sleep)
        dropped = rx.counters().dropped_total
    enc_us, dec_us = _codec_cost_us()
    xs = sorted(latencies)
    result = {
        "bench": "consensus_state_latency",
        "transport": "tcp/127.0.0.1 peer-to-peer, two sessions, one process",
        "samples": len(xs),
        "lost": lost,
        "dropped_by_receiver": dropped,
        "rate_hz": args.rate_hz,
        "p50_us": round(_pct(xs, 50) * 1e6, 1),
        "p90_us": round(_pct(xs, 90) * 1e6, 1),
        "p99_us": round(_pct(xs, 99) * 1e6, 1),
        "max_us": round(xs[-1] * 1e6, 1),
        "mean_us": round(statistics.fmean(xs) * 1e6, 1),
        "encode_us": round(enc_us, 2),
        "decode_us": round(dec_us, 2),
        "payload_bytes": len(encode(state, sender="lead", seq=0, sent_at_s=0.0)),
    }
    print(json.dumps(result))
    if args.json:
        return 0
    print()
    print(f"{'metric':<24}{'value':>12}")
    for k in ("samples", "lost", "dropped_by_receiver", "p50_us", "p90_us", "p99_us", "max_us",
              "mean_us", "encode_us", "decode_us", "payload_bytes"):  # fmt: skip
        print(f"{k:<24}{result[k]:>12}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
