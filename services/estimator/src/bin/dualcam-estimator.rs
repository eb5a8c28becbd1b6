use clap::Parser;
use dualcam_estimator::service;

fn main() -> std::process::ExitCode {
    dualcam_runtime::init_logging();
    let result = service::run(service::EstimatorArgs::parse());
    dualcam_runtime::finish("dualcam-estimator", result)
}
