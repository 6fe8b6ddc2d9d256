"""``sitl-mock``: run N simulated ArduCopters in one process. Thin: parse, build, run, exit."""

from __future__ import annotations

import argparse
import math
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from sitl_mock.params import ParamError, param_known
from sitl_mock.server import ConfigError, MockError, Server, ServerConfig
from sitl_mock.vehicle import Home

EXIT_USAGE = 2
EXIT_RUNTIME = 1


class _ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        # one line, like every other error of this tool
        sys.stderr.write(f"sitl-mock: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def parse_home(text: str) -> Home:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"--home wants LAT,LON,ALT, got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--home wants three numbers, got {text!r}") from None
    if not (math.isfinite(lat + lon + alt) and -90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"--home out of range: {text!r}")
    return Home(lat, lon, alt)


def parse_hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"--udp-out wants HOST:PORT, got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--udp-out port is not a number: {text!r}") from None
    return host, p


def parse_param(text: str) -> tuple[int | None, str, float]:
    """``[I:]NAME=VALUE``: a parameter set at start, for instance I or for all."""
    inst: int | None = None
    spec = text
    head, sep, rest = text.partition(":")
    if sep and head.isdigit():
        inst, spec = int(head), rest
    name, eq, value = spec.partition("=")
    name = name.strip().upper()
    if not eq:
        raise argparse.ArgumentTypeError(f"--param wants [I:]NAME=VALUE, got {text!r}")
    if not param_known(name):
        raise argparse.ArgumentTypeError(f"--param: unknown parameter {name!r}")
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param {name}: not a number: {value!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"--param {name}: value must be finite")
    return inst, name, v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = _ArgumentParser(
        prog="sitl-mock",
        description="Simulated ArduCopter autopilots speaking MAVLink on TCP (one per instance).",
    )
    p.add_argument("--instances", "-n", type=int, default=1, help="number of vehicles (default 1)")
    p.add_argument(
        "--base-port", type=int, default=5760, help="TCP port of instance 0; I uses +10*I"
    )
    p.add_argument("--sysid-base", type=int, default=None, help="SYSID of instance 0 (default 1)")
    p.add_argument("--speedup", type=_positive_float, default=1.0, help="simulated/real time ratio")
    p.add_argument("--home", type=parse_home, default=Home(), help="LAT,LON,ALT of home (AMSL m)")
    p.add_argument(
        "--udp-out",
        type=parse_hostport,
        default=None,
        metavar="HOST:PORT",
        help="also exchange MAVLink with UDP HOST:PORT+10*I (e.g. 127.0.0.1:14550)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (physics, sensors, faults)")
    p.add_argument(
        "--state-dir",
        type=Path,
        default=None,
        help="persist parameters in DIR/instance<I>/params.json",
    )
    p.add_argument("--bind", default="127.0.0.1", help="listen address (default 127.0.0.1)")
    p.add_argument(
        "--ready-delay",
        type=float,
        default=None,
        metavar="S",
        help="pre-arm 'EKF ready' delay in simulated s (sets SIM_ARM_DELAY; default 5)",
    )
    p.add_argument(
        "--physics-hz", type=float, default=200.0, help="physics step rate (default 200)"
    )
    p.add_argument(
        "--param",
        type=parse_param,
        action="append",
        default=[],
        metavar="[I:]NAME=V",
        help="set a parameter at start (repeatable), e.g. SIM_LOSS_PCT=5 or 1:SIM_BIAS_Z=0.3",
    )
    p.add_argument(
        "--signing-key-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing: accept only frames signed with the key in FILE (32 raw bytes "
        "or 64 hex digits, chmod 600) and sign everything sent; counts shown on stop",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no start-up banner")
    p.add_argument(
        "--check-params",
        action="store_true",
        help="only check the --param values against --instances (exit 0, or 2 with one "
        "error line) and start nothing: how a launcher checks them before it starts anyone",
    )
    return p


def check_params(specs: Sequence[tuple[int | None, str, float]], instances: int) -> str | None:
    """Why parsed ``--param`` values cannot apply to ``instances`` vehicles, or None."""
    for inst, name, _ in specs:
        if inst is not None and inst >= instances:
            return (f"--param {inst}:{name}: instance {inst} does not exist (the mock has "
                    f"{instances} vehicles, 0-{instances - 1})")
    return None


def config_from_args(a: argparse.Namespace) -> ServerConfig:
    return ServerConfig(
        instances=a.instances,
        base_port=a.base_port,
        sysid_base=a.sysid_base,
        speedup=a.speedup,
        home=a.home,
        udp_out=a.udp_out,
        seed=a.seed,
        state_dir=a.state_dir,
        bind=a.bind,
        ready_delay_s=a.ready_delay,
        physics_hz=a.physics_hz,
        param_overrides=tuple(a.param),
        signing_key_file=a.signing_key_file,
    )


def signing_summary(stats: list[dict[str, int]]) -> list[str]:
    """One line per instance: what signing accepted and rejected (never the key)."""
    return [
        f"sitl-mock: I{i} signing: accepted {d['accepted']}, rejected unsigned {d['unsigned']}"
        f", bad signature {d['bad_signature']}, replayed {d['replayed']}"
        f", stale new stream {d['stale_new_stream']}; SETUP_SIGNING ignored "
        f"{d['setup_signing_ignored']}; signed sent {d['signed_tx']}"
        for i, d in enumerate(stats)
    ]


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.check_params:
        why = check_params(args.param, args.instances)
        if why is not None:
            sys.stderr.write(f"sitl-mock: error: {why}\n")
            return EXIT_USAGE
        return 0
    try:
        cfg = config_from_args(args)
        server = Server(cfg)
        server.open()
    except (ConfigError, ParamError, MockError, OSError) as e:
        sys.stderr.write(f"sitl-mock: error: {e}\n")
        return EXIT_USAGE if isinstance(e, ConfigError) else EXIT_RUNTIME

    stop = {"flag": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if not args.quiet:
            ports = ", ".join(
                f"I{i}: tcp:{cfg.bind}:{cfg.base_port + 10 * i} sysid {v.vehicle.sysid}"
                for i, v in enumerate(server.instances)
            )
            signing = ", MAVLink 2 signing on" if cfg.signing_key_file is not None else ""
            print(
                f"sitl-mock: {cfg.instances} vehicle(s) at speedup {cfg.speedup}{signing}: {ports}",
                flush=True,
            )
        server.run(lambda: stop["flag"])
    finally:
        server.close()
        for s, h in old.items():
            signal.signal(s, h)
    if not args.quiet:
        for line in signing_summary(server.signing_stats() or []):
            print(line, flush=True)
        print("sitl-mock: stopped", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
