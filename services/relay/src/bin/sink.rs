use clap::Parser;

fn main() -> std::process::ExitCode {
    dualcam_runtime::init_logging();
    let result = dualcam_relay::run_sink(dualcam_relay::SinkArgs::parse());
    dualcam_runtime::finish("dualcam-relay-sink", result)
}
