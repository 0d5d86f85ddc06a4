//! xrfusion's engine: everything that is our own science, with no FFI and no wall clock.
//!
//! Conventions (see the README and `docs/conventions.md`):
//! - Transforms are `a_from_b: Isometry3<f64>`, mapping frame-b coordinates into frame a.
//! - Time is [`time::Timestamp`], i64 nanoseconds on one host-monotonic clock, always passed in.
//! - Units are metres, radians and seconds.
#![forbid(unsafe_code)]

pub mod calibrate;
pub mod correlate;
pub mod eval;
pub mod fusion;
pub mod history;
pub mod math;
pub mod motion;
pub mod pipeline;
pub mod scenario;
pub mod sim;
pub mod skeleton;
pub mod stream;
pub mod time;
