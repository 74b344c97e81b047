"""``sitl-plant`` / ``python -m sitl_plant``: the plant process. Parses arguments, builds, runs, exits 0."""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from types import FrameType

from asd_mav.errors import AsdMavError, ConfigError
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.signing import SigningGuard, load_signing_key
from sitl_plant.autopilot.config import check_link_jitter
from sitl_plant.autopilot.profile import ProfileName
from sitl_plant.config import SitlConfig, config_to_dict, load_sitl_config
from sitl_plant.dynamics.config import RotorHarmonic
from sitl_plant.link.runner import Pacing, Runner, RunnerOptions
from sitl_plant.link.udp import UdpLink
from sitl_plant.session import Simulation

#: how often the parent is looked for with ``--exit-with-parent`` (s)
PARENT_POLL_S = 0.25


def watch_parent(parent_pid: int, orphaned: threading.Event, stop: Callable[[], None]) -> None:
    """A daemon thread that calls ``stop`` (and sets ``orphaned``) once this process's parent is no longer
    ``parent_pid`` (it exited; the process was re-parented), polling every ``PARENT_POLL_S``."""

    def poll() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        orphaned.set()
        stop()

    threading.Thread(target=poll, name="parent-watch", daemon=True).start()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sitl-plant",
        description="Qball-X4-class quadrotor SITL speaking MAVLink 2 over UDP like a PX4 (or ArduPilot "
        "Copter) autopilot (sysid 1, compid 1). Two links, like PX4 SITL: the ground-station link sends to "
        "REMOTE_HOST:UDP, the offboard-API link to REMOTE_HOST:API_UDP; each answers whoever last wrote "
        "to it.",
    )
    p.add_argument(
        "--udp",
        type=int,
        default=14550,
        metavar="PORT",
        help="ground-station link: remote UDP port to send to (14550: QGroundControl, MAVProxy)",
    )
    p.add_argument(
        "--api-udp",
        type=int,
        default=14540,
        metavar="PORT",
        help="offboard-API link: remote UDP port to send to (14540: a companion, MAVSDK); 0 = no API link",
    )
    p.add_argument(
        "--api-bind-port", type=int, default=0, help="local UDP port of the API link (0: any free port)"
    )
    p.add_argument(
        "--autopilot",
        choices=[n.value for n in ProfileName],
        help="look like this autopilot on the wire (config [autopilot] profile; default px4): ardupilot = "
        "HEARTBEAT autopilot 3, Copter modes (GUIDED_NOGPS 20, LAND 9), fast stream requests DENIED, pre-arm "
        "checks failing for 20 s after boot, disarm only when landed",
    )
    p.add_argument(
        "--prearm-delay-s",
        type=float,
        help="arming refused (PreArm: STATUSTEXT) for this long after boot, simulated s (profile default)",
    )
    p.add_argument(
        "--link-baud",
        type=int,
        metavar="BAUD",
        help="a serial link at this baud (8N1) carries the streams: each slowed when they need more than it "
        "carries (ardupilot default 921600, px4 default 0 = none, a UDP link)",
    )
    p.add_argument(
        "--peers",
        metavar="SYS:COMP,...",
        help="obey only these senders, e.g. 1:191,255:190 (default: anyone, as PX4; signing is the boundary)",
    )
    p.add_argument("--remote-host", default="127.0.0.1", help="remote host to send to (127.0.0.1)")
    p.add_argument("--bind-host", default="127.0.0.1", help="local address to bind (127.0.0.1)")
    p.add_argument("--bind-port", type=int, default=0, help="local UDP port to bind (0: any free port)")
    p.add_argument(
        "--airframe", metavar="FILE", help="SITL TOML (configs/airframes/*.toml); default Qball-X4"
    )
    p.add_argument("--seed", type=int, default=0, help="session seed for all sensor noise (0)")
    p.add_argument("--lockstep", action="store_true", help="advance simulated time only on stamped setpoints")
    p.add_argument(
        "--lockstep-timeout-ms", type=float, help="wall ms to wait for a stamped setpoint (config: 100)"
    )
    p.add_argument("--duration-s", type=float, help="exit after this much simulated time, s (default: run)")
    p.add_argument(
        "--physics-hz", type=int, help="physics step rate, Hz, >= 2000 dividing 1e6 (config: 2000)"
    )
    p.add_argument("--payload-kg", type=float, help="payload mass, kg (offset/inertia from the config)")
    p.add_argument(
        "--actuator-delay-s",
        type=float,
        help="apply an actuator setpoint answering the sample stamped t at t + this (the autopilot's own "
        "output delay, jitter-free; default 0 = on arrival)",
    )
    p.add_argument(
        "--link-jitter-s",
        type=float,
        help="a jittery link in simulated time: each actuator setpoint takes effect a further U1 + U2 "
        "later, each uniform in [0, this] s, seeded (0.0027: p99 5 ms; default 0)",
    )
    p.add_argument(
        "--harmonic-amplitude-n",
        type=float,
        help="first-harmonic lift fluctuation A, N, on every rotor (phases 0, π/2, π, 3π/2), replacing "
        "the airframe's harmonics; 0 removes them",
    )
    p.add_argument("--log", metavar="PATH", help="write an MCAP truth/MAVLink log here")
    p.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop (log closed) when the process that started this one exits, even by SIGKILL: a SITL "
        "started by a companion or a test does not outlive it",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key (32 raw bytes or 64 hex characters): sign everything sent, drop unsigned "
        "or wrongly signed input (counted; asd_mav/signing.py)",
    )
    return p


def apply_overrides(cfg: SitlConfig, args: argparse.Namespace) -> SitlConfig:
    """The config with the command-line overrides applied (each checked like the file's values)."""
    if args.physics_hz is not None:
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, physics_hz=args.physics_hz))
    if args.lockstep_timeout_ms is not None:
        cfg = dataclasses.replace(
            cfg, sim=dataclasses.replace(cfg.sim, lockstep_timeout_ms=args.lockstep_timeout_ms)
        )
    if args.actuator_delay_s is not None:
        d = args.actuator_delay_s
        if not (math.isfinite(d) and 0.0 <= d <= 0.1):
            raise ConfigError("--actuator-delay-s", f"must be in [0, 0.1] s, got {d}")
        cfg = dataclasses.replace(cfg, autopilot=dataclasses.replace(cfg.autopilot, actuator_delay_s=d))
    if args.link_jitter_s is not None:
        check_link_jitter(args.link_jitter_s, "--link-jitter-s")
        ap = dataclasses.replace(cfg.autopilot, link_jitter_s=args.link_jitter_s)
        cfg = dataclasses.replace(cfg, autopilot=ap)
    ap = cfg.autopilot
    if args.autopilot is not None:
        ap = dataclasses.replace(ap, profile=ProfileName(args.autopilot))
    if args.prearm_delay_s is not None:
        d = args.prearm_delay_s
        if not (math.isfinite(d) and d >= 0.0):
            raise ConfigError("--prearm-delay-s", f"must be finite and >= 0 s, got {d}")
        ap = dataclasses.replace(ap, prearm_delay_s=d)
    if args.link_baud is not None:
        try:
            ap = dataclasses.replace(ap, link_baud=args.link_baud)
        except ConfigError as exc:
            raise ConfigError("--link-baud", exc.problem) from None
    if args.peers is not None:
        ap = dataclasses.replace(ap, peers=parse_peers(args.peers))
    cfg = dataclasses.replace(cfg, autopilot=ap)
    if args.payload_kg is not None:
        if not math.isfinite(args.payload_kg):
            raise ConfigError("--payload-kg", "must be finite")
        cfg = dataclasses.replace(cfg, payload=dataclasses.replace(cfg.payload, mass_kg=args.payload_kg))
    if args.harmonic_amplitude_n is not None:
        a = args.harmonic_amplitude_n
        if not (math.isfinite(a) and a >= 0.0):
            raise ConfigError("--harmonic-amplitude-n", "must be finite and >= 0")
        harm = () if a == 0.0 else tuple(RotorHarmonic(i, 1, a, (i - 1) * math.pi / 2) for i in (1, 2, 3, 4))
        cfg = dataclasses.replace(cfg, harmonics=harm)
    return cfg


def parse_peers(text: str) -> tuple[tuple[int, int], ...]:
    """``1:191,255:190`` → ((1, 191), (255, 190)); a bad entry is a one-line error naming ``--peers``."""
    out: list[tuple[int, int]] = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        sysid, sep, compid = item.partition(":")
        try:
            pair = (int(sysid), int(compid))
        except ValueError:
            pair = (-1, -1)
        if not sep or not all(0 <= v <= 255 for v in pair):
            raise ConfigError("--peers", f"each entry is SYSID:COMPID with ids 0..255, got {item!r}")
        out.append(pair)
    return tuple(out)


def check_network(args: argparse.Namespace) -> None:
    """Ports in range, a host that resolves, a seed numpy accepts (one-line errors naming the option)."""
    if args.seed < 0:
        raise ConfigError("--seed", f"must be ≥ 0, got {args.seed}")
    if not 1 <= args.udp <= 65535:
        raise ConfigError("--udp", f"must be a UDP port 1..65535, got {args.udp}")
    if not 0 <= args.api_udp <= 65535:
        raise ConfigError("--api-udp", f"must be 0 (no API link) or a UDP port 1..65535, got {args.api_udp}")
    for option, port in (("--bind-port", args.bind_port), ("--api-bind-port", args.api_bind_port)):
        if not 0 <= port <= 65535:
            raise ConfigError(option, f"must be 0 (any) or a UDP port 1..65535, got {port}")
    for option, host in (("--remote-host", args.remote_host), ("--bind-host", args.bind_host)):
        try:
            socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
        except (socket.gaierror, UnicodeError):
            raise ConfigError(option, f"not an IPv4 address or a known host name: {host!r}") from None


def check_can_lift(cfg: SitlConfig) -> None:
    """The rotors must lift airframe + payload (a payload beyond that is a typo, e.g. 50 kg)."""
    af = cfg.airframe
    lift_n = 4 * af.thrust_coeff_n_s2 * af.rotor_speed_max_rad_s**2
    weight_n = (af.mass_kg + cfg.payload.mass_kg) * af.gravity_m_s2
    if weight_n >= lift_n:
        raise ConfigError(
            "--payload-kg",
            f"{cfg.payload.mass_kg:g} kg on a {af.mass_kg:g} kg airframe weighs {weight_n:.1f} N; its rotors "
            f"lift at most {lift_n:.1f} N",
        )


def run(args: argparse.Namespace) -> int:
    check_network(args)
    cfg = load_sitl_config(args.airframe) if args.airframe else SitlConfig()
    cfg = apply_overrides(cfg, args)
    check_can_lift(cfg)
    if args.duration_s is not None and not (math.isfinite(args.duration_s) and args.duration_s > 0):
        raise ConfigError("--duration-s", "must be > 0")
    sim = Simulation(cfg, args.seed)
    pacing = Pacing.LOCKSTEP if args.lockstep else Pacing.REALTIME
    opts = RunnerOptions(
        pacing=pacing,
        lockstep_timeout_s=cfg.sim.lockstep_timeout_ms / 1000.0,
        duration_s=args.duration_s,
        truth_log_hz=cfg.sim.truth_log_hz,
    )
    guard = SigningGuard(load_signing_key(args.signing_key)) if args.signing_key else None
    link = open_link(args.remote_host, args.udp, args.bind_host, args.bind_port, cfg)
    api_link = None
    if args.api_udp:
        try:
            api_link = open_link(args.remote_host, args.api_udp, args.bind_host, args.api_bind_port, cfg)
        except AsdMavError:
            link.close()
            raise
    if guard is not None:
        for lk in (link, api_link):
            if lk is not None:
                guard.install(lk.mav)
    log = None
    if args.log:
        log = SessionLog(
            args.log,
            metadata={
                "component": "sitl_plant",
                "config": config_to_dict(cfg),
                "seed": args.seed,
                "argv": sys.argv,
                "pacing": pacing.value,
                "signing_key_fingerprint": guard.fingerprint if guard is not None else None,
            },
        )
    runner = Runner(sim, link, opts, log, api_link=api_link)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        runner.stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    orphaned = threading.Event()
    if args.exit_with_parent:
        watch_parent(STARTED_BY, orphaned, runner.stop)
    host, port = link.local_address
    api = (
        f"; offboard API link to {args.remote_host}:{args.api_udp} from {api_link.local_address[1]}"
        if api_link is not None
        else ""
    )
    print(
        f"sitl-plant: {cfg.autopilot.profile.value}, {pacing.value}, physics {cfg.sim.physics_hz} Hz, "
        f"ground-station link to {args.remote_host}:{args.udp} "
        f"from {host}:{port}{api}, seed {args.seed}",
        file=sys.stderr,
        flush=True,
    )
    ended = ("fault", "ended by an error", 1)
    # setup's objects (configs, the model, pymavlink's tables, the log's writer) move to the permanent
    # generation: the collector's passes during the run scan only what the run allocates
    gc.collect()
    gc.freeze()
    try:
        stats = runner.run()
        reached = args.duration_s is not None and sim.plant.t_us + 1 >= round(args.duration_s * 1e6)
        why = "its parent process exited" if orphaned.is_set() else "stopped by a signal"
        ended = ("completed", "ran its --duration-s", 0) if reached else ("stopped", why, 0)
    finally:
        link.close()
        if api_link is not None:
            api_link.close()
        if log is not None:
            if guard is not None:
                log.event("signing", "MAVLink 2 signing counters", **guard.counts.as_dict())
            mode = sim.autopilot.mode.name.lower()
            t_s = sim.plant.t_us / 1e6
            log.record_outcome(ended[0], ended[1], exit_code=ended[2], phase=mode, sim_time_s=t_s)
            log.close()
    print(
        f"sitl-plant: stopped at t = {sim.plant.t_us / 1e6:.3f} s simulated; "
        f"lockstep timeouts {stats.lockstep_timeouts}; rejected {sum(sim.autopilot.rejects.values())}"
        + (f"; signing {guard.counts.as_dict()}" if guard is not None else ""),
        file=sys.stderr,
        flush=True,
    )
    return 0


def open_link(remote_host: str, remote_port: int, bind_host: str, bind_port: int, cfg: SitlConfig) -> UdpLink:
    """One link's socket; a port in use is a one-line error."""
    try:
        return UdpLink(
            remote=(remote_host, remote_port),
            bind=(bind_host, bind_port),
            system_id=cfg.autopilot.system_id,
            component_id=cfg.autopilot.component_id,
        )
    except OSError as exc:
        raise AsdMavError(f"cannot bind {bind_host}:{bind_port}: {exc.strerror}") from None


#: the process that started this one, as it was when this module was loaded (``--exit-with-parent``)
STARTED_BY = os.getppid()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except AsdMavError as exc:
        print(f"sitl-plant: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
