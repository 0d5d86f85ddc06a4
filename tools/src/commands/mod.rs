//! One module per subcommand.

pub mod calibration_bench;
pub mod demo;
pub mod simulate;
