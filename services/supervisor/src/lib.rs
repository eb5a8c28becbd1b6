//! The supervisor (`dualcam up`): it launches the service set of a manifest, watches it,
//! restarts what dies, hot-swaps a flying controller, and stops the set in a safe order.
//!
//! - [`manifest`]: the launch manifest, checked whole before anything starts.
//! - [`policy`]: the set and its policy, a state machine with no I/O (start order, heartbeat
//!   deadlines, restarts and backoff, the crash-loop limit, the order of the way down).
//! - [`run`]: the driver: one WaitSet loop that feeds the policy and carries out its actions.
//! - [`control`]: the control service's requests (status, restart, stop, swap).
//! - [`swap`]: the hot swap of a controller, a state machine of its own.
//! - [`envelope`]: the flight envelope a swapped controller keeps on probation.
//! - [`failover`]: a promoted controller standby's switch at the transmitter.
//! - [`stall`]: a stage alive but stuck, found from the loop's messages within frames.
//! - [`metrics`]: tracking error, latency histograms, loop rates, the status line.
//! - [`shutdown`]: the way down and the summary.
//! - [`vehicle`]: whether the vehicle is down, and why; a firmware rebooted in flight.
//! - [`events`]: `events.log`, JSON lines of a typed event enum.
//! - [`notify`]: systemd readiness and watchdog.
//! - [`stale`]: removing what a run whose supervisor died left behind.
//! - [`qos`]: holding the CPUs' wake-up latency while the set runs.

pub mod control;
pub mod envelope;
pub mod events;
pub mod failover;
pub mod graph;
pub mod manifest;
pub mod metrics;
pub mod notify;
pub mod policy;
pub mod probation;
pub mod qos;
pub mod remote;
pub mod run;
pub mod shutdown;
pub mod stale;
pub mod stall;
pub mod standbys;
pub mod swap;
pub mod vehicle;
