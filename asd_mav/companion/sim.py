"""``asd-mav sim``: the bundled SITL as a lockstep subprocess on a free port, flown by the companion.

The companion binds 127.0.0.1 on a free UDP port first, then starts ``python -m sitl_plant --udp PORT
--lockstep ...`` (the SITL sends there and answers whoever replies), flies the scenario over UDP, stops the
SITL with SIGTERM and waits for it. Both logs go to ``OUT/<timestamp>-companion.mcap`` and
``OUT/<timestamp>-sitl.mcap``.

With ``SimOptions.signing_key`` (a key file, as for ``asd-mav --signing-key``) both sides sign with that key:
the SITL gets ``--signing-key FILE`` and the companion's transport a ``SigningGuard`` (link id 1, as
``asd-mav``). Logs and metadata carry the key's fingerprint and the file's path, never the key.
"""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from asd_mav.companion.app import Companion, CompanionResult
from asd_mav.companion.setup import CompanionPlan
from asd_mav.errors import AsdMavError, ConfigError
from asd_mav.link.transport import UdpTransport
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.signing import SigningGuard, load_signing_key
from asd_mav.timebase import Clock, SystemClock

Notify = Callable[[str, str], None]


#: the SITL's lockstep timeout under ``asd-mav sim`` (wall ms; the SITL's own default is 100 ms)
LOCKSTEP_TIMEOUT_MS = 1000.0


@dataclass(frozen=True, slots=True)
class SimOptions:
    out_dir: Path
    seed: int = 0
    payload_kg: float | None = None  # overrides the scenario's [plant] payload
    lockstep: bool = True
    max_wall_s: float = 120.0
    sitl_args: tuple[str, ...] = ()  # extra SITL options (e.g. for benchmarks)
    signing_key: Path | None = None  # MAVLink 2 signing key file for both sides (32 raw bytes or 64 hex)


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
        "--seed",
        str(opts.seed),
        "--log",
        str(log),
    ]
    if opts.lockstep:
        # Both ends are ours and local: wait long for each setpoint, so that a stall of this machine (not of
        # the link) never drops the SITL into real-time pacing mid-flight. sitl_args may override it.
        cmd += ["--lockstep", "--lockstep-timeout-ms", repr(LOCKSTEP_TIMEOUT_MS)]
    if payload:
        cmd += ["--payload-kg", repr(float(payload))]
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
    clk = clock or SystemClock()
    # the key is read (and checked: errors name the file) before anything starts
    guard = (
        SigningGuard(load_signing_key(opts.signing_key), link_id=1, clock=clk)
        if opts.signing_key is not None
        else None
    )
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(clk.wall_ns() / 1e9))
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    comp_log = opts.out_dir / f"{stamp}-companion.mcap"
    sitl_log = opts.out_dir / f"{stamp}-sitl.mcap"
    n = 1
    while comp_log.exists() or sitl_log.exists():
        n += 1
        comp_log = opts.out_dir / f"{stamp}-{n}-companion.mcap"
        sitl_log = opts.out_dir / f"{stamp}-{n}-sitl.mcap"
    controller = plan.build_controller()
    transport = UdpTransport(listen=("127.0.0.1", 0), clock=clk)
    if guard is not None:
        transport.enable_signing(guard)
    port = transport.local_address[1]
    cmd = sitl_command(port, plan, opts, sitl_log)
    stderr_path = opts.out_dir / f".{stamp}-sitl.stderr"
    start = clk.monotonic_ns()
    meta = {
        **plan.metadata(),
        "seed": opts.seed,
        "sitl_command": cmd,
        "sitl_log": str(sitl_log),
        "signing_key_fingerprint": guard.fingerprint if guard is not None else None,
    }
    with open(stderr_path, "wb") as err, SessionLog(comp_log, metadata=meta, clock=clk) as log:
        try:
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        except OSError as exc:
            transport.close()
            raise AsdMavError(f"cannot start the SITL ({cmd[0]}): {exc}") from None
        try:
            comp = Companion(
                transport,
                plan.config,
                controller,
                plan.output,
                plan.scenario,
                log=log,
                clock=clk,
                notify=notify,
            )
            if on_companion is not None:
                on_companion(comp)
            result = comp.run(max_wall_s=opts.max_wall_s)
        finally:
            transport.close()
            rc = stop_process(proc)
            if guard is not None:
                log.event("signing", "MAVLink 2 signing counters", **guard.counts.as_dict())
    text = stderr_path.read_text(errors="replace")
    stderr_path.unlink(missing_ok=True)
    wall = (clk.monotonic_ns() - start) / 1e9
    if guard is None:
        return SimResult(result, comp_log, sitl_log, rc, text, wall)
    return SimResult(result, comp_log, sitl_log, rc, text, wall, guard.fingerprint, guard.counts.as_dict())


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
