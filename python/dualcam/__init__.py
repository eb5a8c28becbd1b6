"""dualcam's Python side: write a controller (or another service) that joins a running set.

- :mod:`dualcam.messages`: the messages, as ctypes structures of the Rust layouts;
- :mod:`dualcam.service`: the service shape (ports, handlers, heartbeat, the loop);
- :mod:`dualcam.controller`: the controller protocol (take-over, generations, traces) and
  the mission executor; a law is a :class:`dualcam.controller.Law`.

See docs/python.md.
"""
