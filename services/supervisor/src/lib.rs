//! The supervisor: [`manifest`] (the launch manifest, checked whole before anything starts)
//! [`run`] (starting, watching, restarting and stopping the set; `dualcam up`) and [`swap`]
//! (hot swap of a flying controller).

pub mod manifest;
pub mod run;
pub mod swap;
