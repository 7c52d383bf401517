//! A small YAML subset, enough for EuRoC / Kalibr / OpenCV `sensor.yaml` files and tagloop's
//! `dataset.yaml`, written here rather than pulled in (`serde_yaml` is unmaintained).
//!
//! Read: block mappings nested by indentation, block sequences (`- item`), flow sequences and
//! mappings (`[1, 2]`, `{cols: 4, rows: 4, data: [...]}`) that may span lines, plain and
//! quoted scalars, `#` comments, `%YAML:1.0` / `---` / `...` lines, and tags such as
//! `!!opencv-matrix` (ignored). Not supported (reported as errors, never a panic): anchors,
//! aliases, multi-line plain or block scalars (`|`, `>`), sequences of mappings.
//!
//! Write: [`YamlOut`] emits flat `key: value` lines and the EuRoC `T_BS` mapping.

use std::fmt::Write as _;

/// A parsed YAML value. Scalars stay text; typed access converts and reports.
#[derive(Debug, Clone, PartialEq)]
pub enum Yaml {
    /// A plain or quoted scalar, as text.
    Scalar(String),
    /// A flow sequence `[a, b, ...]`.
    Seq(Vec<Yaml>),
    /// A mapping, entries in file order.
    Map(Vec<Entry>),
}

/// One `key: value` pair with the 1-based line of its key.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// The key.
    pub key: String,
    /// 1-based line of the key.
    pub line: usize,
    /// The value.
    pub value: Yaml,
}

/// A syntax error at a 1-based line.
#[derive(Debug, Clone, PartialEq)]
pub struct YamlError {
    /// 1-based line of the error.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for YamlError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "line {}: {}", self.line, self.message)
    }
}

/// Deepest nesting accepted (flow or block); deeper input is an error, not a stack overflow.
const MAX_DEPTH: usize = 32;

struct Line<'a> {
    no: usize,
    indent: usize,
    text: &'a str,
}

fn err<T>(line: usize, message: impl Into<String>) -> Result<T, YamlError> {
    Err(YamlError {
        line,
        message: message.into(),
    })
}

/// Removes a trailing `# comment` (a `#` at the start or after whitespace, outside quotes).
/// A quote only opens a quoted scalar at the start of a token, so `VI-Sensor's` is plain.
fn strip_comment(s: &str) -> &str {
    let mut quote: Option<char> = None;
    let mut prev: Option<char> = None;
    for (i, c) in s.char_indices() {
        let token_start = prev.is_none_or(|p| p.is_whitespace() || "[{,:".contains(p));
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None if (c == '\'' || c == '"') && token_start => quote = Some(c),
            None if c == '#' && prev.is_none_or(char::is_whitespace) => return &s[..i],
            None => {}
        }
        prev = Some(c);
    }
    s
}

/// Parses a document whose top level is a mapping (an empty document is an empty mapping).
pub fn parse(text: &str) -> Result<Vec<Entry>, YamlError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let no = i + 1;
        let raw = raw.strip_suffix('\r').unwrap_or(raw);
        let body = strip_comment(raw).trim_end();
        let trimmed = body.trim_start();
        if trimmed.is_empty() {
            continue;
        }
        let lead = &body[..body.len() - trimmed.len()];
        if lead.contains('\t') {
            return err(no, "tab in indentation");
        }
        let indent = lead.len();
        if indent == 0 && (trimmed.starts_with('%') || trimmed == "---" || trimmed == "...") {
            continue;
        }
        lines.push(Line {
            no,
            indent,
            text: trimmed,
        });
    }
    if lines.is_empty() {
        return Ok(Vec::new());
    }
    let mut idx = 0;
    let indent = lines[0].indent;
    let v = parse_block(&lines, &mut idx, indent, 0)?;
    if idx < lines.len() {
        return err(lines[idx].no, "unexpected indentation");
    }
    match v {
        Yaml::Map(m) => Ok(m),
        _ => err(lines[0].no, "top level must be a mapping"),
    }
}

fn is_seq_item(t: &str) -> bool {
    t == "-" || t.starts_with("- ")
}

fn parse_block(
    lines: &[Line],
    idx: &mut usize,
    indent: usize,
    depth: usize,
) -> Result<Yaml, YamlError> {
    if depth > MAX_DEPTH {
        return err(lines[*idx].no, "nesting too deep");
    }
    if is_seq_item(lines[*idx].text) {
        let mut items = Vec::new();
        while *idx < lines.len() && lines[*idx].indent == indent && is_seq_item(lines[*idx].text) {
            let l = &lines[*idx];
            let rest = l.text[1..].trim();
            *idx += 1;
            if rest.is_empty() {
                if *idx < lines.len() && lines[*idx].indent > indent {
                    let ind = lines[*idx].indent;
                    items.push(parse_block(lines, idx, ind, depth + 1)?);
                } else {
                    items.push(Yaml::Scalar(String::new()));
                }
            } else {
                items.push(parse_inline(lines, idx, rest, l.no, depth)?);
            }
        }
        return Ok(Yaml::Seq(items));
    }
    let mut entries: Vec<Entry> = Vec::new();
    while *idx < lines.len() {
        let l = &lines[*idx];
        if l.indent < indent {
            break;
        }
        if l.indent > indent {
            return err(l.no, "unexpected indentation");
        }
        if is_seq_item(l.text) {
            return err(l.no, "sequence item where a `key: value` was expected");
        }
        let (key, rest) = split_key(l.text).ok_or_else(|| YamlError {
            line: l.no,
            message: format!("expected `key: value`, got `{}`", clip(l.text)),
        })?;
        if entries.iter().any(|e| e.key == key) {
            return err(l.no, format!("duplicate key `{key}`"));
        }
        let no = l.no;
        *idx += 1;
        let rest = strip_tag(rest);
        let value = if rest.is_empty() {
            match lines.get(*idx) {
                Some(n) if n.indent > indent => {
                    let ind = n.indent;
                    parse_block(lines, idx, ind, depth + 1)?
                }
                Some(n) if n.indent == indent && is_seq_item(n.text) => {
                    parse_block(lines, idx, indent, depth + 1)?
                }
                _ => Yaml::Scalar(String::new()),
            }
        } else {
            parse_inline(lines, idx, rest, no, depth)?
        };
        entries.push(Entry {
            key,
            line: no,
            value,
        });
    }
    Ok(Yaml::Map(entries))
}

/// `key: rest` with the key unquoted; `None` if the line has no `: ` (or trailing `:`).
fn split_key(t: &str) -> Option<(String, &str)> {
    let (key, rest) = if t.starts_with('"') || t.starts_with('\'') {
        let q = t.chars().next()?;
        let end = t[1..].find(q)? + 1;
        let after = t[end + 1..].trim_start();
        let rest = after.strip_prefix(':')?;
        if !(rest.is_empty() || rest.starts_with(' ')) {
            return None;
        }
        (t[1..end].to_string(), rest)
    } else {
        let i = t
            .match_indices(':')
            .map(|(i, _)| i)
            .find(|&i| t[i + 1..].is_empty() || t[i + 1..].starts_with(' '))?;
        (t[..i].trim_end().to_string(), &t[i + 1..])
    };
    if key.is_empty() {
        return None;
    }
    Some((key, rest.trim()))
}

/// Drops a leading `!tag` / `!!tag`.
fn strip_tag(rest: &str) -> &str {
    if rest.starts_with('!') {
        match rest.find(' ') {
            Some(i) => rest[i..].trim_start(),
            None => "",
        }
    } else {
        rest
    }
}

fn clip(s: &str) -> String {
    s.chars().take(60).collect()
}

/// A value on the key's line: a scalar, or a flow collection that may continue on the
/// following lines (consumed from `idx`).
fn parse_inline(
    lines: &[Line],
    idx: &mut usize,
    rest: &str,
    no: usize,
    depth: usize,
) -> Result<Yaml, YamlError> {
    if rest.starts_with('&') || rest.starts_with('*') {
        return err(no, "anchors and aliases are not supported");
    }
    if rest == "|" || rest == ">" || rest.starts_with("|-") || rest.starts_with(">-") {
        return err(no, "block scalars are not supported");
    }
    if !(rest.starts_with('[') || rest.starts_with('{')) {
        return Ok(Yaml::Scalar(unquote(rest, no)?));
    }
    let mut text = rest.to_string();
    while !balanced(&text) {
        match lines.get(*idx) {
            Some(l) => {
                text.push(' ');
                text.push_str(l.text);
                *idx += 1;
            }
            None => return err(no, "unclosed flow collection"),
        }
    }
    let chars: Vec<char> = text.chars().collect();
    let mut p = Flow {
        s: &chars,
        i: 0,
        line: no,
    };
    let v = p.value(depth)?;
    p.ws();
    if p.i < chars.len() {
        return err(
            no,
            format!("unexpected `{}` after flow collection", chars[p.i]),
        );
    }
    Ok(v)
}

/// Brackets balance outside quotes (closers beyond the openers also count as "done": the
/// flow parser reports them).
fn balanced(s: &str) -> bool {
    let mut depth = 0i64;
    let mut quote: Option<char> = None;
    let mut prev: Option<char> = None;
    for c in s.chars() {
        let token_start = prev.is_none_or(|p| p.is_whitespace() || "[{,:".contains(p));
        prev = Some(c);
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None => match c {
                '\'' | '"' if token_start => quote = Some(c),
                '[' | '{' => depth += 1,
                ']' | '}' => depth -= 1,
                _ => {}
            },
        }
    }
    depth <= 0 && quote.is_none()
}

fn unquote(s: &str, line: usize) -> Result<String, YamlError> {
    let s = s.trim();
    for q in ['"', '\''] {
        if let Some(inner) = s.strip_prefix(q) {
            return match inner.strip_suffix(q) {
                Some(v) => Ok(v.to_string()),
                None => err(line, format!("unterminated quoted string `{}`", clip(s))),
            };
        }
    }
    Ok(s.to_string())
}

struct Flow<'a> {
    s: &'a [char],
    i: usize,
    line: usize,
}

impl Flow<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_whitespace() {
            self.i += 1;
        }
    }

    fn peek(&self) -> Option<char> {
        self.s.get(self.i).copied()
    }

    fn value(&mut self, depth: usize) -> Result<Yaml, YamlError> {
        if depth > MAX_DEPTH {
            return err(self.line, "nesting too deep");
        }
        self.ws();
        match self.peek() {
            Some('[') => {
                self.i += 1;
                let mut items = Vec::new();
                loop {
                    self.ws();
                    if self.peek() == Some(']') {
                        self.i += 1;
                        return Ok(Yaml::Seq(items));
                    }
                    items.push(self.value(depth + 1)?);
                    self.ws();
                    match self.peek() {
                        Some(',') => self.i += 1,
                        Some(']') => {}
                        other => {
                            return err(self.line, format!("expected `,` or `]`, got {other:?}"))
                        }
                    }
                }
            }
            Some('{') => {
                self.i += 1;
                let mut entries: Vec<Entry> = Vec::new();
                loop {
                    self.ws();
                    if self.peek() == Some('}') {
                        self.i += 1;
                        return Ok(Yaml::Map(entries));
                    }
                    let key = match self.scalar(true)? {
                        Yaml::Scalar(k) if !k.is_empty() => k,
                        _ => return err(self.line, "empty key in flow mapping"),
                    };
                    self.ws();
                    if self.peek() != Some(':') {
                        return err(self.line, format!("expected `:` after key `{key}`"));
                    }
                    self.i += 1;
                    let value = self.value(depth + 1)?;
                    if entries.iter().any(|e| e.key == key) {
                        return err(self.line, format!("duplicate key `{key}`"));
                    }
                    entries.push(Entry {
                        key,
                        line: self.line,
                        value,
                    });
                    self.ws();
                    match self.peek() {
                        Some(',') => self.i += 1,
                        Some('}') => {}
                        other => {
                            return err(self.line, format!("expected `,` or `}}`, got {other:?}"))
                        }
                    }
                }
            }
            _ => self.scalar(false),
        }
    }

    /// A scalar up to `,` `]` `}` (and `:` followed by a space or `{`-delimiter when a key).
    fn scalar(&mut self, key: bool) -> Result<Yaml, YamlError> {
        self.ws();
        if let Some(q @ ('"' | '\'')) = self.peek() {
            let start = self.i + 1;
            let mut j = start;
            while j < self.s.len() && self.s[j] != q {
                j += 1;
            }
            if j >= self.s.len() {
                return err(self.line, "unterminated quoted string");
            }
            self.i = j + 1;
            return Ok(Yaml::Scalar(self.s[start..j].iter().collect()));
        }
        let start = self.i;
        while let Some(c) = self.peek() {
            if c == ',' || c == ']' || c == '}' || c == '[' || c == '{' {
                break;
            }
            if key && c == ':' {
                break;
            }
            self.i += 1;
        }
        let text: String = self.s[start..self.i].iter().collect();
        Ok(Yaml::Scalar(text.trim().to_string()))
    }
}

/// Finds a key in a mapping.
pub fn get<'a>(map: &'a [Entry], key: &str) -> Option<&'a Entry> {
    map.iter().find(|e| e.key == key)
}

/// A scalar as a finite number.
pub fn as_f64(v: &Yaml) -> Result<f64, String> {
    match v {
        Yaml::Scalar(s) => match s.trim().parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => Err(format!("`{}` is not a finite number", clip(s))),
        },
        Yaml::Seq(_) => Err("expected a number, got a sequence".into()),
        Yaml::Map(_) => Err("expected a number, got a mapping".into()),
    }
}

/// A scalar as a non-negative integer (`20` or `20.0`).
pub(crate) fn as_u32(v: &Yaml) -> Result<u32, String> {
    let x = as_f64(v)?;
    if x >= 0.0 && x <= u32::MAX as f64 && x.fract() == 0.0 {
        Ok(x as u32)
    } else {
        Err(format!("expected a non-negative integer, got {x}"))
    }
}

/// A sequence of exactly `N` numbers.
pub(crate) fn as_f64_array<const N: usize>(v: &Yaml) -> Result<[f64; N], String> {
    match v {
        Yaml::Seq(items) if items.len() == N => {
            let mut out = [0.0; N];
            for (i, item) in items.iter().enumerate() {
                out[i] = as_f64(item).map_err(|e| format!("element {i}: {e}"))?;
            }
            Ok(out)
        }
        Yaml::Seq(items) => Err(format!("expected {N} numbers, got {}", items.len())),
        _ => Err(format!("expected a sequence of {N} numbers")),
    }
}

/// A scalar as text.
pub fn as_str(v: &Yaml) -> Result<&str, String> {
    match v {
        Yaml::Scalar(s) => Ok(s),
        _ => Err("expected a scalar".into()),
    }
}

/// A 4x4 matrix written as `{cols: 4, rows: 4, data: [16 numbers]}` (EuRoC) or OpenCV's
/// `!!opencv-matrix` with `rows, cols, dt, data` in any order; `data` is row-major.
pub(crate) fn as_matrix4(v: &Yaml) -> Result<[[f64; 4]; 4], String> {
    let Yaml::Map(m) = v else {
        return Err("expected a mapping with rows, cols, data".into());
    };
    for (k, want) in [("rows", 4), ("cols", 4)] {
        let e = get(m, k).ok_or_else(|| format!("missing `{k}`"))?;
        let n = as_u32(&e.value).map_err(|r| format!("`{k}`: {r}"))?;
        if n != want {
            return Err(format!("`{k}` must be 4, got {n}"));
        }
    }
    let data = get(m, "data").ok_or("missing `data`")?;
    let flat: [f64; 16] = as_f64_array(&data.value).map_err(|r| format!("`data`: {r}"))?;
    let mut out = [[0.0; 4]; 4];
    for (i, row) in out.iter_mut().enumerate() {
        row.copy_from_slice(&flat[4 * i..4 * i + 4]);
    }
    Ok(out)
}

/// Emits flat YAML.
#[derive(Default)]
pub struct YamlOut {
    /// The YAML emitted so far.
    pub text: String,
}

impl YamlOut {
    /// Appends `c` as `#` comment lines.
    pub fn comment(&mut self, c: &str) -> &mut Self {
        for l in c.lines() {
            let _ = writeln!(self.text, "# {l}");
        }
        self
    }

    /// A raw (already formatted) value.
    pub fn raw(&mut self, key: &str, value: &str) -> &mut Self {
        let _ = writeln!(self.text, "{key}: {value}");
        self
    }

    /// A string, quoted when it could be misread (empty, special characters, or a number).
    pub fn str(&mut self, key: &str, value: &str) -> &mut Self {
        let plain = !value.is_empty()
            && value.parse::<f64>().is_err()
            && value
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || " _-.()/+".contains(c))
            && !value.starts_with(' ')
            && !value.ends_with(' ')
            && !value.starts_with('-');
        if plain {
            self.raw(key, value)
        } else {
            // Single-quoted: no escapes except '' (which we avoid by replacing).
            let v: String = value
                .chars()
                .map(|c| if c == '\'' || c.is_control() { ' ' } else { c })
                .collect();
            self.raw(key, &format!("'{v}'"))
        }
    }

    /// A number, in the shortest form that reads back exactly.
    pub fn num(&mut self, key: &str, value: f64) -> &mut Self {
        self.raw(key, &super::format::fmt_f64(value))
    }

    /// A flow sequence of numbers.
    pub fn list(&mut self, key: &str, values: &[f64]) -> &mut Self {
        let items: Vec<String> = values.iter().map(|v| super::format::fmt_f64(*v)).collect();
        self.raw(key, &format!("[{}]", items.join(", ")))
    }

    /// EuRoC's `T_BS` layout: `cols`, `rows`, then `data` with one matrix row per line.
    pub(crate) fn matrix4(&mut self, key: &str, m: &[[f64; 4]; 4]) -> &mut Self {
        let _ = writeln!(self.text, "{key}:\n  cols: 4\n  rows: 4");
        let rows: Vec<String> = m
            .iter()
            .map(|r| {
                r.iter()
                    .map(|v| super::format::fmt_f64(*v))
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .collect();
        let _ = writeln!(self.text, "  data: [{}]", rows.join(",\n         "));
        self
    }

    /// An empty line.
    pub(crate) fn blank(&mut self) -> &mut Self {
        self.text.push('\n');
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EUROC_CAM: &str = "# General sensor definitions.
sensor_type: camera
comment: VI-Sensor cam0 (MT9M034)

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
         0.0, 0.0, 0.0, 1.0]

# Camera specific definitions.
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
";

    #[test]
    fn reads_euroc_camera_yaml() {
        let m = parse(EUROC_CAM).unwrap();
        assert_eq!(
            as_str(&get(&m, "sensor_type").unwrap().value).unwrap(),
            "camera"
        );
        assert_eq!(
            as_str(&get(&m, "comment").unwrap().value).unwrap(),
            "VI-Sensor cam0 (MT9M034)"
        );
        let t = as_matrix4(&get(&m, "T_BS").unwrap().value).unwrap();
        assert_eq!(t[1][0], 0.999557249008);
        assert_eq!(t[3], [0.0, 0.0, 0.0, 1.0]);
        let k: [f64; 4] = as_f64_array(&get(&m, "intrinsics").unwrap().value).unwrap();
        assert_eq!(k, [458.654, 457.296, 367.215, 248.375]);
        assert_eq!(get(&m, "rate_hz").unwrap().line, 15);
    }

    #[test]
    fn reads_opencv_matrix_and_flow_mapping() {
        let text = "%YAML:1.0\n---\nT_BS: !!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: d\n   data: [ 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1. ]\nother: {cols: 4, rows: 4, data: [1, 0, 0, 0.5,\n  0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}\nname: 'a: b # c'\n";
        let m = parse(text).unwrap();
        let t = as_matrix4(&get(&m, "T_BS").unwrap().value).unwrap();
        assert_eq!(t[2][2], 1.0);
        let o = as_matrix4(&get(&m, "other").unwrap().value).unwrap();
        assert_eq!(o[0][3], 0.5);
        assert_eq!(as_str(&get(&m, "name").unwrap().value).unwrap(), "a: b # c");
    }

    #[test]
    fn errors_name_lines() {
        assert_eq!(parse("a: 1\n  b: 2\n").unwrap_err().line, 2);
        assert_eq!(parse("a: 1\na: 2\n").unwrap_err().line, 2);
        assert_eq!(parse("x: [1, 2\n").unwrap_err().line, 1);
        assert!(parse("just text\n").is_err());
        // A UTF-8 byte-order mark is not part of the first key.
        assert_eq!(parse("\u{feff}a: 1\n").unwrap()[0].key, "a");
    }

    #[test]
    fn writer_output_parses_back() {
        let mut y = YamlOut::default();
        y.comment("hi")
            .str("s", "tag36h11")
            .str("odd", "x: y, 'q'")
            .num("n", 0.1)
            .list("l", &[1.0, -2.5e-9])
            .matrix4("T_BS", &crate::dataset::format::IDENTITY4);
        let m = parse(&y.text).unwrap();
        assert_eq!(as_str(&get(&m, "odd").unwrap().value).unwrap(), "x: y,  q ");
        assert_eq!(as_f64(&get(&m, "n").unwrap().value).unwrap(), 0.1);
        let l: [f64; 2] = as_f64_array(&get(&m, "l").unwrap().value).unwrap();
        assert_eq!(l, [1.0, -2.5e-9]);
        assert_eq!(
            as_matrix4(&get(&m, "T_BS").unwrap().value).unwrap(),
            crate::dataset::format::IDENTITY4
        );
    }
}
