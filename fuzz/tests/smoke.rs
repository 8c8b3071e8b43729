//! The fuzz harness in the test suite: every parser target for a short seeded run (no
//! crash, no hang, no header-driven allocation), the detectors themselves checked on
//! parsers built to fail, and the regression inputs the long runs found.
use mesometry_formats::volume::StackReader;
use mesometry_formats::FormatErrorKind;
use mesometry_fuzz::targets::{self, Target};
use mesometry_fuzz::{alloc, fuzz, fuzz_target, Config};
use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

/// The allocator's counters and the panic hook are process-wide: the tests take turns.
static SERIAL: Mutex<()> = Mutex::new(());

fn config(name: &str, runs: u64, out: &Path) -> Config {
    // A 2 s timeout: the slowest execution of the 10⁶-run campaigns was under 0.2 s, so
    // only a real hang (or a machine stalled for seconds) trips it.
    Config {
        runs,
        seed: 42,
        timeout: Duration::from_secs(2),
        out_dir: out.to_owned(),
        ..Config::new(name)
    }
}

#[test]
fn every_parser_survives_a_seeded_smoke_run() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = tempfile::tempdir().unwrap();
    let mut ran = 0;
    for &name in targets::NAMES {
        if name == "step" {
            continue; // its own test below
        }
        let runs = 2000;
        let s = fuzz(&config(name, runs, out.path())).unwrap_or_else(|e| panic!("{name}: {e}"));
        println!("{}", s.to_json());
        assert_eq!(s.executions, runs, "{name}");
        assert_eq!(s.crashes, 0, "{name}: crashes, inputs in {:?}", s.findings);
        assert_eq!(
            s.big_allocations, 0,
            "{name}: header-driven allocations, inputs in {:?}",
            s.findings
        );
        assert_eq!(s.hangs, 0, "{name}: hangs, inputs in {:?}", s.findings);
        assert!(
            s.max_alloc <= 64 * 64 * 1024 + s.alloc_floor,
            "{name}: {} bytes",
            s.max_alloc
        );
        // The run is not vacuous: seeds reach the parser and are read, mutants are refused.
        assert!(s.accepted > 0, "{name}: nothing was accepted");
        assert!(s.accepted < runs, "{name}: nothing was refused");
        assert!(
            s.outcomes >= 3,
            "{name}: only {} distinct outcomes",
            s.outcomes
        );
        ran += 1;
    }
    assert!(ran >= 13);
}

/// STEP import (truck-stepio, the structure checks, then tessellation of the exact faces
/// at the target's 1 µm) runs ~500 executions a second, slower than the other parsers, so
/// it gets a run of its own with a generous 10 s timeout for a loaded machine.
#[cfg(feature = "step")]
#[test]
fn step_import_survives_a_seeded_smoke_run() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = tempfile::tempdir().unwrap();
    let runs = 400;
    let s = fuzz(&Config {
        timeout: Duration::from_secs(10),
        ..config("step", runs, out.path())
    })
    .unwrap();
    println!("{}", s.to_json());
    assert_eq!(s.executions, runs);
    assert_eq!(s.crashes, 0, "crashes, inputs in {:?}", s.findings);
    assert_eq!(
        s.big_allocations, 0,
        "big allocations, inputs in {:?}",
        s.findings
    );
    assert_eq!(s.hangs, 0, "hangs, inputs in {:?}", s.findings);
    assert!(s.accepted > 0 && s.accepted < runs, "{}", s.accepted);
}

#[test]
fn the_detectors_catch_a_panic_a_header_driven_allocation_and_a_hang() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = tempfile::tempdir().unwrap();

    // A parser that panics on inputs of length 3 mod 7; the 10-byte seed is one.
    let mut t = Target::custom("panics", vec![b"abcdefghij".to_vec()], |d| {
        if d.len() % 7 == 3 {
            panic!("deliberate panic on a {}-byte input", d.len());
        }
        Err("refused".into())
    });
    let s = fuzz_target(&mut t, &config("panics", 200, out.path())).unwrap();
    assert!(s.crashes >= 1 && s.unique_crashes >= 1, "{:?}", s);
    assert!(s.crashes < 200);
    let crash = s
        .findings
        .iter()
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("crash-")
        })
        .expect("crash saved");
    assert_eq!(std::fs::read(crash).unwrap().len() % 7, 3);
    let note = std::fs::read_to_string(crash.with_extension("txt")).unwrap();
    assert!(
        note.contains("deliberate panic on a") && note.contains("smoke.rs"),
        "{note}"
    );

    // A parser that trusts a 4-byte count and reserves it: 100 MiB for a 16-byte input.
    let mut seed = (100u32 << 20).to_le_bytes().to_vec();
    seed.extend_from_slice(b"twelve bytes");
    let mut t = Target::custom("trusting", vec![seed], |d| {
        if d.len() < 4 {
            return Err("short".into());
        }
        let n = u32::from_le_bytes([d[0], d[1], d[2], d[3]]) as usize & 0x0fff_ffff;
        let v: Vec<u8> = Vec::with_capacity(n);
        Ok(format!("reserved {}", v.capacity()))
    });
    let s = fuzz_target(&mut t, &config("trusting", 50, out.path())).unwrap();
    assert!(s.big_allocations >= 1, "{:?}", s);
    assert!(s.max_alloc >= 100 << 20, "{}", s.max_alloc);
    assert_eq!(s.crashes, 0);

    // A parser that takes 30 ms on inputs starting with 's', against a 10 ms timeout.
    let mut t = Target::custom(
        "slow",
        vec![b"slow input".to_vec(), b"fast input".to_vec()],
        |d| {
            if d.first() == Some(&b's') {
                std::thread::sleep(Duration::from_millis(30));
            }
            Ok(String::new())
        },
    );
    let s = fuzz_target(
        &mut t,
        &Config {
            timeout: Duration::from_millis(10),
            ..config("slow", 20, out.path())
        },
    )
    .unwrap();
    assert!(s.hangs >= 1, "{:?}", s);
    assert!(s.slowest_ms >= 30.0);

    // An honest parser on the same inputs: nothing found.
    let mut t = Target::custom("honest", vec![b"abcdefghij".to_vec()], |d| {
        Ok(format!("{} bytes", d.len()))
    });
    let s = fuzz_target(&mut t, &config("honest", 500, out.path())).unwrap();
    assert_eq!((s.crashes, s.hangs, s.big_allocations), (0, 0, 0));
    assert!(s.max_alloc < 1 << 20, "{}", s.max_alloc);
}

/// Found by the 10⁶-execution TIFF campaign: a 283-byte TIFF whose directory entry
/// declares millions of values made the `tiff` crate reserve 84 MB before reading them.
/// Now refused, naming the entry's byte offset, before the crate sees the directory.
#[test]
fn a_tiff_tag_claiming_more_values_than_the_file_holds_is_refused_without_allocating() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fuzz-tiff-tag-count.tif");
    let data = std::fs::read(&path).unwrap();
    alloc::begin(&data, usize::MAX);
    let r = StackReader::open(&path);
    let stats = alloc::end();
    let e = r.err().expect("the file is refused");
    assert_eq!(e.kind(), FormatErrorKind::Malformed, "{e}");
    assert!(e.position().byte().is_some(), "{e}");
    assert!(
        e.to_string().contains("more than the 283-byte file holds"),
        "{e}"
    );
    // A 283-byte file: nothing but buffers of a few KiB (BufReader's 8 KiB) is needed.
    assert!(
        stats.max_single <= 64 * 1024,
        "largest allocation {} bytes",
        stats.max_single
    );
}

/// An input that aborts the process (a stack overflow, `abort()` in native code) is
/// beyond `catch_unwind`: the `SIGABRT` handler writes it to `abort-current` before the
/// process dies. The test runs itself as a child whose parser aborts on inputs starting
/// with "A", and checks the file the child left.
#[cfg(unix)]
#[test]
fn an_aborting_input_is_written_out_before_the_process_dies() {
    const CHILD: &str = "MESOMETRY_FUZZ_ABORT_CHILD";
    if let Ok(dir) = std::env::var(CHILD) {
        let mut t = Target::custom("aborts", vec![b"fine".to_vec(), b"Abort here".to_vec()], |d| {
            if d.first() == Some(&b'A') {
                std::process::abort();
            }
            Ok(String::new())
        });
        let _ = fuzz_target(&mut t, &config("aborts", 10, Path::new(&dir)));
        unreachable!("the second seed aborts");
    }
    let out = tempfile::tempdir().unwrap();
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "an_aborting_input_is_written_out_before_the_process_dies", "--nocapture", "--test-threads=1"])
        .env(CHILD, out.path())
        .status()
        .unwrap();
    use std::os::unix::process::ExitStatusExt;
    assert_eq!(status.signal(), Some(libc::SIGABRT), "{status:?}");
    let saved = std::fs::read(out.path().join("aborts/abort-current")).expect("abort-current written");
    assert_eq!(saved, b"Abort here");
}
