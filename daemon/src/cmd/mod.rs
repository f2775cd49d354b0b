//! One module per subcommand.

pub mod batch;
pub mod bench;
pub mod conformance;
pub mod paper;
pub mod ports;
pub mod run;
pub mod serve;
