"""The ``/controller`` record of one controller step (fields: ``topics.CONTROLLER_FIELDS``) from the row of
plain values the control loop keeps (:func:`asd_mav.companion.record.controller_row`).

The row is a tuple that marshal writes, as the log's writer process takes it; :func:`controller_payload`
builds the record where the log writes (a writer thread or process; inline, on the loop thread after the
send). This module imports nothing heavy: a writer process looks the builder up by name and imports it.
"""

from __future__ import annotations

from typing import Any

#: one step's record as plain values, in the order ``controller_row`` gives them: vehicle time µs, dt s,
#: mode, angle error rad, body rates rad/s, the controller's internals (dict), saturated flags, rotor speed
#: rad/s or None, torque N m or None, body-rate setpoint rad/s or None, references rad, altitude m and its
#: reference, samples skipped, hold ns, delay s or None, thrust (normalised), latency ns, loop period ns,
#: the torque added to return a hold's impulse N m
ControllerRow = tuple[Any, ...]

#: the controller's internals logged as vectors (roll, pitch, yaw: ``asd_mav.control.AXES``)
INTERNAL_VECTORS: dict[str, tuple[str, str, str]] = {
    name: (f"{name}_roll", f"{name}_pitch", f"{name}_yaw") for name in ("y", "d_l", "u", "u_sat")
}


def controller_payload(row: ControllerRow) -> dict[str, Any]:
    """The ``/controller`` record of a :func:`controller_row` (times µs, angles rad, torques N m)."""
    (
        t_us,
        dt_s,
        mode,
        angle_error,
        rate,
        i,
        saturated,
        rotor_speed,
        torque,
        rate_cmd,
        ref,
        altitude_m,
        altitude_ref_m,
        skipped,
        hold_ns,
        delay_s,
        thrust_norm,
        latency_ns,
        period_ns,
        makeup_nm,
    ) = row
    get = i.get
    rec: dict[str, Any] = {
        "t_ns": t_us * 1000,
        "dt_s": dt_s,
        "mode": mode,
        "angle_error_rad": list(angle_error),
        "rate_rad_s": list(rate),
        **{name: [get(k, 0.0) for k in keys] for name, keys in INTERNAL_VECTORS.items()},
        "saturated": list(saturated),
        "omega0_rad_s": get("omega0_rad_s", 0.0),
        "harmonic_gain": get("harmonic_gain"),
        "rotor_speed_rad_s": rotor_speed if rotor_speed is not None else 0.0,
    }
    if torque is not None:
        rec["torque_cmd_nm"] = list(torque)
    if rate_cmd is not None:
        rec["rate_cmd_rad_s"] = list(rate_cmd)
    rec["ref_rad"] = list(ref)
    rec["altitude_m"] = altitude_m
    rec["altitude_ref_m"] = altitude_ref_m
    rec["skipped"] = skipped
    rec["hold_us"] = hold_ns / 1000.0
    rec["delay_est_us"] = delay_s * 1e6 if delay_s is not None else None
    rec["thrust_norm"] = thrust_norm
    rec["latency_us"] = latency_ns / 1000.0
    rec["deadline_miss"] = latency_ns > period_ns
    rec["makeup_nm"] = list(makeup_nm)
    return rec
