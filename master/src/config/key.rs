//! The dotted key a parse error is about. The TOML parser's message says what is wrong
//! (`unknown field`, `invalid type`, `unknown variant`) and shows the offending line, but with
//! a line to show it leaves out the key's full name, and `rate_hz` alone does not say which
//! of `[loop]` and `[link]` it was. The error's span does: the key is the one written on that
//! line, under the table header above it.

/// The dotted key on the line of byte `at` of `text`: the header of the table it is in and
/// the key before the `=`; a header line is the table itself, and a line that continues a
/// value (a long array) is the key above it. `None` above any key.
pub(super) fn key_at(text: &str, at: usize) -> Option<String> {
    let mut table = String::new();
    let mut last_key = None;
    let mut start = 0;
    for line in text.split_inclusive('\n') {
        let end = start + line.len();
        let code = strip_comment(line).trim();
        if let Some(header) = header(code) {
            table = header;
            last_key = None;
            if (start..end).contains(&at) {
                return Some(table);
            }
        } else {
            if let Some((k, _)) = code.split_once('=') {
                last_key = Some(unquote(k));
            }
            if (start..end).contains(&at) {
                let key = last_key?;
                return Some(if table.is_empty() {
                    key
                } else {
                    format!("{table}.{key}")
                });
            }
        }
        start = end;
    }
    None
}

/// The line number (from 1) of byte `at`.
pub(super) fn line_of(text: &str, at: usize) -> usize {
    text.as_bytes()[..at.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// `[a.b]` or `[[a.b]]` → `a.b`.
fn header(code: &str) -> Option<String> {
    let inner = code.strip_prefix('[')?.strip_suffix(']')?;
    let inner = inner
        .strip_prefix('[')
        .and_then(|i| i.strip_suffix(']'))
        .unwrap_or(inner);
    Some(inner.split('.').map(unquote).collect::<Vec<_>>().join("."))
}

/// A key's parts written `a . "b"` → `a.b`.
fn unquote(key: &str) -> String {
    key.split('.')
        .map(|p| p.trim().trim_matches('"').trim_matches('\''))
        .collect::<Vec<_>>()
        .join(".")
}

/// The line without a trailing comment (a `#` outside a string).
fn strip_comment(line: &str) -> &str {
    let mut quote = None;
    for (i, c) in line.char_indices() {
        match (c, quote) {
            ('"' | '\'', None) => quote = Some(c),
            (q, Some(open)) if q == open => quote = None,
            ('#', None) => return &line[..i],
            _ => {}
        }
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_key_is_the_table_and_the_name_on_the_line() {
        let text = "top = 1\n[loop] # the haptic loop\nrate_hz = \"x\"\n[force.damping]\n\
                    \"enabled\" = 3 # a comment\n";
        let at = |s: &str| text.find(s).unwrap();
        assert_eq!(key_at(text, at("1")).as_deref(), Some("top"));
        assert_eq!(key_at(text, at("[loop]")).as_deref(), Some("loop"));
        assert_eq!(key_at(text, at("\"x\"")).as_deref(), Some("loop.rate_hz"));
        assert_eq!(
            key_at(text, at("3 #")).as_deref(),
            Some("force.damping.enabled")
        );
        assert_eq!(line_of(text, at("\"x\"")), 3);
        let long = "[control.calibration]\nsign = [\n  1.0,\n  \"x\",\n]\n";
        assert_eq!(
            key_at(long, long.find("\"x\"").unwrap()).as_deref(),
            Some("control.calibration.sign")
        );
    }
}
