"""Every topic name, log field and declared JSON Schema of a session log, in one place.

Schemas are declared here (and for MAVLink messages built from pymavlink's field types), never inferred from
a first value: a float field is a *nullable number* (``["number", "null"]``, since NaN/Inf are logged as
``null``), an integer field an integer, fixed-length arrays have their length. Foxglove's plot paths and the
columnar reader both read these schemas.

Clock convention (also written into every log's ``session`` metadata, see :data:`TIME_CONVENTION`):
``log_time`` is the vehicle's clock, ns since its boot (simulated time in the SITL), when the process
received, sent or produced the message; ``publish_time`` is the message's own time stamp in the same clock
(``time_usec``/``time_boot_ms``, the sample time of controller internals), or the log time where it has none.
The wall clock (ns since the UNIX epoch) travels as the field :data:`WALL_FIELD` of every message.
"""

from __future__ import annotations

import functools
from typing import Any, Literal

from asd_mav.mav import mavlink

Direction = Literal["in", "out"]

# -- topics --------------------------------------------------------------------------------------------
EVENTS = "/events"
CONTROLLER = "/controller"
OUTCOME = "/outcome"  #: the flight's final record (also the ``outcome`` metadata record)
SITL_TRUTH = "/sitl/truth"
SITL_STATS = "/sitl/stats"
TIMESYNC = "/timesync"  #: the companion's TIMESYNC estimate after each answer
SITL_APPLIED = "/sitl/applied"  #: one record per setpoint the SITL applied: the sample it answered, when
MAVLINK_PREFIX = "/mavlink/"


def mavlink_topic(direction: Direction, name: str) -> str:
    """``/mavlink/in/<NAME>`` or ``/mavlink/out/<NAME>``."""
    return f"{MAVLINK_PREFIX}{direction}/{name}"


IN_ATTITUDE = mavlink_topic("in", "ATTITUDE")
IN_HIGHRES_IMU = mavlink_topic("in", "HIGHRES_IMU")
IN_ESC = mavlink_topic("in", "ESC_TELEMETRY_1_TO_4")
IN_LOCAL_POSITION = mavlink_topic("in", "LOCAL_POSITION_NED")

# -- fields every message or every MAVLink message carries ---------------------------------------------
WALL_FIELD = "_wall_ns"  #: wall clock, ns since the UNIX epoch, at receipt/send/production
VERDICT_FIELD = "_verdict"  #: a received message's verdict: ACCEPTED or the rejection reason
ACCEPTED = "accepted"
SRC_SYSTEM_FIELD = "_src_system"
SRC_COMPONENT_FIELD = "_src_component"

TIME_CONVENTION = (
    "log_time: vehicle clock ns since boot (simulated time in SITL) at receipt/send/production; "
    "publish_time: the message's own time stamp ns since boot (= log_time where it has none); "
    f"wall clock ns since the UNIX epoch in the field {WALL_FIELD}"
)

SCHEMA_DRAFT = "https://json-schema.org/draft/2020-12/schema"
NUMBER: dict[str, Any] = {"type": ["number", "null"]}  #: a float: NaN/Inf are logged as null
INTEGER: dict[str, Any] = {"type": "integer"}
STRING: dict[str, Any] = {"type": "string"}
BOOLEAN: dict[str, Any] = {"type": "boolean"}


def vector(n: int, item: dict[str, Any] | None = None) -> dict[str, Any]:
    """A fixed-length array of ``n`` items (nullable numbers by default)."""
    return {"type": "array", "items": item or NUMBER, "minItems": n, "maxItems": n}


def object_schema(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    """A channel's JSON Schema: an object with these properties and the wall-clock field."""
    return {
        "$schema": SCHEMA_DRAFT,
        "title": title,
        "type": "object",
        "properties": {**properties, WALL_FIELD: INTEGER},
    }


#: ``/controller``: one record per controller step (angles rad, rates rad/s, torques N·m, u in the
#: controller's own unit: N·m for actuator output, rad/s for rates output)
CONTROLLER_FIELDS: dict[str, dict[str, Any]] = {
    "t_ns": INTEGER,
    "dt_s": NUMBER,
    "mode": STRING,
    "angle_error_rad": vector(3),
    "rate_rad_s": vector(3),
    "y": vector(3),
    "d_l": vector(3),
    "u": vector(3),
    "u_sat": vector(3),
    "saturated": vector(3, BOOLEAN),
    "omega0_rad_s": NUMBER,
    "harmonic_gain": NUMBER,  # the cancellation supervisor's gain 0…1 on the band-pass branch (null: none)
    "rotor_speed_rad_s": NUMBER,
    "torque_cmd_nm": vector(3),
    "rate_cmd_rad_s": vector(3),
    "ref_rad": vector(3),
    "altitude_m": NUMBER,
    "altitude_ref_m": NUMBER,
    "thrust_norm": NUMBER,
    "latency_us": NUMBER,
    "deadline_miss": BOOLEAN,
    "skipped": INTEGER,  # HIGHRES_IMU samples conflated into this step's (queued behind it, not answered)
    "hold_us": NUMBER,  # receipt of the sample → this step's command computed (companion clock), µs
    "delay_est_us": NUMBER,  # the step's AttitudeSample.delay_s in µs; null when unknown (lockstep)
    "makeup_nm": vector(3),  # torque added (in torque_cmd_nm) to return what a hold gave the body
}

#: ``/timesync``: after each TIMESYNC answer, the estimate (ns; offset = vehicle clock − companion monotonic
#: clock at the shortest recent round trip; rate = vehicle clock rate / ours; realtime: rate ≈ 1)
TIMESYNC_FIELDS: dict[str, dict[str, Any]] = {
    "rtt_ns": INTEGER,  # this exchange's round trip
    "rtt_min_ns": INTEGER,  # the shortest in the window (its half: the one-way delay)
    "offset_ns": NUMBER,
    "rate": NUMBER,
    "realtime": BOOLEAN,
    # this request's leg (vehicle clock at its arrival − ours when it left) and the legs' line there: what a
    # setpoint's sample-to-effect delay is built on (``arrival_ns``)
    "leg_ns": INTEGER,
    "leg_fit_ns": NUMBER,
}

EVENT_FIELDS: dict[str, dict[str, Any]] = {
    "kind": STRING,
    "text": STRING,
    "fields": {"type": "object", "additionalProperties": True},
}

#: ``/outcome``: how the flight ended (kind: completed/stopped/fault/no_autopilot)
OUTCOME_FIELDS: dict[str, dict[str, Any]] = {
    "kind": STRING,
    "text": STRING,
    "exit_code": INTEGER,
    "phase": STRING,
    "sim_time_s": NUMBER,
}

SITL_TRUTH_FIELDS: dict[str, dict[str, Any]] = {
    "t_ns": INTEGER,
    "quat_wxyz": vector(4),
    "euler_rad": vector(3),
    "rate_rad_s": vector(3),
    "pos_ned_m": vector(3),
    "vel_ned_m_s": vector(3),
    "rotor_speed_rad_s": vector(4),
    "rotor_angle_rad": vector(4),
    "harmonic_torque_nm": vector(3),
    "disturbance_torque_nm": vector(3),
    "payload_kg": NUMBER,
    "armed": BOOLEAN,
    "mode": STRING,
}

#: ``/sitl/applied``: one record per setpoint the SITL applied to its actuators (vehicle clock, µs since
#: boot):
#: ``answers_us`` is the HIGHRES_IMU sample the setpoint answers (its stamp; -1 when it carries none),
#: ``applied_us`` when the SITL applied it, ``delay_us`` their difference (the loop delay seen by the vehicle)
SITL_APPLIED_FIELDS: dict[str, dict[str, Any]] = {
    "kind": STRING,  # "actuator" | "rates" | "attitude"
    "answers_us": INTEGER,
    "applied_us": INTEGER,
    "delay_us": INTEGER,
}

SITL_STATS_FIELDS: dict[str, dict[str, Any]] = {
    "t_ns": INTEGER,
    "rejected": {"type": "object", "additionalProperties": INTEGER},
    **{
        k: INTEGER
        for k in (
            "rejected_total",
            "unhandled",
            "lockstep_timeouts",
            "lockstep_resumes",
            "realtime_overruns",
            "steps",
            "datagrams_in",
            "messages_in",
            "messages_out",
            "send_errors",
        )
    },
}

#: topic -> declared schema (MAVLink topics: :func:`mavlink_schema`)
DECLARED_SCHEMAS: dict[str, dict[str, Any]] = {
    CONTROLLER: object_schema("controller", CONTROLLER_FIELDS),
    EVENTS: object_schema("events", EVENT_FIELDS),
    OUTCOME: object_schema("outcome", OUTCOME_FIELDS),
    SITL_TRUTH: object_schema("sitl.truth", SITL_TRUTH_FIELDS),
    SITL_STATS: object_schema("sitl.stats", SITL_STATS_FIELDS),
    SITL_APPLIED: object_schema("sitl.applied", SITL_APPLIED_FIELDS),
    TIMESYNC: object_schema("timesync", TIMESYNC_FIELDS),
}

_FLOAT_TYPES = frozenset({"float", "double"})


@functools.cache
def mavlink_schema(direction: Direction, name: str) -> dict[str, Any] | None:
    """The declared schema of ``/mavlink/<direction>/<NAME>`` from pymavlink's field types, or None for a
    message this dialect does not know."""
    msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
    cls = mavlink.mavlink_map.get(msg_id) if isinstance(msg_id, int) else None
    if cls is None:
        return None
    props: dict[str, Any] = {}
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # (wire order)
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        base, alen = ftype.split("[")[0], lengths[fname]
        if base == "char":
            props[fname] = STRING
            continue
        item = NUMBER if base in _FLOAT_TYPES else INTEGER
        props[fname] = vector(alen, item) if alen > 0 else item
    props[SRC_SYSTEM_FIELD] = INTEGER
    props[SRC_COMPONENT_FIELD] = INTEGER
    if direction == "in":
        props[VERDICT_FIELD] = STRING
    return object_schema(f"mavlink.{direction}.{name}", props)


def declared_schema(topic: str) -> dict[str, Any] | None:
    """The declared schema of ``topic``, or None when the topic has none (its schema is then built from its
    first message with numbers nullable: see ``writer.infer_json_schema``)."""
    found = DECLARED_SCHEMAS.get(topic)
    if found is not None:
        return found
    if topic.startswith(MAVLINK_PREFIX):
        parts = topic[len(MAVLINK_PREFIX) :].split("/")
        if len(parts) == 2 and parts[0] in ("in", "out"):
            return mavlink_schema(parts[0], parts[1])
    return None
