use clap::Parser;
use dualcam_plant::service;

fn main() -> std::process::ExitCode {
    dualcam_runtime::init_logging();
    let result = service::run(service::PlantArgs::parse());
    dualcam_runtime::finish("dualcam-plant", result)
}
