//! Checks of the product's text files: (a) they say what the code does, not how it was
//! developed, so the words of the development process (work sessions, numbered issues,
//! development branches, agents, "main's", "the seed's" for an earlier version) do not appear;
//! (b) every relative link of the user documentation (`README.md`, `docs/**/*.md`) names a
//! file or directory inside the repository.

use std::path::{Component, Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Where the process words must not appear: files, or directories scanned recursively (with
/// the file-name suffix a file must have, `""` for every file).
const WORD_SCAN: &[(&str, &str)] = &[
    ("README.md", ""),
    ("CHANGELOG.md", ""),
    ("BENCHMARKS.md", ""),
    ("docs", ""),
    ("scripts", ""),
    ("datasets", ""),
    ("models", ""),
    ("src", ""),
    ("tests", ""),
    ("benches", ""),
];

/// Not scanned for words: this checker (it names the words) and the golden data, whose bytes
/// the golden tests compare and which is regenerated, never edited.
const WORD_SKIP: &[&str] = &["tests/it/docs_check.rs", "tests/golden"];

/// Whole words (ASCII case-insensitive) that name the development process.
const WORDS: &[&str] = &[
    "session",
    "sessions",
    "agent",
    "agents",
    "agent's",
    "branch",
    "branches",
    "branched",
    "main's",
    "main\u{2019}s",
    "seed's",
    "seed\u{2019}s",
    "the issue",
];

/// Legitimate uses: (file, phrase containing the word, why it is not the process word).
const ALLOWED: &[(&str, &str, &str)] = &[
    (
        "src/camera/coverage.rs",
        "selects rather than branches",
        "a branch of the control flow: the code is branch-free",
    ),
    (
        "src/camera/render/shading.rs",
        "rather than a branch",
        "a branch of the control flow, avoided so that the loop vectorises",
    ),
    (
        "src/camera/render/shading.rs",
        "without branches",
        "a branch of the control flow, avoided so that the loop vectorises",
    ),
];

/// A process word found at `file:line`.
#[derive(Debug)]
struct Hit {
    file: String,
    line: usize,
    word: String,
    text: String,
}

fn is_word_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

/// Whether `l[start..end]` is a whole word (no word character on either side).
fn bounded(l: &[u8], start: usize, end: usize) -> bool {
    (start == 0 || !is_word_byte(l[start - 1])) && (end >= l.len() || !is_word_byte(l[end]))
}

/// The byte ranges of the process words in one line (`lower` is the line in ASCII lower case,
/// so byte offsets are the line's).
fn process_words(lower: &str) -> Vec<(usize, usize)> {
    let b = lower.as_bytes();
    let mut out = Vec::new();
    for w in WORDS {
        for (i, _) in lower.match_indices(w) {
            if bounded(b, i, i + w.len()) {
                out.push((i, i + w.len()));
            }
        }
    }
    // "issue 12", "issues 6 and 8", "issue #12", "issue#12".
    for word in ["issue", "issues"] {
        for (i, _) in lower.match_indices(word) {
            let mut j = i + word.len();
            if !bounded(b, i, j) {
                continue;
            }
            while j < b.len() && b[j] == b' ' {
                j += 1;
            }
            if j < b.len() && b[j] == b'#' {
                j += 1;
            }
            let digits = j;
            while j < b.len() && b[j].is_ascii_digit() {
                j += 1;
            }
            if j > digits && j > i + word.len() && bounded(b, i, j) {
                out.push((i, j));
            }
        }
    }
    // "#12" as an issue reference: after a space, a bracket or a comma (not `{:#08x}`, `&#38;`
    // or a colour).
    for (i, _) in lower.match_indices('#') {
        if i > 0 && !matches!(b[i - 1], b' ' | b'\t' | b'(' | b'[' | b',') {
            continue;
        }
        let mut j = i + 1;
        while j < b.len() && b[j].is_ascii_digit() {
            j += 1;
        }
        if j > i + 1 && (j >= b.len() || !is_word_byte(b[j])) {
            out.push((i, j));
        }
    }
    // One hit per place: drop a range inside another ("#4" of "issue #4").
    let all = out.clone();
    out.retain(|&(s, e)| {
        !all.iter()
            .any(|&(s2, e2)| s2 <= s && e <= e2 && (s2, e2) != (s, e))
    });
    out.sort_unstable();
    out.dedup();
    out
}

/// Whether the word at `start..end` of `lower` lies inside an allowed phrase of `file`; marks
/// the entries used.
fn allowed(file: &str, lower: &str, start: usize, end: usize, used: &mut [bool]) -> bool {
    for (k, (f, phrase, _)) in ALLOWED.iter().enumerate() {
        if *f != file {
            continue;
        }
        let phrase = phrase.to_ascii_lowercase();
        if lower
            .match_indices(&phrase)
            .any(|(p, _)| p <= start && end <= p + phrase.len())
        {
            used[k] = true;
            return true;
        }
    }
    false
}

/// Every file under `rel` (a file or a directory), repository-relative with `/` separators,
/// sorted.
fn files_under(rel: &str, suffix: &str, skip: &[&str]) -> Vec<String> {
    fn walk(root: &Path, rel: &str, suffix: &str, skip: &[&str], out: &mut Vec<String>) {
        if skip
            .iter()
            .any(|s| rel == *s || rel.starts_with(&format!("{s}/")))
        {
            return;
        }
        let path = root.join(rel);
        if path.is_dir() {
            let mut names: Vec<String> = std::fs::read_dir(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            names.sort();
            for n in names {
                walk(root, &format!("{rel}/{n}"), suffix, skip, out);
            }
        } else if path.is_file() && rel.ends_with(suffix) {
            out.push(rel.to_string());
        }
    }
    let mut out = Vec::new();
    walk(Path::new(ROOT), rel, suffix, skip, &mut out);
    out
}

/// The file as text, or `None` for a binary file (a NUL byte or not UTF-8: images, Parquet).
fn text_of(rel: &str) -> Option<String> {
    let bytes = std::fs::read(Path::new(ROOT).join(rel)).unwrap();
    if bytes.contains(&0) {
        return None;
    }
    String::from_utf8(bytes).ok()
}

#[test]
fn no_process_words_in_the_product() {
    let mut used = vec![false; ALLOWED.len()];
    let mut hits = Vec::new();
    let mut scanned = 0;
    for (rel, suffix) in WORD_SCAN {
        for file in files_under(rel, suffix, WORD_SKIP) {
            let Some(text) = text_of(&file) else { continue };
            scanned += 1;
            for (n, line) in text.lines().enumerate() {
                let lower = line.to_ascii_lowercase();
                for (s, e) in process_words(&lower) {
                    if !allowed(&file, &lower, s, e, &mut used) {
                        hits.push(Hit {
                            file: file.clone(),
                            line: n + 1,
                            word: line[s..e].to_string(),
                            text: line.trim().to_string(),
                        });
                    }
                }
            }
        }
    }
    assert!(
        scanned > 100,
        "only {scanned} text files found under {ROOT}"
    );
    let report: Vec<String> = hits
        .iter()
        .map(|h| format!("{}:{}: \"{}\" in: {}", h.file, h.line, h.word, h.text))
        .collect();
    assert!(
        hits.is_empty(),
        "{} development-process word(s); say what the code does and why, in the present tense \
         (or add a legitimate use to ALLOWED in tests/it/docs_check.rs):\n{}",
        hits.len(),
        report.join("\n")
    );
    let stale: Vec<String> = ALLOWED
        .iter()
        .zip(&used)
        .filter(|(_, u)| !**u)
        .map(|((f, p, _), _)| format!("{f}: \"{p}\""))
        .collect();
    assert!(
        stale.is_empty(),
        "ALLOWED entries that match nothing any more (remove them):\n{}",
        stale.join("\n")
    );
}

#[test]
fn process_word_matcher_finds_whole_words_only() {
    let found = |l: &str| -> Vec<String> {
        let lower = l.to_ascii_lowercase();
        let mut v: Vec<String> = process_words(&lower)
            .into_iter()
            .map(|(s, e)| lower[s..e].to_string())
            .collect();
        v.sort();
        v
    };
    assert_eq!(found("Session 7 tuned it"), ["session"]);
    assert_eq!(found("see issue 12 and issue #4"), ["issue #4", "issue 12"]);
    assert_eq!(found("fixed in (#31), see #2"), ["#2", "#31"]);
    assert_eq!(
        found("main's binary and the seed's filter"),
        ["main's", "seed's"]
    );
    assert_eq!(found("the issue's bounds"), ["the issue"]);
    assert!(found("mainstream sessionless agentic branching").is_empty());
    assert!(found("{:#08x} &#38; color #fff, the main loop, the seed 7").is_empty());
    assert!(found("session_id MAGENTA subagent").is_empty());
}

/// A link of a Markdown file: its line and its target as written.
#[derive(Debug, PartialEq)]
struct Link {
    line: usize,
    target: String,
}

/// The text of `line` with inline code spans (`` `...` ``, any number of backticks) blanked,
/// so that code such as `a[i](x)` is not read as a link.
fn without_code_spans(line: &str) -> String {
    let b = line.as_bytes();
    let mut out = line.as_bytes().to_vec();
    let mut i = 0;
    while i < b.len() {
        if b[i] != b'`' {
            i += 1;
            continue;
        }
        let mut n = 0;
        while i + n < b.len() && b[i + n] == b'`' {
            n += 1;
        }
        let fence = &line[i..i + n];
        match line[i + n..].find(fence) {
            Some(k) => {
                for c in &mut out[i..i + n + k + n] {
                    *c = b' ';
                }
                i += n + k + n;
            }
            None => i += n,
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// The link destination starting at `s` (just after `](`): `<...>` or up to the `)` that
/// closes it (balanced parentheses), without a `"title"`. `None` if it never closes.
fn destination(s: &str) -> Option<String> {
    let s = s.trim_start();
    if let Some(rest) = s.strip_prefix('<') {
        return rest.find('>').map(|e| rest[..e].to_string());
    }
    let mut depth = 0;
    for (i, c) in s.char_indices() {
        match c {
            '(' => depth += 1,
            ')' if depth == 0 => {
                let d = s[..i].trim();
                // A title after the destination: `(path "title")`.
                let d = d.split_whitespace().next().unwrap_or("");
                return Some(d.to_string());
            }
            ')' => depth -= 1,
            _ => {}
        }
    }
    None
}

/// Every link of a Markdown text outside fenced code blocks: inline links and images
/// `[text](target)`, reference definitions `[name]: target`, and HTML `src="..."` /
/// `href="..."` attributes.
fn markdown_links(text: &str) -> Vec<Link> {
    let mut links = Vec::new();
    let mut fence: Option<String> = None;
    for (n, raw) in text.lines().enumerate() {
        let t = raw.trim_start();
        let marker: String = t.chars().take_while(|c| *c == '`' || *c == '~').collect();
        if marker.len() >= 3 && marker.chars().all(|c| c == marker.chars().next().unwrap()) {
            match &fence {
                None => {
                    fence = Some(marker);
                    continue;
                }
                Some(f)
                    if marker.starts_with(f.as_str()) && t[marker.len()..].trim().is_empty() =>
                {
                    fence = None;
                    continue;
                }
                Some(_) => {}
            }
        }
        if fence.is_some() {
            continue;
        }
        let line = without_code_spans(raw);
        let mut push = |target: String| {
            links.push(Link {
                line: n + 1,
                target,
            })
        };
        for (i, _) in line.match_indices("](") {
            if let Some(d) = destination(&line[i + 2..]) {
                push(d);
            }
        }
        // `[name]: target` at the start of a line (up to three spaces of indent).
        let indent = line.len() - line.trim_start().len();
        let tl = line.trim_start();
        if indent <= 3 && tl.starts_with('[') && !tl.starts_with("[^") {
            if let Some(close) = tl.find("]:") {
                let rest = tl[close + 2..].trim();
                let rest = rest
                    .strip_prefix('<')
                    .map_or(rest, |r| r.split('>').next().unwrap());
                if let Some(d) = rest.split_whitespace().next() {
                    push(d.to_string());
                }
            }
        }
        for attr in ["src=", "href="] {
            for (i, _) in line.match_indices(attr) {
                let rest = &line[i + attr.len()..];
                let Some(q) = rest.chars().next().filter(|c| *c == '"' || *c == '\'') else {
                    continue;
                };
                if let Some(e) = rest[1..].find(q) {
                    push(rest[1..1 + e].to_string());
                }
            }
        }
    }
    links
}

/// Whether `target` leaves the repository's files: a URL with a scheme (`https:`, `mailto:`,
/// ...) or a pure `#anchor`.
fn is_external(target: &str) -> bool {
    if target.is_empty() || target.starts_with('#') {
        return true;
    }
    let scheme: String = target.chars().take_while(|c| *c != ':').collect();
    scheme.len() < target.len()
        && scheme.len() >= 2
        && scheme.starts_with(|c: char| c.is_ascii_alphabetic())
        && scheme
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.'))
}

/// `%20`-style escapes decoded (a Markdown destination may encode spaces).
fn percent_decoded(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 2 < b.len() && b[i + 1..i + 3].iter().all(u8::is_ascii_hexdigit) {
            out.push(u8::from_str_radix(&s[i + 1..i + 3], 16).unwrap());
            i += 3;
            continue;
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// The repository-relative path a relative link of `md_file` names (`#fragment` and `?query`
/// dropped; `/x` is relative to the repository root, as on a forge), or why it is refused.
fn resolve(md_file: &str, target: &str) -> Result<PathBuf, String> {
    let path = target.split(['#', '?']).next().unwrap_or("");
    let path = percent_decoded(path);
    if path.is_empty() {
        return Err("empty path".into());
    }
    let joined = match path.strip_prefix('/') {
        Some(abs) => PathBuf::from(abs),
        None => Path::new(md_file)
            .parent()
            .unwrap_or(Path::new(""))
            .join(&path),
    };
    let mut norm = PathBuf::new();
    for c in joined.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if !norm.pop() {
                    return Err("leaves the repository".into());
                }
            }
            Component::Normal(p) => norm.push(p),
            Component::RootDir | Component::Prefix(_) => {
                return Err("absolute file system path".into())
            }
        }
    }
    Ok(norm)
}

/// The `.gitignore` pattern that ignores `rel`, if any. Understands the forms a crate's
/// `.gitignore` uses: `/name` (at the root), `name` (at any depth), `*.ext`, and `dir/`.
fn ignored_by(rel: &Path) -> Option<String> {
    let text = std::fs::read_to_string(Path::new(ROOT).join(".gitignore")).ok()?;
    let parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    text.lines()
        .map(str::trim)
        .filter(|p| !p.is_empty() && !p.starts_with('#') && !p.starts_with('!'))
        .find(|p| {
            let pat = p.trim_end_matches('/');
            if let Some(anchored) = pat.strip_prefix('/') {
                let a: Vec<&str> = anchored.split('/').collect();
                parts.len() >= a.len() && parts.iter().zip(&a).all(|(x, y)| x == y)
            } else if let Some(ext) = pat.strip_prefix('*') {
                parts.last().is_some_and(|n| n.ends_with(ext))
            } else {
                parts.iter().any(|n| n == pat)
            }
        })
        .map(str::to_string)
}

/// Checks one link; `Err` says why it is broken.
fn check_link(md_file: &str, target: &str) -> Result<(), String> {
    let rel = resolve(md_file, target)?;
    let root = Path::new(ROOT);
    let full = root.join(&rel);
    if !full.exists() {
        return Err(format!("{} does not exist", rel.display()));
    }
    if let Some(pattern) = ignored_by(&rel) {
        return Err(format!(
            "{} is ignored by .gitignore (`{pattern}`): a fresh clone lacks it",
            rel.display()
        ));
    }
    // A symlink inside the repository may still point out of it.
    let canon = full.canonicalize().map_err(|e| e.to_string())?;
    if !canon.starts_with(root.canonicalize().unwrap()) {
        return Err(format!("{} resolves outside the repository", rel.display()));
    }
    Ok(())
}

#[test]
fn relative_links_of_the_documentation_resolve_inside_the_repository() {
    let mut files = files_under("README.md", "", &[]);
    files.extend(files_under("docs", ".md", &[]));
    assert!(
        files.contains(&"README.md".to_string()),
        "README.md missing"
    );
    let mut broken = Vec::new();
    let mut checked = 0;
    for file in &files {
        let text = text_of(file).unwrap_or_else(|| panic!("{file} is not UTF-8 text"));
        for link in markdown_links(&text) {
            if is_external(&link.target) {
                continue;
            }
            checked += 1;
            if let Err(why) = check_link(file, &link.target) {
                broken.push(format!("{file}:{}: ({}) {why}", link.line, link.target));
            }
        }
    }
    assert!(
        broken.is_empty(),
        "{} broken relative link(s) of {checked} (a link must name a file or directory inside \
         the repository):\n{}",
        broken.len(),
        broken.join("\n")
    );
}

#[test]
fn link_parser_reads_markdown_as_written() {
    let md = "\
See [the guide](docs/sim.md#scenarios) and ![plot](img/a%20b.png \"title\").
Code `[a](b)` is not a link, nor is this:
```sh
echo [x](y)
```
[ref]: ../shared/errata.md
<img src=\"docs/img/frame.png\" alt=\"x\"> [f(x)](math/f(x).md) [web](https://a.b/c) [top](#top)
<a href='docs/a.md'>a</a>
";
    let links: Vec<(usize, String)> = markdown_links(md)
        .into_iter()
        .map(|l| (l.line, l.target))
        .collect();
    let expected: Vec<(usize, String)> = [
        (1, "docs/sim.md#scenarios"),
        (1, "img/a%20b.png"),
        (6, "../shared/errata.md"),
        (7, "math/f(x).md"),
        (7, "https://a.b/c"),
        (7, "#top"),
        (7, "docs/img/frame.png"),
        (8, "docs/a.md"),
    ]
    .into_iter()
    .map(|(n, t)| (n, t.to_string()))
    .collect();
    assert_eq!(links, expected);
    assert!(is_external("https://a.b/c") && is_external("mailto:x@y") && is_external("#top"));
    assert!(!is_external("docs/sim.md") && !is_external("../shared"));
    assert_eq!(
        resolve("docs/sim.md", "../README.md#x").unwrap(),
        PathBuf::from("README.md")
    );
    assert_eq!(
        resolve("docs/sim.md", "img/a%20b.png").unwrap(),
        PathBuf::from("docs/img/a b.png")
    );
    assert!(resolve("README.md", "../shared/reference/errata.md").is_err());
    assert!(resolve("docs/sim.md", "../../x").is_err());
    assert_eq!(
        resolve("docs/sim.md", "/src/lib.rs").unwrap(),
        PathBuf::from("src/lib.rs")
    );
    assert_eq!(check_link("docs/sim.md", "../src/lib.rs#L3"), Ok(()));
    assert!(check_link("docs/sim.md", "../src/no-such-file.rs").is_err());
    // Ignored (or, in a fresh clone, absent): not part of the repository either way.
    assert!(check_link("README.md", ".venv").is_err());
}
