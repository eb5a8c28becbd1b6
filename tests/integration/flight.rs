//! The flight (mission, modes and each controller) closed around the simulated plant with
//! perfect sensing: the controllers fly the mission of the paper's §4.2 and hand over
//! mid-flight without a bump. (Here, not in the controller crate: a service crate does not
//! depend on another, and these need the plant.)

use dualcam_controller::flight::Flight;
use dualcam_controller::mission::Mission;
use dualcam_controller::{ControllerKind, Estimate};
use dualcam_ipc::FlightMode;
use dualcam_model::QuadParams;
use dualcam_plant::{Plant, State};

const MISSION: &str = r#"
[[step]]
mode = "take-off"
z = 1.0
[[step]]
mode = "hover"
duration = 1.0
[[step]]
mode = "forward-reverse"
x = 0.4
[[step]]
mode = "left-right"
y = -0.3
[[step]]
mode = "land"
"#;

fn flight(kind: ControllerKind) -> Flight {
    let p = QuadParams::PAPER;
    Flight::new(
        p,
        Mission::parse(MISSION, "t").unwrap(),
        dualcam_controller::make(kind, p),
    )
}

fn fly(kind: ControllerKind, max_s: f64) -> (Flight, Plant, f64) {
    let p = QuadParams::PAPER;
    let mut plant = Plant::new(p, State::at(0.0, 0.0, 0.0), 0.001);
    plant.ground = Some(0.0);
    let mut f = flight(kind);
    let mut max_err: f64 = 0.0;
    let dt = 1.0 / 200.0;
    let mut out = f.step(&plant.state().estimate(), dt);
    let mut t = 0.0;
    while t < max_s && !f.done() {
        for _ in 0..5 {
            plant.step(out.forces);
        }
        t += dt;
        out = f.step(&plant.state().estimate(), dt);
        max_err = max_err.max((plant.state().position - f.setpoint().position).norm());
    }
    (f, plant, max_err)
}

#[test]
fn backstepping_flies_the_whole_mission_and_lands() {
    let (f, plant, max_err) = fly(ControllerKind::Backstepping, 120.0);
    assert!(
        f.done(),
        "mission unfinished at step {} ({:?})",
        f.step_index(),
        plant.state()
    );
    assert!(plant.state().position.z < 0.06);
    // landed near the last horizontal setpoint
    assert!(
        (plant.state().position.x - 0.4).abs() < 0.1
            && (plant.state().position.y + 0.3).abs() < 0.1
    );
    assert!(max_err < 0.5, "tracking error reached {max_err} m");
}

#[test]
fn pd_flies_the_whole_mission_and_lands() {
    let (f, _, _) = fly(ControllerKind::Pd, 120.0);
    assert!(f.done(), "PD mission unfinished at step {}", f.step_index());
}

#[test]
fn restored_controller_continues_without_a_jump() {
    for kind in [ControllerKind::Pd, ControllerKind::Backstepping] {
        let p = QuadParams::PAPER;
        let mut plant = Plant::new(p, State::at(0.0, 0.0, 0.0), 0.001);
        plant.ground = Some(0.0);
        let mut a = flight(kind);
        let dt = 1.0 / 30.0;
        let mut out = a.step(&plant.state().estimate(), dt);
        for _ in 0..150 {
            for _ in 0..33 {
                plant.step(out.forces);
            }
            out = a.step(&plant.state().estimate(), dt);
        }
        assert!(
            a.mode() != FlightMode::Idle && plant.state().position.z > 0.5,
            "mid-flight"
        );
        // stop A mid-flight; B takes over from A's exported state
        let state = a.export(1, 150);
        let mut b = flight(kind);
        b.restore(&state).unwrap();
        for _ in 0..33 {
            plant.step(out.forces);
        }
        let est = plant.state().estimate();
        let ua = a.step(&est, dt);
        let ub = b.step(&est, dt);
        for i in 0..4 {
            assert!(
                (ua.u[i] - ub.u[i]).abs() < 1e-9,
                "{kind:?}: u{} jumps {} → {}",
                i + 1,
                ua.u[i],
                ub.u[i]
            );
        }
        assert_eq!(ua.mode, ub.mode);
    }
}

#[test]
fn a_hover_longer_than_the_default_timeout_is_flown_to_its_end() {
    let p = QuadParams::PAPER;
    let m = "[[step]]\nmode = \"hover\"\nduration = 100.0\n[[step]]\nmode = \"land\"\n";
    let mut f = Flight::new(
        p,
        Mission::parse(m, "t").unwrap(),
        dualcam_controller::make(ControllerKind::Pd, p),
    );
    let est = Estimate::at_rest(0.0, 0.0, 1.0);
    for _ in 0..(99 * 10) {
        f.step(&est, 0.1);
    }
    assert_eq!(f.step_index(), 0, "the hover was cut short");
    for _ in 0..20 {
        f.step(&est, 0.1);
    }
    assert_eq!(f.step_index(), 1, "the hover ended after its duration");
}

#[test]
fn restore_refuses_garbage() {
    let mut f = flight(ControllerKind::Pd);
    let mut s = f.export(1, 0);
    s.setpoint[0] = f64::NAN;
    assert!(f.restore(&s).is_err());
    let mut s = f.export(1, 0);
    s.mission_step = 99;
    assert!(f.restore(&s).is_err());
}
