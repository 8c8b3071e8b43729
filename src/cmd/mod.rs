//! One module per subcommand.
pub mod alignment;
pub mod analyses;
pub mod calibrate;
pub mod compare;
pub mod demo;
pub mod extract;
pub mod fit;
pub mod info;
pub mod model;
pub mod part;
pub mod plugins;
pub mod register;
pub mod simulate;
pub mod units;
