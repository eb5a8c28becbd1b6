//! The supervisor: [`manifest`] (the launch manifest, checked whole before anything starts)
//! and [`run`] (starting, watching, restarting and stopping the set; `dualcam up`).

pub mod manifest;
pub mod run;
