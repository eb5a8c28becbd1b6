"""A controller in Python: poses in, commands out, one generation of a hot-swappable set.

Subclass :class:`Law` with a ``step(est, sp, dt) -> [u1, u2, u3, u4]`` and run it with
:func:`run`; the rest is this module's, and it does what ``dualcam-controller`` does, so the
transmitter, the swap's gate, the latency histograms and the recorder cannot tell the two
apart:

- the attitude set-point a flight controller takes in angle or acro mode, from the law's
  ``tilt_target()`` as the Rust laws give theirs (none for a law without: the command then
  carries none, as the feedback-linearising law's);
- the arguments the supervisor gives a controller (``--mission``, ``--rig``,
  ``--generation``, ``--restore-from``, ``--restore-timeout-ms``; ``--controller`` and
  ``--config`` are refused by name: a Python law is its own);
- the mission, checked by dualcam itself (``dualcam mission FILE --json``: the steps, the
  settings and the rig's vehicle), flown by the mode-based executor of §3.1
  (``services/controller/src/flight.rs``, ported step for step);
- the take-over: with ``--restore-from G`` it waits for generation G's ``ControllerState``
  and continues its mission step, set-point and elapsed time; its own state is published
  after every command for a successor (its ``kind`` is 255, a law dualcam does not know, so
  a Rust successor seeds its own law from the last command);
- each valid pose answered by one ``ControlCommand``: the pose's trace with
  ``controlled_ns`` stamped, this generation, the mode, u inside eq. (32) and the rotor
  forces; a pose not newer than one already flown is never stepped twice; an invalid pose
  gets no command (the transmitter's watchdog decides);
- a non-finite u is sent as it is: the swap's gate refuses the generation that sent it (it
  names the seq and the values), and the transmitter drops it.
"""

import argparse
import json
import math
import os
import shutil
import subprocess
from dataclasses import dataclass, field

from . import messages as m
from .service import (
    COMMAND,
    CONTROLLER_STATE,
    LATEST,
    MULTI,
    POSE,
    STREAM,
    Port,
    Service,
    ServiceError,
    main,
    now_ns,
    topic,
)

GROUND_Z = 0.05


@dataclass
class Estimate:
    """What a law sees of a pose (``dualcam_model::estimate::Estimate``)."""

    position: list
    velocity: list
    # roll ψ, pitch θ, yaw φ (eq. 1), rad
    euler: list
    euler_rates: list
    disturbance: list

    @staticmethod
    def of(pose: m.PoseEstimate) -> "Estimate":
        yaw, pitch, roll = list(pose.yaw_pitch_roll)
        return Estimate(
            list(pose.position), list(pose.velocity), [roll, pitch, yaw], list(pose.angular_velocity), list(pose.disturbance)
        )

    def finite(self) -> bool:
        """As the Rust estimate's: the disturbance (zero when not estimated) is not judged."""
        return all(math.isfinite(v) for v in self.position + self.velocity + self.euler + self.euler_rates)


@dataclass
class Setpoint:
    """Where the law should take the vehicle: position (m), velocity feed-forward, yaw."""

    position: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    velocity: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw: float = 0.0
    yaw_rate: float = 0.0


@dataclass
class Vehicle:
    """The rig's vehicle (``QuadParams``) and the input limits of eq. (32)."""

    mass: float
    arm: float
    ix: float
    iy: float
    iz: float
    c: float
    g: float
    fmax: float
    lo: list
    hi: list

    def limit(self, u: list) -> list:
        """u clamped into eq. (32); a non-finite entry is kept as it is, for the gate to see."""
        return [v if not math.isfinite(v) else min(max(v, lo), hi) for v, lo, hi in zip(u, self.lo, self.hi)]

    def forces(self, u: list) -> list:
        """Rotor forces for u (eq. 18 inverted through eq. 13), saturated to [0, Fmax]."""
        t = self.mass * u[0]
        mx = self.arm * self.ix * u[2]
        my = self.arm * self.iy * u[1]
        mz = self.iz * u[3]
        a, b, c = mx / self.arm, my / self.arm, mz / self.c
        f = [(t - a - b + c) / 4, (t - a + b - c) / 4, (t + a + b + c) / 4, (t + a - b - c) / 4]
        return [min(max(x, 0.0), self.fmax) if math.isfinite(x) else 0.0 for x in f]


class Law:
    """A control law: subclass it. ``step`` returns u1..u4 (u1 = T/m in m/s², u2..u4 the
    normalised torques of eq. 18); ``seed`` takes the last command of the controller taken
    over from (its own state is not this law's)."""

    def __init__(self, vehicle: Vehicle):
        self.vehicle = vehicle

    def step(self, est: Estimate, sp: Setpoint, dt: float) -> list:
        raise NotImplementedError

    def seed(self, last_u: list) -> None:
        """Starts from the predecessor's last command."""

    def tilt_target(self):
        """The (roll, pitch) the last step's outer loop asked for, rad: the set-point a flight
        controller's own attitude loop takes in angle mode (Betaflight, a MAVLink autopilot).
        None for a law without such a loop: its commands then carry no attitude set-point,
        and a set whose vehicle link flies angles holds level."""
        return None


# the gains of the attitude set-point (services/controller/src/lib.rs)
YAW_RATE_GAIN = 1.0
ACRO_TILT_GAIN = 5.0


def wrap_angle(a: float) -> float:
    """An angle in (-pi, pi] (``dualcam_model::frames::wrap_angle``)."""
    w = a - 2 * math.pi * math.floor((a + math.pi) / (2 * math.pi))
    return w + 2 * math.pi if w <= -math.pi else w


def attitude_setpoint(cmd, u: list, tilt, est: "Estimate", sp: "Setpoint") -> None:
    """Fills ``cmd.attitude`` as ``dualcam_controller::attitude_setpoint`` does: thrust u1,
    the law's tilt, a yaw rate towards the set-point's yaw, body rates for acro; left invalid
    without a finite tilt."""
    if tilt is None or not all(math.isfinite(x) for x in tilt) or not math.isfinite(u[0]):
        return
    roll, pitch = tilt
    yaw_rate = sp.yaw_rate + YAW_RATE_GAIN * wrap_angle(sp.yaw - est.euler[2])
    a = cmd.attitude
    a.valid, a.thrust, a.roll, a.pitch, a.yaw_rate = 1, u[0], roll, pitch, yaw_rate
    a.body_rates[:] = [ACRO_TILT_GAIN * (roll - est.euler[0]), ACRO_TILT_GAIN * (pitch - est.euler[1]), yaw_rate]


def generation(s: str) -> int:
    """A generation argument: 1 to 2^32 - 1 (a u32, as the Rust controller's)."""
    try:
        g = int(s)
    except ValueError:
        g = 0
    if not 1 <= g < 2**32:
        raise argparse.ArgumentTypeError(f"{s!r}: a generation is a whole number from 1 to {2**32 - 1}")
    return g


def find_dualcam() -> str:
    """The ``dualcam`` binary: ``$DUALCAM_BIN_DIR`` (the supervisor sets it), the
    repository's ``target/release``, then ``PATH``."""
    here = os.path.dirname(os.path.abspath(__file__))
    for d in [os.environ.get("DUALCAM_BIN_DIR"), os.path.join(here, "..", "..", "target", "release")]:
        if d and os.access(os.path.join(d, "dualcam"), os.X_OK):
            return os.path.join(d, "dualcam")
    found = shutil.which("dualcam")
    if found:
        return found
    raise ServiceError(
        "cannot find the dualcam binary to check the mission: build it (cargo build --release) "
        "or set DUALCAM_BIN_DIR to the directory that holds it"
    )


def load_plan(mission: str, rig) -> dict:
    """The checked mission and the rig's vehicle, as ``dualcam mission FILE --json`` gives
    them (dualcam's own checks: a mission it refuses is refused here with its reason)."""
    cmd = [find_dualcam(), "mission", mission, "--json"]
    if rig:
        cmd += ["--rig", rig]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise ServiceError(f"--mission {mission}: {r.stderr.strip()}")
    return json.loads(r.stdout)


class Flight:
    """The mode-based executor of §3.1 in front of a law (``flight.rs``, the same rules)."""

    def __init__(self, plan: dict, law: Law):
        self.settings = plan["settings"]
        self.steps = plan["steps"]
        self.law = law
        self.step_i = 0
        self.elapsed = 0.0
        self.sp = Setpoint()
        self.mode = m.IDLE
        self.last_u = [0.0] * 4
        self.started = False

    def done(self) -> bool:
        return self.step_i >= len(self.steps)

    @staticmethod
    def _ramp(cur: float, target: float, rate: float, dt: float):
        d = target - cur
        if abs(d) <= rate * dt:
            return target, True
        return cur + math.copysign(rate * dt, d), False

    def step(self, est: Estimate, dt: float) -> list:
        s = self.settings
        if not self.started:
            self.sp = Setpoint([est.position[0], est.position[1], est.position[2]], yaw=est.euler[2])
            self.started = True
        dt = dt if math.isfinite(dt) and dt > 0 else 0.0
        if not self.done():
            st = self.steps[self.step_i]
            kind = st["mode"]
            self.mode = st["flight_mode"]
            self.elapsed += dt
            if st.get("yaw") is not None:
                self.sp.yaw, _ = self._ramp(self.sp.yaw, st["yaw"], math.radians(s["yaw_rate_deg"]), dt)

            def settled(axis: int, target: float) -> bool:
                return abs(est.position[axis] - target) < s["position_tolerance"] and abs(est.velocity[axis]) < s["speed_tolerance"]

            axis = {"take-off": 2, "climb-descend": 2, "left-right": 1, "forward-reverse": 0}.get(kind)
            if axis is not None:
                rate = s["climb_rate"] if axis == 2 else s["move_rate"]
                self.sp.position[axis], arrived = self._ramp(self.sp.position[axis], st["target"], rate, dt)
                done = arrived and settled(axis, st["target"])
            elif kind == "hover":
                done = self.elapsed >= st["duration"]
            else:  # land: aim a little below the surface so the vehicle settles onto it
                self.sp.position[2], _ = self._ramp(self.sp.position[2], s["ground_z"] - 0.2, s["land_rate"], dt)
                done = est.position[2] < s["ground_z"] + GROUND_Z and abs(est.velocity[2]) < 0.2
            if done:
                self.step_i += 1
                self.elapsed = 0.0
            elif self.elapsed > st["timeout"] and kind not in ("land", "hover"):
                lands = [i for i, x in enumerate(self.steps) if x["mode"] == "land"]
                if lands and lands[-1] > self.step_i:
                    self.step_i = lands[-1]
                else:
                    self.step_i += 1
                self.elapsed = 0.0
        if self.done():
            self.mode = m.IDLE
            self.last_u = [0.0] * 4
            return self.last_u
        raw = self.law.step(est, self.sp, dt)
        try:
            raw = [float(x) for x in raw]
        except (TypeError, ValueError) as e:
            raise ServiceError(f"the law's step returned {raw!r}: give four numbers u1..u4 ({e})") from e
        if len(raw) != 4:
            raise ServiceError(f"the law's step returned {len(raw)} numbers: give four, u1..u4")
        u = self.law.vehicle.limit(raw)
        self.last_u = u
        return u

    def export(self, generation: int, last_seq: int) -> m.ControllerState:
        st = m.ControllerState(generation=generation, kind=m.PYTHON, mode=self.mode, last_seq=last_seq)
        st.mission_step = self.step_i
        st.step_elapsed_s = self.elapsed
        st.setpoint[:] = [*self.sp.position, self.sp.yaw]
        st.last_u[:] = self.last_u
        st.slot_count = 1
        st.slots[0] = 1.0 if self.started else 0.0
        return st

    def restore(self, st: m.ControllerState) -> None:
        vals = list(st.setpoint) + list(st.last_u) + [st.step_elapsed_s]
        frm = st.generation
        if not all(math.isfinite(v) for v in vals):
            raise ServiceError(f"--restore-from {frm}: controller state holds a non-finite number")
        if st.mission_step > len(self.steps):
            raise ServiceError(
                f"--restore-from {frm}: controller state is at mission step {st.mission_step} but the mission has {len(self.steps)}"
            )
        self.law.seed(list(st.last_u))
        self.started = st.slots[0] != 0.0
        self.step_i = st.mission_step
        self.elapsed = st.step_elapsed_s
        self.sp = Setpoint(list(st.setpoint)[:3], yaw=st.setpoint[3])
        self.mode = st.mode if st.mode <= m.FAILSAFE else m.HOVER
        self.last_u = list(st.last_u)


class ControllerService(Service):
    """Flies a mission from the pose estimates with a law written in Python; one generation."""

    BINARY = "dualcam-controller (Python)"
    SERVICE = "controller"
    LAW = Law

    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--mission", required=True, help="the mission file (TOML)")
        p.add_argument("--rig", default=os.environ.get("DUALCAM_RIG"), help="the rig file (its [vehicle])")
        p.add_argument("--generation", type=generation, default=1)
        p.add_argument("--restore-from", type=generation)
        p.add_argument("--restore-timeout-ms", type=int, default=3000)
        p.add_argument("--pose-topic", default=POSE, type=topic, help="where the poses come from (a filter's topic)")
        p.add_argument("--controller", help=argparse.SUPPRESS)
        p.add_argument("--config", help=argparse.SUPPRESS)

    def __init__(self, a):
        super().__init__(a)
        if a.restore_from == a.generation:
            raise ServiceError(f"--restore-from {a.generation}: a generation cannot take over from itself")
        for flag in ("controller", "config"):
            if getattr(a, flag):
                raise ServiceError(
                    f"--{flag} {getattr(a, flag)}: a Python controller is its own law; "
                    "drop the flag (swap with --python FILE alone)"
                )
        plan = load_plan(a.mission, a.rig)
        v = plan["vehicle"]
        vehicle = Vehicle(**{k: v[k] for k in ("mass", "arm", "ix", "iy", "iz", "c", "g", "fmax", "lo", "hi")})
        self.flight = Flight(plan, self.LAW(vehicle))
        self.last_capture = None
        self.last_out = None
        self.s = {"commands": 0, "invalid_poses": 0, "repeated_poses": 0, "step_us_max": 0.0, "step_us_sum": 0.0}

    def instance(self) -> str:
        return f"controller@{self.args.generation}"

    def generation(self) -> int:
        return self.args.generation

    def inputs(self) -> list:
        return [Port("poses", m.PoseEstimate, self.args.pose_topic, STREAM, deadline_s=0.1)]

    def polled(self) -> list:
        if self.args.restore_from is None:
            return []
        return [Port("predecessor", m.ControllerState, CONTROLLER_STATE, LATEST)]

    def outputs(self) -> list:
        return [Port("commands", m.ControlCommand, COMMAND, MULTI), Port("state", m.ControllerState, CONTROLLER_STATE, LATEST)]

    def opened(self) -> None:
        frm = self.args.restore_from
        if frm is None:
            return

        def probe():
            found = [s for s in self.ports.predecessor.drain() if s.generation == frm]
            return found[-1] if found else None

        st = self.poll_until(self.args.restore_timeout_ms / 1000.0, probe)
        if st is None:
            raise ServiceError(f"--restore-from {frm}: no controller state of generation {frm} within {self.args.restore_timeout_ms} ms")
        self.flight.restore(st)

    def on_poses(self, pose: m.PoseEstimate) -> None:
        t0 = now_ns()
        est = Estimate.of(pose)
        if pose.valid != 1 or not est.finite():
            self.s["invalid_poses"] += 1
            self.dropped += 1
            return
        capture = pose.trace.capture_ns
        if self.last_capture is not None and capture <= self.last_capture:
            self.s["repeated_poses"] += 1
            return
        dt = 1.0 / 30.0
        if self.last_capture is not None:
            d = (capture - self.last_capture) * 1e-9
            if 0.0 < d < 0.5:
                dt = d
        self.last_capture = capture
        u = self.flight.step(est, dt)
        cmd = m.ControlCommand(trace=pose.trace, generation=self.args.generation, mode=self.flight.mode, valid=1)
        cmd.u[:] = u
        cmd.forces[:] = self.flight.law.vehicle.forces(u) if all(math.isfinite(x) for x in u) else [0.0] * 4
        if self.flight.mode != m.IDLE:
            attitude_setpoint(cmd, u, self.flight.law.tilt_target(), est, self.flight.sp)
        cmd.trace.controlled_ns = now_ns()
        self.ports.commands.send(cmd)
        us = (now_ns() - t0) / 1000.0
        self.s["step_us_max"] = max(self.s["step_us_max"], us)
        self.s["step_us_sum"] += us
        state = self.flight.export(self.args.generation, pose.trace.seq)
        self.ports.state.send(state)
        self.s["commands"] += 1
        self.produced += 1

    def summary(self) -> dict:
        n = max(self.s["commands"], 1)
        return {
            "commands": self.s["commands"],
            "invalid_poses": self.s["invalid_poses"],
            "repeated_poses": self.s["repeated_poses"],
            "mission_step": self.flight.step_i,
            "mission_done": self.flight.done(),
            "step_us_mean": round(self.s["step_us_sum"] / n, 1),
            "step_us_max": round(self.s["step_us_max"], 1),
        }


def run(law: type, argv=None) -> int:
    """Runs ``law`` (a :class:`Law` subclass) as a controller service: ``sys.exit(run(MyLaw))``."""
    svc = type(f"{law.__name__}Controller", (ControllerService,), {"LAW": law})
    return main(svc, argv)
