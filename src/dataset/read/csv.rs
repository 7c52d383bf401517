//! CSV rows: header check, timestamps and numbers, one `(line, value)` per good row, and
//! the monotonic-time filter every stream applies.

use super::*;

/// Column labels of a header constant, as spelled (units dropped), for messages.
pub(super) fn labels(header: &str) -> Vec<&str> {
    header
        .trim_start_matches('#')
        .split(',')
        .map(|c| c.split('[').next().unwrap_or(c).trim())
        .collect()
}

pub(super) fn clip(s: &str) -> String {
    let mut out: String = s.chars().take(40).collect();
    if s.chars().count() > 40 {
        out.push_str("...");
    }
    out
}

/// Parses a timestamp field: a non-negative integer of nanoseconds.
pub(super) fn parse_ts(s: &str) -> Result<u64, String> {
    s.parse::<u64>()
        .map_err(|_| format!("timestamp `{}` is not a non-negative integer [ns]", clip(s)))
}

pub(super) fn parse_num(label: &str, s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => Err(format!("`{label}` = `{}` is not a finite number", clip(s))),
    }
}

/// Splits `bytes` into CSV rows, checks the header, and hands each data row's fields to
/// `parse`; returns `(line, value)` of the rows that parsed. Blank lines and `#` comment
/// lines after the header are ignored.
pub fn parse_csv_rows<T>(
    bytes: &[u8],
    header: &str,
    sink: &mut ProblemSink,
    mut parse: impl FnMut(&[&str]) -> Result<T, String>,
) -> Vec<(usize, T)> {
    let expected = header_names(header);
    let n_cols = expected.len();
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let mut out = Vec::new();
    let mut seen_first = false;
    let ends_with_newline = bytes.last() == Some(&b'\n');
    let n_lines = bytes.split(|&b| b == b'\n').count();
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let no = i + 1;
        let is_last = i + 1 == n_lines;
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let Ok(line) = std::str::from_utf8(raw) else {
            sink.push(Some(no), "not UTF-8 text; row skipped");
            seen_first = true;
            continue;
        };
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if line.starts_with('#') {
            if !seen_first {
                seen_first = true;
                let got = header_names(line);
                if got.len() != n_cols {
                    sink.push(
                        Some(no),
                        format!(
                            "header has {} columns, expected {n_cols} (`{}`)",
                            got.len(),
                            clip(header)
                        ),
                    );
                } else if let Some(k) = (0..n_cols).find(|&k| got[k] != expected[k]) {
                    sink.push(
                        Some(no),
                        format!(
                            "header column {} is `{}`, expected `{}`; columns read in the standard order",
                            k + 1,
                            clip(&got[k]),
                            expected[k]
                        ),
                    );
                }
            }
            continue;
        }
        if !seen_first {
            seen_first = true;
            sink.push(
                Some(no),
                format!("no header line (expected `{}`)", clip(header)),
            );
        }
        let mut fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() == n_cols + 1 && fields.last() == Some(&"") {
            fields.pop();
        }
        let truncated = is_last && !ends_with_newline;
        let result = if fields.len() != n_cols {
            Err(format!("expected {n_cols} fields, found {}", fields.len()))
        } else {
            parse(&fields)
        };
        match result {
            Ok(v) => out.push((no, v)),
            Err(reason) if truncated => sink.push(
                Some(no),
                format!("truncated last row (interrupted write?): {reason}; row skipped"),
            ),
            Err(reason) => sink.push(Some(no), format!("{reason}; row skipped")),
        }
    }
    out
}

/// Keeps rows whose key strictly increases; names and skips the others.
pub(super) fn keep_increasing<T, K: PartialOrd + Copy + std::fmt::Debug>(
    rows: Vec<(usize, T)>,
    sink: &mut ProblemSink,
    key: impl Fn(&T) -> K,
    show: impl Fn(K) -> String,
) -> Vec<(usize, T)> {
    let mut out: Vec<(usize, T)> = Vec::with_capacity(rows.len());
    for (line, r) in rows {
        let k = key(&r);
        if let Some((last_line, last)) = out.last() {
            let lk = key(last);
            if k == lk {
                sink.push(
                    Some(line),
                    format!(
                        "duplicate timestamp {} (first at line {last_line}); row skipped",
                        show(k)
                    ),
                );
                continue;
            }
            if k < lk {
                sink.push(
                    Some(line),
                    format!(
                        "timestamp {} goes back from {} (line {last_line}); row skipped",
                        show(k),
                        show(lk)
                    ),
                );
                continue;
            }
        }
        out.push((line, r));
    }
    out
}

pub(super) fn nums<const N: usize>(
    labels: &[&str],
    fields: &[&str],
    from: usize,
) -> Result<[f64; N], String> {
    let mut out = [0.0; N];
    for (k, v) in out.iter_mut().enumerate() {
        *v = parse_num(labels[from + k], fields[from + k])?;
    }
    Ok(out)
}
