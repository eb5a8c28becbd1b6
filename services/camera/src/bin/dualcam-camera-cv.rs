//! The camera process able to open V4L2 devices and files (see
//! `dualcam_camera::service::register_capture`); `dualcam-camera` execs it for such a source.
fn main() -> std::process::ExitCode {
    dualcam_camera::service::register_capture();
    dualcam_runtime::service::main::<dualcam_camera::service::CameraService>()
}
