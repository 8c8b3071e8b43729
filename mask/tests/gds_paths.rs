//! GDSII PATH elements (types 0, 2, 4) become the polygons the specification draws, on
//! a stream written byte by byte here.
use mesometry_mask::gds::{flatten_gds, GdsOptions};

fn record(out: &mut Vec<u8>, kind: u8, dtype: u8, data: &[u8]) {
    out.extend(((data.len() + 4) as u16).to_be_bytes());
    out.extend([kind, dtype]);
    out.extend(data);
}

/// GDSII excess-64 base-16 real.
fn real8(v: f64) -> [u8; 8] {
    let mut e = 0i32;
    let mut m = v;
    while m >= 1.0 {
        m /= 16.0;
        e += 1;
    }
    while m < 1.0 / 16.0 {
        m *= 16.0;
        e -= 1;
    }
    let mant = (m * 2f64.powi(56)).round() as u64;
    let mut b = mant.to_be_bytes();
    b[0] = (e + 64) as u8;
    b
}

fn stream(pathtype: i16, ext: Option<(i32, i32)>) -> Vec<u8> {
    let mut s = Vec::new();
    record(&mut s, 0x00, 0x02, &600i16.to_be_bytes());
    record(&mut s, 0x01, 0x02, &[0; 24]);
    record(&mut s, 0x02, 0x06, b"LIB\0");
    let units: Vec<u8> = real8(1e-3).into_iter().chain(real8(1e-9)).collect();
    record(&mut s, 0x03, 0x05, &units);
    record(&mut s, 0x05, 0x02, &[0; 24]);
    record(&mut s, 0x06, 0x06, b"WIRE");
    record(&mut s, 0x09, 0x00, &[]);
    record(&mut s, 0x0D, 0x02, &7i16.to_be_bytes());
    record(&mut s, 0x0E, 0x02, &0i16.to_be_bytes());
    record(&mut s, 0x21, 0x02, &pathtype.to_be_bytes());
    record(&mut s, 0x0F, 0x03, &10i32.to_be_bytes());
    if let Some((b, e)) = ext {
        record(&mut s, 0x30, 0x03, &b.to_be_bytes());
        record(&mut s, 0x31, 0x03, &e.to_be_bytes());
    }
    // An L: (0, 0) → (100, 0) → (100, 50).
    let xy: Vec<u8> = [0i32, 0, 100, 0, 100, 50].iter().flat_map(|v| v.to_be_bytes()).collect();
    record(&mut s, 0x10, 0x03, &xy);
    record(&mut s, 0x11, 0x00, &[]);
    record(&mut s, 0x07, 0x00, &[]);
    record(&mut s, 0x04, 0x00, &[]);
    s
}

fn outline(pathtype: i16, ext: Option<(i32, i32)>) -> Vec<[i64; 2]> {
    let (polys, report) = flatten_gds(&stream(pathtype, ext), "wire.gds", &GdsOptions::default()).unwrap();
    assert!((report.unit_um - 1e-3).abs() < 1e-15, "{}", report.unit_um);
    assert_eq!(polys.len(), 1);
    assert_eq!(polys[0].layer, "7/0");
    polys[0].points.clone()
}

#[test]
fn flush_square_and_custom_path_ends() {
    // Half width 5 either side; the corner mitred at (95, 5) inside and (105, −5) outside.
    assert_eq!(outline(0, None), vec![[0, 5], [95, 5], [95, 50], [105, 50], [105, -5], [0, -5]]);
    // Type 2: both ends extended by half the width.
    assert_eq!(outline(2, None), vec![[-5, 5], [95, 5], [95, 55], [105, 55], [105, -5], [-5, -5]]);
    // Type 4: the ends extended by BGNEXTN 3 and ENDEXTN 8.
    assert_eq!(outline(4, Some((3, 8))), vec![[-3, 5], [95, 5], [95, 58], [105, 58], [105, -5], [-3, -5]]);
}
