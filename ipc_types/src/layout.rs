//! The byte layouts of the messages another language shares (the Python services of
//! `python/dualcam`): every field's name, offset, size and type as the compiler placed it.
//!
//! Each entry is checked by the compiler against its type: a field renamed or retyped here
//! and not in the struct (or the reverse) fails to build, and so does a field added to the
//! struct and not listed (the destructuring names every field). The test in
//! `tests/integration/python.rs` compares these with the ctypes structures of
//! `python/dualcam/messages.py` and fails on any difference.

use core::mem::{align_of, offset_of, size_of};

use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;

use crate::{
    AttitudeSetpoint, ControlCommand, ControllerState, Heartbeat, PoseEstimate, Promote, Trace,
};

/// One field of a message.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FieldLayout {
    /// The field's name.
    pub name: &'static str,
    /// Bytes from the start of the message.
    pub offset: usize,
    /// Its size in bytes.
    pub size: usize,
    /// Its Rust type as written (`u64`, `[f64; 3]`, `Trace`).
    pub ty: &'static str,
}

/// One message type.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TypeLayout {
    /// The Rust type's name.
    pub rust: &'static str,
    /// Its iceoryx2 type name (`dualcam::PoseEstimate@2`): the two languages must give the
    /// same, or iceoryx2 opens two different services.
    pub type_name: &'static str,
    /// `size_of`, bytes.
    pub size: usize,
    /// `align_of`, bytes.
    pub align: usize,
    /// In declaration order.
    pub fields: Vec<FieldLayout>,
}

/// The layout of `$t`, whose fields are listed with their types.
macro_rules! layout {
    ($t:ident { $($f:ident : $fty:ty),* $(,)? }) => {{
        // every field named (no `..`): a field added to the struct breaks the build here
        #[allow(dead_code)]
        fn exhaustive(v: &$t) {
            let $t { $($f: _),* } = v;
        }
        // every listed type is the field's own
        $( let _: fn(&$t) -> &$fty = |v| &v.$f; )*
        TypeLayout {
            rust: stringify!($t),
            // SAFETY: `type_name` has no precondition; iceoryx2 marks it unsafe because an
            // implementation's name must match its layout, which this module checks.
            type_name: unsafe { <$t as ZeroCopySend>::type_name() },
            size: size_of::<$t>(),
            align: align_of::<$t>(),
            fields: vec![$(FieldLayout {
                name: stringify!($f),
                offset: offset_of!($t, $f),
                size: size_of::<$fty>(),
                ty: stringify!($fty),
            }),*],
        }
    }};
}

/// The messages of a Python controller or estimator, in the order of
/// `python/dualcam/messages.py`.
pub fn layouts() -> Vec<TypeLayout> {
    vec![
        layout!(Trace {
            seq: u64,
            capture_ns: u64,
            publish_ns: u64,
            tracked_ns: u64,
            estimated_ns: u64,
            controlled_ns: u64,
            transmitted_ns: u64,
        }),
        layout!(PoseEstimate {
            trace: Trace,
            sim_time_ns: u64,
            method: u8,
            valid: u8,
            fallback: u8,
            quality: f32,
            rotation: [f64; 9],
            position: [f64; 3],
            velocity: [f64; 3],
            angular_velocity: [f64; 3],
            yaw_pitch_roll: [f64; 3],
            disturbance: [f64; 3],
            position_std: [f32; 3],
            vision_age_ms: f32,
        }),
        layout!(AttitudeSetpoint {
            valid: u8,
            thrust: f64,
            roll: f64,
            pitch: f64,
            yaw_rate: f64,
            body_rates: [f64; 3],
        }),
        layout!(ControlCommand {
            trace: Trace,
            generation: u32,
            mode: u8,
            valid: u8,
            u: [f64; 4],
            forces: [f64; 4],
            attitude: AttitudeSetpoint,
        }),
        layout!(ControllerState {
            generation: u32,
            kind: u8,
            mode: u8,
            last_seq: u64,
            mission_step: u32,
            step_elapsed_s: f64,
            setpoint: [f64; 4],
            last_u: [f64; 4],
            slot_count: u32,
            slots: [f64; 32],
        }),
        layout!(Heartbeat {
            service: [u8; 32],
            instance: [u8; 32],
            pid: u32,
            generation: u32,
            cycles: u64,
            deadline_misses: u64,
            core_requested: i32,
            core_applied: i32,
            priority_requested: i32,
            priority_applied: i32,
            stamp_ns: u64,
            produced: u64,
            dropped: u64,
            seq: u64,
        }),
        layout!(Promote {
            pid: u32,
            id: u32,
            stamp_ns: u64,
        }),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_layouts_are_those_the_compiler_made() {
        let all = layouts();
        let pose = all.iter().find(|l| l.rust == "PoseEstimate").unwrap();
        assert_eq!(pose.size, size_of::<PoseEstimate>());
        assert_eq!(pose.type_name, "dualcam::PoseEstimate@2");
        // fields in order, none overlapping, all inside the message
        for l in &all {
            let mut end = 0;
            for f in &l.fields {
                assert!(f.offset >= end, "{}.{} overlaps", l.rust, f.name);
                end = f.offset + f.size;
            }
            assert!(end <= l.size, "{}", l.rust);
        }
    }
}
