"""Zenoh peers of the bridge that break its rules (issue 42's tests), with Zenoh's own Python
binding in client mode over the link the bridges speak (mutual TLS over QUIC).

  zenoh_peer.py put KEYDIR ENDPOINT N KEY...
      with a host's certificate, puts N samples on each key given (a client sends what it
      puts whatever the other side declared); the vehicle's access control must drop those
      on keys the host may not publish, and count them.
  zenoh_peer.py knock CA ENDPOINT TRIES
      trusts the deployment's CA but presents no certificate of its own, TRIES times; the
      listener must refuse every handshake. Prints `read` if a session ever opened.
"""
import json
import sys
import time

import zenoh

TLS = "transport/link/tls/"


def config(endpoint, tls):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("client"))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    for k, v in tls:
        c.insert_json5(TLS + k, json.dumps(v))
    return c


def put(keys, endpoint, n, *put_keys):
    s = zenoh.open(
        config(
            endpoint,
            [
                ("root_ca_certificate", f"{keys}/ca.pem"),
                ("connect_certificate", f"{keys}/host.pem"),
                ("connect_private_key", f"{keys}/host.key"),
                ("enable_mtls", True),
                ("verify_name_on_connect", False),
            ],
        )
    )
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


def knock(ca, endpoint, tries):
    for _ in range(int(tries)):
        c = config(
            endpoint,
            [("root_ca_certificate", ca), ("verify_name_on_connect", False)],
        )
        # one attempt a try, given up after 2 s
        c.insert_json5("connect/timeout_ms", "2000")
        c.insert_json5("connect/exit_on_failure", "true")
        try:
            s = zenoh.open(c)
        except Exception as e:  # zenoh.ZError: no link could be opened
            print("refused", type(e).__name__, str(e).splitlines()[0] if str(e) else "")
            continue
        print("read: a session opened without a certificate")
        s.close()


{"put": put, "knock": knock}[sys.argv[1]](*sys.argv[2:])
