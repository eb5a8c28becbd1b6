use clap::Parser;
use dualcam_tracker::service;

fn main() -> std::process::ExitCode {
    dualcam_runtime::init_logging();
    let result = service::run(service::TrackerArgs::parse());
    dualcam_runtime::finish("dualcam-tracker", result)
}
