//! One module per subcommand.

pub mod demo;
pub mod simulate;
pub mod spooky;
