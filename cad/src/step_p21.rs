//! The ISO 10303-21 ("Part 21") reader: the text of a STEP file into the DATA section's
//! entity instances, as ruststep's AST (which truck-stepio's `Table` takes).
//!
//! Why not ruststep's own parser: measured on the 30 files of `../shared/data/step-real`,
//! it refuses four valid ones — a comment before the header or between header entities
//! (`/* … */` is allowed anywhere a space is, ISO 10303-21 §5.6), and a space between a
//! keyword and its `(` (SolidWorks writes `PRODUCT_DEFINITION ( 'UNKNOWN', … ) ;`). Fixing
//! that by rewriting the text first needs a tokeniser that knows strings and comments,
//! which is most of a reader; its nom errors also name a line but no column and recurse
//! without a bound. This reader is one pass over the bytes with a token look-ahead of
//! one: comments and white space anywhere between tokens, simple and complex (external
//! mapping, `#1=(A()B()C());`) instances, typed parameters (`LENGTH_MEASURE(1.)`),
//! strings with `''` and the `\X\`, `\X2\…\X0\`, `\X4\…\X0\`, `\S\` and `\P?\`
//! directives decoded, binaries, enumerations, `$` and `*`, several DATA sections, and
//! anything after `END-ISO-10303-21;` (signatures) ignored. Errors carry the 1-based
//! line and column. Parameter lists may nest at most [`MAX_NESTING`] deep, so the
//! recursive descent cannot overflow the stack.
use crate::step_graph::MAX_NESTING;
use truck_stepio::r#in::ruststep::ast::{DataSection, EntityInstance, Name, Parameter, Record, SubSuperRecord};

/// A syntax error: where and what.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SyntaxError {
    /// 1-based line.
    pub line: usize,
    /// 1-based column (characters).
    pub column: usize,
    /// What was expected or found.
    pub message: String,
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    /// A keyword, or the `ISO-10303-21` / `END-ISO-10303-21` tokens (letters, digits,
    /// `_`, `-`, and a leading `!` for user-defined keywords).
    Word(String),
    /// `#123`.
    Entity(u64),
    /// `@123`.
    Value(u64),
    /// `#NAME`, `@NAME`: constant instance names.
    ConstEntity(String),
    ConstValue(String),
    Int(i64),
    Real(f64),
    Str(String),
    Enum(String),
    Binary(String),
    Dollar,
    Star,
    Open,
    Close,
    Comma,
    Semi,
    Eq,
    Eof,
}

fn describe(t: &Tok) -> String {
    match t {
        Tok::Word(w) => format!("keyword {w}"),
        Tok::Entity(i) => format!("#{i}"),
        Tok::Value(i) => format!("@{i}"),
        Tok::ConstEntity(s) => format!("#{s}"),
        Tok::ConstValue(s) => format!("@{s}"),
        Tok::Int(i) => format!("integer {i}"),
        Tok::Real(x) => format!("real {x}"),
        Tok::Str(_) => "a string".into(),
        Tok::Enum(e) => format!(".{e}."),
        Tok::Binary(_) => "a binary".into(),
        Tok::Dollar => "$".into(),
        Tok::Star => "*".into(),
        Tok::Open => "(".into(),
        Tok::Close => ")".into(),
        Tok::Comma => ",".into(),
        Tok::Semi => ";".into(),
        Tok::Eq => "=".into(),
        Tok::Eof => "the end of the file".into(),
    }
}

struct Lexer<'a> {
    b: &'a [u8],
    text: &'a str,
    i: usize,
    line: usize,
    /// Byte offset where the current line starts.
    line_start: usize,
    /// The peeked token and where it starts.
    peeked: Option<(Tok, usize, usize)>,
}

impl<'a> Lexer<'a> {
    fn new(text: &'a str) -> Self {
        Lexer { b: text.as_bytes(), text, i: 0, line: 1, line_start: 0, peeked: None }
    }

    fn column_at(&self, line_start: usize, at: usize) -> usize {
        1 + self.text.get(line_start..at).map_or(at - line_start, |s| s.chars().count())
    }

    fn err_here(&self, message: impl Into<String>) -> SyntaxError {
        SyntaxError { line: self.line, column: self.column_at(self.line_start, self.i), message: message.into() }
    }

    fn bump(&mut self) {
        if self.b[self.i] == b'\n' {
            self.line += 1;
            self.line_start = self.i + 1;
        }
        self.i += 1;
    }

    /// Skips white space (including control characters, which some writers leave) and
    /// comments.
    fn skip_space(&mut self) -> Result<(), SyntaxError> {
        while self.i < self.b.len() {
            let c = self.b[self.i];
            if c.is_ascii_whitespace() || c < 0x20 {
                self.bump();
            } else if c == b'/' && self.b.get(self.i + 1) == Some(&b'*') {
                let (line, col) = (self.line, self.column_at(self.line_start, self.i));
                self.bump();
                self.bump();
                loop {
                    if self.i + 1 >= self.b.len() {
                        return Err(SyntaxError { line, column: col, message: "a comment that is never closed (no */)".into() });
                    }
                    if self.b[self.i] == b'*' && self.b[self.i + 1] == b'/' {
                        self.bump();
                        self.bump();
                        break;
                    }
                    self.bump();
                }
            } else {
                break;
            }
        }
        Ok(())
    }

    /// The next token with its line and column.
    fn next(&mut self) -> Result<(Tok, usize, usize), SyntaxError> {
        if let Some(t) = self.peeked.take() {
            return Ok(t);
        }
        self.skip_space()?;
        let (line, col) = (self.line, self.column_at(self.line_start, self.i));
        let Some(&c) = self.b.get(self.i) else { return Ok((Tok::Eof, line, col)) };
        let start = self.i;
        let word_char = |c: u8| c.is_ascii_alphanumeric() || c == b'_' || c == b'-';
        let tok = match c {
            b'(' => {
                self.bump();
                Tok::Open
            }
            b')' => {
                self.bump();
                Tok::Close
            }
            b',' => {
                self.bump();
                Tok::Comma
            }
            b';' => {
                self.bump();
                Tok::Semi
            }
            b'=' => {
                self.bump();
                Tok::Eq
            }
            b'$' => {
                self.bump();
                Tok::Dollar
            }
            b'*' => {
                self.bump();
                Tok::Star
            }
            b'#' | b'@' => {
                self.bump();
                let s = self.i;
                while self.i < self.b.len() && (self.b[self.i].is_ascii_alphanumeric() || self.b[self.i] == b'_') {
                    self.bump();
                }
                let name = &self.text[s..self.i];
                if name.is_empty() {
                    return Err(SyntaxError { line, column: col, message: format!("'{}' without an instance name", c as char) });
                }
                if name.bytes().all(|d| d.is_ascii_digit()) {
                    let n: u64 = name.parse().map_err(|_| SyntaxError {
                        line,
                        column: col,
                        message: format!("instance name {}{name} is too large", c as char),
                    })?;
                    if c == b'#' {
                        Tok::Entity(n)
                    } else {
                        Tok::Value(n)
                    }
                } else if c == b'#' {
                    Tok::ConstEntity(name.to_string())
                } else {
                    Tok::ConstValue(name.to_string())
                }
            }
            b'\'' => Tok::Str(self.string(line, col)?),
            b'"' => {
                self.bump();
                let s = self.i;
                while self.i < self.b.len() && self.b[self.i].is_ascii_hexdigit() {
                    self.bump();
                }
                let hex = self.text[s..self.i].to_string();
                if self.b.get(self.i) != Some(&b'"') {
                    return Err(self.err_here("a binary that is not closed by '\"'"));
                }
                self.bump();
                Tok::Binary(hex)
            }
            b'.' if self.b.get(self.i + 1).is_some_and(|d| d.is_ascii_alphabetic() || *d == b'_') => {
                self.bump();
                let s = self.i;
                while self.i < self.b.len() && (self.b[self.i].is_ascii_alphanumeric() || self.b[self.i] == b'_') {
                    self.bump();
                }
                let e = self.text[s..self.i].to_string();
                if self.b.get(self.i) != Some(&b'.') {
                    return Err(self.err_here(format!("enumeration .{e} is not closed by '.'")));
                }
                self.bump();
                Tok::Enum(e)
            }
            b'+' | b'-' | b'.' | b'0'..=b'9' => self.number(line, col)?,
            c if c.is_ascii_alphabetic() || c == b'_' || c == b'!' => {
                self.bump();
                while self.i < self.b.len() && word_char(self.b[self.i]) {
                    self.bump();
                }
                Tok::Word(self.text[start..self.i].to_ascii_uppercase())
            }
            _ => {
                let ch = self.text[self.i..].chars().next().unwrap_or('?');
                return Err(SyntaxError { line, column: col, message: format!("unexpected character {ch:?}") });
            }
        };
        Ok((tok, line, col))
    }

    fn peek(&mut self) -> Result<&Tok, SyntaxError> {
        if self.peeked.is_none() {
            let t = self.next()?;
            self.peeked = Some(t);
        }
        Ok(&self.peeked.as_ref().expect("just peeked").0)
    }

    fn number(&mut self, line: usize, col: usize) -> Result<Tok, SyntaxError> {
        let s = self.i;
        if matches!(self.b[self.i], b'+' | b'-') {
            self.bump();
        }
        let digits = |l: &mut Self| {
            let d = l.i;
            while l.i < l.b.len() && l.b[l.i].is_ascii_digit() {
                l.bump();
            }
            l.i - d
        };
        let int_digits = digits(self);
        let mut real = false;
        let mut frac_digits = 0;
        if self.b.get(self.i) == Some(&b'.') {
            real = true;
            self.bump();
            frac_digits = digits(self);
        }
        if int_digits + frac_digits == 0 {
            return Err(SyntaxError { line, column: col, message: "a sign or '.' without a number".into() });
        }
        if matches!(self.b.get(self.i), Some(b'E' | b'e')) {
            real = true;
            self.bump();
            if matches!(self.b.get(self.i), Some(b'+' | b'-')) {
                self.bump();
            }
            if digits(self) == 0 {
                return Err(SyntaxError { line, column: col, message: "an exponent without digits".into() });
            }
        }
        let s = &self.text[s..self.i];
        let bad = || SyntaxError { line, column: col, message: format!("{s} is not a number") };
        if real {
            s.parse::<f64>().map(Tok::Real).map_err(|_| bad())
        } else {
            s.parse::<i64>()
                .map(Tok::Int)
                .map_err(|_| SyntaxError { line, column: col, message: format!("integer {s} does not fit 64 bits") })
        }
    }

    /// A quoted string from the opening `'`: `''` is a quote; the control directives
    /// decoded (ISO 10303-21 §6.4.3).
    fn string(&mut self, line: usize, col: usize) -> Result<String, SyntaxError> {
        let unclosed = || SyntaxError { line, column: col, message: "a string that is never closed (no ')".into() };
        self.bump();
        let mut out = String::new();
        loop {
            let Some(&c) = self.b.get(self.i) else { return Err(unclosed()) };
            match c {
                b'\'' => {
                    self.bump();
                    if self.b.get(self.i) == Some(&b'\'') {
                        out.push('\'');
                        self.bump();
                    } else {
                        return Ok(out);
                    }
                }
                b'\\' => {
                    let rest = &self.b[self.i..];
                    let hex = |h: &[u8]| std::str::from_utf8(h).ok().and_then(|h| u32::from_str_radix(h, 16).ok());
                    if rest.starts_with(b"\\\\") {
                        out.push('\\');
                        self.bump();
                        self.bump();
                    } else if rest.starts_with(b"\\X2\\") || rest.starts_with(b"\\X4\\") {
                        let width = if rest[2] == b'2' { 4 } else { 8 };
                        for _ in 0..4 {
                            self.bump();
                        }
                        let mut units: Vec<u32> = Vec::new();
                        loop {
                            let r = &self.b[self.i..];
                            if r.starts_with(b"\\X0\\") {
                                for _ in 0..4 {
                                    self.bump();
                                }
                                break;
                            }
                            let Some(v) = r.get(..width).and_then(hex) else {
                                return Err(self.err_here("a \\X2\\ or \\X4\\ string directive not ended by \\X0\\"));
                            };
                            units.push(v);
                            for _ in 0..width {
                                self.bump();
                            }
                        }
                        if width == 4 {
                            let u16s: Vec<u16> = units.iter().map(|&u| u as u16).collect();
                            out.extend(char::decode_utf16(u16s).map(|r| r.unwrap_or('\u{fffd}')));
                        } else {
                            out.extend(units.iter().map(|&u| char::from_u32(u).unwrap_or('\u{fffd}')));
                        }
                    } else if rest.starts_with(b"\\X\\") && rest.get(3..5).and_then(hex).is_some() {
                        let v = rest.get(3..5).and_then(hex).unwrap_or(0);
                        out.push(char::from_u32(v).unwrap_or('\u{fffd}'));
                        for _ in 0..5 {
                            self.bump();
                        }
                    } else if rest.starts_with(b"\\S\\") && rest.len() > 3 {
                        // \S\c: the character c + 128 of the current (ISO 8859) page.
                        out.push(char::from_u32(rest[3] as u32 + 128).unwrap_or('\u{fffd}'));
                        for _ in 0..4 {
                            self.bump();
                        }
                    } else if rest.len() >= 4 && rest[1] == b'P' && rest[3] == b'\\' {
                        // \P?\: a code page switch; the names keep the Latin-1 meaning.
                        for _ in 0..4 {
                            self.bump();
                        }
                    } else if rest.starts_with(b"\\N\\") || rest.starts_with(b"\\F\\") {
                        for _ in 0..3 {
                            self.bump();
                        }
                    } else {
                        // A lone backslash (writers put Windows paths in names): itself.
                        out.push('\\');
                        self.bump();
                    }
                }
                _ => {
                    // Copy the whole UTF-8 character (the text is valid UTF-8).
                    let ch = self.text[self.i..].chars().next().unwrap_or('\u{fffd}');
                    out.push(ch);
                    for _ in 0..ch.len_utf8() {
                        self.bump();
                    }
                }
            }
        }
    }
}

struct Parser<'a> {
    lx: Lexer<'a>,
}

impl<'a> Parser<'a> {
    fn expect(&mut self, want: Tok, what: &str) -> Result<(), SyntaxError> {
        let (t, line, column) = self.lx.next()?;
        if t == want {
            Ok(())
        } else {
            Err(SyntaxError { line, column, message: format!("expected {what}, found {}", describe(&t)) })
        }
    }

    fn keyword(&mut self, what: &str) -> Result<(String, usize, usize), SyntaxError> {
        match self.lx.next()? {
            (Tok::Word(w), l, c) => Ok((w, l, c)),
            (t, line, column) => Err(SyntaxError { line, column, message: format!("expected {what}, found {}", describe(&t)) }),
        }
    }

    /// `KEYWORD ( [parameter {, parameter}] )`, the keyword already read.
    fn record_body(&mut self, name: String) -> Result<Record, SyntaxError> {
        self.expect(Tok::Open, &format!("'(' after {name}"))?;
        let list = self.list_rest(1)?;
        Ok(Record { name, parameter: Parameter::List(list) })
    }

    /// The parameters of a list whose `(` has been read, through its `)`.
    fn list_rest(&mut self, depth: usize) -> Result<Vec<Parameter>, SyntaxError> {
        let mut out = Vec::new();
        if *self.lx.peek()? == Tok::Close {
            self.lx.next()?;
            return Ok(out);
        }
        loop {
            out.push(self.parameter(depth)?);
            match self.lx.next()? {
                (Tok::Comma, ..) => continue,
                (Tok::Close, ..) => return Ok(out),
                (t, line, column) => {
                    return Err(SyntaxError { line, column, message: format!("expected ',' or ')' in a list, found {}", describe(&t)) })
                }
            }
        }
    }

    fn parameter(&mut self, depth: usize) -> Result<Parameter, SyntaxError> {
        let (t, line, column) = self.lx.next()?;
        Ok(match t {
            Tok::Open => {
                if depth + 1 > MAX_NESTING {
                    return Err(SyntaxError {
                        line,
                        column,
                        message: format!("parentheses nest deeper than {MAX_NESTING} levels; no STEP entity needs that"),
                    });
                }
                Parameter::List(self.list_rest(depth + 1)?)
            }
            Tok::Word(keyword) => {
                // A typed parameter: KEYWORD ( parameter ).
                self.expect(Tok::Open, &format!("'(' after the type {keyword}"))?;
                if depth + 1 > MAX_NESTING {
                    return Err(SyntaxError {
                        line,
                        column,
                        message: format!("parentheses nest deeper than {MAX_NESTING} levels; no STEP entity needs that"),
                    });
                }
                let inner = self.parameter(depth + 1)?;
                self.expect(Tok::Close, &format!("')' closing the typed parameter {keyword}"))?;
                Parameter::Typed { keyword, parameter: Box::new(inner) }
            }
            Tok::Entity(i) => Parameter::Ref(Name::Entity(i)),
            Tok::Value(i) => Parameter::Ref(Name::Value(i)),
            Tok::ConstEntity(s) => Parameter::Ref(Name::ConstantEntity(s)),
            Tok::ConstValue(s) => Parameter::Ref(Name::ConstantValue(s)),
            Tok::Int(i) => Parameter::Integer(i),
            Tok::Real(x) => Parameter::Real(x),
            Tok::Str(s) => Parameter::String(s),
            Tok::Binary(s) => Parameter::String(s),
            Tok::Enum(e) => Parameter::Enumeration(e),
            Tok::Dollar => Parameter::NotProvided,
            Tok::Star => Parameter::Omitted,
            t => return Err(SyntaxError { line, column, message: format!("expected a parameter, found {}", describe(&t)) }),
        })
    }

    /// Skips a section's contents through its `ENDSEC;` (HEADER, ANCHOR, REFERENCE),
    /// checking only that they are tokens.
    fn skip_section(&mut self, name: &str) -> Result<(), SyntaxError> {
        loop {
            match self.lx.next()? {
                (Tok::Word(w), ..) if w == "ENDSEC" => return self.expect(Tok::Semi, "';' after ENDSEC"),
                (Tok::Eof, line, column) => {
                    return Err(SyntaxError { line, column, message: format!("the {name} section has no ENDSEC") })
                }
                _ => {}
            }
        }
    }

    fn data_section(&mut self, entities: &mut Vec<EntityInstance>, lines: &mut Vec<(u64, usize)>) -> Result<(), SyntaxError> {
        // DATA [ ( parameters ) ] ;
        if *self.lx.peek()? == Tok::Open {
            self.lx.next()?;
            self.list_rest(1)?;
        }
        self.expect(Tok::Semi, "';' after DATA")?;
        loop {
            let (t, line, column) = self.lx.next()?;
            let id = match t {
                Tok::Entity(id) => id,
                Tok::Word(w) if w == "ENDSEC" => return self.expect(Tok::Semi, "';' after ENDSEC"),
                t => {
                    return Err(SyntaxError {
                        line,
                        column,
                        message: format!("expected an entity instance (#id = …) or ENDSEC, found {}", describe(&t)),
                    })
                }
            };
            self.expect(Tok::Eq, &format!("'=' after #{id}"))?;
            let inst = match self.lx.next()? {
                (Tok::Word(name), ..) => EntityInstance::Simple { id, record: self.record_body(name)? },
                (Tok::Open, ..) => {
                    let mut parts = Vec::new();
                    while *self.lx.peek()? != Tok::Close {
                        let (name, ..) = self.keyword("a record of a complex instance")?;
                        parts.push(self.record_body(name)?);
                    }
                    self.lx.next()?;
                    if parts.is_empty() {
                        return Err(SyntaxError { line, column, message: format!("complex instance #{id} has no records") });
                    }
                    EntityInstance::Complex { id, subsuper: SubSuperRecord(parts) }
                }
                (t, l, c) => {
                    return Err(SyntaxError { line: l, column: c, message: format!("expected a record after #{id} =, found {}", describe(&t)) })
                }
            };
            self.expect(Tok::Semi, &format!("';' ending #{id}"))?;
            entities.push(inst);
            lines.push((id, line));
        }
    }
}

/// What [`read`] returns: the entity instances of all DATA sections, in file order,
/// and the line each starts on.
pub(crate) struct Data {
    /// The instances as one DATA section.
    pub section: DataSection,
    /// `(id, line)` of each instance, in file order.
    pub lines: Vec<(u64, usize)>,
}

/// Reads an ISO 10303-21 exchange structure; see the module docs.
pub(crate) fn read(text: &str) -> Result<Data, SyntaxError> {
    let mut p = Parser { lx: Lexer::new(text) };
    let (w, line, column) = p.keyword("ISO-10303-21;")?;
    if w != "ISO-10303-21" {
        return Err(SyntaxError { line, column, message: format!("expected ISO-10303-21; at the start, found {w}") });
    }
    p.expect(Tok::Semi, "';' after ISO-10303-21")?;
    let (w, line, column) = p.keyword("HEADER;")?;
    if w != "HEADER" {
        return Err(SyntaxError { line, column, message: format!("expected the HEADER section, found {w}") });
    }
    p.expect(Tok::Semi, "';' after HEADER")?;
    p.skip_section("HEADER")?;
    let mut entities = Vec::new();
    let mut lines = Vec::new();
    let mut data_sections = 0;
    loop {
        let (w, line, column) = p.keyword("a section or END-ISO-10303-21;")?;
        match w.as_str() {
            "ANCHOR" | "REFERENCE" => {
                p.expect(Tok::Semi, &format!("';' after {w}"))?;
                p.skip_section(&w)?;
            }
            "DATA" => {
                data_sections += 1;
                p.data_section(&mut entities, &mut lines)?;
            }
            "END-ISO-10303-21" => {
                p.expect(Tok::Semi, "';' after END-ISO-10303-21")?;
                break;
            }
            _ => return Err(SyntaxError { line, column, message: format!("expected a section or END-ISO-10303-21;, found {w}") }),
        }
    }
    if data_sections == 0 {
        let (line, column) = (p.lx.line, p.lx.column_at(p.lx.line_start, p.lx.i));
        return Err(SyntaxError { line, column, message: "no DATA section".into() });
    }
    Ok(Data { section: DataSection { meta: Vec::new(), entities }, lines })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wrap(data: &str) -> String {
        format!(
            "/* before */ISO-10303-21;\nHEADER;/* a */\nFILE_DESCRIPTION (( 'x' ),'2;1');\nFILE_NAME('a','',(''),(''),'','','');\n\
             FILE_SCHEMA(('AP214'));\nENDSEC;\nDATA;\n{data}\nENDSEC;\nEND-ISO-10303-21;\nSIGNATURE anything\n"
        )
    }

    #[test]
    fn reads_every_form() {
        let t = wrap(
            "#1 = PRODUCT_DEFINITION ( 'a''b', '\\X2\\00E9\\X0\\t\\X\\E9', #9, $ ) ;\n\
             /* comment */ #2=(LENGTH_UNIT()NAMED_UNIT(*)SI_UNIT(.MILLI.,.METRE.));\n\
             #3=MEASURE_REPRESENTATION_ITEM('',LENGTH_MEASURE(1.E-3),#2);\n\
             #4=B(( (1,2.5),(-3,.5E1) ), \"0F\", -7, +2.);",
        );
        let d = read(&t).unwrap();
        let e = &d.section.entities;
        assert_eq!(e.len(), 4);
        let EntityInstance::Simple { id: 1, record } = &e[0] else { panic!("{:?}", e[0]) };
        assert_eq!(record.name, "PRODUCT_DEFINITION");
        let Parameter::List(p) = &record.parameter else { panic!() };
        assert_eq!(p[0], Parameter::String("a'b".into()));
        assert_eq!(p[1], Parameter::String("ét\u{e9}".into()));
        assert_eq!(p[2], Parameter::Ref(Name::Entity(9)));
        assert_eq!(p[3], Parameter::NotProvided);
        let EntityInstance::Complex { id: 2, subsuper } = &e[1] else { panic!() };
        let names: Vec<&str> = subsuper.0.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["LENGTH_UNIT", "NAMED_UNIT", "SI_UNIT"]);
        assert_eq!(subsuper.0[1].parameter, Parameter::List(vec![Parameter::Omitted]));
        let EntityInstance::Simple { record, .. } = &e[2] else { panic!() };
        let Parameter::List(p) = &record.parameter else { panic!() };
        assert_eq!(p[1], Parameter::Typed { keyword: "LENGTH_MEASURE".into(), parameter: Box::new(Parameter::Real(1e-3)) });
        let EntityInstance::Simple { record, .. } = &e[3] else { panic!() };
        let Parameter::List(p) = &record.parameter else { panic!() };
        assert_eq!(p[2], Parameter::Integer(-7));
        assert_eq!(p[3], Parameter::Real(2.0));
        assert_eq!(d.lines.iter().map(|l| l.1).collect::<Vec<_>>(), [8, 9, 10, 11]);
    }

    #[test]
    fn errors_have_line_and_column() {
        let t = wrap("#1=A(1.);\n#2=B(#1,;");
        let e = read(&t).err().unwrap();
        assert_eq!((e.line, e.column), (9, 9), "{e:?}");
        assert!(e.message.contains("expected a parameter"), "{e:?}");
        let e = read(&wrap("#1=A('abc);")).err().unwrap();
        assert_eq!((e.line, e.column), (8, 6), "{e:?}");
        let e = read(&wrap("#1=A(1.)")).err().unwrap();
        assert!(e.message.contains("';' ending #1"), "{e:?}");
        let e = read(&wrap("#1=A(99999999999999999999);")).err().unwrap();
        assert!(e.message.contains("64 bits"), "{e:?}");
        let deep = format!("#1=A({}1.{});", "(".repeat(40), ")".repeat(40));
        let e = read(&wrap(&deep)).err().unwrap();
        assert!(e.message.contains("nest deeper"), "{e:?}");
        assert!(read("").is_err());
        assert!(read("ISO-10303-21;\nHEADER;\nENDSEC;\nEND-ISO-10303-21;").err().unwrap().message.contains("no DATA"));
        let e = read(&wrap("/* open")).err().unwrap();
        assert!(e.message.contains("never closed"), "{e:?}");
    }
}
