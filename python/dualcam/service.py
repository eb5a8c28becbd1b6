"""The shape of a dualcam service, in Python: the mirror of ``dualcam_runtime::Service``.

A service declares its ports (``inputs``, ``polled``, ``outputs``: name, message, topic and
QoS, an input optionally with a deadline), handles each input by a method ``on_<name>``, and
returns its summary. :func:`main` does the rest as the Rust harness does for every binary:

- the arguments every service takes (``--deployment``, ``--iox-root``, ``--iox-prefix``, also
  from ``DUALCAM_DEPLOYMENT``/``DUALCAM_IOX_ROOT``/``DUALCAM_IOX_PREFIX``, or ``--run DIR``, a
  run directory of ``dualcam up`` whose ``ipc.json`` names them; ``--core``,
  ``--priority``; ``--ports``, which prints the ports as JSON and exits, as ``dualcam up
  --dry-run`` asks) beside the service's own;
- the iceoryx2 node named by the instance, every topic a pub-sub service paired with an event
  service of the same name (``dualcam/<deployment>/<topic>``), so a send wakes the
  subscribers' WaitSets, Rust or Python;
- a heartbeat every 100 ms with the loop's counters, which the supervisor watches;
- a WaitSet loop over the inputs, their deadlines (armed by an input's first event, a gap
  longer is one miss) and the heartbeat's interval;
- a clean end on SIGTERM/SIGINT (iceoryx2's termination request): the summary as one JSON
  line on stdout and exit 0; a handler's exception ends the service with the error on stderr
  and exit 1, as a Rust handler's ``Err`` does.
"""

import argparse
import ctypes
import json
import os
import string
import sys
import time
import traceback
from dataclasses import dataclass
from typing import Optional

import iceoryx2 as iox2

from . import messages as m


def now_ns() -> int:
    """CLOCK_MONOTONIC in ns: the clock of every stamp in a trace."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


@dataclass(frozen=True)
class Qos:
    """Queue and port sizes: every opener of a topic asks for the same (``dualcam_runtime::Qos``)."""

    buffer: int
    history: int
    max_publishers: int
    max_subscribers: int
    shared: bool

    def as_json(self) -> dict:
        """As ``--ports`` prints it (the Rust spelling)."""
        return {
            "buffer": self.buffer,
            "history": self.history,
            "max-publishers": self.max_publishers,
            "max-subscribers": self.max_subscribers,
            "shared": self.shared,
        }


# the constants of dualcam_runtime::Qos (the test of the package compares them)
STREAM = Qos(4, 0, 4, 8, False)
MULTI = Qos(8, 0, 6, 8, True)
HEARTBEAT = Qos(64, 0, 32, 8, True)
LATEST = Qos(2, 1, 6, 8, False)

# topics (ipc_types/src/names.rs)
POSE = "pose"
COMMAND = "command"
CONTROLLER_STATE = "controller/state"
HEARTBEAT_TOPIC = "heartbeat"


@dataclass
class Port:
    """One declared port."""

    name: str
    message: type
    topic: str
    qos: Qos
    deadline_s: Optional[float] = None


def topic(s: str) -> str:
    """A topic argument: 1 to 64 of ``[a-z0-9_/-]``, no ``/`` at either end (as the Rust
    services check it)."""
    ok = all(c in string.ascii_lowercase or c in string.digits or c in "_-/" for c in s)
    if not s or len(s) > 64 or not ok or s.startswith("/") or s.endswith("/"):
        raise argparse.ArgumentTypeError(
            f"{s!r} is not a topic: 1 to 64 of a-z 0-9 _ - /, no / at either end (pose, pose/filtered)"
        )
    return s


class ServiceError(Exception):
    """A refusal with its reason (printed as ``<binary>: <reason>``, exit 1)."""


def _service_name(deployment: str, topic: str) -> "iox2.ServiceName":
    return iox2.ServiceName.new(f"dualcam/{deployment}/{topic}")


def _open_pair(node, deployment: str, port: Port):
    name = _service_name(deployment, port.topic)
    try:
        pubsub = (
            node.service_builder(name)
            .publish_subscribe(port.message)
            .subscriber_max_buffer_size(port.qos.buffer)
            .history_size(port.qos.history)
            .max_publishers(port.qos.max_publishers)
            .max_subscribers(port.qos.max_subscribers)
            .enable_safe_overflow(True)
            .open_or_create()
        )
        event = (
            node.service_builder(name)
            .event()
            .max_notifiers(port.qos.max_publishers + 2)
            .max_listeners(port.qos.max_subscribers + 2)
            .open_or_create()
        )
    except Exception as e:  # iceoryx2's errors name the cause; add the topic
        raise ServiceError(
            f"opening {port.topic} ({port.message.__name__}): {e!r}; "
            "is the set's world the one given (--deployment, --iox-root, --iox-prefix)?"
        ) from e
    return pubsub, event


class Subscriber:
    """An input (or a polled port): a subscriber and a listener on the same name."""

    def __init__(self, node, deployment: str, port: Port):
        pubsub, event = _open_pair(node, deployment, port)
        self.port = port
        self.subscriber = pubsub.subscriber_builder().buffer_size(port.qos.buffer).create()
        self.listener = event.listener_builder().create()

    def drain(self) -> list:
        """Every pending message, each a copy (the samples go back at once)."""
        # the events are consumed with the samples, so the WaitSet does not wake again
        self.listener.try_wait()
        out = []
        size = ctypes.sizeof(self.port.message)
        while True:
            sample = self.subscriber.receive()
            if sample is None:
                return out
            v = self.port.message()
            ctypes.memmove(ctypes.addressof(v), sample.payload_ptr, size)
            sample.delete()
            out.append(v)


class Publisher:
    """An output: a publisher and a notifier; every send wakes the subscribers."""

    def __init__(self, node, deployment: str, port: Port):
        pubsub, event = _open_pair(node, deployment, port)
        self.port = port
        self.publisher = pubsub.publisher_builder().create()
        self.notifier = event.notifier_builder().create()

    def send(self, value) -> None:
        """Publishes a copy of ``value`` and notifies."""
        self.publisher.send_copy(value)
        self.notifier.notify()


class Ports:
    """The opened ports, by name (``ports.commands.send(...)``)."""

    def __init__(self, opened: dict):
        self.__dict__.update(opened)


class Service:
    """A dualcam service. Subclass it and give:

    - ``BINARY``: the name it goes by in messages;
    - ``SERVICE``: its kind in the heartbeat (``controller``);
    - ``add_arguments(parser)`` (static), its own arguments;
    - ``__init__(self, args)``: the state, files read and checked (a refusal raises
      :class:`ServiceError` before anything is opened);
    - ``instance(self)``, ``generation(self)``: its heartbeat's identity;
    - ``inputs(self)``, ``polled(self)``, ``outputs(self)``: lists of :class:`Port`;
    - ``on_<input>(self, msg)`` per message of each input, ``missed_<input>(self)`` on a
      deadline's miss (optional);
    - ``opened(self)``: once the ports are open, before the loop (optional);
    - ``summary(self)``: a dict, printed as one JSON line at the end.

    The loop's counters (``self.produced``, ``self.dropped``) travel in the heartbeat.
    """

    BINARY = "dualcam-python"
    SERVICE = "python"

    def __init__(self, args):
        self.args = args
        self.ports: Optional[Ports] = None
        self.node = None
        self.cycles = 0
        self.deadline_misses = 0
        self.produced = 0
        self.dropped = 0

    @staticmethod
    def add_arguments(parser: argparse.ArgumentParser) -> None:
        """The service's own arguments."""

    def instance(self) -> str:
        return self.SERVICE

    def generation(self) -> int:
        return 0

    def inputs(self) -> list:
        return []

    def polled(self) -> list:
        return []

    def outputs(self) -> list:
        return []

    def opened(self) -> None:
        """Runs once the ports are open, before the loop."""

    def summary(self) -> dict:
        return {}

    def declare(self) -> list:
        """The ports as ``--ports`` prints them (the Rust ``PortDecl``)."""

        def decl(p: Port, direction: str) -> dict:
            return {
                "port": p.name,
                "direction": direction,
                "topic": p.topic,
                "message": p.message.__name__,
                "shared": p.qos.shared,
                "qos": p.qos.as_json(),
            }

        return (
            [decl(p, "subscribe") for p in self.inputs()]
            + [decl(p, "subscribe") for p in self.polled()]
            + [decl(p, "publish") for p in self.outputs()]
        )

    def poll_until(self, timeout_s: float, probe):
        """Calls ``probe()`` every 10 ms until it returns something or ``timeout_s`` passes
        (None then); a termination request raises :class:`ServiceError`."""
        end = time.monotonic() + timeout_s
        while True:
            found = probe()
            if found is not None:
                return found
            if time.monotonic() >= end:
                return None
            try:
                self.node.wait(iox2.Duration.from_millis(10))
            except iox2.NodeWaitFailure as e:
                raise ServiceError("terminated while waiting") from e


def _common_parser(cls) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=cls.BINARY, description=(cls.__doc__ or "").strip().split("\n")[0])
    p.add_argument("--deployment", default=os.environ.get("DUALCAM_DEPLOYMENT", "default"))
    p.add_argument("--iox-root", default=os.environ.get("DUALCAM_IOX_ROOT", "/tmp/iceoryx2/"))
    p.add_argument("--iox-prefix", default=os.environ.get("DUALCAM_IOX_PREFIX", "iox2_dualcam_"))
    p.add_argument("--run", help="join the set of this run directory (its ipc.json names the world)")
    p.add_argument("--core", type=int, help="pin the process to this core")
    p.add_argument("--priority", type=int, choices=range(1, 100), metavar="1..99", help="SCHED_FIFO priority")
    p.add_argument("--ports", action="store_true", help="print the ports as JSON and exit")
    p.add_argument("--standby", action="store_true", help=argparse.SUPPRESS)
    cls.add_arguments(p)
    return p


def _join_run(a) -> None:
    """Takes the world of the run directory ``a.run`` (``dualcam up``'s ``ipc.json``)."""
    path = os.path.join(a.run, "ipc.json")
    try:
        with open(path, encoding="utf-8") as f:
            world = json.load(f)
        a.deployment, a.iox_root, a.iox_prefix = world["deployment"], world["iox_root"], world["iox_prefix"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ServiceError(f"--run {a.run}: {path} does not name a run's world ({e!r}); give a run directory of dualcam up") from e


def _config(a) -> "iox2.config.Config":
    cfg = iox2.config.default()
    root = a.iox_root if a.iox_root.endswith("/") else a.iox_root + "/"
    cfg.global_cfg.prefix = iox2.FileName.new(a.iox_prefix)
    cfg.global_cfg.root_path = iox2.Path.new(root)
    return cfg


def _realtime(a, log) -> tuple:
    """Pins and prioritises as asked; a refusal is reported and recorded, never hidden."""
    core_applied, prio_applied = -1, 0
    if a.core is not None:
        try:
            os.sched_setaffinity(0, {a.core})
            core_applied = a.core
        except OSError as e:
            log(f"cannot pin to core {a.core}: {e}")
    if a.priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.priority))
            prio_applied = a.priority
        except OSError as e:
            log(f"SCHED_FIFO priority {a.priority} refused: {e}; running at normal priority")
    return core_applied, prio_applied


def _log(binary: str):
    def log(msg: str) -> None:
        sys.stderr.write(f"{binary}: {msg}\n")
        sys.stderr.flush()

    return log


def main(cls, argv=None) -> int:
    """Runs service ``cls`` until SIGTERM/SIGINT or until it stops itself; returns the exit
    code (``sys.exit(main(MyService))``)."""
    log = _log(cls.BINARY)
    parser = _common_parser(cls)
    a = parser.parse_args(argv)
    try:
        if a.run:
            _join_run(a)
        svc = cls(a)
        if a.ports:
            print(json.dumps(svc.declare()))
            return 0
        if a.standby:
            raise ServiceError("a Python service keeps no warm standby (drop standby = 1 from its manifest entry)")
        return _run(svc, a, log)
    except ServiceError as e:
        log(str(e))
        return 1
    except Exception:  # a handler's error: the service stops, as a Rust handler's Err does
        log("stopped on an error:\n" + traceback.format_exc())
        return 1


def _run(svc: Service, a, log) -> int:
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    instance = svc.instance()
    try:
        node = iox2.NodeBuilder.new().name(iox2.NodeName.new(instance)).config(_config(a)).create(iox2.ServiceType.Ipc)
    except Exception as e:
        raise ServiceError(f"creating node {instance} (root {a.iox_root}, prefix {a.iox_prefix}): {e!r}") from e
    node.try_cleanup_dead_nodes()
    svc.node = node
    core_applied, prio_applied = _realtime(a, log)
    hb = Publisher(node, a.deployment, Port("heartbeat", m.Heartbeat, HEARTBEAT_TOPIC, HEARTBEAT))
    opened = {}
    inputs = []
    for p in svc.inputs():
        s = Subscriber(node, a.deployment, p)
        opened[p.name] = s
        inputs.append(s)
    for p in svc.polled():
        opened[p.name] = Subscriber(node, a.deployment, p)
    for p in svc.outputs():
        opened[p.name] = Publisher(node, a.deployment, p)
    svc.ports = Ports(opened)
    svc.opened()

    beats = 0

    def beat() -> None:
        nonlocal beats
        beats += 1
        h = m.Heartbeat(
            service=m.fixed_name(svc.SERVICE),
            instance=m.fixed_name(instance),
            pid=os.getpid(),
            generation=svc.generation(),
            cycles=svc.cycles,
            deadline_misses=svc.deadline_misses,
            core_requested=-1 if a.core is None else a.core,
            core_applied=core_applied,
            priority_requested=a.priority or 0,
            priority_applied=prio_applied,
            stamp_ns=now_ns(),
            produced=svc.produced,
            dropped=svc.dropped,
            seq=beats,
        )
        hb.send(h)

    waitset = iox2.WaitSetBuilder.new().create(iox2.ServiceType.Ipc)
    guards = []
    for s in inputs:
        if s.port.deadline_s is not None:
            g = waitset.attach_deadline(s.listener, iox2.Duration.from_secs_f64(s.port.deadline_s))
        else:
            g = waitset.attach_notification(s.listener)
        on = getattr(svc, f"on_{s.port.name}", None)
        if on is None:
            raise ServiceError(f"{type(svc).__name__} declares the input {s.port.name!r} but has no handler on_{s.port.name}(self, msg)")
        guards.append((g, s, on, getattr(svc, f"missed_{s.port.name}", None)))
    tick = waitset.attach_interval(iox2.Duration.from_millis(100))
    beat()
    seen = set()
    log(f"{instance} ready (pid {os.getpid()}, deployment {a.deployment})")
    while True:
        notifications, result = waitset.wait_and_process()
        # SIGTERM and SIGINT are termination requests; another signal only interrupts the wait
        if result == iox2.WaitSetRunResult.TerminationRequest:
            exit_label = "terminated"
            break
        for attachment in notifications:
            if attachment.has_event_from(tick):
                beat()
                continue
            for g, s, on, missed in guards:
                if attachment.has_event_from(g):
                    seen.add(s.port.name)
                    msgs = s.drain()
                    if msgs:
                        svc.cycles += 1
                    for msg in msgs:
                        on(msg)
                elif attachment.has_missed_deadline(g) and s.port.name in seen:
                    # a deadline is armed by the input's first event, as the Rust loop's
                    svc.deadline_misses += 1
                    if missed is not None:
                        missed()
    beat()
    out = {"exit": exit_label}
    out.update(svc.summary())
    print(json.dumps(out), flush=True)
    return 0
