//! One module per subcommand.
pub mod extract;
pub mod info;
pub mod model;
pub mod part;
pub mod simulate;
