//! Property tests of every parser a user's file reaches, and of the transmitter's handling of
//! whatever a peer process publishes: none may panic, whatever the input. Each parser gets
//! 10 000 cases: the shipped files mutated (tokens spliced in at random places: extreme
//! numbers, NaN, quotes, brackets, NUL, long words, non-ASCII; lines dropped and doubled;
//! the text cut short) and random text. Longer runs: `PROPTEST_CASES=1000000 cargo test
//! --release -p dualcam --test integration fuzz::`.

use std::path::Path;

use proptest::prelude::*;

use crate::util::repo;

/// The pieces spliced into a seed.
const TOKENS: &[&str] = &[
    "1e308",
    "-1e308",
    "-1",
    "0",
    "nan",
    "inf",
    "18446744073709551615",
    "-9223372036854775809",
    "1e-320",
    "\"",
    "'",
    "[",
    "]",
    "{",
    "}",
    "=",
    ",",
    "\n",
    "#",
    "[[step]]",
    "[[service]]",
    "\u{0}",
    "ü",
    "🚁",
    "\\",
    "\r\n",
    "true",
    ".",
    "-",
];

/// One edit of a text, as chars (so the result stays UTF-8, as `read_to_string` gives).
#[derive(Debug, Clone)]
enum Edit {
    Insert(f64, usize),
    Delete(f64, usize),
    DropLine(f64),
    DoubleLine(f64),
    Cut(f64),
    Long(f64, usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (0.0..1.0f64, 0..TOKENS.len()).prop_map(|(p, t)| Edit::Insert(p, t)),
        (0.0..1.0f64, 1..8usize).prop_map(|(p, n)| Edit::Delete(p, n)),
        (0.0..1.0f64).prop_map(Edit::DropLine),
        (0.0..1.0f64).prop_map(Edit::DoubleLine),
        (0.5..1.0f64).prop_map(Edit::Cut),
        (0.0..1.0f64, 1..400usize).prop_map(|(p, n)| Edit::Long(p, n)),
    ]
}

fn apply(seed: &str, edits: &[Edit]) -> String {
    let mut c: Vec<char> = seed.chars().collect();
    let at = |p: f64, len: usize| ((p * len as f64) as usize).min(len);
    for e in edits {
        match e {
            Edit::Insert(p, t) => {
                let i = at(*p, c.len());
                c.splice(i..i, TOKENS[*t].chars());
            }
            Edit::Delete(p, n) => {
                let i = at(*p, c.len());
                let j = (i + n).min(c.len());
                c.drain(i..j);
            }
            Edit::Cut(p) => {
                let i = at(*p, c.len());
                c.truncate(i);
            }
            Edit::Long(p, n) => {
                let i = at(*p, c.len());
                c.splice(i..i, std::iter::repeat_n('9', *n));
            }
            Edit::DropLine(p) | Edit::DoubleLine(p) => {
                let text: String = c.iter().collect();
                let mut lines: Vec<&str> = text.lines().collect();
                if lines.is_empty() {
                    continue;
                }
                let i = at(*p, lines.len() - 1);
                if matches!(e, Edit::DropLine(_)) {
                    lines.remove(i);
                } else {
                    lines.insert(i, lines[i]);
                }
                c = lines.join("\n").chars().collect();
            }
        }
    }
    c.into_iter().collect()
}

fn seed(path: &str) -> String {
    std::fs::read_to_string(repo().join(path)).unwrap()
}

/// A mutated seed or random text.
fn input(seeds: Vec<String>) -> impl Strategy<Value = String> {
    let n = seeds.len();
    prop_oneof![
        4 => (0..n, prop::collection::vec(edit(), 1..12))
            .prop_map(move |(s, e)| apply(&seeds[s], &e)),
        1 => ".{0,400}",
    ]
}

fn cases() -> ProptestConfig {
    ProptestConfig {
        cases: std::env::var("PROPTEST_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(10_000),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(cases())]

    #[test]
    fn the_manifest_parser_never_panics(text in input(vec![
        seed("deploy/sim.toml"), seed("deploy/sim-rt.toml"), seed("deploy/hardware.toml"),
    ])) {
        let bin = crate::util::bin("dualcam");
        let _ = dualcam_supervisor::manifest::parse(
            Path::new("fuzz.toml"),
            &text,
            bin.parent().unwrap(),
        );
    }

    #[test]
    fn the_mission_parser_never_panics(text in input(vec![
        seed("deploy/missions/sim.toml"), seed("deploy/missions/hover.toml"),
        seed("deploy/missions/demo.toml"),
    ])) {
        let _ = dualcam_controller::mission::Mission::parse(&text, "fuzz.toml");
    }

    #[test]
    fn the_controller_config_parser_never_panics(text in input(vec![
        seed("deploy/controllers/pd.toml"), seed("deploy/controllers/backstepping-fast.toml"),
    ])) {
        let _ = dualcam_controller::config::ControllerConfig::parse(&text, "fuzz.toml");
    }

    #[test]
    fn the_transmitter_config_parser_never_panics(text in input(vec![
        seed("deploy/transmitter/sim.toml"), seed("deploy/transmitter/hardware.toml"),
    ])) {
        let _ = dualcam_transmitter::config::parse(&text);
    }

    #[test]
    fn the_colour_table_parser_never_panics(text in input(vec![seed("deploy/colors/sim.txt")])) {
        let _ = dualcam_tracker::table::ColorTable::parse(&text, "fuzz.txt");
    }

    #[test]
    fn the_events_log_reader_never_panics(text in input(vec![
        "{\"t\":1.0,\"unix\":2.0,\"event\":\"hung\",\"service\":\"a\",\"pid\":1,\"silent_ms\":3,\"deadline_ms\":1,\"starting\":false}\n{\"t\":1.5,\"event\":\"stop\",\"reason\":\"signal\",\"detail\":null}\n".to_string(),
    ])) {
        let _ = dualcam_supervisor::events::read(&text);
    }

    /// Whatever a peer publishes as a command, the transmitter neither panics nor emits
    /// anything outside the input limits of eq. (32) (but the failsafe's cut) or non-finite.
    #[test]
    fn the_transmitter_emits_only_finite_limited_commands_whatever_it_is_sent(
        cmds in prop::collection::vec((
            0u32..4,
            any::<u64>(),
            prop_oneof![Just(0u64), any::<u64>(), (0u64..40_000_000_000)],
            prop::array::uniform4(prop_oneof![
                any::<f64>(), -1e3..1e3f64, Just(f64::NAN), Just(f64::INFINITY)
            ]),
            0u8..3,
        ), 1..40),
        switches in prop::collection::vec((0u32..4, any::<u64>()), 0..3),
    ) {
        use dualcam_transmitter::arbiter::{Arbiter, ArbiterConfig};
        let p = dualcam_plant::QuadParams::PAPER;
        let mut a = Arbiter::new(p, ArbiterConfig::default(), 1);
        a.set_armed(true);
        for (g, from) in switches {
            let _ = a.switch_at(g, from);
        }
        let limits = *a.limits();
        let mut t = 20.0;
        for (generation, seq, capture_ns, u, valid) in cmds {
            let c = dualcam_ipc::ControlCommand {
                trace: dualcam_ipc::Trace::new(seq, capture_ns),
                generation,
                valid,
                u,
                ..Default::default()
            };
            t += 0.01;
            for out in [a.on_command(&c, t), a.tick(t)].into_iter().flatten() {
                prop_assert!(out.iter().all(|v| v.is_finite()), "{out:?}");
                // within eq. (32), or the failsafe's cut (motors off)
                prop_assert!(limits.contains(&out) || out == [0.0; 4], "outside the limits: {:?}", out);
            }
        }
    }

    /// What `dualcam estimate` and the estimator service do with any observations a tracker
    /// line can carry (any blob number, duplicates, NaN, huge or negative values): every
    /// method returns a pose or an error, never a panic, and an accepted pose is finite.
    #[test]
    fn every_pose_method_survives_any_observations(
        method in prop::sample::select(vec![
            dualcam_estimator::Method::TwoCamera,
            dualcam_estimator::Method::Direct,
            dualcam_estimator::Method::FourPoint,
            dualcam_estimator::Method::Linear,
            dualcam_estimator::Method::Stereo,
            dualcam_estimator::Method::Joint,
            dualcam_estimator::Method::PnpIppe,
            dualcam_estimator::Method::PnpSqpnp,
        ]),
        ground in prop::collection::vec(obs(), 0..9),
        onboard in prop::collection::vec(obs(), 0..3),
        stereo in prop::collection::vec(obs(), 0..7),
    ) {
        use dualcam_estimator::{Observations, Setup, accept, estimate};
        let o = Observations { ground, onboard, stereo };
        let setup = Setup::default();
        if let Ok(p) = estimate(method, &o, &setup).and_then(|p| accept(&o, &setup.rig, p)) {
            prop_assert!(p.0.position.iter().all(|v| v.is_finite()), "{:?}", p.0);
        }
    }
}

/// A blob observation as a `dualcam track` line may give it.
fn obs() -> impl Strategy<Value = dualcam_estimator::Obs> {
    let num = prop_oneof![
        4 => 200.0..440.0f64, 1 => any::<f64>(), 1 => Just(f64::NAN), 1 => -1e6..1e6f64,
    ];
    (
        0u8..8,
        num.clone(),
        num.clone(),
        prop_oneof![4 => 5.0..800.0f64, 1 => any::<f64>()],
    )
        .prop_map(|(number, u, v, area)| dualcam_estimator::Obs { number, u, v, area })
}
