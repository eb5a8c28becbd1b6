use clap::Parser;
use dualcam_controller::service;

fn main() -> std::process::ExitCode {
    dualcam_runtime::init_logging();
    let result = service::run(service::ControllerArgs::parse());
    dualcam_runtime::finish("dualcam-controller", result)
}
