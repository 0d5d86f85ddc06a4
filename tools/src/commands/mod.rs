//! One module per subcommand.

pub mod calibration_bench;
pub mod demo;
pub mod replay;
pub mod serve;
pub mod simulate;
pub mod spooky;
pub mod status;
