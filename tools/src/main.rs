//! `dualcam`: the one command line of the project, a subcommand per job.

use std::process::ExitCode;

use clap::{CommandFactory, Parser, Subcommand};

#[cfg(feature = "full")]
mod calibrate;
#[cfg(feature = "full")]
mod cameras;
#[cfg(feature = "full")]
mod chaos;
#[cfg(feature = "full")]
mod colortable;
mod control;
#[cfg(feature = "full")]
mod doctor;
#[cfg(feature = "full")]
mod estimate;
mod head;
mod inspect;
#[cfg(feature = "full")]
mod keys;
mod latency;
mod mission;
mod plot;
#[cfg(feature = "full")]
mod pose_compare;
mod record;
#[cfg(feature = "full")]
mod relay;
mod replay;
#[cfg(feature = "full")]
mod sim;
mod swap;
mod top;
mod topic;
#[cfg(feature = "full")]
mod track;
#[cfg(feature = "full")]
mod tx;
mod up;
mod view;

/// Vision-based control of a quadrotor from two cameras that see each other.
#[derive(Debug, Parser)]
#[command(name = "dualcam", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

// parsed once per process: a variant's size does not matter
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Subcommand)]
enum Cmd {
    /// Start the service set of a manifest (default deploy/sim.toml) and watch it.
    Up(up::UpArgs),
    /// Per service of the running set: pid, state, restarts, core and priority applied, loop rate, misses.
    Status(dualcam_client::run::RunArg),
    /// A full-screen dashboard of the running set: services, latency, flight, events; keys
    /// restart, swap and stop.
    Top(top::TopArgs),
    /// Restart one service of the running set.
    Restart(control::RestartArgs),
    /// Stop the running set.
    Stop(dualcam_client::run::RunArg),
    /// Hot-swap a controller of the running set: shadow, switch at a frame, stop the old one.
    Swap(swap::SwapArgs),
    /// Per-stage and end-to-end latency percentiles of a run, and a percentile plot.
    Latency(latency::LatencyArgs),
    #[cfg(feature = "full")]
    /// Run the two-process 30 Hz frame relay and print its latency summary.
    Relay(relay::RelayArgs),
    #[cfg(feature = "full")]
    /// The deployment's keys for the link between two hosts: `init` a CA, a `host`'s key
    /// and certificate, `check` them.
    Keys(keys::KeysArgs),
    #[cfg(feature = "full")]
    /// Offline lock-step simulation of the paper's scenarios (CSV + PNG).
    Sim(sim::SimArgs),
    #[cfg(feature = "full")]
    /// Build a colour table from labelled samples (simulated frames or image rectangles).
    Colortable(colortable::ColortableArgs),
    #[cfg(feature = "full")]
    /// Calibrate a camera from a chessboard: intrinsics (OpenCV and ROS YAML, the rig's
    /// section), its pose from a board at a known place, or read a calibration.
    Calibrate(calibrate::CalibrateArgs),
    #[cfg(feature = "full")]
    /// The V4L2 cameras here: formats, frame sizes, controls and their values.
    Cameras(cameras::CamerasArgs),
    #[cfg(feature = "full")]
    /// Track colour blobs in videos or images; one JSON line per frame.
    Track(track::TrackArgs),
    #[cfg(feature = "full")]
    /// Reproduce Table 1 and Fig. 12: every pose method on the same noisy observations.
    PoseCompare(pose_compare::PoseCompareArgs),
    #[cfg(feature = "full")]
    /// Estimate poses from `dualcam track` lines of both cameras; one JSON line per frame.
    Estimate(estimate::EstimateArgs),
    /// The running set's topics: list them, measure a rate (hz), print messages (echo).
    Topic(topic::TopicArgs),
    /// What a recording holds: channels, counts, rates, gaps, drops; CSV export; a flight plot.
    Inspect(inspect::InspectArgs),
    /// Replay a recording through the real processes (the replaced ones' topics from the file)
    /// and compare what they make with what was recorded.
    Replay(replay::ReplayArgs),
    /// The live view of a running set (`dualcam up --view`): probe its channels and rates.
    View(view::ViewArgs),
    #[cfg(feature = "full")]
    /// Talk to the transmitter: arm, disarm, switch generation, status.
    Tx(tx::TxArgs),
    /// Point the pan/tilt head by hand (goto, drive, stop) or show where it is.
    Head(head::HeadArgs),
    #[cfg(feature = "full")]
    /// A fault campaign while the set flies (kills, stops, a CPU hog), each fault judged
    /// against its expected outcome; a report in markdown and JSON, exit 1 on a failure.
    Chaos(chaos::ChaosArgs),
    #[cfg(feature = "full")]
    /// Benchmarks that print ratios against a baseline measured in the same run.
    #[command(subcommand)]
    Bench(BenchCmd),
    /// The flight recorder's ring of a running set (`dualcam up --ring S`): `save` writes
    /// the seconds around now.
    Record(record::RecordArgs),
    #[cfg(feature = "full")]
    /// What this machine allows before a real flight: real-time priorities, memory locks,
    /// the PM QoS device, cameras, serial ports, the SITL, /dev/shm, the clock source; each
    /// line a pass, a warning or a failure with its fix (exit 1 on a failure).
    Doctor(doctor::DoctorArgs),
    /// A mission as a controller flies it, checked as the controller checks it, with the
    /// rig's vehicle and the input limits of eq. (32) (`--json` for a controller in Python).
    Mission(mission::MissionArgs),
    /// A shell's completions for dualcam, on stdout: `source <(dualcam completions bash)`,
    /// or into the shell's completion directory.
    Completions {
        /// bash, zsh, fish, elvish or powershell.
        shell: clap_complete::Shell,
    },
    /// A command of the full build, in a build without it (`deploy/setup.sh` builds what
    /// running a set needs first).
    #[cfg(not(feature = "full"))]
    #[command(external_subcommand)]
    NotBuilt(Vec<String>),
}

#[cfg(feature = "full")]
#[derive(Debug, Subcommand)]
enum BenchCmd {
    /// One hop (publish → woken by event → receive) through the harness and raw iceoryx2.
    Ipc(dualcam_bench::ipc::BenchIpcArgs),
    /// Plant and controller step cost, and simulator throughput against real time.
    Sim(dualcam_bench::sim::BenchSimArgs),
    /// Our tracker against the OpenCV baseline and the memory-bandwidth bound.
    Tracker(dualcam_bench::tracker::BenchTrackerArgs),
    /// µs per estimate of every pose method.
    Pose(pose_compare::BenchPoseArgs),
    /// The whole sim set: latency against its measured lower bound, unthrottled headroom,
    /// pinned + SCHED_FIFO against unpinned.
    Pipeline(dualcam_bench::pipeline::BenchPipelineArgs),
    /// The supervisor's start-up time per service and its reaction to a hung (SIGSTOP) and a
    /// killed service, over repeated starts of a manifest.
    Supervisor(dualcam_bench::supervisor::BenchSupervisorArgs),
    /// Each service killed and frozen in turn while the vehicle hovers, then the supervisor:
    /// time to a flying replacement and the vehicle's deviation against the hover's own.
    Recovery(dualcam_bench::recovery::BenchRecoveryArgs),
    /// Warm standbys against cold restarts, same run: each of the controller, the estimator
    /// and the trackers killed N times; time to the first command after the kill, frames
    /// missed, the vehicle's deviation; the standbys' cost in latency and CPU.
    Failover(dualcam_bench::failover::BenchFailoverArgs),
    /// The realism hover through vision dropouts (cameras frozen, a blob occluded), fused
    /// with the IMU against vision-only, same seeds, lock-step: failsafe entries, deviation
    /// against the hold's own, re-convergence, refusals.
    Dropout(dualcam_bench::dropout::BenchDropoutArgs),
    /// The paper's §6 plan: the quadrotor follows the robot that carries the ground camera
    /// and lands on it while it drives, over seeds at each speed against the still robot,
    /// lock-step: following error, landing error, touchdown speed, landings, aborts.
    Marsupial(dualcam_bench::marsupial::BenchMarsupialArgs),
    /// The live view's cost to the loop: end-to-end p50/p99 with a Foxglove client
    /// attached against without, same run.
    View(dualcam_bench::view::BenchViewArgs),
    /// The pan/tilt set's mission flown with the head following and with it fixed: mission
    /// done or failsafe, the pose error with the head moving against still, the tracking
    /// error.
    Pantilt(dualcam_bench::pantilt::BenchPantiltArgs),
    /// One synthetic five-stage pipeline (frame → blobs → pose → command → actuation) on
    /// dualcam's runtime, raw iceoryx2 and dora-rs in the same run: per hop and end to end,
    /// CPU per process, the ratios to dualcam.
    Peers(dualcam_bench::peers::BenchPeersArgs),
    /// The bridge's cross-host hop against raw Zenoh, and the two-host set's end to end
    /// against the one-host set's (root: between two network namespaces).
    Bridge(dualcam_bench::bridge::BenchBridgeArgs),
    /// A controller written in Python against the Rust PD in one run: end to end and the
    /// controller's stage p50/p99, CPU, and the missed cycles of swaps Rust ↔ Python.
    Python(dualcam_bench::python::BenchPythonArgs),
    /// The flight recorder's ring: the hover's end-to-end p50/p99 with a ring against
    /// without (sets before and after, same run), the recorder's memory and what it held.
    Ring(dualcam_bench::ring::BenchRingArgs),
    /// One stage of `bench peers` (started by it).
    #[command(hide = true)]
    PeerStage {
        #[command(flatten)]
        common: dualcam_runtime::service::CommonArgs,
        #[command(flatten)]
        args: dualcam_bench::peers::PeerStageArgs,
    },
}

fn main() -> ExitCode {
    dualcam_runtime::init_logging();
    let cli = Cli::parse();
    let result = match cli.command {
        #[cfg(feature = "full")]
        Cmd::Relay(a) => relay::run(a),
        #[cfg(feature = "full")]
        Cmd::Keys(a) => keys::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Ipc(a)) => dualcam_bench::ipc::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Bridge(a)) => dualcam_bench::bridge::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Python(a)) => dualcam_bench::python::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Ring(a)) => dualcam_bench::ring::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Sim(a)) => dualcam_bench::sim::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Tracker(a)) => dualcam_bench::tracker::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Pose(a)) => pose_compare::bench(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Pipeline(a)) => dualcam_bench::pipeline::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Supervisor(a)) => dualcam_bench::supervisor::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Recovery(a)) => dualcam_bench::recovery::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Dropout(a)) => dualcam_bench::dropout::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Marsupial(a)) => dualcam_bench::marsupial::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Failover(a)) => dualcam_bench::failover::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::View(a)) => dualcam_bench::view::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Pantilt(a)) => dualcam_bench::pantilt::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::Peers(a)) => dualcam_bench::peers::run(a),
        #[cfg(feature = "full")]
        Cmd::Bench(BenchCmd::PeerStage { common, args }) => {
            dualcam_bench::peers::run_stage(common, args)
        }
        Cmd::View(a) => view::run(a),
        #[cfg(feature = "full")]
        Cmd::Sim(a) => sim::main(a),
        #[cfg(feature = "full")]
        Cmd::Tx(a) => tx::run(a),
        Cmd::Head(a) => head::run(a),
        Cmd::Topic(a) => topic::run(a),
        Cmd::Inspect(a) => inspect::run(a),
        Cmd::Replay(a) => replay::run(a),
        Cmd::Up(a) => up::run(a),
        #[cfg(feature = "full")]
        Cmd::Chaos(a) => chaos::run(a),
        Cmd::Latency(a) => latency::run(a),
        Cmd::Status(a) => control::status(a),
        Cmd::Top(a) => top::run(a),
        Cmd::Restart(a) => control::restart(a),
        Cmd::Stop(a) => control::stop(a),
        Cmd::Swap(a) => swap::run(a),
        #[cfg(feature = "full")]
        Cmd::Estimate(a) => estimate::run(a),
        #[cfg(feature = "full")]
        Cmd::PoseCompare(a) => pose_compare::run(a),
        #[cfg(feature = "full")]
        Cmd::Track(a) => track::run(a),
        #[cfg(feature = "full")]
        Cmd::Colortable(a) => colortable::run(a),
        #[cfg(feature = "full")]
        Cmd::Calibrate(a) => calibrate::run(a),
        #[cfg(feature = "full")]
        Cmd::Cameras(a) => cameras::run(a),
        #[cfg(feature = "full")]
        Cmd::Doctor(a) => doctor::run(a),
        Cmd::Mission(a) => mission::run(a),
        Cmd::Record(a) => record::run(a),
        #[cfg(not(feature = "full"))]
        Cmd::NotBuilt(words) => not_built(words.first().map_or("", String::as_str)),
        Cmd::Completions { shell } => {
            clap_complete::generate(
                shell,
                &mut Cli::command(),
                "dualcam",
                &mut std::io::stdout(),
            );
            Ok(())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dualcam: {}", dualcam_runtime::error_text(&e));
            ExitCode::FAILURE
        }
    }
}

/// In a build without the full feature: a command of the full build is refused with how to
/// build it; any other word is clap's unknown subcommand (with its suggestion), as always.
#[cfg(not(feature = "full"))]
fn not_built(word: &str) -> anyhow::Result<()> {
    const FULL_ONLY: [&str; 13] = [
        "relay",
        "keys",
        "sim",
        "colortable",
        "calibrate",
        "cameras",
        "track",
        "pose-compare",
        "estimate",
        "tx",
        "chaos",
        "bench",
        "doctor",
    ];
    if FULL_ONLY.contains(&word) {
        anyhow::bail!(
            "`dualcam {word}` is not in this build, which holds what running a set needs (deploy/setup.sh builds it first): build every command and service with deploy/setup.sh --all"
        );
    }
    Cli::command()
        .error(
            clap::error::ErrorKind::InvalidSubcommand,
            format!("unrecognized subcommand '{word}'"),
        )
        .exit()
}

#[cfg(test)]
mod cli_tests {
    use super::*;

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn a_run_is_named_before_or_after_the_subcommand() {
        for args in [
            &["dualcam", "head", "--runs", "elsewhere", "state"][..],
            &["dualcam", "head", "state", "--runs", "elsewhere"][..],
        ] {
            let cli = Cli::try_parse_from(args).unwrap_or_else(|e| panic!("{args:?}: {e}"));
            let Cmd::Head(h) = cli.command else {
                panic!("{args:?}: not head");
            };
            assert_eq!(
                h.run.runs,
                std::path::PathBuf::from("elsewhere"),
                "{args:?}"
            );
            assert!(matches!(h.op, head::HeadOp::State), "{args:?}");
        }
    }
}
