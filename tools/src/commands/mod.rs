//! One module per subcommand.

pub mod calibration_bench;
pub mod demo;
pub mod demo_openxr;
pub mod install;
pub mod install_openxr;
pub mod install_steamvr;
pub mod replay;
pub mod serve;
pub mod simulate;
pub mod spooky;
pub mod status;
