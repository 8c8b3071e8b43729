//! A tiny embedded 5×7 bitmap font for the labels of the error-map images: digits, signs,
//! upper-case letters, a little punctuation, and the `µ`, `m`, `±`, `°` of units. Lower-case
//! letters other than `m` are drawn as their capitals; a character the font lacks is drawn
//! as an open box, so a missing glyph is visible rather than silently dropped.

/// Glyph cell width in font pixels.
pub const GLYPH_W: usize = 5;
/// Glyph cell height in font pixels.
pub const GLYPH_H: usize = 7;
/// Horizontal advance per character, in font pixels (one blank column).
pub const ADVANCE: usize = GLYPH_W + 1;

/// Rows top to bottom; `#` is ink.
type Glyph = [&'static str; GLYPH_H];

const GLYPHS: &[(char, Glyph)] = &[
    (' ', ["     ", "     ", "     ", "     ", "     ", "     ", "     "]),
    ('0', [" ### ", "#   #", "#  ##", "# # #", "##  #", "#   #", " ### "]),
    ('1', ["  #  ", " ##  ", "  #  ", "  #  ", "  #  ", "  #  ", " ### "]),
    ('2', [" ### ", "#   #", "    #", "   # ", "  #  ", " #   ", "#####"]),
    ('3', ["#####", "   # ", "  #  ", "   # ", "    #", "#   #", " ### "]),
    ('4', ["   # ", "  ## ", " # # ", "#  # ", "#####", "   # ", "   # "]),
    ('5', ["#####", "#    ", "#### ", "    #", "    #", "#   #", " ### "]),
    ('6', ["  ## ", " #   ", "#    ", "#### ", "#   #", "#   #", " ### "]),
    ('7', ["#####", "    #", "   # ", "  #  ", " #   ", " #   ", " #   "]),
    ('8', [" ### ", "#   #", "#   #", " ### ", "#   #", "#   #", " ### "]),
    ('9', [" ### ", "#   #", "#   #", " ####", "    #", "   # ", " ##  "]),
    ('A', [" ### ", "#   #", "#   #", "#####", "#   #", "#   #", "#   #"]),
    ('B', ["#### ", "#   #", "#   #", "#### ", "#   #", "#   #", "#### "]),
    ('C', [" ### ", "#   #", "#    ", "#    ", "#    ", "#   #", " ### "]),
    ('D', ["###  ", "#  # ", "#   #", "#   #", "#   #", "#  # ", "###  "]),
    ('E', ["#####", "#    ", "#    ", "#### ", "#    ", "#    ", "#####"]),
    ('F', ["#####", "#    ", "#    ", "#### ", "#    ", "#    ", "#    "]),
    ('G', [" ### ", "#   #", "#    ", "# ###", "#   #", "#   #", " ####"]),
    ('H', ["#   #", "#   #", "#   #", "#####", "#   #", "#   #", "#   #"]),
    ('I', [" ### ", "  #  ", "  #  ", "  #  ", "  #  ", "  #  ", " ### "]),
    ('J', ["  ###", "   # ", "   # ", "   # ", "   # ", "#  # ", " ##  "]),
    ('K', ["#   #", "#  # ", "# #  ", "##   ", "# #  ", "#  # ", "#   #"]),
    ('L', ["#    ", "#    ", "#    ", "#    ", "#    ", "#    ", "#####"]),
    ('M', ["#   #", "## ##", "# # #", "# # #", "#   #", "#   #", "#   #"]),
    ('N', ["#   #", "#   #", "##  #", "# # #", "#  ##", "#   #", "#   #"]),
    ('O', [" ### ", "#   #", "#   #", "#   #", "#   #", "#   #", " ### "]),
    ('P', ["#### ", "#   #", "#   #", "#### ", "#    ", "#    ", "#    "]),
    ('Q', [" ### ", "#   #", "#   #", "#   #", "# # #", "#  # ", " ## #"]),
    ('R', ["#### ", "#   #", "#   #", "#### ", "# #  ", "#  # ", "#   #"]),
    ('S', [" ####", "#    ", "#    ", " ### ", "    #", "    #", "#### "]),
    ('T', ["#####", "  #  ", "  #  ", "  #  ", "  #  ", "  #  ", "  #  "]),
    ('U', ["#   #", "#   #", "#   #", "#   #", "#   #", "#   #", " ### "]),
    ('V', ["#   #", "#   #", "#   #", "#   #", "#   #", " # # ", "  #  "]),
    ('W', ["#   #", "#   #", "#   #", "# # #", "# # #", "# # #", " # # "]),
    ('X', ["#   #", "#   #", " # # ", "  #  ", " # # ", "#   #", "#   #"]),
    ('Y', ["#   #", "#   #", " # # ", "  #  ", "  #  ", "  #  ", "  #  "]),
    ('Z', ["#####", "    #", "   # ", "  #  ", " #   ", "#    ", "#####"]),
    ('m', ["     ", "     ", "## # ", "# # #", "# # #", "#   #", "#   #"]),
    ('µ', ["     ", "     ", "#  # ", "#  # ", "#  # ", "### #", "#    "]),
    ('±', ["  #  ", "  #  ", "#####", "  #  ", "  #  ", "     ", "#####"]),
    ('°', [" ##  ", "#  # ", " ##  ", "     ", "     ", "     ", "     "]),
    ('-', ["     ", "     ", "     ", " ### ", "     ", "     ", "     "]),
    ('+', ["     ", "  #  ", "  #  ", "#####", "  #  ", "  #  ", "     "]),
    ('.', ["     ", "     ", "     ", "     ", "     ", " ##  ", " ##  "]),
    (',', ["     ", "     ", "     ", "     ", " ##  ", "  #  ", " #   "]),
    (':', ["     ", " ##  ", " ##  ", "     ", " ##  ", " ##  ", "     "]),
    ('(', ["   # ", "  #  ", " #   ", " #   ", " #   ", "  #  ", "   # "]),
    (')', [" #   ", "  #  ", "   # ", "   # ", "   # ", "  #  ", " #   "]),
    ('/', ["     ", "    #", "   # ", "  #  ", " #   ", "#    ", "     "]),
    ('=', ["     ", "     ", "#####", "     ", "#####", "     ", "     "]),
    ('%', ["##   ", "##  #", "   # ", "  #  ", " #   ", "#  ##", "   ##"]),
];

/// The open box drawn for a character the font does not have.
const MISSING: Glyph = ["#####", "#   #", "#   #", "#   #", "#   #", "#   #", "#####"];

fn glyph(c: char) -> &'static Glyph {
    let find = |c: char| GLYPHS.iter().find(|(g, _)| *g == c).map(|(_, g)| g);
    find(c).or_else(|| find(c.to_ascii_uppercase())).unwrap_or(&MISSING)
}

/// Whether font pixel (`col`, `row`) of `c`'s glyph is ink.
pub fn ink(c: char, col: usize, row: usize) -> bool {
    glyph(c).get(row).and_then(|r| r.as_bytes().get(col)).is_some_and(|&b| b == b'#')
}

/// Width in image pixels of `text` drawn at integer `scale` (no trailing blank column).
#[cfg(test)]
pub fn text_width(text: &str, scale: usize) -> usize {
    let n = text.chars().count();
    if n == 0 {
        0
    } else {
        (n * ADVANCE - 1) * scale
    }
}

/// Calls `put(x, y)` for every ink pixel of `text` with its top-left corner at (`x`, `y`),
/// each font pixel a `scale`×`scale` block.
pub fn rasterize(text: &str, x: i64, y: i64, scale: usize, mut put: impl FnMut(i64, i64)) {
    let s = scale as i64;
    for (k, c) in text.chars().enumerate() {
        let x0 = x + (k * ADVANCE) as i64 * s;
        for row in 0..GLYPH_H {
            for col in 0..GLYPH_W {
                if ink(c, col, row) {
                    for dy in 0..s {
                        for dx in 0..s {
                            put(x0 + col as i64 * s + dx, y + row as i64 * s + dy);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_glyph_is_five_by_seven_and_distinct() {
        for (c, g) in GLYPHS {
            assert!(g.iter().all(|r| r.chars().count() == GLYPH_W), "glyph {c:?}");
            assert!(g.iter().all(|r| r.chars().all(|ch| ch == '#' || ch == ' ')), "glyph {c:?}");
        }
        for (i, (a, ga)) in GLYPHS.iter().enumerate() {
            for (b, gb) in &GLYPHS[i + 1..] {
                assert_ne!(a, b, "duplicate entry");
                assert!(ga != gb || *a == ' ', "{a:?} and {b:?} look the same");
            }
        }
    }

    #[test]
    fn lower_case_falls_back_to_capitals_and_unknown_to_a_box() {
        assert_eq!(glyph('x'), glyph('X'));
        assert_ne!(glyph('m'), glyph('M'));
        assert_eq!(glyph('€'), &MISSING);
        assert_eq!(text_width("µm", 2), 22);
        let mut n = 0;
        rasterize("1", 0, 0, 1, |_, _| n += 1);
        assert_eq!(n, 10); // the ink of '1' counted by hand: 1 + 2 + 1 + 1 + 1 + 1 + 3
    }
}
