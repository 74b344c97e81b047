"""The parameter protocol (PARAM_REQUEST_LIST / READ / SET → PARAM_VALUE with index and count) over the
simulation's knobs, named like PX4's SIH_* parameters, so a ground station can change the plant mid-flight.

| name | unit | what |
| --- | --- | --- |
| SIH_PAYLOAD_KG | kg | payload mass (at the configured offset; the hover rotor speed moves with it) |
| SIH_INERTIA_SC | – | scale of the airframe's inertia (the controller's model does not change) |
| SIH_HARM_AMP | N | first-harmonic lift fluctuation on every rotor (phases 0, π/2, π, 3π/2); 0 = none |
| SIH_ACT_DELAY | s | actuator setpoint applied this long after the sample it answers (0 = on arrival) |
| SIH_NOISE_SC | – | scale of the IMU's white noise (gyro and accelerometer) |
| SIH_FAULT_MOT | – | rotor 1-4 whose speed command is scaled by SIH_FAULT_EFF; 0 = no fault |
| SIH_FAULT_EFF | – | that rotor's command scale, 0 (stopped) … 1 (healthy) |
| GUID_OPTIONS | bits | ArduPilot profile only: bit 3 = SET_ATTITUDE_TARGET thrust is thrust (read, stored) |
| ARMING_CHECK | bits | ArduPilot profile only: 1 = all pre-arm checks run (read only; MAVProxy reads it) |

Values are sent C-cast as floats (MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT). A set outside a parameter's range or
non-finite is refused: the PARAM_VALUE answer carries the unchanged value and a STATUSTEXT says why. Every
accepted change is an event (``param``) in the SITL's log.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeAlias

from asd_mav.mav import mavlink
from sitl_plant.autopilot.profile import ProfileName
from sitl_plant.autopilot.supervisor import statustext
from sitl_plant.dynamics.config import AirframeConfig, PayloadConfig, RotorHarmonic

if TYPE_CHECKING:
    from sitl_plant.autopilot.autopilot import Autopilot

Message: TypeAlias = Any  # a pymavlink message: fields are dynamic attributes

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: name (≤ 16 characters), MAV_PARAM_TYPE, range (inclusive), getter and setter."""

    name: str
    kind: int
    low: float
    high: float
    get: Callable[[], float]
    set: Callable[[float], None]


def first_harmonics(amplitude_n: float) -> tuple[RotorHarmonic, ...]:
    """First-harmonic lift fluctuation ``amplitude_n`` on every rotor, phases 0, π/2, π, 3π/2 (0: none)."""
    if amplitude_n == 0.0:
        return ()
    return tuple(RotorHarmonic(i, 1, amplitude_n, (i - 1) * math.pi / 2) for i in (1, 2, 3, 4))


class ParamTable:
    """The autopilot's parameters (see the module docstring)."""

    def __init__(self, ap: Autopilot, airframe: AirframeConfig) -> None:
        self._ap = ap
        self._airframe = airframe
        self._inertia_scale = 1.0
        self._noise_scale = 1.0
        self._harm_amp = max((h.amplitude_n for h in ap.plant.harmonics if h.order == 1), default=0.0)
        self._guid_options = 0
        self._imu_sigma = ap.sensors.imu.noise_sigma
        act = ap.act
        specs = [
            ParamSpec(
                "SIH_PAYLOAD_KG", REAL32, 0.0, 2.0, lambda: ap.plant.payload.mass_kg, self._set_payload
            ),
            ParamSpec("SIH_INERTIA_SC", REAL32, 0.25, 4.0, lambda: self._inertia_scale, self._set_inertia),
            ParamSpec("SIH_HARM_AMP", REAL32, 0.0, 5.0, lambda: self._harm_amp, self._set_harmonics),
            ParamSpec("SIH_ACT_DELAY", REAL32, 0.0, 0.1, lambda: act.delay_us / 1e6, self._set_delay),
            ParamSpec("SIH_NOISE_SC", REAL32, 0.0, 10.0, lambda: self._noise_scale, self._set_noise),
            ParamSpec("SIH_FAULT_MOT", INT32, 0, 4, lambda: float(act.fault_rotor), self._set_fault_rotor),
            ParamSpec("SIH_FAULT_EFF", REAL32, 0.0, 1.0, lambda: act.fault_scale, self._set_fault_scale),
        ]
        if ap.profile.name is ProfileName.ARDUPILOT:
            specs.append(
                ParamSpec("GUID_OPTIONS", INT32, 0, 65535, lambda: float(self._guid_options), self._set_guid)
            )
            specs.append(ParamSpec("ARMING_CHECK", INT32, 1, 1, lambda: 1.0, lambda v: None))
        self.specs = specs
        self._by_name = {s.name: i for i, s in enumerate(specs)}

    # ------------------------------------------------------------------ setters

    def _rebuild(self, payload: PayloadConfig | None = None) -> None:
        plant = self._ap.plant
        af = self._airframe
        if self._inertia_scale != 1.0:
            k = self._inertia_scale
            jx, jy, jz = af.inertia_kg_m2
            af = dataclasses.replace(af, inertia_kg_m2=(k * jx, k * jy, k * jz))
        plant.reconfigure(af, payload or plant.payload, first_harmonics(self._harm_amp))

    def _set_payload(self, v: float) -> None:
        self._rebuild(dataclasses.replace(self._ap.plant.payload, mass_kg=v))

    def _set_inertia(self, v: float) -> None:
        self._inertia_scale = v
        self._rebuild()

    def _set_harmonics(self, v: float) -> None:
        self._harm_amp = v
        self._rebuild()

    def _set_delay(self, v: float) -> None:
        self._ap.act.delay_us = round(v * 1e6)

    def _set_noise(self, v: float) -> None:
        self._noise_scale = v
        gyro, accel = self._imu_sigma
        self._ap.sensors.imu.set_noise_sigma(v * gyro, v * accel)

    def _set_fault_rotor(self, v: float) -> None:
        self._ap.act.fault_rotor = round(v)

    def _set_fault_scale(self, v: float) -> None:
        self._ap.act.fault_scale = v

    def _set_guid(self, v: float) -> None:
        self._guid_options = round(v)

    # ------------------------------------------------------------------ protocol

    def value(self, index: int) -> Message:
        s = self.specs[index]
        return mavlink.MAVLink_param_value_message(
            s.name.encode(), float(s.get()), s.kind, len(self.specs), index
        )

    def handle(self, msg: Message) -> list[Message] | None:
        """PARAM_* messages → the PARAM_VALUE answers (None: not a parameter message)."""
        t = msg.get_type()
        if t not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return None
        if msg.target_system not in (0, self._ap.cfg.system_id):
            return []  # for another vehicle (a ground station broadcasting to all): not ours to answer
        if t == "PARAM_REQUEST_LIST":
            return [self.value(i) for i in range(len(self.specs))]
        name = _name(msg.param_id)
        if t == "PARAM_REQUEST_READ":
            index = msg.param_index if msg.param_index >= 0 else self._by_name.get(name, -1)
            if not 0 <= index < len(self.specs):
                return [statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name or index}")]
            return [self.value(index)]
        index = self._by_name.get(name, -1)
        if index < 0:
            return [statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")]
        s = self.specs[index]
        v = float(msg.param_value)
        if not (math.isfinite(v) and s.low <= v <= s.high) or (s.kind == INT32 and v != round(v)):
            text = f"{name}: {v:g} refused, range {s.low:g}..{s.high:g}"
            return [self.value(index), statustext(mavlink.MAV_SEVERITY_WARNING, text)]
        old = float(s.get())
        s.set(v)
        new = float(s.get())
        self._ap.record_event("param", f"{name} {old:g} → {new:g}", name=name, old=old, new=new)
        return [self.value(index)]


def _name(pid: Any) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode(errors="replace")
    return str(pid).rstrip("\x00")
