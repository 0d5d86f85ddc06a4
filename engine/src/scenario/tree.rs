//! A TOML document as a tree that remembers, for every key and value, its line, and typed
//! accessors over it that know their dotted key path, so every error can name both.
//!
//! `toml_edit` parses (it is the parser under `toml` 0.8); its spans are byte ranges, turned
//! into 1-based lines here. Tables without a span of their own (implicit and dotted tables)
//! take the line of their key. Syntax errors from the parser carry a span but no key; the key
//! is then reconstructed from the table headers above the failing line ([`guess_key`]).

use std::path::Path;

use toml_edit::{ImDocument, Item, Value};

use super::{Located, ScenarioError};

pub(super) type Result<T> = std::result::Result<T, ScenarioError>;

/// The file being parsed: its path for messages and where its lines start.
#[derive(Debug)]
pub(super) struct Cx<'a> {
    pub path: &'a Path,
    line_starts: Vec<usize>,
}

impl<'a> Cx<'a> {
    pub fn new(path: &'a Path, text: &str) -> Cx<'a> {
        let line_starts = std::iter::once(0)
            .chain(text.bytes().enumerate().filter(|&(_, b)| b == b'\n').map(|(i, _)| i + 1))
            .collect();
        Cx { path, line_starts }
    }

    /// The 1-based line holding byte `offset`.
    pub fn line(&self, offset: usize) -> usize {
        self.line_starts.partition_point(|&start| start <= offset)
    }

    pub fn err(&self, line: Option<usize>, key: &str, message: impl Into<String>) -> ScenarioError {
        ScenarioError {
            path: self.path.to_path_buf(),
            line,
            key: (!key.is_empty()).then(|| key.to_string()),
            message: message.into(),
        }
    }
}

/// A parsed value and the line it starts on.
#[derive(Debug)]
pub(super) struct Node {
    pub line: usize,
    pub kind: Kind,
}

#[derive(Debug)]
pub(super) enum Kind {
    Str(String),
    Int(i64),
    Float(f64),
    Bool(bool),
    Datetime(String),
    /// An array of values or an array of tables (`[[x]]`).
    Array(Vec<Node>),
    /// A table (`[x]`, inline, implicit or dotted), keys in file order.
    Table(Vec<Entry>),
}

/// One `key = value` of a table.
#[derive(Debug)]
pub(super) struct Entry {
    pub key: String,
    pub key_line: usize,
    pub node: Node,
}

impl Kind {
    /// How a value is named in "got ..." messages.
    fn describe(&self) -> String {
        match self {
            Kind::Str(s) => format!("the string {s:?}"),
            Kind::Int(i) => format!("the integer {i}"),
            Kind::Float(f) => format!("the number {f}"),
            Kind::Bool(b) => format!("`{b}`"),
            Kind::Datetime(d) => format!("the date-time {d}"),
            Kind::Array(_) => "an array".to_string(),
            Kind::Table(_) => "a table".to_string(),
        }
    }
}

/// Parses `text` into the root table.
pub(super) fn parse_document(cx: &Cx<'_>, text: &str) -> Result<Node> {
    let doc = ImDocument::parse(text).map_err(|e| {
        let line = e.span().map(|s| cx.line(s.start));
        let message = e.message().trim().replace('\n', "; ");
        let key = line.and_then(|l| guess_key(text, l)).unwrap_or_default();
        cx.err(line, &key, format!("not valid TOML: {message}"))
    })?;
    Ok(from_table(cx, doc.as_table(), 1))
}

fn from_table(cx: &Cx<'_>, table: &toml_edit::Table, fallback_line: usize) -> Node {
    let line = table.span().map_or(fallback_line, |s| cx.line(s.start));
    let entries = table
        .iter()
        .map(|(name, item)| {
            let key_span = table.get_key_value(name).and_then(|(k, _)| k.span());
            let key_line = key_span.map_or(line, |s| cx.line(s.start));
            Entry { key: name.to_string(), key_line, node: from_item(cx, item, key_line) }
        })
        .collect();
    Node { line, kind: Kind::Table(entries) }
}

fn from_item(cx: &Cx<'_>, item: &Item, fallback_line: usize) -> Node {
    match item {
        Item::Value(v) => from_value(cx, v, fallback_line),
        Item::Table(t) => from_table(cx, t, fallback_line),
        Item::ArrayOfTables(a) => {
            let line = a.span().map_or(fallback_line, |s| cx.line(s.start));
            let tables = a.iter().map(|t| from_table(cx, t, line)).collect();
            Node { line, kind: Kind::Array(tables) }
        }
        // Never stored in a parsed document; an empty table is the harmless reading.
        Item::None => Node { line: fallback_line, kind: Kind::Table(Vec::new()) },
    }
}

fn from_value(cx: &Cx<'_>, value: &Value, fallback_line: usize) -> Node {
    let line = value.span().map_or(fallback_line, |s| cx.line(s.start));
    let kind = match value {
        Value::String(s) => Kind::Str(s.value().clone()),
        Value::Integer(i) => Kind::Int(*i.value()),
        Value::Float(f) => Kind::Float(*f.value()),
        Value::Boolean(b) => Kind::Bool(*b.value()),
        Value::Datetime(d) => Kind::Datetime(d.value().to_string()),
        Value::Array(a) => Kind::Array(a.iter().map(|v| from_value(cx, v, line)).collect()),
        Value::InlineTable(t) => Kind::Table(
            t.iter()
                .map(|(name, v)| {
                    let key_span = t.get_key_value(name).and_then(|(k, _)| k.span());
                    let key_line = key_span.map_or(line, |s| cx.line(s.start));
                    Entry { key: name.to_string(), key_line, node: from_value(cx, v, key_line) }
                })
                .collect(),
        ),
    };
    Node { line, kind }
}

/// A key as written in a dotted path: bare when possible, else quoted.
fn key_part(key: &str) -> String {
    let bare =
        !key.is_empty() && key.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if bare {
        key.to_string()
    } else {
        format!("{key:?}")
    }
}

/// `parent.key`, or `key` at the top level.
pub(super) fn join(parent: &str, key: &str) -> String {
    if parent.is_empty() {
        key_part(key)
    } else {
        format!("{parent}.{}", key_part(key))
    }
}

/// A table being read, with its dotted key path (empty for the top level).
#[derive(Debug, Clone)]
pub(super) struct Tab<'a> {
    pub cx: &'a Cx<'a>,
    pub key: String,
    /// Line of the header or inline table; `None` for the top level.
    pub line: Option<usize>,
    pub entries: &'a [Entry],
}

/// A value being read, with its dotted key path.
#[derive(Debug, Clone)]
pub(super) struct Val<'a> {
    pub cx: &'a Cx<'a>,
    pub key: String,
    pub node: &'a Node,
}

impl<'a> Tab<'a> {
    pub fn root(cx: &'a Cx<'a>, node: &'a Node) -> Tab<'a> {
        match &node.kind {
            Kind::Table(entries) => Tab { cx, key: String::new(), line: None, entries },
            _ => Tab { cx, key: String::new(), line: None, entries: &[] },
        }
    }

    /// The dotted path of a key of this table.
    pub fn child_key(&self, key: &str) -> String {
        join(&self.key, key)
    }

    /// An error about the table itself.
    pub fn err(&self, message: impl Into<String>) -> ScenarioError {
        self.cx.err(self.line, &self.key, message)
    }

    /// An error about a key of this table at the line of the table (e.g. a missing key).
    pub fn err_key(&self, key: &str, message: impl Into<String>) -> ScenarioError {
        self.cx.err(self.line, &self.child_key(key), message)
    }

    pub fn get(&self, key: &str) -> Option<Val<'a>> {
        self.entries.iter().find(|e| e.key == key).map(|e| Val {
            cx: self.cx,
            key: self.child_key(key),
            node: &e.node,
        })
    }

    pub fn has(&self, key: &str) -> bool {
        self.entries.iter().any(|e| e.key == key)
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The value of a required key; `what` says what it is, for the message.
    pub fn req(&self, key: &str, what: &str) -> Result<Val<'a>> {
        self.get(key).ok_or_else(|| {
            self.err_key(key, format!("missing: this key is required ({what}, e.g. {key} = ...)"))
        })
    }

    /// Fails on the first key that is not in `allowed`, naming it, its line, a likely intended
    /// key and every key allowed here.
    pub fn allow(&self, allowed: &[&str]) -> Result<()> {
        let Some(entry) = self.entries.iter().find(|e| !allowed.contains(&e.key.as_str())) else {
            return Ok(());
        };
        let hint = suggest(&entry.key, allowed)
            .map(|s| format!(" (did you mean `{s}`?)"))
            .unwrap_or_default();
        let list = allowed.iter().map(|k| format!("`{k}`")).collect::<Vec<_>>().join(", ");
        let here = if self.key.is_empty() {
            "at the top level".to_string()
        } else {
            format!("in `{}`", self.key)
        };
        Err(self.cx.err(
            Some(entry.key_line),
            &self.child_key(&entry.key),
            format!("unknown key{hint}; the keys allowed {here} are {list}"),
        ))
    }

    /// Every `(key, value)` of the table, in file order.
    pub fn iter(&self) -> impl Iterator<Item = (&'a str, Val<'a>)> + '_ {
        self.entries.iter().map(|e| {
            (e.key.as_str(), Val { cx: self.cx, key: self.child_key(&e.key), node: &e.node })
        })
    }
}

impl<'a> Val<'a> {
    pub fn line(&self) -> usize {
        self.node.line
    }

    pub fn err(&self, message: impl Into<String>) -> ScenarioError {
        self.cx.err(Some(self.node.line), &self.key, message)
    }

    fn wrong_type(&self, expected: &str) -> ScenarioError {
        self.err(format!("expected {expected}, got {}", self.node.kind.describe()))
    }

    /// A finite number; integers are accepted (`60` for `60.0`).
    pub fn num(&self) -> Result<f64> {
        let v = match self.node.kind {
            Kind::Float(f) => f,
            // Lossless for every value a scenario can sensibly hold (|i| < 2^53).
            Kind::Int(i) => i as f64,
            _ => return Err(self.wrong_type("a number")),
        };
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(format!("must be a finite number (got {v})")))
        }
    }

    /// A finite number > 0.
    pub fn positive(&self) -> Result<f64> {
        let v = self.num()?;
        if v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(format!("must be > 0 (got {v})")))
        }
    }

    /// A finite number >= 0.
    pub fn non_negative(&self) -> Result<f64> {
        let v = self.num()?;
        if v >= 0.0 {
            Ok(v + 0.0) // -0.0 reads as 0
        } else {
            Err(self.err(format!("must be >= 0 (got {v})")))
        }
    }

    /// A whole number >= 0.
    pub fn unsigned(&self) -> Result<u64> {
        match self.node.kind {
            Kind::Int(i) => {
                u64::try_from(i).map_err(|_| self.err(format!("must be >= 0 (got {i})")))
            }
            _ => Err(self.wrong_type("a whole number")),
        }
    }

    pub fn boolean(&self) -> Result<bool> {
        match self.node.kind {
            Kind::Bool(b) => Ok(b),
            _ => Err(self.wrong_type("`true` or `false`")),
        }
    }

    pub fn string(&self) -> Result<&'a str> {
        match &self.node.kind {
            Kind::Str(s) => Ok(s),
            Kind::Int(i) => Err(self.err(format!(
                "expected a string, got the integer {i} (names are strings: write \"{i}\")"
            ))),
            _ => Err(self.wrong_type("a string")),
        }
    }

    /// A string that is not empty (nor only spaces).
    pub fn name(&self) -> Result<&'a str> {
        let s = self.string()?;
        if s.trim().is_empty() {
            Err(self.err("must not be empty"))
        } else {
            Ok(s)
        }
    }

    /// A non-empty string with its line and key.
    pub fn located_name(&self) -> Result<Located<String>> {
        Ok(Located { value: self.name()?.to_string(), line: self.line(), key: self.key.clone() })
    }

    /// A table; `expected` describes it for the message when the value is something else.
    pub fn table(&self, expected: &str) -> Result<Tab<'a>> {
        match &self.node.kind {
            Kind::Table(entries) => {
                Ok(Tab { cx: self.cx, key: self.key.clone(), line: Some(self.node.line), entries })
            }
            _ => Err(self.wrong_type(expected)),
        }
    }

    /// An array of tables (`[[key]]` or `key = [{ ... }, ...]`).
    pub fn tables(&self, expected: &str) -> Result<Vec<Tab<'a>>> {
        self.elements(expected)?.iter().map(|v| v.table(expected)).collect()
    }

    /// The elements of an array, each with its `key[i]` path.
    pub fn elements(&self, expected: &str) -> Result<Vec<Val<'a>>> {
        match &self.node.kind {
            Kind::Array(items) => Ok(items
                .iter()
                .enumerate()
                .map(|(i, node)| Val { cx: self.cx, key: format!("{}[{i}]", self.key), node })
                .collect()),
            _ => Err(self.wrong_type(expected)),
        }
    }

    /// `[x, y, z]`: three finite numbers.
    pub fn vec3(&self) -> Result<[f64; 3]> {
        let items = self.elements("an array of 3 numbers, e.g. [0.0, 0.0, 0.0]")?;
        if items.len() != 3 {
            return Err(self.err(format!(
                "expected 3 numbers [x, y, z], got {} element{}",
                items.len(),
                if items.len() == 1 { "" } else { "s" }
            )));
        }
        Ok([items[0].num()?, items[1].num()?, items[2].num()?])
    }
}

/// The allowed key the user most likely meant: same up to case, or at most two edits away
/// (one for short keys).
pub(super) fn suggest<'k>(key: &str, allowed: &[&'k str]) -> Option<&'k str> {
    let lower = key.to_lowercase();
    if let Some(k) = allowed.iter().find(|k| k.to_lowercase() == lower) {
        return Some(k);
    }
    let limit = if key.chars().count() <= 4 { 1 } else { 2 };
    allowed
        .iter()
        .map(|k| (edit_distance(&lower, k), *k))
        .filter(|&(d, _)| d <= limit)
        .min_by_key(|&(d, _)| d)
        .map(|(_, k)| k)
}

/// Edit distance by characters, counting a swap of two neighbours as one edit (optimal string
/// alignment), so `nmae` is one edit from `name`.
pub(super) fn edit_distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().collect();
    let b: Vec<char> = b.chars().collect();
    // d[i][j]: distance between a[..i] and b[..j].
    let mut d = vec![vec![0usize; b.len() + 1]; a.len() + 1];
    for (i, row) in d.iter_mut().enumerate() {
        row[0] = i;
    }
    for (j, cell) in d[0].iter_mut().enumerate() {
        *cell = j;
    }
    for i in 1..=a.len() {
        for j in 1..=b.len() {
            let cost = usize::from(a[i - 1] != b[j - 1]);
            let mut best = (d[i - 1][j] + 1).min(d[i][j - 1] + 1).min(d[i - 1][j - 1] + cost);
            if i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1] {
                best = best.min(d[i - 2][j - 2] + 1);
            }
            d[i][j] = best;
        }
    }
    d[a.len()][b.len()]
}

/// The dotted key path (with array indices) of what is written on `line` (1-based), from the
/// table headers above it: for syntax errors, which the parser reports without a key. Best
/// effort: multi-line strings and arrays above the line can mislead it.
pub(super) fn guess_key(text: &str, line: usize) -> Option<String> {
    // (dotted header path without indices, number of `[[...]]` seen) for arrays of tables.
    let mut arrays: Vec<(String, usize)> = Vec::new();
    let mut table = String::new();
    for (n, raw) in text.lines().enumerate().take(line) {
        let s = raw.trim();
        let is_target = n + 1 == line;
        if let Some(header) = header_of(s) {
            let (parts, is_array) = header;
            let plain = parts.join(".");
            if is_array {
                // A new element resets the arrays nested in the previous one.
                arrays.retain(|(p, _)| !p.starts_with(&format!("{plain}.")));
                match arrays.iter_mut().find(|(p, _)| *p == plain) {
                    Some((_, count)) => *count += 1,
                    None => arrays.push((plain.clone(), 1)),
                }
            }
            let mut path = String::new();
            let mut prefix = String::new();
            for part in &parts {
                prefix = if prefix.is_empty() { part.clone() } else { format!("{prefix}.{part}") };
                path = join(&path, part);
                if let Some((_, count)) = arrays.iter().find(|(p, _)| *p == prefix) {
                    path = format!("{path}[{}]", count - 1);
                }
            }
            table = path;
            if is_target {
                return Some(table);
            }
        } else if is_target {
            let (key, _) = s.split_once('=')?;
            let key: Vec<String> = key.split('.').map(unquote).collect();
            if key.iter().any(|k| k.is_empty() || k.starts_with('#')) {
                return None;
            }
            return Some(key.iter().fold(table.clone(), |acc, k| join(&acc, k)));
        }
    }
    None
}

/// `[a.b]` → (["a", "b"], false); `[[a.b]]` → (["a", "b"], true).
fn header_of(s: &str) -> Option<(Vec<String>, bool)> {
    let (inner, is_array) = if let Some(rest) = s.strip_prefix("[[") {
        (rest.split_once("]]")?.0, true)
    } else if let Some(rest) = s.strip_prefix('[') {
        (rest.split_once(']')?.0, false)
    } else {
        return None;
    };
    Some((inner.split('.').map(unquote).collect(), is_array))
}

fn unquote(part: &str) -> String {
    part.trim().trim_matches(|c| c == '"' || c == '\'').to_string()
}
