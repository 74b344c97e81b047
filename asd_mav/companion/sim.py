"""``asd-mav sim``: the bundled SITL as a lockstep subprocess on a free port, flown by the companion.

The companion binds 127.0.0.1 on a free UDP port first, then starts ``python -m sitl_plant --udp PORT
--lockstep ...`` (the SITL sends there and answers whoever replies), flies the scenario over UDP, stops the
SITL with SIGTERM and waits for it. Both logs go to ``OUT/<timestamp>-companion.mcap`` and
``OUT/<timestamp>-sitl.mcap``.

With ``SimOptions.signing_key`` (a key file, as for ``asd-mav --signing-key``) both sides sign with that key:
the SITL gets ``--signing-key FILE`` and the companion's transport a ``SigningGuard`` (link id 1, as
``asd-mav``). Logs and metadata carry the key's fingerprint and the file's path, never the key.

Before anything starts, the SITL airframe with its payload must be able to hover under the companion's
altitude hold (refused with the numbers otherwise). The SITL runs in its own session, so a Ctrl-C on the
terminal reaches only the companion, which lands before it stops the SITL. In lockstep, wall time is not a
fault: the wall limit (``max_wall_s``, default derived from the scenario's duration) lands the vehicle, a SITL
that exits or stalls (no simulated-time progress for ``stall_wall_s``) ends the flight with its own words.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from asd_mav.companion.app import Companion, CompanionResult
from asd_mav.companion.config import G_M_S2
from asd_mav.companion.setup import CompanionPlan, open_error, open_flight
from asd_mav.errors import AsdMavError, ConfigError
from asd_mav.link.transport import UdpTransport
from asd_mav.signing import SigningGuard, load_signing_key
from asd_mav.timebase import Clock, SystemClock

Notify = Callable[[str, str], None]


#: the SITL's lockstep timeout under ``asd-mav sim`` (wall ms; the SITL's own default is 100 ms)
LOCKSTEP_TIMEOUT_MS = 1000.0
#: the altitude hold must keep this much upward acceleration in hand at hover (m/s²) to climb and brake
CLIMB_MARGIN_M_S2 = 1.0
#: default wall limit: this many wall seconds per simulated second of the expected flight, at least the floor
WALL_PER_SIM_S = 10.0
WALL_FLOOR_S = 120.0
#: simulated time around the scenario: handshake, take-off, settle, braking, landing (s)
FLIGHT_OVERHEAD_S = 40.0


@dataclass(frozen=True, slots=True)
class SimOptions:
    out_dir: Path
    seed: int = 0
    payload_kg: float | None = None  # overrides the scenario's [plant] payload
    #: the SITL's link jitter in simulated time (s a leg, ``sitl-plant --link-jitter-s``; 0 = none)
    link_jitter_s: float = 0.0
    lockstep: bool = True
    max_wall_s: float | None = None  # None: derived from the scenario's duration (wall_limit_s)
    stall_wall_s: float = 30.0  # lockstep: no simulated-time progress for this long (wall) = a stalled SITL
    sitl_args: tuple[str, ...] = ()  # extra SITL options (e.g. for benchmarks)
    signing_key: Path | None = None  # MAVLink 2 signing key file for both sides (32 raw bytes or 64 hex)
    #: given the companion's UDP port, the port the SITL is to send to (a link impairment proxy between them)
    link_proxy: Callable[[int], int] | None = None
    #: the CPUs the SITL process may run on (None: any); e.g. a core of its own, as an autopilot has its own
    #: processor on a vehicle (benchmarks)
    sitl_cpus: frozenset[int] | None = None


@dataclass(frozen=True, slots=True)
class SimResult:
    companion: CompanionResult
    companion_log: Path
    sitl_log: Path
    sitl_returncode: int | None
    sitl_stderr: str
    wall_s: float
    signing_fingerprint: str | None = None  # the key's fingerprint when signed (safe to show)
    signing_counts: dict[str, int] | None = None  # the companion's SigningCounts.as_dict() when signed
    log_error: str | None = None  # the companion log's write error, if any (the log is incomplete)


def wall_limit_s(plan: CompanionPlan, opts: SimOptions) -> float:
    """The wall-time limit: ``opts.max_wall_s``, or ``WALL_PER_SIM_S`` per simulated second of the flight."""
    if opts.max_wall_s is not None:
        return opts.max_wall_s
    return max(WALL_FLOOR_S, WALL_PER_SIM_S * (plan.scenario.duration_s + FLIGHT_OVERHEAD_S))


def check_can_hover(plan: CompanionPlan, payload_kg: float, option: str) -> None:
    """Refuse a SITL set-up the companion's altitude hold cannot lift (numbers, file and fields named)."""
    from sitl_plant.config import SitlConfig, load_sitl_config  # the bundled SITL's own description

    airframe = plan.scenario.plant.airframe
    path = (plan.scenario_path.parent / airframe).resolve() if airframe else None
    sitl = load_sitl_config(path) if path is not None else SitlConfig()
    af = sitl.airframe
    mass = af.mass_kg + payload_kg
    need_n = mass * (G_M_S2 + CLIMB_MARGIN_M_S2)
    rotors_n = 4 * af.thrust_coeff_n_s2 * af.rotor_speed_max_rad_s**2
    cfg = plan.config
    have_n = min(cfg.hold_thrust_max_n, sitl.actuator.thrust_max_n, rotors_n)
    if need_n > have_n:
        raise ConfigError(
            option,
            f"{payload_kg:g} kg payload: the vehicle cannot hover — {af.mass_kg:g} kg airframe "
            f"({path or 'the SITL default'}) + payload = {mass:g} kg needs {need_n:.1f} N with "
            f"{CLIMB_MARGIN_M_S2:g} m/s² to climb; available {have_n:.1f} N (altitude hold in "
            f"{plan.config_path}: hold.mass_kg {cfg.hold.mass_kg:g} kg × (g + hold.altitude_accel_max_m_s2 "
            f"{cfg.hold.altitude_accel_max_m_s2:g}) = {cfg.hold_thrust_max_n:.1f} N; SITL thrust scaling "
            f"{sitl.actuator.thrust_max_n:g} N; rotors {rotors_n:.1f} N)",
        )


def check_link_jitter(link_jitter_s: float) -> None:
    """ConfigError naming ``--link-jitter-s`` unless it is in the SITL's range (checked before it starts)."""
    from sitl_plant.autopilot.config import check_link_jitter as check  # the bundled SITL's own bound

    check(link_jitter_s, "--link-jitter-s")


def sitl_command(port: int, plan: CompanionPlan, opts: SimOptions, log: Path) -> list[str]:
    """The SITL command line for this plan."""
    plant = plan.scenario.plant
    payload = plant.payload_kg if opts.payload_kg is None else opts.payload_kg
    cmd = [
        sys.executable,
        "-m",
        "sitl_plant",
        "--udp",
        str(port),
        "--api-udp",  # the companion flies on the link it was given; nothing goes to another port
        "0",
        "--seed",
        str(opts.seed),
        "--log",
        str(log),
        "--exit-with-parent",  # a companion killed mid-flight leaves no SITL behind
    ]
    if opts.lockstep:
        # Both ends are ours and local: wait long for each setpoint, so that a stall of this machine (not of
        # the link) never drops the SITL into real-time pacing mid-flight. sitl_args may override it.
        cmd += ["--lockstep", "--lockstep-timeout-ms", repr(LOCKSTEP_TIMEOUT_MS)]
    if payload:
        cmd += ["--payload-kg", repr(float(payload))]
    if opts.link_jitter_s:
        cmd += ["--link-jitter-s", repr(float(opts.link_jitter_s))]
    if plant.airframe:
        cmd += ["--airframe", str((plan.scenario_path.parent / plant.airframe).resolve())]
    if opts.signing_key is not None:
        cmd += ["--signing-key", str(opts.signing_key)]
    return [*cmd, *opts.sitl_args]


def run_sim(
    plan: CompanionPlan,
    opts: SimOptions,
    *,
    notify: Notify | None = None,
    clock: Clock | None = None,
    on_companion: Callable[[Companion], None] | None = None,
) -> SimResult:
    """Start the SITL, fly ``plan`` against it, stop it; both logs are closed on return."""
    if opts.payload_kg is not None and not 0.0 <= opts.payload_kg <= 1.0:
        raise ConfigError("--payload-kg", f"must be in [0, 1], got {opts.payload_kg}")
    check_link_jitter(opts.link_jitter_s)
    if opts.max_wall_s is not None and not (math.isfinite(opts.max_wall_s) and opts.max_wall_s > 0):
        raise ConfigError("--max-wall-s", f"must be > 0, got {opts.max_wall_s}")
    payload = plan.scenario.plant.payload_kg if opts.payload_kg is None else opts.payload_kg
    where = f"{plan.scenario_path}: plant.payload_kg"
    check_can_hover(plan, payload, "--payload-kg" if opts.payload_kg is not None else where)
    clk = clock or SystemClock()
    # the key is read (and checked: errors name the file) before anything starts
    guard = (
        SigningGuard(load_signing_key(opts.signing_key), link_id=1, clock=clk)
        if opts.signing_key is not None
        else None
    )
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(clk.wall_ns() / 1e9))
    try:
        opts.out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise open_error("--out", opts.out_dir, exc) from None
    comp_log = opts.out_dir / f"{stamp}-companion.mcap"
    sitl_log = opts.out_dir / f"{stamp}-sitl.mcap"
    n = 1
    while comp_log.exists() or sitl_log.exists():
        n += 1
        comp_log = opts.out_dir / f"{stamp}-{n}-companion.mcap"
        sitl_log = opts.out_dir / f"{stamp}-{n}-sitl.mcap"
    transport = UdpTransport(listen=("127.0.0.1", 0), clock=clk)
    port = transport.local_address[1]
    if opts.link_proxy is not None:
        port = opts.link_proxy(port)
    cmd = sitl_command(port, plan, opts, sitl_log)
    stderr_path = opts.out_dir / f".{stamp}-sitl.stderr"
    start = clk.monotonic_ns()
    meta = {"seed": opts.seed, "sitl_command": cmd, "sitl_log": str(sitl_log)}
    try:
        err = open(stderr_path, "wb")  # noqa: SIM115 - closed below
    except OSError as exc:
        transport.close()
        raise open_error("--out", opts.out_dir, exc) from None
    with err:
        flight = open_flight(
            plan,
            transport,
            comp_log,
            metadata=meta,
            guard=guard,
            clock=clk,
            notify=notify,
            option="--out",
            realtime=not opts.lockstep,
        )
        log, comp = flight.log, flight.companion
        with log:
            try:
                # its own session: a terminal's Ctrl-C reaches the companion only (it lands, then stops SITL)
                proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
            except OSError as exc:
                transport.close()
                raise AsdMavError(f"cannot start the SITL ({cmd[0]}): {exc}") from None
            if opts.sitl_cpus is not None:
                os.sched_setaffinity(proc.pid, opts.sitl_cpus)
            try:
                if on_companion is not None:
                    on_companion(comp)
                result = fly_against(comp, proc, stderr_path, opts, wall_limit_s(plan, opts), clk)
            finally:
                transport.close()
                rc = stop_process(proc)
                if guard is not None:
                    log.event("signing", "MAVLink 2 signing counters", **guard.counts.as_dict())
    text = stderr_path.read_text(errors="replace")
    stderr_path.unlink(missing_ok=True)
    wall = (clk.monotonic_ns() - start) / 1e9
    if guard is None:
        return SimResult(result, comp_log, sitl_log, rc, text, wall, log_error=log.error)
    return SimResult(
        result, comp_log, sitl_log, rc, text, wall, guard.fingerprint, guard.counts.as_dict(), log.error
    )


def fly_against(
    comp: Companion,
    proc: subprocess.Popen[bytes],
    stderr_path: Path,
    opts: SimOptions,
    max_wall_s: float,
    clock: Clock,
) -> CompanionResult:
    """Run the companion against the SITL process: past ``max_wall_s`` land; a SITL that exits ends the
    flight with the SITL's own last words; in lockstep, no simulated-time progress for ``stall_wall_s``
    (wall) is a stalled SITL."""
    start = last_progress = clock.monotonic_ns()
    last_sim_us = -1
    while comp.poll_guarded(0.01):
        now = clock.monotonic_ns()
        rc = proc.poll()
        if rc is not None:
            comp.abort(f"the SITL exited with status {rc}: {sitl_error(stderr_path)}")
            break
        sim_us = comp.link.sim_time_us
        if sim_us != last_sim_us:
            last_sim_us, last_progress = sim_us, now
        elif opts.lockstep and sim_us > 0 and now - last_progress > opts.stall_wall_s * 1e9:
            comp.abort(
                f"lockstep stalled: simulated time stuck at {sim_us / 1e6:.3f} s for {opts.stall_wall_s:g} s "
                "wall; stopped commanding"
            )
            break
        if now - start > max_wall_s * 1e9:
            comp.land_early(f"wall-time limit {max_wall_s:g} s reached (--max-wall-s)")
    return comp.result()


def sitl_error(stderr_path: Path) -> str:
    """The SITL's last line of stderr (its own error message), or a placeholder."""
    try:
        lines = [x for x in stderr_path.read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        return "(no output)"
    return lines[-1] if lines else "(no output)"


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 10.0) -> int | None:
    """SIGTERM, wait, then kill; the exit status (None if it had to be killed and did not report)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        try:
            return proc.wait(5)
        except subprocess.TimeoutExpired:
            return None


def with_duration(plan: CompanionPlan, duration_s: float) -> CompanionPlan:
    return dataclasses.replace(plan, scenario=dataclasses.replace(plan.scenario, duration_s=duration_s))
