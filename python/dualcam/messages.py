"""The messages a Python service exchanges with the Rust ones, as ctypes structures.

Each mirrors a ``#[repr(C)]`` type of ``ipc_types/src/lib.rs`` field by field, with the
same iceoryx2 type name (``type_name()``), so that iceoryx2 opens the same service for both
languages. They are written here by hand and kept honest by a test
(``tests/integration/python.rs``) that compares every field's name, offset, size and type
with the Rust definitions (``dualcam_ipc::layout``) and fails on any drift.

``python -m dualcam.messages`` prints these layouts as JSON (what the test reads).
"""

import ctypes
import json
import sys

NAME_BYTES = 32
CONTROLLER_STATE_SLOTS = 32

# FlightMode (ipc_types: `FlightMode` as u8)
IDLE, TAKE_OFF, HOVER, CLIMB_DESCEND, LEFT_RIGHT, FORWARD_REVERSE, LAND, FAILSAFE = range(8)
# the ground robot's steps (a Rust controller flies them; a Python law's missions have none)
FOLLOW, LAND_ON = 8, 9
# ControllerKind (as u8); a Python law says it is none of these (`PYTHON`), so that a Rust
# successor seeds its own law from the last command instead of reading foreign slots
PD, BACKSTEPPING, FEEDBACK_LINEARISING = range(3)
PYTHON = 255


class _Message(ctypes.Structure):
    """A message: its iceoryx2 type name is its class attribute ``TYPE_NAME``."""

    TYPE_NAME = ""

    @classmethod
    def type_name(cls) -> str:
        """The iceoryx2 type name (the Rust type's ``#[type_name]``)."""
        return cls.TYPE_NAME


class Trace(_Message):
    """The per-frame latency trace (``dualcam_ipc::Trace``)."""

    TYPE_NAME = "dualcam::Trace@1"
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("capture_ns", ctypes.c_uint64),
        ("publish_ns", ctypes.c_uint64),
        ("tracked_ns", ctypes.c_uint64),
        ("estimated_ns", ctypes.c_uint64),
        ("controlled_ns", ctypes.c_uint64),
        ("transmitted_ns", ctypes.c_uint64),
    ]


class PoseEstimate(_Message):
    """A pose of the estimator (``dualcam_ipc::PoseEstimate``)."""

    TYPE_NAME = "dualcam::PoseEstimate@2"
    _fields_ = [
        ("trace", Trace),
        ("sim_time_ns", ctypes.c_uint64),
        ("method", ctypes.c_uint8),
        ("valid", ctypes.c_uint8),
        ("fallback", ctypes.c_uint8),
        ("quality", ctypes.c_float),
        ("rotation", ctypes.c_double * 9),
        ("position", ctypes.c_double * 3),
        ("velocity", ctypes.c_double * 3),
        ("angular_velocity", ctypes.c_double * 3),
        ("yaw_pitch_roll", ctypes.c_double * 3),
        ("disturbance", ctypes.c_double * 3),
        ("position_std", ctypes.c_float * 3),
        ("vision_age_ms", ctypes.c_float),
    ]


class AttitudeSetpoint(_Message):
    """A command as a flight controller's set-point (``dualcam_ipc::AttitudeSetpoint``)."""

    TYPE_NAME = "dualcam::AttitudeSetpoint@1"
    _fields_ = [
        ("valid", ctypes.c_uint8),
        ("thrust", ctypes.c_double),
        ("roll", ctypes.c_double),
        ("pitch", ctypes.c_double),
        ("yaw_rate", ctypes.c_double),
        ("body_rates", ctypes.c_double * 3),
    ]


class ControlCommand(_Message):
    """A controller's command (``dualcam_ipc::ControlCommand``)."""

    TYPE_NAME = "dualcam::ControlCommand@2"
    _fields_ = [
        ("trace", Trace),
        ("generation", ctypes.c_uint32),
        ("mode", ctypes.c_uint8),
        ("valid", ctypes.c_uint8),
        ("u", ctypes.c_double * 4),
        ("forces", ctypes.c_double * 4),
        ("attitude", AttitudeSetpoint),
    ]


class ControllerState(_Message):
    """What a successor takes over from (``dualcam_ipc::ControllerState``)."""

    TYPE_NAME = "dualcam::ControllerState@2"
    _fields_ = [
        ("generation", ctypes.c_uint32),
        ("kind", ctypes.c_uint8),
        ("mode", ctypes.c_uint8),
        ("last_seq", ctypes.c_uint64),
        ("mission_step", ctypes.c_uint32),
        ("step_elapsed_s", ctypes.c_double),
        ("setpoint", ctypes.c_double * 4),
        ("last_u", ctypes.c_double * 4),
        ("slot_count", ctypes.c_uint32),
        ("slots", ctypes.c_double * CONTROLLER_STATE_SLOTS),
    ]


class Heartbeat(_Message):
    """A service's heartbeat (``dualcam_ipc::Heartbeat``)."""

    TYPE_NAME = "dualcam::Heartbeat@2"
    _fields_ = [
        ("service", ctypes.c_uint8 * NAME_BYTES),
        ("instance", ctypes.c_uint8 * NAME_BYTES),
        ("pid", ctypes.c_uint32),
        ("generation", ctypes.c_uint32),
        ("cycles", ctypes.c_uint64),
        ("deadline_misses", ctypes.c_uint64),
        ("core_requested", ctypes.c_int32),
        ("core_applied", ctypes.c_int32),
        ("priority_requested", ctypes.c_int32),
        ("priority_applied", ctypes.c_int32),
        ("stamp_ns", ctypes.c_uint64),
        ("produced", ctypes.c_uint64),
        ("dropped", ctypes.c_uint64),
        ("seq", ctypes.c_uint64),
    ]


class Promote(_Message):
    """The supervisor's promotion of a warm standby (``dualcam_ipc::Promote``)."""

    TYPE_NAME = "dualcam::Promote@1"
    _fields_ = [
        ("pid", ctypes.c_uint32),
        ("id", ctypes.c_uint32),
        ("stamp_ns", ctypes.c_uint64),
    ]


MESSAGES = [Trace, PoseEstimate, AttitudeSetpoint, ControlCommand, ControllerState, Heartbeat, Promote]

_SCALARS = {
    ctypes.c_uint8: "u8",
    ctypes.c_uint32: "u32",
    ctypes.c_uint64: "u64",
    ctypes.c_int32: "i32",
    ctypes.c_float: "f32",
    ctypes.c_double: "f64",
}


def rust_spelling(t) -> str:
    """The Rust spelling of a ctypes field type: ``u64``, ``[f64; 3]``, ``Trace``."""
    if t in _SCALARS:
        return _SCALARS[t]
    if issubclass(t, ctypes.Array):
        return f"[{rust_spelling(t._type_)}; {t._length_}]"
    return t.__name__


def fixed_name(text: str) -> "ctypes.Array":
    """A NUL-padded name field (``NAME_BYTES``), as ``dualcam_ipc::fixed_name`` makes one."""
    raw = text.encode()[:NAME_BYTES]
    return (ctypes.c_uint8 * NAME_BYTES)(*raw)


def layouts() -> list:
    """Every message's layout: Rust name, type name, size, alignment and fields."""
    out = []
    for m in MESSAGES:
        fields = []
        for name, t in m._fields_:
            d = getattr(m, name)
            fields.append({"name": name, "offset": d.offset, "size": d.size, "ty": rust_spelling(t)})
        out.append(
            {
                "rust": m.__name__,
                "type_name": m.type_name(),
                "size": ctypes.sizeof(m),
                "align": ctypes.alignment(m),
                "fields": fields,
            }
        )
    return out


if __name__ == "__main__":
    json.dump(layouts(), sys.stdout)
    sys.stdout.write("\n")
