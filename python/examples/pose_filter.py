#!/usr/bin/env python3
"""A pose filter between the estimator and the controller: poses in from `pose`, out on
`pose/filtered`, where a controller started with `--pose-topic pose/filtered` reads them.

The filter here is a stub to replace with yours (`filter` below): a first-order low-pass
on the velocities, `--alpha 1` passing every pose through untouched. Every pose goes out
with its trace (its `estimated_ns` restamped at the filter's publish, so the controller's
stage in the latency histograms is the controller's alone); an invalid one is passed on
invalid, for the controller to refuse.
"""

import sys

from dualcam import messages as m
from dualcam.service import POSE, STREAM, Port, Service, ServiceError, main, now_ns, topic


class PoseFilter(Service):
    """Filters the estimator's poses for the controller."""

    BINARY = "pose_filter.py"
    SERVICE = "filter"

    @staticmethod
    def add_arguments(p):
        p.add_argument("--alpha", type=float, default=0.7, help="weight of the newest velocity, (0, 1]")
        p.add_argument("--output", type=topic, default="pose/filtered")

    def __init__(self, a):
        super().__init__(a)
        if not 0.0 < a.alpha <= 1.0:
            raise ServiceError(f"--alpha {a.alpha}: give a weight in (0, 1]")
        self.velocity = None
        self.rates = None
        self.forwarded = 0

    def inputs(self):
        return [Port("poses", m.PoseEstimate, POSE, STREAM, deadline_s=0.1)]

    def outputs(self):
        return [Port("filtered", m.PoseEstimate, self.args.output, STREAM)]

    def filter(self, pose):
        """The stub: replace with your filter. Changes `pose` in place."""
        if pose.valid != 1:
            self.velocity = self.rates = None
            return
        a = self.args.alpha
        v, w = list(pose.velocity), list(pose.angular_velocity)
        if self.velocity is not None:
            v = [a * x + (1 - a) * y for x, y in zip(v, self.velocity)]
            w = [a * x + (1 - a) * y for x, y in zip(w, self.rates)]
        self.velocity, self.rates = v, w
        pose.velocity[:] = v
        pose.angular_velocity[:] = w

    def on_poses(self, pose):
        self.filter(pose)
        pose.trace.estimated_ns = now_ns()
        self.ports.filtered.send(pose)
        self.forwarded += 1
        self.produced += 1

    def summary(self):
        return {"forwarded": self.forwarded}


if __name__ == "__main__":
    sys.exit(main(PoseFilter))
