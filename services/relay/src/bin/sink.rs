use clap::Parser;

fn main() -> std::process::ExitCode {
    dualcam_runtime::init_logging();
    match dualcam_relay::run_sink(dualcam_relay::SinkArgs::parse()) {
        Ok(summary) => {
            println!("{}", serde_json::to_string(&summary).unwrap_or_default());
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("dualcam-relay-sink: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
