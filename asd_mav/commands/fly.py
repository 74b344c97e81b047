"""``asd-mav [options]``: the companion against an autopilot, e.g. ``asd-mav --udp 14550``.

Listens on UDP 0.0.0.0:PORT (the ground-station convention) or opens any pymavlink address with
``--connect``, performs the handshake, flies the scenario, lands and disarms; SIGINT/SIGTERM land early.
Exit status: 0 flown (or stopped cleanly), 1 a link fault or no autopilot, 2 bad options.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from asd_mav.companion.app import Companion
from asd_mav.companion.setup import CompanionPlan, StopOnSignal, make_plan, set_realtime_priority
from asd_mav.control import KINDS
from asd_mav.link.transport import UdpTransport, open_transport, parse_host_port
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.signing import SigningGuard, load_signing_key


def add_companion_options(p: argparse.ArgumentParser) -> None:
    """Options shared with ``asd-mav sim``."""
    p.add_argument("--config", metavar="FILE", help="companion TOML (default configs/companion.toml)")
    p.add_argument("--controller", choices=KINDS, help="attitude controller (config: pi)")
    p.add_argument("--output", choices=("actuator", "rates"), help="setpoint kind (config: actuator)")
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


def run(args: argparse.Namespace) -> int:
    plan = plan_from_args(args)
    controller = plan.build_controller()
    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)
    guard = SigningGuard(load_signing_key(args.signing_key), link_id=1) if args.signing_key else None
    if args.connect:
        transport = open_transport(args.connect)
    else:
        transport = UdpTransport(listen=parse_host_port(args.udp or "14550", "0.0.0.0"))
    log_path = (
        Path(args.log)
        if args.log
        else Path("logs") / time.strftime("%Y%m%d-%H%M%S-companion.mcap", time.gmtime())
    )

    def notify(kind: str, text: str) -> None:
        if not args.quiet or kind in ("error", "warning"):
            print(f"asd-mav: {kind}: {text}", file=sys.stderr, flush=True)

    if guard is not None:
        transport.enable_signing(guard)  # type: ignore[attr-defined]
    meta = {
        **plan.metadata(),
        "transport": transport.description,
        "signing_key_fingerprint": guard.fingerprint if guard is not None else None,
    }
    with SessionLog(log_path, metadata=meta) as log:
        comp = Companion(
            transport,
            plan.config,
            controller,
            plan.output,
            plan.scenario,
            log=log,
            notify=notify,
            target_system=args.target_system,
        )

        print(f"asd-mav: waiting for an autopilot on {transport.description}", file=sys.stderr, flush=True)
        try:
            with StopOnSignal() as stop:  # SIGINT/SIGTERM: land and disarm
                stop.attach(comp)
                result = comp.run()
        finally:
            transport.close()
            if guard is not None:
                log.event("signing", "MAVLink 2 signing counters", **guard.counts.as_dict())
    lat = result.latency
    print(
        f"asd-mav: {result.outcome.value}: {result.text}; {result.steps} steps, "
        f"latency p50 {lat.p50_us:.0f} µs p99 {lat.p99_us:.0f} µs, {lat.deadline_misses} deadline misses; "
        f"log {log_path}",
        file=sys.stderr,
    )
    return result.exit_code
