"""One flight in one process: the SITL's ``Simulation`` stepped by its own lockstep ``Runner`` and the real
``Companion``, joined by an in-memory link that hands pymavlink message objects across (no sockets, no
encoding).

The runner keeps its lockstep ordering (frozen start, then: step until a HIGHRES_IMU goes out, wait for the
setpoint stamped with it, act on everything received, step again). Where the UDP runner blocks on its
socket, the in-memory link runs the companion on what the SITL sent until the companion's inbox is empty;
the companion's answers are then waiting for the runner's drain. Wall time on both sides is a simulated
wall clock (:class:`LoopClock`): it moves with the plant's simulated time and with every wait that found
nothing to read, so the companion's link watchdogs and the SITL's frozen-start resends still run.

Differences from the UDP flight, by construction: message fields are not rounded to the wire's float32,
receipt latency is zero, and the companion's own wall-timed messages (heartbeat, command retries) land at
deterministic simulated times. The flight is reproducible bit for bit from (configs, seed).

What the metrics read (the SITL's truth at the truth-log rate, the companion's ``/controller`` records) is
kept in memory as columns; the MCAP session logs are written only when a flight's logs are kept, and that
changes nothing in the flight.
"""

from __future__ import annotations

import contextlib
import io
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from asd_mav.companion.app import Companion, CompanionResult
from asd_mav.companion.setup import CompanionPlan
from asd_mav.evaluate.metrics import FlightColumns
from asd_mav.link.transport import COMPANION_COMPONENT, COMPANION_SYSTEM, Received
from asd_mav.mav import mavlink
from asd_mav.mcaplog.topics import CONTROLLER
from asd_mav.mcaplog.writer import SessionLog
from sitl_plant.config import SitlConfig, config_to_dict
from sitl_plant.dynamics.rotation import quat_to_euler
from sitl_plant.link.runner import Pacing, Runner, RunnerOptions
from sitl_plant.link.udp import Datagram, LinkCounters
from sitl_plant.session import Simulation

#: the wall clock's reading at simulated boot (ns since the UNIX epoch; any fixed value keeps runs equal)
WALL_EPOCH_NS = 1_800_000_000_000_000_000
#: the in-memory addresses of the two ends (what ``Received.address`` / ``Datagram.sender`` carry)
SITL_ADDRESS = ("sitl", 1)
COMPANION_ADDRESS = ("companion", 1)
#: simulated wall s the SITL waits for a stamped setpoint before pacing on its own (the companion answers at
#: once in process: a timeout means it stopped answering)
LOCKSTEP_TIMEOUT_S = 1.0
#: simulated s after the scenario's nominal end (take-off, settle, landing, disarm) at which a flight that
#: has not finished is ended
FLIGHT_MARGIN_S = 60.0
#: the ``/controller`` fields the metrics read
CONTROLLER_COLUMNS = ("angle_error_rad", "torque_cmd_nm", "saturated", "latency_us", "harmonic_gain")


class LoopClock:
    """Simulated wall clock of an in-process flight: plant time plus the time spent waiting idle (ns)."""

    def __init__(self, sim: Simulation) -> None:
        self._plant = sim.plant
        self._idle_ns = 0

    def monotonic_ns(self) -> int:
        return self._idle_ns + self._plant.t_ns

    def wall_ns(self) -> int:
        return WALL_EPOCH_NS + self._idle_ns + self._plant.t_ns

    def wait(self, dt_ns: int) -> None:
        self._idle_ns += max(0, dt_ns)

    def sleep_until_ns(self, t_ns: int) -> None:
        self.wait(t_ns - self.monotonic_ns())


def _stamp(msg: mavlink.MAVLink_message, system: int, component: int, seq: int) -> None:
    """Give a message object the header that packing it would (source ids, sequence)."""
    h = msg._header
    msg._header = mavlink.MAVLink_header(h.msgId, 0, 0, 0, seq, system, component)


class CompanionEnd:
    """The companion's :class:`~asd_mav.link.transport.Transport`: message objects from a queue, never
    blocking (the driver steps the plant instead of waiting)."""

    description = "in-process link"
    signed = False

    def __init__(self, inbox: deque[Received], outbox: deque[mavlink.MAVLink_message]) -> None:
        self._inbox = inbox
        self._outbox = outbox
        self._seq = 0

    def receive(self, timeout_s: float) -> Received | None:
        return self._inbox.popleft() if self._inbox else None

    def send(self, msg: mavlink.MAVLink_message) -> bytes:
        _stamp(msg, COMPANION_SYSTEM, COMPANION_COMPONENT, self._seq)
        self._seq = (self._seq + 1) % 256
        self._outbox.append(msg)
        return b""

    def set_peer(self, address: tuple[str, int] | None) -> None:
        """One peer only."""

    def close(self) -> None:
        self._inbox.clear()


class SitlEnd:
    """The SITL runner's side (the part of ``UdpLink`` the runner uses). :meth:`wait` runs the companion."""

    def __init__(self, clock: LoopClock, system_id: int, component_id: int) -> None:
        self.to_companion: deque[Received] = deque()
        self.to_sitl: deque[mavlink.MAVLink_message] = deque()
        self.remote = COMPANION_ADDRESS
        self.local_address = SITL_ADDRESS
        self.counters = LinkCounters()
        self.companion: Companion | None = None
        self.runner: Runner | None = None
        self._clock = clock
        self._ids = (system_id, component_id)
        self._seq = 0

    def _out(self, msgs: tuple[mavlink.MAVLink_message, ...]) -> None:
        for m in msgs:
            _stamp(m, *self._ids, self._seq)
            self._seq = (self._seq + 1) % 256
        now = self._clock.monotonic_ns()
        self.to_companion.append(Received(msgs, SITL_ADDRESS, now, WALL_EPOCH_NS + now))
        self.counters.messages_out += len(msgs)

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self._out((msg,))

    def send_many(self, msgs: list[mavlink.MAVLink_message]) -> None:
        """One instant's messages as one datagram, as the UDP link bundles them."""
        self._out(tuple(msgs))

    def receive(self) -> list[Datagram]:
        out = [Datagram((m,), (), (), COMPANION_ADDRESS) for m in self.to_sitl]
        self.counters.datagrams_in += len(out)
        self.counters.messages_in += len(out)
        self.to_sitl.clear()
        return out

    def wait(self, timeout_s: float) -> bool:
        """Run the companion on everything sent to it; if it answered nothing, let ``timeout_s`` of
        simulated wall time pass (its timers run) and ask it again."""
        self._serve()
        if not self.to_sitl and timeout_s > 0:
            self._clock.wait(int(timeout_s * 1e9))
            self._serve()
        return bool(self.to_sitl)

    def _serve(self) -> None:
        comp = self.companion
        assert comp is not None and self.runner is not None
        while True:
            if not comp.poll(0.0):
                self.runner.stop()  # the flight has ended: nothing more to simulate
                return
            if not self.to_companion:
                return

    def close(self) -> None:
        self.to_companion.clear()
        self.to_sitl.clear()


class FlightLog(SessionLog):
    """The companion's session log in a sweep flight: keeps the ``/controller`` columns the metrics read in
    memory, and writes the MCAP file only when the logs are kept (``path``; None: an in-memory stream that
    receives the header and metadata only)."""

    def __init__(self, path: Path | None, *, metadata: Mapping[str, Any], clock: LoopClock) -> None:
        super().__init__(path if path is not None else io.BytesIO(), metadata=metadata, clock=clock)
        self._keep = path is not None
        self.logs_traffic = self._keep  # the metrics never read the MAVLink traffic
        self.controller: dict[str, list[Any]] = {k: [] for k in CONTROLLER_COLUMNS}
        self.controller_t_ns: list[int] = []

    def write(
        self,
        topic: str,
        payload: Mapping[str, Any],
        *,
        publish_time_ns: int | None = None,
        wall_ns: int | None = None,
    ) -> None:
        if topic == CONTROLLER:
            t_ns = self.vehicle_time_ns() if publish_time_ns is None else publish_time_ns
            self.controller_t_ns.append(t_ns)
            for k, col in self.controller.items():
                col.append(payload.get(k))
        if not self._keep:
            return
        # orjson writes NaN/Inf as null, as SessionLog does, about ten times faster than the json module
        data = orjson.dumps(payload, option=orjson.OPT_SERIALIZE_NUMPY)
        self.write_encoded(topic, data, sample=payload, publish_time_ns=publish_time_ns, wall_ns=wall_ns)

    def write_built(
        self,
        topic: str,
        build: Callable[[Any], Mapping[str, Any]],
        source: Any,
        *,
        publish_time_ns: int | None = None,
        wall_ns: int | None = None,
    ) -> None:
        """``/controller``: built and kept as :meth:`write` keeps it. The MAVLink traffic comes only when the
        logs are kept (``logs_traffic``; otherwise ``log_mavlink`` notes its publish time only)."""
        if topic == CONTROLLER:
            self.write(topic, build(source), publish_time_ns=publish_time_ns, wall_ns=wall_ns)
        else:
            super().write_built(topic, build, source, publish_time_ns=publish_time_ns, wall_ns=wall_ns)

    def columns(self) -> dict[str, np.ndarray]:
        """The ``/controller`` columns as ``load_topics`` gives them (a field no record had is left out)."""
        out = {k: np.asarray(v) for k, v in self.controller.items() if v and v[0] is not None}
        out["t_pub_ns"] = np.asarray(self.controller_t_ns, np.int64)
        return out


class TruthSimulation(Simulation):
    """The SITL's :class:`Simulation`, keeping in memory, every ``every`` physics steps, the true state the
    metrics read (what the runner logs on ``/sitl/truth`` at that rate). Batches are split at those steps,
    which changes nothing: ``advance`` equals stepping one period at a time."""

    def __init__(self, cfg: SitlConfig, seed: int, every: int) -> None:
        super().__init__(cfg, seed)
        self._every = every
        self._rows: list[tuple[float, ...]] = []
        self._record()

    def _record(self) -> None:
        p = self.plant
        roll, pitch, yaw = quat_to_euler(p.qw, p.qx, p.qy, p.qz)
        w, th = p.w, p.theta
        self._rows.append(
            (p.t_ns, p.p, p.q, p.r, roll, pitch, yaw, w[0], w[1], w[2], w[3], th[0], th[1], th[2], th[3])
        )

    def advance(self, max_steps: int) -> tuple[list[mavlink.MAVLink_message], int]:
        plant, every = self.plant, self._every
        done = 0
        while True:
            msgs, n = super().advance(min(max_steps - done, every - plant.steps % every))
            done += n
            if plant.steps % every == 0:
                self._record()
            if msgs or done >= max_steps:
                return msgs, done

    def columns(self) -> dict[str, np.ndarray]:
        """The ``/sitl/truth`` columns the metrics read, as ``load_topics`` gives them."""
        a = np.asarray(self._rows, float)
        return {
            "t_pub_ns": np.asarray([r[0] for r in self._rows], np.int64),
            "rate_rad_s": a[:, 1:4],
            "euler_rad": a[:, 4:7],
            "rotor_speed_rad_s": a[:, 7:11],
            "rotor_angle_rad": a[:, 11:15],
        }


@dataclass(frozen=True, slots=True)
class InProcessResult:
    """An in-process flight's outcome, what the metrics read of it, and its two logs (None: not kept)."""

    companion: CompanionResult
    columns: FlightColumns
    companion_log: Path | None
    sitl_log: Path | None
    lockstep_timeouts: int
    sim_time_s: float


def fly_inprocess(
    plan: CompanionPlan,
    sitl: SitlConfig,
    seed: int,
    out_dir: Path,
    *,
    keep_logs: bool = False,
    controller: Any = None,
) -> InProcessResult:
    """Fly ``plan`` against a SITL built from ``sitl`` (sensor noise from ``seed``) in this process. The
    records the metrics read are kept in memory; with ``keep_logs`` the companion's and the SITL's full
    session logs go to ``out_dir/companion.mcap`` and ``out_dir/sitl.mcap`` too (the flight is the same bit
    for bit). ``controller``: a built controller (default: ``plan.build_controller()``)."""
    comp_path = out_dir / "companion.mcap" if keep_logs else None
    sitl_path = out_dir / "sitl.mcap" if keep_logs else None
    every = max(1, round(sitl.sim.physics_hz / sitl.sim.truth_log_hz))
    sim = TruthSimulation(sitl, seed, every)
    clock = LoopClock(sim)
    end = SitlEnd(clock, sitl.autopilot.system_id, sitl.autopilot.component_id)
    transport = CompanionEnd(end.to_companion, end.to_sitl)
    sc = plan.scenario
    bound_s = sc.duration_s + FLIGHT_MARGIN_S
    opts = RunnerOptions(
        pacing=Pacing.LOCKSTEP,
        lockstep_timeout_s=LOCKSTEP_TIMEOUT_S,
        duration_s=bound_s,
        truth_log_hz=sitl.sim.truth_log_hz,
    )
    sitl_meta = {
        "component": "sitl_plant",
        "config": config_to_dict(sitl),
        "seed": seed,
        "pacing": "inprocess",
    }
    comp_meta = {**plan.metadata(), "seed": seed, "sitl_log": str(sitl_path or ""), "link": "inprocess"}
    with contextlib.ExitStack() as stack:
        slog = None
        if sitl_path is not None:
            slog = stack.enter_context(SessionLog(sitl_path, metadata=sitl_meta, clock=clock))
        clog = FlightLog(comp_path, metadata=comp_meta, clock=clock)
        stack.enter_context(clog)
        comp = Companion(
            transport,
            plan.config,
            controller if controller is not None else plan.build_controller(),
            plan.output,
            sc,
            log=clog,
            clock=clock,
        )
        runner = Runner(sim, end, opts, slog, clock)  # type: ignore[arg-type]  # SitlEnd: UdpLink's interface
        end.companion, end.runner = comp, runner
        stats = runner.run()
        result = comp.result()
    columns = FlightColumns(sim.columns(), clog.columns(), stats.lockstep_timeouts)
    t_s = sim.plant.t_us / 1e6
    return InProcessResult(result, columns, comp_path, sitl_path, stats.lockstep_timeouts, t_s)
