//! Natural ("human") ordering of section file names and the check of their numbering.
//!
//! Microscope software names sections `slice1.tif … slice10.tif` or `img_0001.tif …`;
//! plain byte order would put `slice10` before `slice2`. Names are compared as runs of
//! digits (by numeric value, however long) and runs of other characters (by bytes).
use std::cmp::Ordering;

/// One run of a file name: digits or non-digits.
#[derive(Debug, PartialEq, Eq)]
enum Run<'a> {
    Digits(&'a str),
    Text(&'a str),
}

fn runs(s: &str) -> impl Iterator<Item = Run<'_>> {
    let mut rest = s;
    std::iter::from_fn(move || {
        let first = rest.chars().next()?;
        let digit = first.is_ascii_digit();
        let end = rest.find(|c: char| c.is_ascii_digit() != digit).unwrap_or(rest.len());
        let (run, tail) = rest.split_at(end);
        rest = tail;
        Some(if digit { Run::Digits(run) } else { Run::Text(run) })
    })
}

/// Compares two digit strings by value without parsing (any length): fewer significant
/// digits is smaller, then digit by digit.
fn cmp_digits(a: &str, b: &str) -> Ordering {
    let a_sig = a.trim_start_matches('0');
    let b_sig = b.trim_start_matches('0');
    a_sig.len().cmp(&b_sig.len()).then_with(|| a_sig.cmp(b_sig))
}

/// Natural order of two names: `"slice2" < "slice10"`, `"a9b" < "a10a"`. Equal values
/// with different zero padding (`"1"`, `"01"`) fall back to byte order of the whole
/// names (`"01"` first), so the order is total and deterministic.
///
/// # Example
/// ```
/// use mesometry_formats::volume::natural_cmp;
/// use std::cmp::Ordering;
/// assert_eq!(natural_cmp("slice2.tif", "slice10.tif"), Ordering::Less);
/// assert_eq!(natural_cmp("img_010", "img_9"), Ordering::Greater);
/// assert_eq!(natural_cmp("a", "a"), Ordering::Equal);
/// ```
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let mut ra = runs(a);
    let mut rb = runs(b);
    loop {
        match (ra.next(), rb.next()) {
            (None, None) => return a.cmp(b),
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(x), Some(y)) => {
                let o = match (&x, &y) {
                    (Run::Digits(p), Run::Digits(q)) => cmp_digits(p, q),
                    // A digit run sorts before text, as '0'–'9' precede letters in ASCII.
                    (Run::Digits(_), Run::Text(_)) => Ordering::Less,
                    (Run::Text(_), Run::Digits(_)) => Ordering::Greater,
                    (Run::Text(p), Run::Text(q)) => p.cmp(q),
                };
                if o != Ordering::Equal {
                    return o;
                }
            }
        }
    }
}

/// The section number a file stem carries: its last run of digits, with the text before
/// and after it (`"slice_012_cut"` → `("slice_", 12, "_cut")`). `None` without digits or
/// when the number does not fit in `u64`.
pub(crate) fn section_number(stem: &str) -> Option<(&str, u64, &str)> {
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end].rfind(|c: char| !c.is_ascii_digit()).map_or(0, |p| p + 1);
    let n = stem[start..end].parse().ok()?;
    Some((&stem[..start], n, &stem[end..]))
}

/// A numbering problem among naturally sorted names.
#[derive(Debug, PartialEq, Eq)]
pub(crate) enum NumberingGap {
    /// `missing` (and maybe more, up to `after`'s number − 1) is absent between the two
    /// neighbouring names.
    Missing { missing: u64, before: usize, after: usize },
    /// Two names carry the same number (`slice_1`, `slice_01`).
    Duplicate { number: u64, first: usize, second: usize },
}

/// Checks that names sharing one pattern `prefix NUMBER suffix` are numbered
/// consecutively. Names in natural order; returns the first problem. When the names do
/// not all follow one pattern (no digits, or different prefixes) nothing can be said
/// about gaps and `None` is returned.
pub(crate) fn check_numbering(stems: &[&str]) -> Option<NumberingGap> {
    let parsed: Vec<(&str, u64, &str)> = stems.iter().map(|s| section_number(s)).collect::<Option<_>>()?;
    let (p0, _, s0) = *parsed.first()?;
    if parsed.iter().any(|&(p, _, s)| p != p0 || s != s0) {
        return None;
    }
    // Natural order of a shared prefix and suffix is numeric order of the numbers.
    for (idx, w) in parsed.windows(2).enumerate() {
        let (a, b) = (w[0].1, w[1].1);
        if b == a {
            return Some(NumberingGap::Duplicate { number: a, first: idx, second: idx + 1 });
        }
        if b > a + 1 {
            return Some(NumberingGap::Missing { missing: a + 1, before: idx, after: idx + 1 });
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order_sorts_numbers_by_value() {
        let mut v = vec!["slice10.tif", "slice2.tif", "slice1.tif", "slice002b.tif", "slice02.tif"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(v, ["slice1.tif", "slice02.tif", "slice2.tif", "slice002b.tif", "slice10.tif"]);
        // Longer than u64: compared digit-wise.
        assert_eq!(natural_cmp("x123456789012345678901234567890", "x99999999999999999999"), Ordering::Greater);
    }

    #[test]
    fn section_numbers_and_gaps() {
        assert_eq!(section_number("slice_012_cut"), Some(("slice_", 12, "_cut")));
        assert_eq!(section_number("7"), Some(("", 7, "")));
        assert_eq!(section_number("overview"), None);
        assert_eq!(check_numbering(&["s_001", "s_002", "s_003"]), None);
        assert_eq!(
            check_numbering(&["s_001", "s_002", "s_004"]),
            Some(NumberingGap::Missing { missing: 3, before: 1, after: 2 })
        );
        assert_eq!(
            check_numbering(&["s_1", "s_01"]),
            Some(NumberingGap::Duplicate { number: 1, first: 0, second: 1 })
        );
        // Different patterns: no claim about gaps.
        assert_eq!(check_numbering(&["a_1", "b_3"]), None);
    }
}
