//! Prints the built-in gear's mask profile as JSON, the input of
//! `mask/tests/data/make_masks.py`, which draws it as DXF and GDSII with independent
//! writers (ezdxf, gdstk).
fn main() {
    let p = mesometry_cad::gear::gear_profile(&mesometry_cad::GearParams::default()).expect("default gear");
    println!("{}", serde_json::to_string(&p).expect("profile serialises"));
}
