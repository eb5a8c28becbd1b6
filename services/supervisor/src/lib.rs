//! The supervisor: [`manifest`] (the launch manifest, checked whole before anything starts)
//! [`run`] (starting, watching, restarting and stopping the set; `dualcam up`) and [`swap`]
//! (hot swap of a flying controller); [`qos`] holds the CPUs' wake-up latency while it runs.

pub mod manifest;
pub mod qos;
pub mod run;
pub mod swap;
