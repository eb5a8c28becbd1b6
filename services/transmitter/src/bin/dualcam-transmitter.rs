use clap::Parser;
use dualcam_transmitter::service;

fn main() -> std::process::ExitCode {
    dualcam_runtime::init_logging();
    let result = service::run(service::TransmitterArgs::parse());
    dualcam_runtime::finish("dualcam-transmitter", result)
}
