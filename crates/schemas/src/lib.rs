//! What a recording and the live view carry, apart from the processes that write and show
//! them (the recorder, the player, the live view and the supervisor all read it; none of them
//! depends on another for it).
//!
//! - [`topics`]: the channels and schemas of a recording (exact JSON messages with their
//!   JSON Schema, Foxglove's well-known schemas for images, overlays and transforms) and the
//!   message forms;
//! - [`fox`]: Foxglove's messages made from dualcam's (overlays, transforms, latency);
//! - [`clock`]: the messages' monotonic stamps on the realtime clock;
//! - [`settings`]: which frames' images are kept, and the chunk compression.

pub mod clock;
pub mod fox;
pub mod settings;
pub mod topics;
