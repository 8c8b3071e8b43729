//! features.csv and faces.csv: one row per feature (per face), deviation statistics in µm.
//! RFC 4180: comma separated, fields with a comma, quote or line break quoted with
//! doubled quotes; numbers in Rust's shortest round-trip form; an empty field where a
//! statistic does not exist (a feature no point reached).
use mesometry_core::deviation::{DeviationReport, DeviationStats};

const STAT_COLUMNS: &str = "count,mean,std,min,max,rms,p05,p95";

/// A field, quoted when it must be.
pub fn field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) || s.starts_with(' ') || s.ends_with(' ') {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        String::new()
    }
}

fn stats(s: &DeviationStats) -> String {
    let v = [s.mean, s.std, s.min, s.max, s.rms, s.p05, s.p95];
    std::iter::once(s.count.to_string()).chain(v.iter().map(|&x| num(x))).collect::<Vec<_>>().join(",")
}

/// features.csv: `name,label,faces,count,mean,std,min,max,rms,p05,p95`.
pub fn features(rep: &DeviationReport) -> String {
    let mut out = format!("name,label,faces,{STAT_COLUMNS}\r\n");
    for f in &rep.per_feature {
        out += &format!(
            "{},{},{},{}\r\n",
            field(&f.feature),
            field(f.label.as_deref().unwrap_or("")),
            f.faces,
            stats(&f.stats)
        );
    }
    out
}

/// faces.csv: `face,feature,count,mean,std,min,max,rms,p05,p95`.
pub fn faces(rep: &DeviationReport) -> String {
    let mut out = format!("face,feature,{STAT_COLUMNS}\r\n");
    for f in &rep.per_face {
        out += &format!("{},{},{}\r\n", f.face, field(f.feature.as_deref().unwrap_or("")), stats(&f.stats));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoting() {
        assert_eq!(field("inner hub"), "inner hub");
        assert_eq!(field("a,b"), "\"a,b\"");
        assert_eq!(field("say \"hi\""), "\"say \"\"hi\"\"\"");
    }
}
