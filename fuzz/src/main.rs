//! `mesometry-fuzz <target> --runs N [--seed S] [--timeout-ms T] [--max-len B] [--out DIR]`:
//! fuzzes one parser and prints the summary as JSON. `mesometry-fuzz --list` names the
//! targets; `mesometry-fuzz <target> --replay FILE` runs one input and prints what it
//! did (outcome, allocations, time). Exit status 1 when anything was found (crash, hang, big allocation), 2 on a
//! usage error.
use mesometry_fuzz::{fuzz, targets, Config};
use std::time::Duration;

fn usage() -> ! {
    eprintln!(
        "usage: mesometry-fuzz <target> --replay FILE\n       mesometry-fuzz <target> [--runs N] [--seed S] [--timeout-ms T] [--max-len BYTES] [--out DIR] [--quiet]\n\
         targets: {}",
        targets::NAMES.join(", ")
    );
    std::process::exit(2)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--list") {
        println!("{}", targets::NAMES.join("\n"));
        return;
    }
    let Some(target) = args.first().filter(|a| !a.starts_with('-')) else {
        usage()
    };
    if args.get(1).map(String::as_str) == Some("--replay") {
        let Some(file) = args.get(2) else { usage() };
        let data = std::fs::read(file).unwrap_or_else(|e| {
            eprintln!("mesometry-fuzz: {file}: {e}");
            std::process::exit(2)
        });
        match mesometry_fuzz::replay(target, &data) {
            Ok(r) => {
                let j = serde_json::json!({
                    "input_len": data.len(),
                    "panicked": r.panicked,
                    "outcome": match &r.outcome { Ok(s) => format!("ok: {s}"), Err(e) => format!("error: {e}") },
                    "max_alloc_bytes": r.alloc.max_single,
                    "peak_live_bytes": r.alloc.peak_live,
                    "over_limit": r.alloc.over_limit,
                    "ms": r.elapsed.as_secs_f64() * 1e3,
                });
                println!("{}", serde_json::to_string_pretty(&j).expect("serialises"));
            }
            Err(e) => {
                eprintln!("mesometry-fuzz: {e}");
                std::process::exit(2)
            }
        }
        return;
    }
    let mut cfg = Config {
        progress: true,
        ..Config::new(target)
    };
    let mut it = args[1..].iter();
    while let Some(a) = it.next() {
        let mut val = || it.next().cloned().unwrap_or_else(|| usage());
        match a.as_str() {
            "--runs" => cfg.runs = val().parse().unwrap_or_else(|_| usage()),
            "--seed" => cfg.seed = val().parse().unwrap_or_else(|_| usage()),
            "--timeout-ms" => {
                cfg.timeout = Duration::from_millis(val().parse().unwrap_or_else(|_| usage()))
            }
            "--max-len" => cfg.max_len = val().parse().unwrap_or_else(|_| usage()),
            "--out" => cfg.out_dir = val().into(),
            "--quiet" => cfg.progress = false,
            _ => usage(),
        }
    }
    match fuzz(&cfg) {
        Ok(s) => {
            println!(
                "{}",
                serde_json::to_string_pretty(&s.to_json()).expect("summary serialises")
            );
            if s.crashes + s.hangs + s.big_allocations > 0 {
                std::process::exit(1);
            }
        }
        Err(e) => {
            eprintln!("mesometry-fuzz: {e}");
            std::process::exit(2);
        }
    }
}
