"""A stand-in autopilot for the MAVLink tests, written with pymavlink (PyPI), not our code.

  mavlink_peer.py serve SECONDS   listens on UDP 127.0.0.1 (port 0: the first line printed is
                                  the port), decodes what arrives, answers as an ArduPilot
                                  would: HEARTBEAT, ATTITUDE, SYS_STATUS and RC_CHANNELS at
                                  10 Hz, armed and disarmed by MAV_CMD_COMPONENT_ARM_DISARM
                                  (acknowledged with COMMAND_ACK); after SECONDS it prints a
                                  JSON summary of what it decoded and exits.
  mavlink_peer.py parse FILE      decodes the raw bytes of FILE and prints the same summary.
"""

import json
import socket
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2

MAV_CMD_COMPONENT_ARM_DISARM = 400


class Summary:
    def __init__(self):
        self.counts = {}
        self.bad = 0
        self.senders = set()
        self.targets = set()
        self.arm_commands = []
        self.last_override = None
        self.overrides_armed = 0
        self.last_attitude = None
        self.attitude_targets_thrust = []
        self.heartbeat = None
        self.seq_gaps = 0
        self.last_seq = None

    def take(self, m):
        t = m.get_type()
        if t == "BAD_DATA":
            self.bad += 1
            return
        self.counts[t] = self.counts.get(t, 0) + 1
        self.senders.add((m.get_srcSystem(), m.get_srcComponent()))
        seq = m.get_seq()
        if self.last_seq is not None and seq != (self.last_seq + 1) % 256:
            self.seq_gaps += 1
        self.last_seq = seq
        if t == "HEARTBEAT":
            self.heartbeat = {
                "type": m.type,
                "autopilot": m.autopilot,
                "system_status": m.system_status,
                "mavlink_version": m.mavlink_version,
            }
        elif t == "RC_CHANNELS_OVERRIDE":
            self.targets.add((m.target_system, m.target_component))
            ch = [getattr(m, "chan%d_raw" % i) for i in range(1, 19)]
            self.last_override = ch
            if ch[4] > 1900 and ch[2] > 1100:
                self.overrides_armed += 1
        elif t == "SET_ATTITUDE_TARGET":
            self.targets.add((m.target_system, m.target_component))
            self.last_attitude = {
                "q": list(m.q),
                "thrust": m.thrust,
                "body_yaw_rate": m.body_yaw_rate,
                "type_mask": m.type_mask,
            }
            self.attitude_targets_thrust.append(m.thrust)
        elif t == "COMMAND_LONG":
            self.targets.add((m.target_system, m.target_component))
            if m.command == MAV_CMD_COMPONENT_ARM_DISARM:
                self.arm_commands.append(m.param1)

    def json(self):
        thrust = self.attitude_targets_thrust
        return json.dumps(
            {
                "counts": self.counts,
                "bad_data": self.bad,
                "senders": sorted(self.senders),
                "targets": sorted(self.targets),
                "arm_commands": self.arm_commands,
                "last_override": self.last_override,
                "overrides_armed": self.overrides_armed,
                "last_attitude": self.last_attitude,
                "max_thrust": max(thrust) if thrust else None,
                "heartbeat": self.heartbeat,
                "seq_gaps": self.seq_gaps,
            }
        )


def serve(seconds):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.02)
    print(sock.getsockname()[1], flush=True)
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    s = Summary()
    armed = False
    peer = None
    boot = time.monotonic()
    next_out = boot
    end = boot + seconds
    while time.monotonic() < end:
        try:
            data, peer = sock.recvfrom(65536)
            for m in rx.parse_buffer(data) or []:
                s.take(m)
                if m.get_type() == "COMMAND_LONG" and m.command == MAV_CMD_COMPONENT_ARM_DISARM:
                    armed = m.param1 == 1.0
                    sock.sendto(tx.command_ack_encode(m.command, 0).pack(tx), peer)
        except socket.timeout:
            pass
        now = time.monotonic()
        if peer is not None and now >= next_out:
            next_out = now + 0.1
            base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if armed:
                base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
            state = mavlink2.MAV_STATE_ACTIVE if armed else mavlink2.MAV_STATE_STANDBY
            ms = int((now - boot) * 1000)
            ch = (s.last_override or [0] * 18)[:18]
            out = [
                tx.heartbeat_encode(
                    mavlink2.MAV_TYPE_QUADROTOR,
                    mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base,
                    4,
                    state,
                ),
                tx.attitude_encode(ms, 0.05, -0.02, 1.25, 0.0, 0.0, 0.0),
                tx.sys_status_encode(0, 0, 0, 250, 12600, 150, 87, 0, 0, 0, 0, 0, 0),
                tx.rc_channels_encode(ms, 8, *ch, 255),
            ]
            for m in out:
                sock.sendto(m.pack(tx), peer)
    print(s.json(), flush=True)


def parse(path):
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    s = Summary()
    with open(path, "rb") as f:
        data = f.read()
    for m in rx.parse_buffer(data) or []:
        s.take(m)
    print(s.json(), flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "serve":
        serve(float(sys.argv[2]))
    elif sys.argv[1] == "parse":
        parse(sys.argv[2])
    else:
        sys.exit("usage: mavlink_peer.py serve SECONDS | parse FILE")
