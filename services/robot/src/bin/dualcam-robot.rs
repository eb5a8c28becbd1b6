fn main() -> std::process::ExitCode {
    dualcam_runtime::service::main::<dualcam_robot::service::RobotService>()
}
