//! The size of the workspace's functions: in the non-test code of every workspace
//! package's `src/` (the binary's and each crate's), no function is longer than
//! [`MAX_LINES`] lines or takes more than [`MAX_ARGS`] arguments, but those
//! [`STILL_OVER`] lists, a list that only shrinks.
//!
//! Test code does not count: an item under `#[cfg(test)]` (a `mod tests { … }`, or the
//! file a `#[cfg(test)] mod x;` names) is skipped, and `tests/`, `benches/` and
//! `examples/` are not read. A function's length runs from the line of its `fn` to the
//! line of its closing brace, both included (its doc comment and attributes left
//! out); a nested `fn` counts in its own length and in its parent's. Arguments are
//! counted as clippy's `too_many_arguments` counts them, `self` included.
//!
//! `cargo test --all-features --test tests function_size -- --nocapture` prints the
//! five longest functions; a failure lists them with what is over.

use std::path::{Path, PathBuf};

/// The longest a function may be, in lines.
const MAX_LINES: usize = 80;
/// The most arguments a function may take.
const MAX_ARGS: usize = 7;

/// The functions still over a limit (file, function name), left for a later pass:
/// `src/sim/` (issue 46), `src/runtime/remote/` and `src/runtime/agent/remote.rs`
/// (issue 45) and `src/runtime/agent/mavlink/shim.rs` (issue 41), which landed beside
/// this list, `common/src/belief.rs` and `common/src/scenario/emitters.rs` (issue 37,
/// several emitters). Each must still be over: one brought under the limits leaves
/// the list.
const STILL_OVER: &[(&str, &str)] = &[
    ("common/src/belief.rs", "into_belief"),
    ("common/src/scenario/emitters.rs", "resolve_one"),
    ("src/runtime/agent/mavlink/shim.rs", "absorb"),
    ("src/runtime/agent/mavlink/shim.rs", "enter_mode"),
    ("src/runtime/agent/mavlink/shim.rs", "fly_tick"),
    ("src/runtime/agent/mavlink/shim.rs", "identify"),
    ("src/runtime/agent/remote.rs", "open"),
    ("src/runtime/remote/bridge.rs", "start"),
    ("src/runtime/remote/bridge.rs", "up_thread"),
    ("src/sim/merge.rs", "run"),
    ("src/sim/plot.rs", "draw_snapshots"),
    ("src/sim/shard.rs", "run"),
];

/// One function: where it is, how long, how many arguments.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Function {
    /// Relative to the workspace root.
    file: String,
    name: String,
    line: usize,
    lines: usize,
    args: usize,
}

impl Function {
    fn is_over(&self) -> bool {
        self.lines > MAX_LINES || self.args > MAX_ARGS
    }
}

impl std::fmt::Display for Function {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:4} lines, {} args: {}:{} {}",
            self.lines, self.args, self.file, self.line, self.name
        )
    }
}

/// What the scanner sees of Rust source: comments and the insides of literals are
/// gone, every identifier and punctuation character is a token on its line.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Tok {
    Ident(String),
    /// One punctuation character, or `->` / `=>` (so that their `>` closes nothing).
    Punct(&'static str),
    /// A string, character or number literal, or a lifetime.
    Other,
}

/// The tokens of `src`, each with its line (from 1).
fn tokens(src: &str) -> Vec<(Tok, usize)> {
    let chars: Vec<char> = src.chars().collect();
    let (mut i, mut line, mut out) = (0, 1, Vec::new());
    let at = |i: usize, s: &str| s.chars().enumerate().all(|(k, c)| chars.get(i + k) == Some(&c));
    while i < chars.len() {
        let c = chars[i];
        let start_line = line;
        if c == '\n' {
            line += 1;
            i += 1;
        } else if c.is_whitespace() {
            i += 1;
        } else if at(i, "//") {
            while i < chars.len() && chars[i] != '\n' {
                i += 1;
            }
        } else if at(i, "/*") {
            let mut depth = 0;
            while i < chars.len() {
                if at(i, "/*") {
                    depth += 1;
                    i += 2;
                } else if at(i, "*/") {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    line += usize::from(chars[i] == '\n');
                    i += 1;
                }
            }
        } else if let Some(end) = raw_string_end(&chars, i) {
            line += chars[i..end].iter().filter(|&&c| c == '\n').count();
            out.push((Tok::Other, start_line));
            i = end;
        } else if c == '"' || ((c == 'b' || c == 'c') && chars.get(i + 1) == Some(&'"')) {
            let begin = i;
            i += if c == '"' { 1 } else { 2 };
            while i < chars.len() && chars[i] != '"' {
                i += if chars[i] == '\\' { 2 } else { 1 };
            }
            i = i.min(chars.len());
            line += chars[begin..i].iter().filter(|&&c| c == '\n').count();
            out.push((Tok::Other, start_line));
            i += 1;
        } else if c == '\'' || (c == 'b' && chars.get(i + 1) == Some(&'\'')) {
            i = char_or_lifetime_end(&chars, if c == 'b' { i + 1 } else { i });
            out.push((Tok::Other, start_line));
        } else if c.is_alphabetic() || c == '_' {
            let begin = if at(i, "r#") { i + 2 } else { i };
            let mut end = begin;
            while end < chars.len() && (chars[end].is_alphanumeric() || chars[end] == '_') {
                end += 1;
            }
            out.push((Tok::Ident(chars[begin..end].iter().collect()), start_line));
            i = end;
        } else if c.is_ascii_digit() {
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            out.push((Tok::Other, start_line));
        } else if at(i, "->") || at(i, "=>") {
            out.push((Tok::Punct(if c == '-' { "->" } else { "=>" }), start_line));
            i += 2;
        } else {
            const PUNCT: &str = "{}()[]<>,;#:&*!=+-/%^|.?@$~";
            let p = PUNCT.find(c).map_or("?", |k| &PUNCT[k..k + 1]);
            out.push((Tok::Punct(p), start_line));
            i += 1;
        }
    }
    out
}

/// The end (one past) of a raw string literal (`r"…"`, `r#"…"#`, `br#…`, `cr#…`)
/// starting at `i`, if one does.
fn raw_string_end(chars: &[char], i: usize) -> Option<usize> {
    let mut k = i;
    if matches!(chars.get(k), Some('b' | 'c')) {
        k += 1;
    }
    if chars.get(k) != Some(&'r') {
        return None;
    }
    k += 1;
    let hashes = chars[k..].iter().take_while(|&&c| c == '#').count();
    k += hashes;
    if chars.get(k) != Some(&'"') {
        return None;
    }
    k += 1;
    while k < chars.len() {
        if chars[k] == '"' && chars[k + 1..].iter().take(hashes).filter(|&&c| c == '#').count() == hashes {
            return Some(k + 1 + hashes);
        }
        k += 1;
    }
    Some(chars.len())
}

/// The end (one past) of the character literal or lifetime at `i` (a `'`).
fn char_or_lifetime_end(chars: &[char], i: usize) -> usize {
    match (chars.get(i + 1), chars.get(i + 2)) {
        (Some('\\'), _) => {
            let mut k = i + 2;
            while k < chars.len() && chars[k] != '\'' {
                k += 1;
            }
            k + 1
        }
        (Some(_), Some('\'')) => i + 3,
        _ => {
            let mut k = i + 1;
            while k < chars.len() && (chars[k].is_alphanumeric() || chars[k] == '_') {
                k += 1;
            }
            k
        }
    }
}

fn punct(t: &(Tok, usize), p: &str) -> bool {
    matches!(&t.0, Tok::Punct(q) if *q == p)
}

/// The index of the bracket closing the one at `open` (`{`, `(` or `[`).
fn closing(toks: &[(Tok, usize)], open: usize) -> usize {
    let (o, c) = match &toks[open].0 {
        Tok::Punct("(") => ("(", ")"),
        Tok::Punct("[") => ("[", "]"),
        _ => ("{", "}"),
    };
    let mut depth = 0;
    for (k, t) in toks.iter().enumerate().skip(open) {
        if punct(t, o) {
            depth += 1;
        } else if punct(t, c) {
            depth -= 1;
            if depth == 0 {
                return k;
            }
        }
    }
    toks.len() - 1
}

/// The last token of the item starting at `k`: its closing brace, or its `;`.
fn item_end(toks: &[(Tok, usize)], mut k: usize) -> usize {
    while k < toks.len() {
        if punct(&toks[k], "{") {
            return closing(toks, k);
        }
        if punct(&toks[k], ";") {
            return k;
        }
        if punct(&toks[k], "(") || punct(&toks[k], "[") {
            k = closing(toks, k);
        }
        k += 1;
    }
    toks.len() - 1
}

/// The arguments between the parentheses at `open` and `close`.
fn count_args(toks: &[(Tok, usize)], open: usize, close: usize) -> usize {
    let (mut depth, mut commas, mut trailing) = (0i32, 0, true);
    for t in &toks[open + 1..close] {
        match &t.0 {
            Tok::Punct("(" | "[" | "{" | "<") => depth += 1,
            Tok::Punct(")" | "]" | "}" | ">") => depth -= 1,
            Tok::Punct(",") if depth == 0 => {
                commas += 1;
                trailing = true;
                continue;
            }
            _ => {}
        }
        trailing = false;
    }
    if open + 1 == close {
        0
    } else {
        commas + usize::from(!trailing)
    }
}

/// The functions of one file (`file` names it in the result), and the files its
/// `#[cfg(test)] mod x;` items name (the module names).
fn functions(file: &str, src: &str) -> (Vec<Function>, Vec<String>) {
    let toks = tokens(src);
    let (mut found, mut test_modules, mut k) = (Vec::new(), Vec::new(), 0);
    while k < toks.len() {
        if punct(&toks[k], "#") && toks.get(k + 1).is_some_and(|t| punct(t, "[")) {
            let end = closing(&toks, k + 1);
            let is_cfg_test = toks[k + 2..end]
                .iter()
                .map(|t| match &t.0 {
                    Tok::Ident(s) => s.as_str(),
                    Tok::Punct(p) => p,
                    Tok::Other => "",
                })
                .eq(["cfg", "(", "test", ")"]);
            if !is_cfg_test {
                k = end + 1;
                continue;
            }
            let mut item = end + 1;
            while toks.get(item).is_some_and(|t| punct(t, "#")) {
                item = closing(&toks, item + 1) + 1;
            }
            let item_last = item_end(&toks, item);
            if let Some(m) = (item..item_last).find(|&j| toks[j].0 == Tok::Ident("mod".into()))
                && let Some((Tok::Ident(name), _)) = toks.get(m + 1)
                && toks.get(m + 2).is_some_and(|t| punct(t, ";"))
            {
                test_modules.push(name.clone());
            }
            k = item_last + 1;
            continue;
        }
        if toks[k].0 == Tok::Ident("fn".into())
            && let Some((Tok::Ident(name), _)) = toks.get(k + 1)
            && let Some(f) = function_at(&toks, k, file, name)
        {
            found.push(f);
        }
        k += 1;
    }
    (found, test_modules)
}

/// The function whose `fn` is token `k`, if it has a body.
fn function_at(toks: &[(Tok, usize)], k: usize, file: &str, name: &str) -> Option<Function> {
    let mut j = k + 2;
    if toks.get(j).is_some_and(|t| punct(t, "<")) {
        let mut depth = 0;
        loop {
            depth += i32::from(punct(&toks[j], "<")) - i32::from(punct(&toks[j], ">"));
            j += 1;
            if depth == 0 {
                break;
            }
        }
    }
    if !toks.get(j).is_some_and(|t| punct(t, "(")) {
        return None;
    }
    let params_end = closing(toks, j);
    let args = count_args(toks, j, params_end);
    let body = (params_end..toks.len()).find(|&b| punct(&toks[b], "{") || punct(&toks[b], ";"))?;
    if punct(&toks[body], ";") {
        return None;
    }
    let last = closing(toks, body);
    Some(Function {
        file: file.to_string(),
        name: name.to_string(),
        line: toks[k].1,
        lines: toks[last].1 - toks[k].1 + 1,
        args,
    })
}

/// Every `.rs` file under `dir`, sorted.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                todo.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                files.push(p);
            }
        }
    }
    files.sort();
    files
}

/// Every function of the non-test code in the `src/` of every workspace package.
fn workspace_functions() -> Vec<Function> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut all = Vec::new();
    for pkg in crate::layout::workspace().values() {
        let manifest = Path::new(pkg["manifest_path"].as_str().unwrap());
        let src = manifest.parent().unwrap().join("src");
        let mut found = Vec::new();
        let mut test_files = Vec::new();
        for path in rust_files(&src) {
            let rel = path.strip_prefix(root).unwrap().to_string_lossy().into_owned();
            let (fns, test_modules) = functions(&rel, &std::fs::read_to_string(&path).unwrap());
            // A module's files: beside `mod.rs`, `lib.rs` or `main.rs`, else in the
            // folder named as the file.
            let stem = path.file_stem().unwrap().to_string_lossy();
            let dir = match stem.as_ref() {
                "mod" | "lib" | "main" => path.parent().unwrap().to_path_buf(),
                _ => path.with_extension(""),
            };
            for m in test_modules {
                test_files.push(dir.join(format!("{m}.rs")));
                test_files.push(dir.join(&m).join("mod.rs"));
            }
            found.push((path, fns));
        }
        all.extend(
            found
                .into_iter()
                .filter(|(path, _)| !test_files.contains(path))
                .flat_map(|(_, fns)| fns),
        );
    }
    all.sort_by(|a, b| b.lines.cmp(&a.lines).then_with(|| a.file.cmp(&b.file)));
    all
}

#[test]
fn no_function_is_over_80_lines_or_7_arguments_but_the_listed_ones() {
    let all = workspace_functions();
    let top: Vec<String> = all.iter().take(5).map(ToString::to_string).collect();
    println!("the five longest functions:\n  {}", top.join("\n  "));
    let listed = |f: &Function| STILL_OVER.contains(&(f.file.as_str(), f.name.as_str()));
    let over: Vec<String> = all
        .iter()
        .filter(|f| f.is_over() && !listed(f))
        .map(ToString::to_string)
        .collect();
    let no_longer: Vec<String> = STILL_OVER
        .iter()
        .filter(|(file, name)| {
            !all.iter()
                .any(|f| f.file == *file && f.name == *name && f.is_over())
        })
        .map(|(file, name)| format!("{file} {name}"))
        .collect();
    assert!(
        over.is_empty() && no_longer.is_empty(),
        "over {MAX_LINES} lines or {MAX_ARGS} arguments:\n  {}\nlisted in STILL_OVER but no longer over \
         (take them off the list):\n  {}\nthe five longest:\n  {}",
        over.join("\n  "),
        no_longer.join("\n  "),
        top.join("\n  ")
    );
}

#[test]
fn the_scanner_measures_functions_and_skips_test_code() {
    let src = r####"
/// Doc.
fn two(a: u32, b: Vec<(u8, u8)>) -> u32 {
    let s = "} { fn fake() {";
    let r = r#"}"#;
    let c = '}';
    // fn commented() {}
    /* fn block() { /* nested */ } */
    a
}

impl X {
    fn method<'a, F: Fn(u8) -> u8>(&'a self, f: F,) {}
    fn declared(&self);
}

#[cfg(test)]
mod tests {
    fn in_a_test_module() {
        let x = 1;
    }
}

#[cfg(test)]
mod more;
"####;
    let (fns, test_modules) = functions("x.rs", src);
    let seen: Vec<(&str, usize, usize, usize)> = fns
        .iter()
        .map(|f| (f.name.as_str(), f.line, f.lines, f.args))
        .collect();
    assert_eq!(seen, [("two", 3, 8, 2), ("method", 13, 1, 2)]);
    assert_eq!(test_modules, ["more"]);
}
