fn main() -> std::process::ExitCode {
    dualcam_runtime::service::main::<dualcam_tracker::service::TrackerService>()
}
