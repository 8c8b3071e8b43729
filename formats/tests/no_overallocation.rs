//! A header's claim is never trusted for allocation: while the readers parse files whose
//! headers declare 10¹² records (or lists of millions of entries), no single allocation
//! may exceed a small bound. The test binary has its own global allocator, and a single
//! test, so nothing else allocates while it is armed.
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

struct Watching;

static ARMED: AtomicBool = AtomicBool::new(false);
static LARGEST: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Watching {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if ARMED.load(Ordering::Relaxed) {
            LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if ARMED.load(Ordering::Relaxed) {
            LARGEST.fetch_max(new_size, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Watching = Watching;

#[test]
fn huge_declared_counts_allocate_nothing_large() {
    let mut cases: Vec<(&str, Vec<u8>)> = Vec::new();
    for (enc, n) in [("binary_little_endian", "1000000000000"), ("ascii", "1000000000000"), ("binary_big_endian", "18446744073709551615")] {
        let mut d = format!(
            "ply\nformat {enc} 1.0\nelement vertex {n}\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
        )
        .into_bytes();
        d.extend_from_slice(&[0u8; 64]);
        cases.push(("ply", d));
    }
    // Plausible vertex count, but a face list claiming 4·10⁹ indices (uint count).
    let mut d = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
property float z\nelement face 1\nproperty list uint int vertex_indices\nend_header\n"
        .to_vec();
    d.extend_from_slice(&[0u8; 12]);
    d.extend_from_slice(&u32::MAX.to_le_bytes());
    d.extend_from_slice(&[0u8; 40]);
    cases.push(("ply", d));
    cases.push(("ds", b"1000000000000\n1 2 3\n".to_vec()));
    cases.push(("ds", b"18446744073709551615\n1 2 3\n".to_vec()));
    cases.push(("json", br#"{"name": "x", "faces": [], "mesh": {"vertices": [], "triangles": [], "face_ids": [0, 0, 0"#.to_vec()));

    for (kind, data) in &cases {
        LARGEST.store(0, Ordering::Relaxed);
        ARMED.store(true, Ordering::Relaxed);
        let p = Path::new("claim");
        let failed = match *kind {
            "ply" => mesometry_formats::ply::parse_ply(data, p).is_err(),
            "ds" => mesometry_formats::ds::parse_ds(data, p).is_err(),
            _ => mesometry_formats::model_json::parse_model_json(data, p).is_err(),
        };
        ARMED.store(false, Ordering::Relaxed);
        let largest = LARGEST.load(Ordering::Relaxed);
        println!("{kind}: largest allocation {largest} bytes");
        assert!(failed, "{kind} case should be rejected");
        // The parsers' own buffers (ply-rs-bw caps preallocation at 65 536 elements) stay
        // far below 1 MiB; a trusted claim would ask for terabytes.
        assert!(largest < 1 << 20, "{kind}: an allocation of {largest} bytes");
    }
}
