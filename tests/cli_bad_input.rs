//! End-to-end: every malformed file of the formats corpus, read through the command line,
//! gives exit code 2 and one error line naming the file — never a panic.
use std::process::Command;

#[test]
fn malformed_corpus_exits_2_naming_the_file() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("formats/tests/data/bad");
    let expected = std::fs::read_to_string(dir.join("EXPECTED.txt")).expect("corpus index");
    let mut n = 0;
    for line in expected.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()) {
        let mut cols = line.split_whitespace();
        let (file, _kind, pos) = (cols.next().unwrap(), cols.next().unwrap(), cols.next().unwrap());
        let path = dir.join(file);
        let o = Command::new(env!("CARGO_BIN_EXE_mesometry")).arg("info").arg(&path).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{file}: {err}");
        assert!(err.contains(&path.display().to_string()), "{file}: error does not name the file: {err}");
        assert!(!err.contains("panicked"), "{file}: {err}");
        // The position the corpus promises appears in the message.
        if let Some(l) = pos.strip_prefix("line:") {
            let l = l.split(',').next().unwrap();
            assert!(err.contains(&format!("line {l}")), "{file}: expected line {l} in: {err}");
        } else if let Some(b) = pos.strip_prefix("byte:") {
            assert!(err.contains(&format!("byte {b}")), "{file}: expected byte {b} in: {err}");
        }
        assert!(o.stdout.is_empty(), "{file}: nothing on stdout on error");
        n += 1;
    }
    assert!(n >= 30, "corpus has {n} files");
}

#[test]
fn info_summarises_a_good_cloud() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.xyz");
    std::fs::write(&p, "# three points in mm\n0 0 0\n1 0 0\n0 2 0.5\n").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_mesometry"))
        .args(["info", "--json", "--cloud-units", "mm"])
        .arg(&p)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["points"], 3);
    assert_eq!(v["bounds_um"][1][1], 2000.0);
    assert_eq!(v["bounds_um"][1][2], 500.0);
}
