use clap::Parser;

fn main() -> std::process::ExitCode {
    dualcam_runtime::init_logging();
    match dualcam_relay::run_source(dualcam_relay::SourceArgs::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dualcam-relay-source: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
