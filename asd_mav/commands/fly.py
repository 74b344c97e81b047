"""``asd-mav [options]``: the companion against an autopilot, e.g. ``asd-mav --udp 14550``.

Listens on UDP 0.0.0.0:PORT (the ground-station convention) or opens any pymavlink address with
``--connect``, performs the handshake, flies the scenario, lands and disarms; SIGINT/SIGTERM land early.
SIGHUP lands too. Console output never stops the flight (a closed stderr is ignored). The log is never
overwritten (``--force`` replaces an existing file); a log write error is reported once, the flight goes on.
Exit status: 0 flown (or stopped cleanly), 1 a fault, no autopilot or a hard landing, 2 bad options,
3 flown and landed but the log is incomplete (a write error).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from asd_mav.companion.app import CompanionResult
from asd_mav.companion.setup import (
    CompanionPlan,
    Console,
    StopOnSignal,
    check_new_log,
    make_plan,
    open_flight,
    set_realtime_priority,
    unique_log_path,
)
from asd_mav.control import KINDS
from asd_mav.errors import AsdMavError
from asd_mav.link.transport import PymavlinkTransport, UdpTransport, open_transport, parse_host_port
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.signing import SigningGuard, load_signing_key

#: exit status when the flight ended as planned but its log is incomplete (a write error)
EXIT_LOG_INCOMPLETE = 3


def add_companion_options(p: argparse.ArgumentParser) -> None:
    """Options shared with ``asd-mav sim``."""
    p.add_argument("--config", metavar="FILE", help="companion TOML (default configs/companion.toml)")
    p.add_argument("--controller", choices=KINDS, help="attitude controller (config: pi)")
    p.add_argument(
        "--output",
        choices=("auto", "actuator", "rates"),
        help="setpoint kind (config: auto = actuator where the autopilot takes it, else rates)",
    )
    p.add_argument("--scenario", metavar="FILE|NAME", help="scenario TOML or a name in configs/scenarios")
    p.add_argument("--duration-s", type=float, help="scenario duration, simulated s (overrides the scenario)")
    p.add_argument("--rate-hz", type=float, help="loop rate, Hz (config: 500)")
    p.add_argument(
        "--rt-priority", type=int, metavar="N", help="run the loop under SCHED_FIFO priority N (Linux, root)"
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key (32 raw bytes or 64 hex characters): sign everything sent, drop unsigned "
        "or wrongly signed input (counted; asd_mav/signing.py); asd-mav sim: the SITL signs with it too",
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    where = p.add_mutually_exclusive_group()
    where.add_argument("--udp", type=str, metavar="[HOST:]PORT", help="listen on UDP (default 0.0.0.0:14550)")
    where.add_argument(
        "--connect", metavar="URL", help="pymavlink address: udpin:, udpout:, tcp:, /dev/tty..."
    )
    p.add_argument(
        "--target-system", type=int, help="fly only this autopilot system id (default: first heard)"
    )
    p.add_argument("--log", metavar="PATH", help="MCAP log path (default logs/<timestamp>-companion.mcap)")
    p.add_argument("--force", action="store_true", help="replace the --log file if it exists")
    p.add_argument("--quiet", action="store_true", help="print only the outcome")
    add_companion_options(p)


def plan_from_args(args: argparse.Namespace) -> CompanionPlan:
    """The companion plan from the options of :func:`add_companion_options`."""
    return make_plan(
        config_path=args.config,
        controller=args.controller,
        output=args.output,
        scenario=args.scenario,
        duration_s=args.duration_s,
        loop_rate_hz=args.rate_hz,
    )


def exit_status(result: CompanionResult, log: SessionLog) -> int:
    """The process's exit status (module docstring)."""
    code = result.exit_code
    return EXIT_LOG_INCOMPLETE if code == 0 and log.error is not None else code


def run(args: argparse.Namespace) -> int:
    if args.target_system is not None and not 1 <= args.target_system <= 255:
        raise AsdMavError(f"--target-system: must be a MAVLink system id 1..255, got {args.target_system}")
    plan = plan_from_args(args)
    plan.build_controller()  # a design that cannot be built is an error before the link opens
    log_path = Path(args.log) if args.log else unique_log_path(Path("logs"), "companion")
    check_new_log(log_path, "--log", args.force)
    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)
    guard = SigningGuard(load_signing_key(args.signing_key), link_id=1) if args.signing_key else None
    transport: UdpTransport | PymavlinkTransport
    if args.connect:
        transport = open_transport(args.connect)
    else:
        transport = UdpTransport(listen=parse_host_port(args.udp or "14550", "0.0.0.0"))
    console = Console("asd-mav")

    def notify(kind: str, text: str) -> None:
        if not args.quiet or kind in ("error", "warning"):
            console.say(f"{kind}: {text}")

    flight = open_flight(
        plan,
        transport,
        log_path,
        guard=guard,
        notify=notify,
        target_system=args.target_system,
        exclusive=not args.force,
    )
    log, comp = flight.log, flight.companion
    with log:
        console.say(f"waiting for an autopilot on {transport.description}")
        try:
            with StopOnSignal() as stop:  # SIGINT/SIGTERM/SIGHUP: land and disarm
                stop.attach(comp)
                result = comp.run()
        finally:
            transport.close()
            if guard is not None:
                log.event("signing", "MAVLink 2 signing counters", **guard.counts.as_dict())
    lat = result.latency
    latency = (
        f"latency p50 {lat.p50_us:.0f} µs p99 {lat.p99_us:.0f} µs, {lat.deadline_misses} deadline misses"
        if lat.count
        else "no samples answered"
    )
    status = exit_status(result, log)
    incomplete = "; the log is incomplete (write error)" if log.error is not None else ""
    console.say(
        f"{result.outcome.value}: {result.text}; {result.steps} steps, {latency}; log {log_path}{incomplete}"
    )
    return status
