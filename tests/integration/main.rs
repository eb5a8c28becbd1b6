//! Integration tests: they start the real binaries, each test on its own iceoryx2 prefix and
//! root, and leave no process and no shared memory behind.
//!
//! The service binaries must be built in the same profile first:
//! `cargo build --release --workspace --bins && cargo test --release --workspace`.

mod bench;
mod estimator;
mod firmware;
mod flight;
mod fusion;
mod fuzz;
mod hardening;
mod head;
mod live;
mod mavlink;
mod peers;
mod python;
mod realcam;
mod realism;
mod record;
mod relay;
mod rendered;
mod robot;
mod shape;
mod simplex;
mod standby;
mod supervisor;
mod swap;
mod tools;
mod transmitter;
mod two_host;
mod util;
mod vision;
mod watch;
