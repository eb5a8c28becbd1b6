//! The benchmarks of `dualcam bench …`: each runs what it measures against a baseline run in
//! the same run and prints ratios (`docs/benchmarks.md`); the set-running helpers they share
//! (`set`) and the command line's small utilities (`util`: progress bars, the machine and
//! versions a report names).

pub mod bridge;
pub mod dropout;
pub mod failover;
pub mod ipc;
pub mod marsupial;
pub mod pantilt;
pub mod peers;
pub mod pipeline;
pub mod python;
pub mod recovery;
pub mod ring;
pub mod set;
pub mod sim;
pub mod supervisor;
pub mod tracker;
pub mod util;
pub mod view;
