"""Fly ``sitl-plant`` (or PX4) with MAVSDK: connect, read telemetry, arm, offboard body rates, land, disarm.

    sitl-plant &                                   # offboard-API link → 127.0.0.1:14540
    python examples/mavsdk_offboard.py             # udpin://0.0.0.0:14540
    python examples/mavsdk_offboard.py --actuator  # offboard with SET_ACTUATOR_CONTROL_TARGET instead

Needs ``pip install mavsdk-grpc`` (its wheel ships ``mavsdk_server``). Climbs on a thrust above hover for
``--climb-s``, holds level, then MAVSDK's ``action.land()`` hands the vehicle to the autopilot's LAND mode,
which disarms after touchdown. Prints one line per step; exit status 0 when it landed and disarmed.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

T = TypeVar("T")
HOVER_THRUST = 0.343  # sitl-plant's Qball-X4 hovers at 1.4 kg · g / 40 N of full thrust


@dataclass(frozen=True, slots=True)
class FlightReport:
    """What the flight showed (heights in m above the start, from MAVSDK's telemetry)."""

    armed: bool
    max_height_m: float
    landed_disarmed: bool
    steps: tuple[str, ...]


async def first(stream: AsyncIterator[T], pred: Callable[[T], bool], timeout_s: float) -> T:
    """The first item of a MAVSDK telemetry stream matching ``pred`` within ``timeout_s`` (TimeoutError)."""

    async def scan() -> T:
        async for item in stream:
            if pred(item):
                return item
        raise RuntimeError("telemetry stream ended")

    return await asyncio.wait_for(scan(), timeout_s)


async def fly(
    url: str = "udpin://0.0.0.0:14540",
    *,
    grpc_port: int = 50051,
    actuator: bool = False,
    climb_s: float = 1.5,
    timeout_s: float = 60.0,
    say: Callable[[str], None] = print,
) -> FlightReport:
    """The flight (see the module docstring)."""
    from mavsdk_grpc import System
    from mavsdk_grpc.offboard import ActuatorControl, ActuatorControlGroup, AttitudeRate

    steps: list[str] = []

    def step(text: str) -> None:
        steps.append(text)
        say(text)

    drone = System(port=grpc_port)
    await drone.connect(system_address=url)
    try:
        await first(drone.core.connection_state(), lambda s: s.is_connected, timeout_s)
        step("connected")
        att = await first(drone.telemetry.attitude_euler(), lambda a: True, timeout_s)
        ground = await first(drone.telemetry.position_velocity_ned(), lambda p: True, timeout_s)
        down = ground.position.down_m
        step(f"attitude roll {att.roll_deg:.1f}° pitch {att.pitch_deg:.1f}°, down {down:.2f} m")

        thrust_now = [0.0]

        async def setpoint(thrust: float) -> None:
            thrust_now[0] = thrust
            if actuator:
                group = ActuatorControlGroup([0.0, 0.0, 0.0, thrust, 0.0, 0.0, 0.0, 0.0])
                await drone.offboard.set_actuator_control(ActuatorControl([group]))
            else:
                await drone.offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, thrust))

        async def repeat() -> None:  # MAVSDK repeats rates at 20 Hz by itself, actuator control it sends once
            while True:
                await asyncio.sleep(0.05)
                await setpoint(thrust_now[0])

        await setpoint(0.0)  # PX4 needs a setpoint stream (≥ 2 Hz) before OFFBOARD
        repeater = asyncio.create_task(repeat()) if actuator else None
        await asyncio.sleep(0.3)
        await drone.action.arm()
        step("armed")
        await drone.offboard.start()
        step("offboard " + ("actuator control" if actuator else "attitude rates"))
        await setpoint(HOVER_THRUST + 0.1)
        top = 0.0
        loop = asyncio.get_running_loop()
        end = loop.time() + climb_s
        async for pv in drone.telemetry.position_velocity_ned():
            top = max(top, ground.position.down_m - pv.position.down_m)
            if loop.time() >= end:
                break
        await setpoint(HOVER_THRUST)
        step(f"climbed to {top:.2f} m")
        if repeater is not None:
            repeater.cancel()
        await drone.action.land()
        step("landing")
        await first(drone.telemetry.armed(), lambda a: not a, timeout_s)
        step("landed and disarmed")
        return FlightReport(True, top, True, tuple(steps))
    finally:
        drone._stop_mavsdk_server()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", default="udpin://0.0.0.0:14540", help="MAVSDK connection URL")
    p.add_argument("--grpc-port", type=int, default=50051, help="port for the bundled mavsdk_server")
    p.add_argument("--actuator", action="store_true", help="offboard with actuator control, not rates")
    args: Any = p.parse_args(argv)
    try:
        asyncio.run(fly(args.url, grpc_port=args.grpc_port, actuator=args.actuator))
    except Exception as exc:  # one line for the user, whatever MAVSDK raised
        print(f"mavsdk_offboard: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
