"""Building a companion from config and options (shared by ``asd-mav`` and ``asd-mav sim``)."""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Protocol

from asd_mav.companion.config import (
    CompanionConfig,
    LoadedConfig,
    Scenario,
    load_companion_config,
    load_scenario,
    resolve_scenario,
)
from asd_mav.control import (
    KINDS,
    AttitudeController,
    ControlLimits,
    OutputMode,
    build_controller,
    load_controller_config,
)
from asd_mav.errors import AsdMavError, ConfigError
from asd_mav.link.transport import Transport
from asd_mav.mcaplog.flight import design_record
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.signing import SigningGuard
from asd_mav.timebase import Clock

Notify = Callable[[str, str], None]  # (kind, text)

if TYPE_CHECKING:
    from asd_mav.companion.app import Companion


@dataclass(frozen=True, slots=True)
class CompanionPlan:
    """Everything resolved: config, controller, output, scenario (with command-line overrides)."""

    config: CompanionConfig
    controller_kind: str
    output: OutputMode
    scenario: Scenario
    scenario_path: Path
    controller_path: Path
    config_path: Path | None = None  # the companion config file (None: built in code)
    #: the user gave no output: ``output`` is a first guess, the companion chooses it from the autopilot
    output_auto: bool = False

    def build_controller(self) -> AttitudeController:
        return self.controller_for_period(self.config.loop_period_s)

    def controller_for_period(self, loop_period_s: float) -> AttitudeController:
        """The same design discretised for another loop period (a stream slower than configured)."""
        return self.controller_for(self.output, loop_period_s)

    def controller_for(self, output: OutputMode, loop_period_s: float) -> AttitudeController:
        """The design for ``output`` (rates: the primary system is the autopilot's closed rate loop,
        ``[rates_design]``) discretised at ``loop_period_s``."""
        cfg = load_controller_config(self.controller_path)
        lim = self.config.limits
        return build_controller(
            cfg,
            kind=self.controller_kind,
            output=output,
            loop_period_s=loop_period_s,
            limits=ControlLimits(torque_max_nm=lim.torque_max_nm, rate_max_rad_s=lim.rate_max_rad_s),
        )

    def metadata(self) -> dict[str, object]:
        """The session metadata of a flight of this plan, with the resolved ``design`` (the controller this
        plan builds, its coefficients included)."""
        return {
            "component": "companion",
            "design": design_record(
                kind=self.controller_kind,
                output=self.output.value,
                loop_period_s=self.config.loop_period_s,
                config=load_controller_config(self.controller_path),
                controller=self.build_controller(),
                source=self.controller_path,
            ),
            "controller": self.controller_kind,
            "output": "auto" if self.output_auto else self.output.value,
            "scenario": dataclasses.asdict(self.scenario),
            "scenario_path": str(self.scenario_path),
            "controller_config_path": str(self.controller_path),
            "design_file": self.controller_path.name,
            "companion_config": dataclasses.asdict(self.config),
        }


def make_plan(
    *,
    config_path: str | Path | None = None,
    controller: str | None = None,
    output: str | None = None,
    scenario: str | Path | None = None,
    duration_s: float | None = None,
    loop_rate_hz: float | None = None,
) -> CompanionPlan:
    """Load the companion config and apply command-line overrides (errors name the option)."""
    loaded: LoadedConfig = load_companion_config(config_path)
    cfg = loaded.companion
    if loop_rate_hz is not None:
        try:
            cfg = dataclasses.replace(cfg, loop_rate_hz=float(loop_rate_hz))
        except ConfigError as exc:
            raise ConfigError("--rate-hz", exc.problem) from None
    kind = controller or cfg.controller
    out_s = output or cfg.output
    auto = out_s == "auto"
    try:
        out = OutputMode.ACTUATOR if auto else OutputMode(out_s)
    except ValueError:
        raise ConfigError("--output", f"must be 'auto', 'actuator' or 'rates', got {out_s!r}") from None
    sc_path = resolve_scenario(Path(scenario) if scenario is not None else loaded.scenario_path)
    sc = load_scenario(sc_path)
    design = (sc_path.parent / sc.design).resolve() if sc.design else loaded.controller_path
    if sc.design and not design.is_file():
        raise ConfigError("design", f"no such file {design}", str(sc_path))
    if duration_s is not None:
        try:
            sc = dataclasses.replace(sc, duration_s=float(duration_s))
        except ConfigError as exc:
            raise ConfigError("--duration-s", exc.problem) from None
    if kind not in KINDS:
        raise ConfigError("--controller", f"must be one of {list(KINDS)}, got {kind!r}")
    return CompanionPlan(cfg, kind, out, sc, sc_path, design, loaded.source, output_auto=auto)


def set_realtime_priority(priority: int) -> None:
    """Run this process (and the children it starts) under SCHED_FIFO at ``priority`` (1..99; Linux).

    The loop blocks on its socket between samples, so it does not hog a core; what it buys is that the
    scheduler no longer preempts the sensor → setpoint path on a busy machine. Needs CAP_SYS_NICE.
    """
    if not 1 <= priority <= 99:
        raise ConfigError("--rt-priority", f"must be in 1..99, got {priority}")
    if not hasattr(os, "sched_setscheduler"):
        raise AsdMavError("--rt-priority: SCHED_FIFO is not available on this system")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise AsdMavError("--rt-priority: not permitted (needs CAP_SYS_NICE, e.g. run as root)") from None


class Console:
    """One-line status messages on stderr that never stop a flight: once stderr is closed or broken (a pipe
    whose reader left, a terminal gone with SIGHUP), output is dropped and stderr points at /dev/null."""

    def __init__(self, prog: str) -> None:
        self.prog = prog
        self.broken = False

    def say(self, text: str, *, stream: str = "stderr") -> None:
        """Print ``PROG: text`` (``stream="stdout"``: the bare text on stdout); never raises."""
        if self.broken:
            return
        try:
            if stream == "stdout":
                print(text, file=sys.stdout, flush=True)
            else:
                print(f"{self.prog}: {text}", file=sys.stderr, flush=True)
        except (OSError, ValueError, AttributeError):  # closed pipe, closed file, no stream at all
            self.broken = True
            _silence_console()


def _silence_console() -> None:
    """Point stdout and stderr at /dev/null, so that later writes and the interpreter's exit flush succeed."""
    try:
        null = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        return
    for fd in (1, 2):
        with contextlib.suppress(OSError):
            os.dup2(null, fd)
    os.close(null)


def unique_log_path(folder: Path, suffix: str) -> Path:
    """``folder/<UTC timestamp>-SUFFIX.mcap``, numbered (``-2``, ``-3``...) rather than overwriting a log."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    path = folder / f"{stamp}-{suffix}.mcap"
    n = 1
    while path.exists():
        n += 1
        path = folder / f"{stamp}-{n}-{suffix}.mcap"
    return path


def check_new_log(path: Path, option: str, force: bool) -> None:
    """A log path must be new (``force``: an existing file may be replaced) and its folder writable."""
    if path.is_dir():
        raise AsdMavError(f"{option} {path}: is a folder (give a file name)")
    if path.exists() and not force:
        raise AsdMavError(f"{option} {path}: exists (a previous flight's log); choose a new name or --force")
    parent = path.parent if str(path.parent) else Path(".")
    if parent.exists() and not os.access(parent, os.W_OK):
        raise AsdMavError(f"{option} {path}: folder {parent} is not writable")


def open_error(option: str, path: Path, exc: OSError) -> AsdMavError:
    """A one-line error for a log (or folder) that cannot be created."""
    return AsdMavError(f"{option} {path}: cannot create ({exc.strerror or exc})")


#: signals that land the vehicle: Ctrl-C, a polite kill, and a terminal or SSH session going away
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopOnSignal:
    """SIGINT/SIGTERM/SIGHUP → ``request_stop()`` on the attached companion (land and disarm), also when the
    signal comes before the companion exists. A context manager that restores the previous handlers."""

    def __init__(self) -> None:
        self._comp: Companion | None = None
        self.requested = False
        self.signal_name = ""
        self._old: dict[int, Any] = {}

    def attach(self, comp: Companion) -> None:
        self._comp = comp
        if self.requested:
            comp.request_stop(self.signal_name)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True
        self.signal_name = signal.Signals(signum).name
        if self._comp is not None:
            self._comp.request_stop(self.signal_name)

    def __enter__(self) -> StopOnSignal:
        for sig in STOP_SIGNALS:
            self._old[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


class SignedTransport(Transport, Protocol):
    """A transport that can sign what it sends and check what it receives (MAVLink 2 signing)."""

    def enable_signing(self, guard: SigningGuard) -> None: ...


@dataclass(frozen=True, slots=True)
class Flight:
    """A companion wired to its transport and session log (close the transport, then the log)."""

    companion: Companion
    transport: Transport
    log: SessionLog


def open_flight(
    plan: CompanionPlan,
    transport: SignedTransport,
    log_path: Path,
    *,
    metadata: Mapping[str, object] | None = None,
    guard: SigningGuard | None = None,
    clock: Clock | None = None,
    notify: Notify | None = None,
    target_system: int | None = None,
    exclusive: bool = True,
    option: str = "--log",
    adapt_to_rate: bool = True,
    realtime: bool = True,
) -> Flight:
    """The one place a flight is wired: signing on the transport (``guard``), the session log at
    ``log_path`` with the plan's metadata (and the transport, the key's fingerprint, ``metadata``), the
    companion flying the plan's controller (``adapt_to_rate``: a design for a slower delivered rate when
    needed; ``realtime``: see ``Companion``). A log that cannot be created closes the transport and is a
    one-line AsdMavError naming ``option``; a log write error later is told to ``notify`` once and the flight
    goes on."""
    from asd_mav.companion.app import Companion

    try:
        controller = plan.build_controller()
    except BaseException:
        transport.close()
        raise
    if guard is not None:
        transport.enable_signing(guard)
    meta = {
        **plan.metadata(),
        "transport": transport.description,
        "signing_key_fingerprint": guard.fingerprint if guard is not None else None,
        **(metadata or {}),
    }

    def on_log_error(text: str) -> None:
        if notify is not None:
            notify("error", text)

    try:
        # a writer process (not a thread, whose serialisation holds the GIL against the loop) where there
        # are cores for it: the loop only hands each iteration's messages over, docs/hardening.md
        log = SessionLog(
            log_path,
            metadata=meta,
            clock=clock,
            on_error=on_log_error,
            exclusive=exclusive,
            process=plan.config.log_in_process(os.cpu_count()),
        )
    except FileExistsError:
        transport.close()
        raise AsdMavError(
            f"{option} {log_path}: exists (a previous flight's log); choose a new name or --force"
        ) from None
    except OSError as exc:
        transport.close()
        raise open_error(option, log_path, exc) from None
    comp = Companion(
        transport,
        plan.config,
        controller,
        plan.output,
        plan.scenario,
        log=log,
        clock=clock,
        notify=notify,
        target_system=target_system,
        controller_factory=plan.controller_for_period if adapt_to_rate else None,
        output_factory=plan.controller_for if plan.output_auto else None,
        realtime=realtime,
    )
    # setup's objects (configs, designs, pymavlink's tables) move to the permanent generation: the collector's
    # rare full passes during the flight then scan only what the flight allocates
    gc.collect()
    gc.freeze()
    return Flight(comp, transport, log)
