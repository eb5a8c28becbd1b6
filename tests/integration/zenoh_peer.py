"""A Zenoh peer of the bridge that breaks its rules (issue 42's tests): Zenoh's own Python
binding, in client mode (which sends what it puts whatever the other side declared), with a
host's certificate, puts N samples on each key given. The vehicle's access control must drop
those on keys the host may not publish, and count them.

usage: zenoh_peer.py KEYDIR ENDPOINT N KEY...
"""
import json
import sys
import time

import zenoh


def main():
    keys, endpoint, n, *put_keys = sys.argv[1:]
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("client"))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    tls = "transport/link/tls/"
    for k, v in [
        ("root_ca_certificate", f"{keys}/ca.pem"),
        ("connect_certificate", f"{keys}/host.pem"),
        ("connect_private_key", f"{keys}/host.key"),
        ("enable_mtls", True),
        ("verify_name_on_connect", False),
    ]:
        c.insert_json5(tls + k, json.dumps(v))
    s = zenoh.open(c)
    time.sleep(1.0)
    # a session's put on an undeclared key is sent whatever the other side declared (a
    # declared publisher would wait to hear of a subscriber)
    for _ in range(int(n)):
        for k in put_keys:
            s.put(k, b"\x00" * 40)
        time.sleep(0.01)
    time.sleep(0.5)
    s.close()
    print("put", n, "on each of", len(put_keys), "keys")


main()
