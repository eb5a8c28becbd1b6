use clap::Parser;
use dualcam_camera::service;

fn main() -> std::process::ExitCode {
    dualcam_runtime::init_logging();
    let result = service::run(service::CameraArgs::parse());
    dualcam_runtime::finish("dualcam-camera", result)
}
