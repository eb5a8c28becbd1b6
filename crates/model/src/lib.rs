//! The shared model of the world, below every service: what the processes agree on about
//! the vehicle, the frames, the cameras and the blobs. Service crates depend on this, on
//! `dualcam-ipc` and on `dualcam-runtime`, never on each other.
//!
//! - [`vehicle`]: the paper's parameters and the rotor mixing of eq. (13);
//! - [`frames`]: rotations and Euler angles (W: z up; B: the body, z up);
//! - [`head`]: the ground camera's pan/tilt head: its geometry, its angles at a capture;
//! - [`camera`]: the camera model (intrinsics, distortion, mounting) and the blob layout;
//! - [`color`]: BT.601 colour conversions and relighting a pixel;
//! - [`yuv`]: YUYV images to and from RGB/BGR (the frames' pixel format);
//! - [`estimate`]: what a controller knows of the vehicle;
//! - [`limits`]: the input limits of eq. (32);
//! - [`filter`]: the α–β filter of the estimator's velocities;
//! - [`kind`]: the controller kinds and their one string form;
//! - [`realism`]: the simulation's camera and plant imperfections (`[sim]` of a rig);
//! - [`rig`]: the rig file (`--rig FILE`): cameras, mounting, blobs and vehicle;
//! - [`config`]: the one TOML loader (kebab-case keys, errors with file, line and key).

pub mod camera;
pub mod color;
pub mod config;
pub mod estimate;
pub mod filter;
pub mod frames;
pub mod head;
pub mod kind;
pub mod limits;
pub mod realism;
pub mod rig;
pub mod rover;
pub mod vehicle;
pub mod yuv;

pub use limits::InputLimits;
pub use vehicle::QuadParams;
