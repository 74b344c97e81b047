"""A companion flying the real SITL process through the UDP impairment proxy (hardening tests, benches).

Topology: SITL (process, side A, told ``--udp <proxy.a_port>``) ⇄ proxy ⇄ companion (in this process, side B,
a ``UdpTransport`` listening on a free port). ``Direction.A_TO_B`` is telemetry, ``B_TO_A`` setpoints and
commands. Both logs are written to ``tmp_path``.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from asd_mav.companion.app import Companion, CompanionResult
from asd_mav.companion.setup import CompanionPlan, make_plan, open_flight
from asd_mav.companion.sim import SimOptions, sitl_command, stop_process, with_duration
from asd_mav.link.transport import UdpTransport
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.testing import Impairment, UdpImpairmentProxy

Notify = Callable[[str, str], None]


class Rig:
    """SITL process + proxy + in-process companion. ``run()`` flies; ``close()`` stops all (safe twice)."""

    def __init__(
        self,
        tmp_path: Path,
        *,
        scenario: str = "hover",
        duration_s: float | None = 2.0,
        lockstep: bool = True,
        seed: int = 3,
        telemetry: Impairment | None = None,
        commands: Impairment | None = None,
        sitl_args: Sequence[str] = ("--lockstep-timeout-ms", "20"),
        plan: CompanionPlan | None = None,
        transport_hook: Callable[[UdpTransport], None] | None = None,
    ) -> None:
        self.tmp = tmp_path
        plan = plan or make_plan(scenario=scenario)
        if duration_s is not None:
            plan = with_duration(plan, duration_s)
        self.plan = plan
        self.hooks: list[Notify] = []
        self.said: list[tuple[str, str]] = []
        self.transport = UdpTransport(listen=("127.0.0.1", 0))
        if transport_hook is not None:
            transport_hook(self.transport)
        port = self.transport.local_address[1]
        self.proxy = UdpImpairmentProxy(("127.0.0.1", port), a_to_b=telemetry, b_to_a=commands, seed=seed)
        self.sitl_log = tmp_path / "sitl.mcap"
        self.comp_log = tmp_path / "companion.mcap"
        self.opts = SimOptions(tmp_path, seed=seed, lockstep=lockstep)
        self.sitl_args = tuple(sitl_args)
        self.stderr_path = tmp_path / "sitl.stderr"
        self.procs: list[subprocess.Popen[bytes]] = []
        self.proc = self.start_sitl(self.sitl_log)
        flight = open_flight(
            plan,
            self.transport,
            self.comp_log,
            notify=self._notify,
            exclusive=False,
            adapt_to_rate=False,
            realtime=not lockstep,
        )
        self.log: SessionLog = flight.log
        self.comp: Companion = flight.companion
        self._closed = False

    def start_sitl(self, log: Path, extra: Sequence[str] = ()) -> subprocess.Popen[bytes]:
        cmd = [*sitl_command(self.proxy.a_port, self.plan, self.opts, log), *self.sitl_args, *extra]
        with open(self.stderr_path, "ab") as err:
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        self.procs.append(proc)
        return proc

    def _notify(self, kind: str, text: str) -> None:
        self.said.append((kind, text))
        for h in list(self.hooks):
            h(kind, text)

    def run(self, max_wall_s: float = 60.0) -> CompanionResult:
        try:
            return self.comp.run(max_wall_s=max_wall_s)
        finally:
            self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.transport.close()
        self.log.close()
        self.returncodes = [stop_process(p) for p in self.procs]
        self.proxy.close()

    def sitl_stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")[-3000:] if self.stderr_path.exists() else ""


def on_phase(rig: Rig, phase: str, action: Callable[[], Any]) -> None:
    """Run ``action`` once, when the companion enters ``phase`` (e.g. "scenario")."""
    done = [False]

    def hook(kind: str, text: str) -> None:
        if not done[0] and kind == "phase" and text.startswith(phase):
            done[0] = True
            action()

    rig.hooks.append(hook)
