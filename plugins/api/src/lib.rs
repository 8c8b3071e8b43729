//! # mesometry-plugin-api
//!
//! The stable C ABI through which third-party plugins (feature analyses, model
//! importers) are loaded into mesometry. This crate depends on nothing else in the
//! workspace so a plugin can be built against it alone.
//!
//! The ABI is versioned: a host refuses a plugin whose [`ABI_MAJOR`] differs from its own,
//! and accepts any minor version (minor versions only append fields, guarded by the
//! entry struct's size). The entry struct and the export macro arrive with the plugin
//! issue; the version constants are fixed here first so every plugin agrees on them.
#![warn(missing_docs)]

/// Major ABI version: changes on any incompatible change.
pub const ABI_MAJOR: u32 = 0;
/// Minor ABI version: grows when fields are appended compatibly.
pub const ABI_MINOR: u32 = 1;

/// Whether a plugin built for ABI `major.minor` can be loaded by this host.
///
/// # Example
/// ```
/// use mesometry_plugin_api::{abi_compatible, ABI_MAJOR};
/// assert!(abi_compatible(ABI_MAJOR, 0));
/// assert!(!abi_compatible(ABI_MAJOR + 1, 0));
/// ```
pub fn abi_compatible(major: u32, _minor: u32) -> bool {
    major == ABI_MAJOR
}
