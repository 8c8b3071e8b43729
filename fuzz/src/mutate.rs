//! Structure-aware mutations of corpus files.
//!
//! Each generated input is a corpus file with one to four [`Mutation`]s applied. The
//! mutations are drawn with the `arbitrary` crate from bytes of a seeded ChaCha8 stream,
//! so a run is reproducible from its seed. Besides blind byte-level changes (bit flips,
//! interesting machine words, truncation, deletion, duplication, splices between two
//! corpus files), the mutator knows the shape of the text formats: it finds the numbers
//! in a file's header (up to `end_header`, the first blank line, or the first KiB) and
//! replaces one or all of them with hostile values (0, −1, 2³², 10¹², NaN, 10³⁰⁸,
//! 2⁶⁴ …) — the mutation that finds allocations driven by a header's claim — and it
//! inserts tokens from a dictionary built from the corpus's own words (PLY keywords,
//! JSON keys, NRRD fields, STEP entity names).
use arbitrary::{Arbitrary, Unstructured};
use rand::RngCore;
use rand_chacha::ChaCha8Rng;

/// Hostile numbers for text headers and fields.
pub const HOSTILE_NUMBERS: &[&str] = &[
    "0",
    "-1",
    "1",
    "2",
    "255",
    "256",
    "65535",
    "65536",
    "2147483647",
    "2147483648",
    "4294967295",
    "4294967296",
    "1000000000000",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "99999999999999999999999999999999",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "1e309",
    "-1e308",
    "1e-320",
    "-0",
    "0.5",
    "1e999",
    "3.4e38",
];

/// Hostile machine words for binary formats (written at 1, 2, 4 or 8 bytes).
const HOSTILE_WORDS: &[u64] = &[
    0,
    1,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0x8000,
    0xffff,
    0x1_0000,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x1_0000_0000,
    0x7fff_ffff_ffff_ffff,
    0xffff_ffff_ffff_ffff,
    1_000_000_000_000,
    0x7ff8_0000_0000_0000, // f64 NaN
    0x7ff0_0000_0000_0000, // f64 +inf
];

/// Width of a machine word.
#[derive(Arbitrary, Debug, Clone, Copy)]
pub enum Width {
    /// 1 byte.
    W1,
    /// 2 bytes.
    W2,
    /// 4 bytes.
    W4,
    /// 8 bytes.
    W8,
}

/// One change to an input. Positions and indices are reduced modulo the input's size.
#[derive(Arbitrary, Debug, Clone)]
pub enum Mutation {
    /// Flip one bit.
    FlipBit {
        /// Byte position.
        pos: u32,
        /// Bit 0–7.
        bit: u8,
    },
    /// Set one byte.
    SetByte {
        /// Byte position.
        pos: u32,
        /// New value.
        value: u8,
    },
    /// Overwrite a machine word with a hostile value.
    Word {
        /// Byte position.
        pos: u32,
        /// Word width.
        width: Width,
        /// Index into the hostile words.
        which: u8,
        /// Byte order.
        big_endian: bool,
    },
    /// Cut the input.
    Truncate {
        /// New length (mod len + 1).
        at: u32,
    },
    /// Delete a range.
    Delete {
        /// Start.
        pos: u32,
        /// Length (at most 256).
        len: u8,
    },
    /// Copy a range elsewhere (repeated up to 16 times).
    Duplicate {
        /// Source start.
        pos: u32,
        /// Source length.
        len: u8,
        /// Insertion point.
        to: u32,
        /// Copies, 1–16.
        times: u8,
    },
    /// This input's head joined to another corpus file's tail.
    Splice {
        /// Which corpus file.
        other: u16,
        /// Cut in this input.
        at: u32,
        /// Cut in the other.
        from: u32,
    },
    /// Replace the numbers of the header: all of them, or the `which`-th.
    HeaderNumbers {
        /// Index into the hostile numbers.
        value: u8,
        /// Every number in the header (else one).
        all: bool,
        /// Which number when not all.
        which: u16,
    },
    /// Replace one number anywhere in the input.
    AnyNumber {
        /// Which number.
        which: u16,
        /// Index into the hostile numbers.
        value: u8,
    },
    /// Insert or overwrite with a dictionary token.
    Token {
        /// Dictionary index.
        token: u16,
        /// Position.
        pos: u32,
        /// Overwrite the word at `pos` instead of inserting.
        replace: bool,
    },
    /// Insert arbitrary bytes.
    Insert {
        /// Position.
        pos: u32,
        /// The bytes (at most 16 used).
        bytes: Vec<u8>,
    },
    /// Repeat one line many times.
    RepeatLine {
        /// Which line.
        line: u16,
        /// Copies (1–255).
        times: u8,
    },
}

fn modulo(x: u32, n: usize) -> usize {
    if n == 0 {
        0
    } else {
        x as usize % n
    }
}

/// End of the header: after `end_header`, at the first blank line, or the first KiB.
pub fn header_end(data: &[u8]) -> usize {
    if let Some(p) = find(data, b"end_header") {
        return p + 10;
    }
    let lim = data.len().min(4096);
    if let Some(p) = find(&data[..lim], b"\n\n") {
        return p + 1;
    }
    data.len().min(1024)
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// Byte ranges of the number tokens in `data` (a digit run with an optional sign,
/// fraction and exponent).
pub fn number_spans(data: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < data.len() {
        let start = i;
        let mut j = i;
        if data[j] == b'-' || data[j] == b'+' {
            j += 1;
        }
        if j < data.len()
            && data[j].is_ascii_digit()
            && (start == 0 || !data[start - 1].is_ascii_alphanumeric())
        {
            while j < data.len() && (data[j].is_ascii_digit() || data[j] == b'.') {
                j += 1;
            }
            if j < data.len() && (data[j] == b'e' || data[j] == b'E') {
                let mut k = j + 1;
                if k < data.len() && (data[k] == b'-' || data[k] == b'+') {
                    k += 1;
                }
                if k < data.len() && data[k].is_ascii_digit() {
                    j = k;
                    while j < data.len() && data[j].is_ascii_digit() {
                        j += 1;
                    }
                }
            }
            out.push((start, j));
            i = j.max(start + 1);
        } else {
            i += 1;
        }
    }
    out
}

/// Words of a corpus (alphanumeric/underscore runs of 2–32 bytes), deduplicated, for
/// the token mutation; plus `extra`.
pub fn dictionary(corpus: &[Vec<u8>], extra: &[&str]) -> Vec<Vec<u8>> {
    let mut set = std::collections::BTreeSet::new();
    for f in corpus {
        let head = &f[..f.len().min(64 * 1024)];
        for w in head.split(|b| !(b.is_ascii_alphanumeric() || *b == b'_')) {
            if (2..=32).contains(&w.len()) && !w[0].is_ascii_digit() {
                set.insert(w.to_vec());
            }
        }
    }
    for e in extra {
        set.insert(e.as_bytes().to_vec());
    }
    for s in [
        "\n", "\r\n", " ", "\t", ",", "\"", "{", "}", "[", "]", "(", ")", ":", ";", "#", "=", "\0",
        "\u{feff}", "é",
    ] {
        set.insert(s.as_bytes().to_vec());
    }
    set.into_iter().collect()
}

fn replace_span(data: &mut Vec<u8>, (a, b): (usize, usize), with: &[u8]) {
    data.splice(a..b, with.iter().copied());
}

fn apply(m: &Mutation, data: &mut Vec<u8>, corpus: &[Vec<u8>], dict: &[Vec<u8>]) {
    let n = data.len();
    match *m {
        Mutation::FlipBit { pos, bit } => {
            if n > 0 {
                data[modulo(pos, n)] ^= 1 << (bit % 8);
            }
        }
        Mutation::SetByte { pos, value } => {
            if n > 0 {
                data[modulo(pos, n)] = value;
            }
        }
        Mutation::Word {
            pos,
            width,
            which,
            big_endian,
        } => {
            let w = match width {
                Width::W1 => 1,
                Width::W2 => 2,
                Width::W4 => 4,
                Width::W8 => 8,
            };
            if n >= w {
                let p = modulo(pos, n - w + 1);
                let v = HOSTILE_WORDS[which as usize % HOSTILE_WORDS.len()];
                let bytes = if big_endian {
                    v.to_be_bytes()[8 - w..].to_vec()
                } else {
                    v.to_le_bytes()[..w].to_vec()
                };
                data[p..p + w].copy_from_slice(&bytes);
            }
        }
        Mutation::Truncate { at } => data.truncate(modulo(at, n + 1)),
        Mutation::Delete { pos, len } => {
            if n > 0 {
                let p = modulo(pos, n);
                let e = (p + len as usize + 1).min(n);
                data.drain(p..e);
            }
        }
        Mutation::Duplicate {
            pos,
            len,
            to,
            times,
        } => {
            if n > 0 {
                let p = modulo(pos, n);
                let e = (p + len as usize + 1).min(n);
                let chunk = data[p..e].to_vec();
                let t = modulo(to, n + 1);
                let copies = 1 + times as usize % 16;
                let ins: Vec<u8> = chunk
                    .iter()
                    .copied()
                    .cycle()
                    .take(chunk.len() * copies)
                    .collect();
                data.splice(t..t, ins);
            }
        }
        Mutation::Splice { other, at, from } => {
            if !corpus.is_empty() {
                let o = &corpus[other as usize % corpus.len()];
                let a = modulo(at, n + 1);
                let f = modulo(from, o.len() + 1);
                data.truncate(a);
                data.extend_from_slice(&o[f..]);
            }
        }
        Mutation::HeaderNumbers { value, all, which } => {
            let he = header_end(data);
            let spans = number_spans(&data[..he]);
            let v = HOSTILE_NUMBERS[value as usize % HOSTILE_NUMBERS.len()].as_bytes();
            if all {
                for &s in spans.iter().rev() {
                    replace_span(data, s, v);
                }
            } else if !spans.is_empty() {
                replace_span(data, spans[which as usize % spans.len()], v);
            }
        }
        Mutation::AnyNumber { which, value } => {
            let spans = number_spans(data);
            if !spans.is_empty() {
                let v = HOSTILE_NUMBERS[value as usize % HOSTILE_NUMBERS.len()].as_bytes();
                replace_span(data, spans[which as usize % spans.len()], v);
            }
        }
        Mutation::Token {
            token,
            pos,
            replace,
        } => {
            if !dict.is_empty() {
                let t = &dict[token as usize % dict.len()];
                let p = modulo(pos, n + 1);
                if replace && p < n {
                    let mut e = p;
                    while e < n && (data[e].is_ascii_alphanumeric() || data[e] == b'_') {
                        e += 1;
                    }
                    data.splice(p..e.max(p + 1), t.iter().copied());
                } else {
                    data.splice(p..p, t.iter().copied());
                }
            }
        }
        Mutation::Insert { pos, ref bytes } => {
            let p = modulo(pos, n + 1);
            data.splice(p..p, bytes.iter().take(16).copied());
        }
        Mutation::RepeatLine { line, times } => {
            let starts: Vec<usize> = std::iter::once(0)
                .chain(
                    data.iter()
                        .enumerate()
                        .filter(|(_, b)| **b == b'\n')
                        .map(|(i, _)| i + 1),
                )
                .filter(|&s| s < n)
                .collect();
            if !starts.is_empty() {
                let k = line as usize % starts.len();
                let a = starts[k];
                let e = data[a..]
                    .iter()
                    .position(|b| *b == b'\n')
                    .map_or(n, |q| a + q + 1);
                let l = data[a..e].to_vec();
                let copies = 1 + times as usize;
                let ins: Vec<u8> = l.iter().copied().cycle().take(l.len() * copies).collect();
                data.splice(e..e, ins);
            }
        }
    }
}

/// Makes a new input from `base`: 1–4 mutations drawn from `rng`. The result is cut
/// to `max_len` bytes.
pub fn mutate(
    base: &[u8],
    corpus: &[Vec<u8>],
    dict: &[Vec<u8>],
    rng: &mut ChaCha8Rng,
    max_len: usize,
    out: &mut Vec<u8>,
) -> Vec<Mutation> {
    let mut raw = [0u8; 96];
    rng.fill_bytes(&mut raw);
    let mut u = Unstructured::new(&raw);
    let count = 1 + (u.arbitrary::<u8>().unwrap_or(0) % 4) as usize;
    out.clear();
    out.extend_from_slice(base);
    let mut done = Vec::with_capacity(count);
    for _ in 0..count {
        let Ok(m) = u.arbitrary::<Mutation>() else {
            break;
        };
        apply(&m, out, corpus, dict);
        out.truncate(max_len);
        done.push(m);
    }
    if done.is_empty() {
        // The byte stream ran dry: still change something.
        let m = Mutation::FlipBit {
            pos: rng.next_u32(),
            bit: (rng.next_u32() % 8) as u8,
        };
        apply(&m, out, corpus, dict);
        done.push(m);
    }
    done
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn numbers_are_found_with_sign_fraction_and_exponent() {
        let s = b"element vertex 12\nx -1.5e-3 y2 7";
        let spans = number_spans(s);
        let got: Vec<&[u8]> = spans.iter().map(|&(a, b)| &s[a..b]).collect();
        assert_eq!(got, vec![&b"12"[..], b"-1.5e-3", b"7"]);
    }

    #[test]
    fn all_header_numbers_are_replaced_and_the_body_kept() {
        let mut d = b"ply\nelement vertex 3\nproperty float x\nend_header\n1 2 3\n".to_vec();
        let m = Mutation::HeaderNumbers {
            value: 12,
            all: true,
            which: 0,
        };
        apply(&m, &mut d, &[], &[]);
        assert_eq!(
            d,
            b"ply\nelement vertex 1000000000000\nproperty float x\nend_header\n1 2 3\n".to_vec()
        );
    }

    #[test]
    fn mutation_is_reproducible_from_the_seed() {
        let corpus = vec![b"ply\nformat ascii 1.0\nelement vertex 1\nend_header\n0 0 0\n".to_vec()];
        let dict = dictionary(&corpus, &[]);
        let run = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut out = Vec::new();
            (0..50)
                .map(|_| {
                    mutate(&corpus[0], &corpus, &dict, &mut rng, 4096, &mut out);
                    out.clone()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }
}
