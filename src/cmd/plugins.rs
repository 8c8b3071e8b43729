//! `mesometry plugins`: the analyses and model importers this mesometry knows — the
//! built-in ones and those of the plugin libraries given with `--plugin PATH` — with
//! their kind, origin, ABI version and description. Loading a library here runs exactly
//! the checks `compare --plugin` runs, so it is also the way to vet a plugin.
use crate::dynamic::{self, LoadedPlugin};
use crate::error::CliError;
use crate::output::{print_json, Context};
use clap::Args;
use mesometry_core::analysis::{PluginOrigin, PluginRegistry};
use serde_json::{json, Value};
use std::path::PathBuf;

/// Arguments of `mesometry plugins`.
#[derive(Debug, Args)]
#[command(after_help = "Examples:\n  \
    mesometry plugins\n  \
    mesometry plugins --plugin target/release/libmesometry_example_dynamic.so --json")]
pub struct PluginsArgs {
    /// A plugin library (.so, .dylib, .dll) to load and list. Repeatable.
    #[arg(long, value_name = "PATH")]
    pub plugin: Vec<PathBuf>,
    /// Print the list as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// One line of the listing.
struct Entry {
    name: String,
    kind: &'static str,
    origin: Option<PathBuf>,
    abi: Option<(u32, u32)>,
    plugin_version: Option<String>,
    extensions: Vec<String>,
    description: String,
}

fn entries(registry: &PluginRegistry, loaded: &[LoadedPlugin]) -> Vec<Entry> {
    let lib_of = |o: &PluginOrigin| match o {
        PluginOrigin::BuiltIn => None,
        PluginOrigin::Dynamic(p) => loaded.iter().find(|l| &l.path == p),
    };
    let origin_of = |o: &PluginOrigin| match o {
        PluginOrigin::BuiltIn => None,
        PluginOrigin::Dynamic(p) => Some(p.clone()),
    };
    let mut v = Vec::new();
    for (a, o) in registry.analyses() {
        let lib = lib_of(o);
        v.push(Entry {
            name: a.name().to_owned(),
            kind: "analysis",
            origin: origin_of(o),
            abi: lib.map(|l| l.abi),
            plugin_version: lib.map(|l| l.version.clone()),
            extensions: Vec::new(),
            description: a.description().to_owned(),
        });
    }
    for (i, o) in registry.importers() {
        let lib = lib_of(o);
        v.push(Entry {
            name: i.name().to_owned(),
            kind: "model importer",
            origin: origin_of(o),
            abi: lib.map(|l| l.abi),
            plugin_version: lib.map(|l| l.version.clone()),
            extensions: i.extensions(),
            description: i.description().to_owned(),
        });
    }
    v
}

/// Runs `mesometry plugins`.
pub fn run(args: &PluginsArgs, _ctx: &Context) -> Result<(), CliError> {
    // The built-in analyses and importers (cmd::analyses, re-exported by compare).
    let mut registry = crate::cmd::compare::builtin_registry();
    let mut loaded = Vec::new();
    for path in &args.plugin {
        loaded.push(dynamic::load(path, &mut registry)?);
    }
    let list = entries(&registry, &loaded);
    if args.json {
        let items: Vec<Value> = list
            .iter()
            .map(|e| {
                json!({
                    "name": e.name,
                    "kind": e.kind,
                    "origin": e.origin.as_ref().map_or_else(|| "built-in".to_owned(), |p| p.display().to_string()),
                    "abi": e.abi.map(|(a, b)| format!("{a}.{b}")),
                    "plugin_version": e.plugin_version,
                    "extensions": e.extensions,
                    "description": e.description,
                })
            })
            .collect();
        let libs: Vec<Value> = loaded
            .iter()
            .map(|l| {
                json!({
                    "path": l.path.display().to_string(),
                    "name": l.name,
                    "version": l.version,
                    "abi": format!("{}.{}", l.abi.0, l.abi.1),
                    "analysis": l.analysis,
                    "importer": l.importer,
                })
            })
            .collect();
        print_json(&json!({
            "host_abi": format!("{}.{}", mesometry_plugin_api::ABI_MAJOR, mesometry_plugin_api::ABI_MINOR),
            "plugins": items,
            "libraries": libs,
        }));
        return Ok(());
    }
    println!("Plugin ABI of this mesometry: {}.{}", mesometry_plugin_api::ABI_MAJOR, mesometry_plugin_api::ABI_MINOR);
    if list.is_empty() {
        println!("No analyses or model importers.");
        return Ok(());
    }
    let origins: Vec<String> = list
        .iter()
        .map(|e| {
            e.origin.as_ref().map_or_else(
                || "built-in".to_owned(),
                |p| match &e.plugin_version {
                    Some(v) if !v.is_empty() => format!("{} (v{v})", p.display()),
                    _ => p.display().to_string(),
                },
            )
        })
        .collect();
    let w = list.iter().map(|e| e.name.chars().count()).max().unwrap_or(0).max(4);
    let wo = origins.iter().map(|o| o.chars().count()).max().unwrap_or(0).max(6);
    println!("{:<w$}  {:<14}  {:<5}  {:<wo$}  DESCRIPTION", "NAME", "KIND", "ABI", "ORIGIN");
    for (e, origin) in list.iter().zip(&origins) {
        let abi = e.abi.map_or_else(|| "-".to_owned(), |(a, b)| format!("{a}.{b}"));
        let mut description = e.description.clone();
        if !e.extensions.is_empty() {
            description = format!("[.{}] {description}", e.extensions.join(", ."));
        }
        println!("{:<w$}  {:<14}  {:<5}  {:<wo$}  {}", e.name, e.kind, abi, origin, description.trim_end());
    }
    Ok(())
}
