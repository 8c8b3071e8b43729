//! Shared output helpers: JSON on stdout, progress bars on stderr.
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;

/// Global output settings of one invocation.
#[derive(Debug, Clone, Copy)]
pub struct Context {
    /// `--quiet`: no progress bars.
    pub quiet: bool,
}

impl Context {
    /// A spinner with a message, hidden when stderr is not a terminal or with `--quiet`.
    pub fn spinner(&self, msg: &str) -> ProgressBar {
        if self.quiet || !std::io::stderr().is_terminal() {
            return ProgressBar::hidden();
        }
        let pb = ProgressBar::new_spinner();
        pb.set_style(ProgressStyle::with_template("{spinner} {msg} {elapsed}").expect("static template"));
        pb.set_message(msg.to_owned());
        pb.enable_steady_tick(std::time::Duration::from_millis(120));
        pb
    }
}

impl Context {
    /// A progress bar over `len` steps, hidden when stderr is not a terminal or with `--quiet`.
    pub fn progress(&self, len: u64, msg: &str) -> ProgressBar {
        if self.quiet || !std::io::stderr().is_terminal() {
            return ProgressBar::hidden();
        }
        let pb = ProgressBar::new(len);
        pb.set_style(
            ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} {elapsed} (eta {eta})")
                .expect("static template")
                .progress_chars("=> "),
        );
        pb.set_message(msg.to_owned());
        pb
    }
}

/// Prints one JSON value on stdout (the `--json` contract: nothing else goes there).
pub fn print_json(v: &serde_json::Value) {
    println!("{}", serde_json::to_string_pretty(v).expect("serialising a serde_json::Value cannot fail"));
}
