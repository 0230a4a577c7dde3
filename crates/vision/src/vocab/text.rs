//! DBoW2 / ORB-SLAM text vocabulary format (`ORBvoc.txt`), as written by
//! `TemplatedVocabulary::saveToTextFile` and read by `loadFromTextFile` (ORB_SLAM2's
//! `Thirdparty/DBoW2`):
//!
//! ```text
//! k L  scoringType weightingType            <- note DBoW2 writes two spaces after L
//! parent isLeaf b0 b1 … b31  weight        <- one line per node except the root, node ids 1, 2, …
//! ```
//!
//! `b0 … b31` are the descriptor bytes in OpenCV order, each followed by a space (`FORB::toString`),
//! hence the double space before the weight, which is printed by `operator<<(double)` (C `%g`,
//! 6 significant digits). Leaves become words in file order. Export reproduces these bytes
//! exactly, so import → export of a file this crate (or DBoW2) wrote is byte-identical.
//!
//! Import is stricter than DBoW2 (which trusts the file): every token is checked and any problem
//! is a [`TextFormatError`] with the 1-based line number. Blank lines are skipped (DBoW2 turns
//! the empty line after the final newline into a bogus child of the root).

use std::fmt::Write as _;
use std::io::BufRead;

use thiserror::Error;

use super::tree::{DbowScoring, DbowWeighting, RawNode, TreeError, Vocabulary};
use lifemap_geometry::features::Descriptor;

/// What is wrong on a line.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TextErrorKind {
    #[error("the file is empty")]
    Empty,
    #[error("missing field `{0}`")]
    MissingField(&'static str),
    #[error("field `{field}`: `{token}` is not a valid value")]
    BadValue { field: &'static str, token: String },
    #[error("unexpected extra token `{0}`")]
    TrailingToken(String),
    #[error("{0}")]
    Tree(TreeError),
    #[error("read error: {0}")]
    Io(String),
}

/// A malformed vocabulary file: 1-based line number and reason.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("vocabulary text line {line}: {kind}")]
pub struct TextFormatError {
    pub line: usize,
    pub kind: TextErrorKind,
}

fn err(line: usize, kind: TextErrorKind) -> TextFormatError {
    TextFormatError { line, kind }
}

fn next_token<'a>(
    tokens: &mut impl Iterator<Item = &'a str>,
    line: usize,
    field: &'static str,
) -> Result<&'a str, TextFormatError> {
    tokens.next().ok_or_else(|| err(line, TextErrorKind::MissingField(field)))
}

fn parse_int<T: std::str::FromStr>(
    token: &str,
    line: usize,
    field: &'static str,
) -> Result<T, TextFormatError> {
    token
        .parse::<T>()
        .map_err(|_| err(line, TextErrorKind::BadValue { field, token: token.to_owned() }))
}

fn bad(line: usize, field: &'static str, token: &str) -> TextFormatError {
    err(line, TextErrorKind::BadValue { field, token: token.to_owned() })
}

struct Header {
    k: u32,
    depth: u32,
    scoring: DbowScoring,
    weighting: DbowWeighting,
}

fn parse_header(s: &str, line: usize) -> Result<Header, TextFormatError> {
    let mut t = s.split_ascii_whitespace();
    let k_tok = next_token(&mut t, line, "k")?;
    let k: u32 = parse_int(k_tok, line, "k")?;
    let l_tok = next_token(&mut t, line, "L")?;
    let depth: u32 = parse_int(l_tok, line, "L")?;
    let s_tok = next_token(&mut t, line, "scoringType")?;
    let scoring = DbowScoring::from_code(parse_int(s_tok, line, "scoringType")?)
        .ok_or_else(|| bad(line, "scoringType", s_tok))?;
    let w_tok = next_token(&mut t, line, "weightingType")?;
    let weighting = DbowWeighting::from_code(parse_int(w_tok, line, "weightingType")?)
        .ok_or_else(|| bad(line, "weightingType", w_tok))?;
    if let Some(extra) = t.next() {
        return Err(err(line, TextErrorKind::TrailingToken(extra.to_owned())));
    }
    if !(2..=255).contains(&k) {
        return Err(bad(line, "k", k_tok));
    }
    if !(1..=16).contains(&depth) {
        return Err(bad(line, "L", l_tok));
    }
    Ok(Header { k, depth, scoring, weighting })
}

fn parse_node(s: &str, line: usize) -> Result<RawNode, TextFormatError> {
    let mut t = s.split_ascii_whitespace();
    let parent = parse_int(next_token(&mut t, line, "parent")?, line, "parent")?;
    let leaf_tok = next_token(&mut t, line, "isLeaf")?;
    let is_leaf = match leaf_tok {
        "0" => false,
        "1" => true,
        other => return Err(bad(line, "isLeaf", other)),
    };
    let mut bytes = [0u8; 32];
    for b in bytes.iter_mut() {
        *b = parse_int(next_token(&mut t, line, "descriptor byte")?, line, "descriptor byte")?;
    }
    let w_tok = next_token(&mut t, line, "weight")?;
    let weight: f64 = w_tok.parse().map_err(|_| bad(line, "weight", w_tok))?;
    if !(weight.is_finite() && weight >= 0.0) {
        return Err(bad(line, "weight", w_tok));
    }
    if let Some(extra) = t.next() {
        return Err(err(line, TextErrorKind::TrailingToken(extra.to_owned())));
    }
    Ok(RawNode { parent, is_leaf, centroid: Descriptor(bytes).words(), weight })
}

impl Vocabulary {
    /// Parses a DBoW2 text vocabulary held in memory.
    pub fn from_dbow2_text(text: &str) -> Result<Self, TextFormatError> {
        Self::read_dbow2_text(text.as_bytes())
    }

    /// Parses a DBoW2 text vocabulary from a reader (e.g. a `BufReader<File>` on `ORBvoc.txt`).
    pub fn read_dbow2_text(mut reader: impl BufRead) -> Result<Self, TextFormatError> {
        let mut buf = String::new();
        let mut line_no = 0usize;
        let mut header = None;
        let mut nodes = Vec::new();
        let mut node_lines = vec![0usize]; // node id → line (root: 0)
        loop {
            buf.clear();
            let n = reader
                .read_line(&mut buf)
                .map_err(|e| err(line_no + 1, TextErrorKind::Io(e.to_string())))?;
            if n == 0 {
                break;
            }
            line_no += 1;
            if buf.trim().is_empty() {
                continue;
            }
            match header {
                None => header = Some(parse_header(&buf, line_no)?),
                Some(_) => {
                    nodes.push(parse_node(&buf, line_no)?);
                    node_lines.push(line_no);
                }
            }
        }
        let header = header.ok_or_else(|| err(1, TextErrorKind::Empty))?;
        Vocabulary::from_raw(header.k, header.depth, header.scoring, header.weighting, &nodes)
            .map_err(|e| {
                let node = match &e {
                    TreeError::ParentNotBefore { node, .. }
                    | TreeError::ParentIsLeaf { node, .. }
                    | TreeError::ChildrenNotConsecutive { node, .. }
                    | TreeError::TooManyChildren { node, .. }
                    | TreeError::TooDeep { node, .. }
                    | TreeError::InternalWithoutChildren { node }
                    | TreeError::BadWeight { node, .. } => *node as usize,
                    TreeError::BadBranching(_) | TreeError::BadDepth(_) => 0,
                    TreeError::NoWords => node_lines.len() - 1,
                };
                let line = node_lines.get(node).copied().filter(|&l| l > 0).unwrap_or(1);
                err(line, TextErrorKind::Tree(e))
            })
    }

    /// Writes the vocabulary exactly as DBoW2's `saveToTextFile` does.
    pub fn to_dbow2_text(&self) -> String {
        let mut out = String::with_capacity(self.num_nodes() * 140);
        // `write!` into a String cannot fail.
        let _ = writeln!(
            out,
            "{} {}  {} {}",
            self.branching(),
            self.depth(),
            self.scoring() as u8,
            self.weighting() as u8
        );
        for node in self.raw_nodes() {
            let _ = write!(out, "{} {} ", node.parent, u8::from(node.is_leaf));
            for b in Descriptor::from_words(node.centroid).0 {
                let _ = write!(out, "{b} ");
            }
            let _ = writeln!(out, " {}", format_c_g(node.weight));
        }
        out
    }
}

/// C's `printf("%g", x)` (precision 6), which is what `std::ostream << double` prints.
pub(crate) fn format_c_g(x: f64) -> String {
    if x == 0.0 {
        return if x.is_sign_negative() { "-0" } else { "0" }.to_owned();
    }
    if !x.is_finite() {
        return if x.is_nan() {
            "nan".to_owned()
        } else if x > 0.0 {
            "inf".to_owned()
        } else {
            "-inf".to_owned()
        };
    }
    let sci = format!("{x:.5e}");
    let (mantissa, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    if !(-4..6).contains(&exp) {
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{}e{sign}{:02}", strip_fraction_zeros(mantissa), exp.abs())
    } else {
        let precision = (5 - exp) as usize;
        strip_fraction_zeros(&format!("{x:.precision$}")).to_owned()
    }
}

fn strip_fraction_zeros(s: &str) -> &str {
    if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.') } else { s }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn c_g_formatting_matches_printf() {
        let cases = [
            (0.0, "0"),
            (1.0, "1"),
            (7.148_694_2, "7.14869"),
            (0.693_148_5, "0.693148"),
            (123_456.7, "123457"),
            (1_234_567.0, "1.23457e+06"),
            (0.000_012_5, "1.25e-05"),
            (0.000_1, "0.0001"),
            (2.5, "2.5"),
            (9.999_999, "10"),
            (999_999.6, "1e+06"),
        ];
        for (x, want) in cases {
            assert_eq!(format_c_g(x), want, "{x}");
        }
    }

    /// A 2-ary, depth-2 file in DBoW2's layout: node 1 (internal, byte 0 = 1), node 2 (leaf,
    /// bytes 254, 255…), nodes 3 and 4 (leaves under node 1).
    fn tiny() -> String {
        let line = |parent: u32, leaf: u8, first: u8, rest: u8, weight: &str| {
            let mut s = format!("{parent} {leaf} {first} ");
            for _ in 1..32 {
                s.push_str(&format!("{rest} "));
            }
            s + " " + weight + "\n"
        };
        "2 2  0 0\n".to_owned()
            + &line(0, 0, 1, 0, "0")
            + &line(0, 1, 254, 255, "0.693147")
            + &line(1, 1, 0, 0, "0.405465")
            + &line(1, 1, 3, 0, "1.09861")
    }

    #[test]
    fn tiny_file_parses_and_round_trips() {
        let v = Vocabulary::from_dbow2_text(&tiny()).expect("valid file");
        assert_eq!((v.branching(), v.depth(), v.num_words()), (2, 2, 3));
        // Words in file order of leaves: node 2 → word 0, node 3 → 1, node 4 → 2.
        assert_eq!(v.word_node(0), Some(2));
        assert_eq!(v.word_node(2), Some(4));
        assert_eq!(v.word_weight(1), 0.405465);
        assert_eq!(v.to_dbow2_text(), tiny());
    }

    fn error_line(text: &str) -> (usize, TextErrorKind) {
        match Vocabulary::from_dbow2_text(text) {
            Ok(_) => panic!("accepted malformed input"),
            Err(e) => (e.line, e.kind),
        }
    }

    #[test]
    fn malformed_inputs_are_typed_errors_with_lines() {
        assert_eq!(error_line("").1, TextErrorKind::Empty);
        assert!(matches!(
            error_line("10 x 0 0\n"),
            (1, TextErrorKind::BadValue { field: "L", .. })
        ));
        assert!(matches!(
            error_line("10 6 9 0\n"),
            (1, TextErrorKind::BadValue { field: "scoringType", .. })
        ));
        let byte_out_of_range = tiny().replacen("254", "256", 1);
        assert!(matches!(
            error_line(&byte_out_of_range),
            (3, TextErrorKind::BadValue { field: "descriptor byte", .. })
        ));
        let truncated: String = tiny().lines().take(3).collect::<Vec<_>>().join("\n") + "\n0 1 3 4";
        assert!(matches!(error_line(&truncated), (4, TextErrorKind::MissingField(_))));
        let child_of_leaf = tiny().replacen("\n1 1 0 0", "\n2 1 0 0", 1);
        assert!(matches!(
            error_line(&child_of_leaf),
            (4, TextErrorKind::Tree(TreeError::ParentIsLeaf { .. }))
        ));
        let forward_parent = tiny().replacen("\n1 1 0 0", "\n9 1 0 0", 1);
        assert!(matches!(
            error_line(&forward_parent),
            (4, TextErrorKind::Tree(TreeError::ParentNotBefore { .. }))
        ));
        let nan_weight = tiny().replacen("1.09861", "nan", 1);
        assert!(matches!(
            error_line(&nan_weight),
            (5, TextErrorKind::BadValue { field: "weight", .. })
        ));
        let dangling: String = tiny().lines().take(2).map(|l| format!("{l}\n")).collect();
        assert!(matches!(
            error_line(&dangling),
            (
                _,
                TextErrorKind::Tree(TreeError::NoWords | TreeError::InternalWithoutChildren { .. })
            )
        ));
    }
}
