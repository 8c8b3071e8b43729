//! # mesometry-fuzz
//!
//! A stable-Rust fuzz harness for mesometry's file parsers (cargo-fuzz needs nightly and
//! libFuzzer; this runs on the stable toolchain the project builds with).
//!
//! For each target ([`targets::NAMES`]) it starts from a seed corpus — the valid and
//! malformed files under the test-data folders plus files written by mesometry's own
//! writers — and generates structure-aware mutations of them ([`mutate`]). Each execution
//! runs the parser under [`std::panic::catch_unwind`] and measures:
//! - **crashes**: a panic; the input is written to `<out>/<target>/crash-<hash>` with the
//!   panic message beside it (`.txt`);
//! - **hangs**: an execution longer than the timeout (`hang-<hash>`); a watchdog thread
//!   saves the input and ends the process if one runs past 10 × the timeout (≥ 10 s), so an
//!   endless loop is reported, not waited for;
//! - **header-driven allocations**: a counting global allocator ([`alloc`]) records the
//!   largest single allocation and the peak live bytes of each execution; a request above
//!   64 × the input's size + 16 MiB is a finding (`bigalloc-<hash>`). No honest parse of
//!   an input needs more: a header's count can only be trusted as far as the file's size
//!   supports it.
//!
//! Feedback without coverage instrumentation: an input whose outcome (the error message
//! with its numbers and quoted text removed, or "ok") is new is added to the working
//! corpus, so inputs that reach a new check are mutated further.
//!
//! # Example
//! ```
//! use mesometry_fuzz::{fuzz, Config};
//! let dir = tempfile::tempdir().unwrap();
//! let cfg = Config { runs: 300, out_dir: dir.path().to_owned(), ..Config::new("xyz") };
//! let s = fuzz(&cfg).unwrap();
//! assert_eq!(s.executions, 300);
//! assert_eq!(s.crashes, 0);
//! assert_eq!(s.big_allocations, 0);
//! ```
#![warn(missing_docs)]

pub mod abort;
pub mod alloc;
pub mod mutate;
pub mod targets;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashSet;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[global_allocator]
static GLOBAL: alloc::Counting = alloc::Counting;

/// A fuzz run's settings.
#[derive(Debug, Clone)]
pub struct Config {
    /// Target name (one of [`targets::NAMES`]).
    pub target: String,
    /// Executions in all (seeds included).
    pub runs: u64,
    /// RNG seed: the same seed gives the same inputs.
    pub seed: u64,
    /// An execution longer than this is a hang.
    pub timeout: Duration,
    /// Longest generated input, bytes.
    pub max_len: usize,
    /// Where findings are written (`<out_dir>/<target>/…`).
    pub out_dir: PathBuf,
    /// Print progress to stderr.
    pub progress: bool,
}

impl Config {
    /// Defaults for `target`: 10⁶ runs, seed 1, 1 s timeout, inputs ≤ 64 KiB, findings in
    /// the workspace's `target/fuzz-crashes`.
    pub fn new(target: &str) -> Config {
        Config {
            target: target.to_owned(),
            runs: 1_000_000,
            seed: 1,
            timeout: Duration::from_secs(1),
            max_len: 64 * 1024,
            out_dir: targets::workspace_root().join("target/fuzz-crashes"),
            progress: false,
        }
    }
}

/// The figures of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Target name.
    pub target: String,
    /// Executions in all.
    pub executions: u64,
    /// Executions that panicked.
    pub crashes: u64,
    /// Distinct panic messages.
    pub unique_crashes: usize,
    /// Executions over the timeout.
    pub hangs: u64,
    /// Executions with an allocation over the limit.
    pub big_allocations: u64,
    /// Largest single allocation seen, bytes.
    pub max_alloc: usize,
    /// Size of the input that made it, bytes.
    pub max_alloc_input_len: usize,
    /// Largest peak of live bytes of one execution.
    pub max_peak_live: usize,
    /// Slowest execution, ms.
    pub slowest_ms: f64,
    /// Executions per second (wall clock).
    pub exec_per_s: f64,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Seed files.
    pub seed_corpus: usize,
    /// Corpus size at the end (seeds + inputs with a new outcome).
    pub final_corpus: usize,
    /// Distinct outcomes seen.
    pub outcomes: usize,
    /// Executions the parser accepted.
    pub accepted: u64,
    /// Findings written, paths.
    pub findings: Vec<PathBuf>,
    /// The RNG seed.
    pub seed: u64,
    /// The allocation limit's constant term (the limit is 64 × input size + this).
    pub alloc_floor: usize,
}

impl Summary {
    /// The summary as a JSON object.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "target": self.target,
            "executions": self.executions,
            "crashes": self.crashes,
            "unique_crashes": self.unique_crashes,
            "hangs": self.hangs,
            "big_allocations": self.big_allocations,
            "max_alloc_bytes": self.max_alloc,
            "max_alloc_input_len": self.max_alloc_input_len,
            "max_peak_live_bytes": self.max_peak_live,
            "slowest_ms": (self.slowest_ms * 1000.0).round() / 1000.0,
            "exec_per_s": self.exec_per_s.round(),
            "seconds": (self.seconds * 10.0).round() / 10.0,
            "seed_corpus": self.seed_corpus,
            "final_corpus": self.final_corpus,
            "outcomes": self.outcomes,
            "accepted": self.accepted,
            "seed": self.seed,
            "alloc_limit": format!("64 x input + {} MiB", self.alloc_floor >> 20),
            "findings": self.findings.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        })
    }
}

/// FNV-1a, 64 bit: names finding files by their content.
pub fn fnv64(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

/// An outcome's class for corpus feedback: the message after the file name, with
/// numbers and quoted text removed, cut to 64 characters.
pub fn signature(outcome: &targets::Outcome) -> String {
    let msg = match outcome {
        Ok(_) => return "ok".into(),
        Err(m) => m,
    };
    let body = msg.split_once(": ").map_or(msg.as_str(), |(_, b)| b);
    let mut s = String::new();
    let mut in_quote = false;
    for c in body.chars() {
        if c == '"' || c == '\'' {
            in_quote = !in_quote;
            continue;
        }
        if in_quote || c.is_ascii_digit() {
            continue;
        }
        s.push(c);
        if s.len() >= 64 {
            break;
        }
    }
    s
}

static PANIC_MSG: Mutex<Option<String>> = Mutex::new(None);

/// The largest single allocation an execution on `len` input bytes may make, with the
/// default floor of 16 MiB (see [`targets::Target::alloc_floor`]).
pub fn alloc_limit(len: usize) -> usize {
    64 * len + (16 << 20)
}

fn save(dir: &Path, kind: &str, data: &[u8], note: &str) -> PathBuf {
    let _ = std::fs::create_dir_all(dir);
    let p = dir.join(format!("{kind}-{:016x}", fnv64(data)));
    let _ = std::fs::write(&p, data);
    let _ = std::fs::write(p.with_extension("txt"), note);
    p
}

/// Runs the fuzz campaign `cfg` describes.
pub fn fuzz(cfg: &Config) -> Result<Summary, String> {
    let mut target = targets::make(&cfg.target).ok_or_else(|| {
        format!(
            "no target '{}' (targets: {})",
            cfg.target,
            targets::NAMES.join(", ")
        )
    })?;
    fuzz_target(&mut target, cfg)
}

/// Runs the campaign `cfg` describes on `target` (`cfg.target` only names the findings'
/// folder): the entry point for a target built with [`targets::Target::custom`].
pub fn fuzz_target(target: &mut targets::Target, cfg: &Config) -> Result<Summary, String> {
    let seeds: Vec<Vec<u8>> = target
        .seeds
        .iter()
        .filter(|s| !s.is_empty())
        .map(|s| s[..s.len().min(cfg.max_len)].to_vec())
        .collect();
    if seeds.is_empty() {
        return Err(format!("target '{}' has no seed files", cfg.target));
    }
    let dict = mutate::dictionary(&seeds, target.dict_extra);
    let out_dir = cfg.out_dir.join(&cfg.target);
    let _ = std::fs::create_dir_all(&out_dir);
    alloc::set_emergency_path(out_dir.join("bigalloc-current"));
    abort::install(&out_dir.join("abort-current"));

    // Watchdog: saves the input and ends the process on an endless execution.
    let current = Arc::new(Mutex::new(Vec::<u8>::new()));
    let started_ns = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let t0 = Instant::now();
    let hard = (cfg.timeout * 10).max(Duration::from_secs(10));
    let watchdog = {
        let (current, started_ns, stop, out_dir) = (
            current.clone(),
            started_ns.clone(),
            stop.clone(),
            out_dir.clone(),
        );
        std::thread::spawn(move || {
            while !stop.load(Relaxed) {
                std::thread::sleep(Duration::from_millis(100));
                let s = started_ns.load(Relaxed);
                if s != 0 && t0.elapsed().as_nanos() as u64 > s + hard.as_nanos() as u64 {
                    let data = current.lock().map(|d| d.clone()).unwrap_or_default();
                    let p = save(
                        &out_dir,
                        "hang",
                        &data,
                        &format!("execution still running after {hard:?}"),
                    );
                    eprintln!(
                        "mesometry-fuzz: an execution ran past {hard:?}; input saved to {}",
                        p.display()
                    );
                    std::process::exit(3);
                }
            }
        })
    };

    let prev_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|info| {
        let msg = match info.payload().downcast_ref::<&str>() {
            Some(s) => (*s).to_owned(),
            None => info
                .payload()
                .downcast_ref::<String>()
                .cloned()
                .unwrap_or_else(|| "non-string panic".into()),
        };
        let loc = info
            .location()
            .map(|l| format!("{}:{}:{}", l.file(), l.line(), l.column()))
            .unwrap_or_default();
        if let Ok(mut g) = PANIC_MSG.lock() {
            *g = Some(format!("panicked at {loc}: {msg}"));
        }
    }));

    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut corpus = seeds.clone();
    let mut seen: HashSet<String> = HashSet::new();
    let mut crash_msgs: HashSet<String> = HashSet::new();
    let mut s = Summary {
        target: cfg.target.clone(),
        executions: 0,
        crashes: 0,
        unique_crashes: 0,
        hangs: 0,
        big_allocations: 0,
        max_alloc: 0,
        max_alloc_input_len: 0,
        max_peak_live: 0,
        slowest_ms: 0.0,
        exec_per_s: 0.0,
        seconds: 0.0,
        seed_corpus: seeds.len(),
        final_corpus: 0,
        outcomes: 0,
        accepted: 0,
        findings: Vec::new(),
        seed: cfg.seed,
        alloc_floor: target.alloc_floor,
    };
    let mut input = Vec::with_capacity(cfg.max_len + 64);
    let mut last_report = Instant::now();
    while s.executions < cfg.runs {
        let i = s.executions as usize;
        if i < seeds.len() {
            input.clear();
            input.extend_from_slice(&seeds[i]);
        } else {
            // Favour the seeds a third of the time so the corpus's growth does not
            // drown them.
            let base = if rng.random_bool(1.0 / 3.0) {
                &seeds[rng.random_range(0..seeds.len())]
            } else {
                &corpus[rng.random_range(0..corpus.len())]
            };
            let base = base.clone();
            mutate::mutate(&base, &corpus, &dict, &mut rng, cfg.max_len, &mut input);
            if let Some(fix) = target.fixup {
                if rng.random_bool(0.75) {
                    fix(&mut input);
                }
            }
        }
        {
            let mut c = current.lock().map_err(|_| "watchdog lock poisoned")?;
            c.clear();
            c.extend_from_slice(&input);
        }
        abort::set_input(&input);
        let limit = 64 * input.len() + target.alloc_floor;
        started_ns.store(t0.elapsed().as_nanos() as u64 + 1, Relaxed);
        let start = Instant::now();
        alloc::begin(&input, limit);
        let result = catch_unwind(AssertUnwindSafe(|| target.run(&input)));
        let stats = alloc::end();
        let elapsed = start.elapsed();
        started_ns.store(0, Relaxed);
        s.executions += 1;

        let ms = elapsed.as_secs_f64() * 1e3;
        if ms > s.slowest_ms {
            s.slowest_ms = ms;
        }
        if stats.max_single > s.max_alloc {
            s.max_alloc = stats.max_single;
            s.max_alloc_input_len = input.len();
        }
        s.max_peak_live = s.max_peak_live.max(stats.peak_live);
        if elapsed > cfg.timeout {
            s.hangs += 1;
            s.findings.push(save(
                &out_dir,
                "hang",
                &input,
                &format!("{ms:.1} ms (timeout {:?})", cfg.timeout),
            ));
        }
        if stats.over_limit > 0 {
            s.big_allocations += 1;
            let _ = std::fs::remove_file(out_dir.join("bigalloc-current"));
            s.findings.push(save(
                &out_dir,
                "bigalloc",
                &input,
                &format!(
                    "largest allocation {} bytes for a {}-byte input (limit {limit})",
                    stats.max_single,
                    input.len()
                ),
            ));
        }
        match result {
            Err(_) => {
                let msg = PANIC_MSG
                    .lock()
                    .ok()
                    .and_then(|mut g| g.take())
                    .unwrap_or_else(|| "panic".into());
                s.crashes += 1;
                if crash_msgs.insert(msg.clone()) {
                    let p = save(&out_dir, "crash", &input, &msg);
                    eprintln!(
                        "mesometry-fuzz: {}: crash {}: {msg}",
                        cfg.target,
                        p.display()
                    );
                    s.findings.push(p);
                }
            }
            Ok(outcome) => {
                if outcome.is_ok() {
                    s.accepted += 1;
                }
                if seen.insert(signature(&outcome)) && corpus.len() < 4096 && i >= seeds.len() {
                    corpus.push(input.clone());
                }
            }
        }
        if cfg.progress && last_report.elapsed() > Duration::from_secs(10) {
            last_report = Instant::now();
            eprintln!(
                "mesometry-fuzz: {}: {} / {} executions, {:.0}/s, {} crashes, {} big allocations, corpus {}",
                cfg.target,
                s.executions,
                cfg.runs,
                s.executions as f64 / t0.elapsed().as_secs_f64(),
                s.crashes,
                s.big_allocations,
                corpus.len()
            );
        }
    }
    std::panic::set_hook(prev_hook);
    stop.store(true, Relaxed);
    let _ = watchdog.join();
    s.seconds = t0.elapsed().as_secs_f64();
    s.exec_per_s = s.executions as f64 / s.seconds.max(1e-9);
    s.final_corpus = corpus.len();
    s.outcomes = seen.len();
    s.unique_crashes = crash_msgs.len();
    Ok(s)
}

/// What one replayed input did.
#[derive(Debug, Clone)]
pub struct Replay {
    /// The parser's result, or `Err("panic: …")` when it panicked.
    pub outcome: targets::Outcome,
    /// Whether it panicked.
    pub panicked: bool,
    /// Its allocations.
    pub alloc: alloc::AllocStats,
    /// Its wall-clock time.
    pub elapsed: Duration,
}

/// Runs target `name` once on `data` (to reproduce a finding).
pub fn replay(name: &str, data: &[u8]) -> Result<Replay, String> {
    let mut target = targets::make(name).ok_or_else(|| format!("no target '{name}'"))?;
    alloc::set_emergency_path(
        std::env::temp_dir().join(format!("mesometry-fuzz-replay-{}", std::process::id())),
    );
    let start = Instant::now();
    alloc::begin(data, 64 * data.len() + target.alloc_floor);
    let r = catch_unwind(AssertUnwindSafe(|| target.run(data)));
    let stats = alloc::end();
    let elapsed = start.elapsed();
    Ok(match r {
        Ok(outcome) => Replay {
            outcome,
            panicked: false,
            alloc: stats,
            elapsed,
        },
        Err(p) => {
            let msg = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            Replay {
                outcome: Err(format!("panic: {msg}")),
                panicked: true,
                alloc: stats,
                elapsed,
            }
        }
    })
}
