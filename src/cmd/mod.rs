//! One module per subcommand.
pub mod compare;
pub mod demo;
pub mod extract;
pub mod info;
pub mod model;
pub mod part;
pub mod register;
pub mod simulate;
