//! The small subset of YAML that calibration files use: nested block mappings, flow sequences and
//! mappings (possibly spanning lines), block sequences of scalars, comments, quoted scalars, tags.
//!
//! Why hand-written: `serde_yaml` is deprecated and unmaintained, and the YAML crates that remain
//! reject OpenCV's `%YAML:1.0` directive (not valid YAML: the colon) or its `!!opencv-matrix` tag
//! unless pre-processed. Calibration files are tiny and need exactly this much; keeping the line
//! number on every node lets errors say where a bad value is, which a generic deserialiser hides.

/// A parsed value with the (1-based) line it started on.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    pub line: usize,
    pub tag: Option<String>,
    pub value: Value,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    Scalar(String),
    Seq(Vec<Node>),
    Map(Vec<(String, Node)>),
}

impl Node {
    /// The value under `key` when this is a mapping.
    pub fn get(&self, key: &str) -> Option<&Node> {
        match &self.value {
            Value::Map(m) => m.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    pub fn as_scalar(&self) -> Option<&str> {
        match &self.value {
            Value::Scalar(s) => Some(s),
            _ => None,
        }
    }

    /// A short description for error messages ("a mapping", "a list", "'abc'").
    pub fn describe(&self) -> String {
        match &self.value {
            Value::Scalar(s) => format!("'{s}'"),
            Value::Seq(_) => "a list".into(),
            Value::Map(_) => "a mapping".into(),
        }
    }
}

struct Line<'a> {
    no: usize,
    indent: usize,
    text: &'a str,
}

/// Parse a document whose top level is a mapping. Errors carry the line number.
pub fn parse(text: &str) -> Result<Node, String> {
    let mut lines = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let no = i + 1;
        let s = strip_comment(raw);
        let t = s.trim_end();
        if t.trim().is_empty() {
            continue;
        }
        if t.starts_with('%') || t == "---" || t == "..." || t.starts_with("--- ") {
            continue;
        }
        let indent = t.len() - t.trim_start().len();
        if t[..indent].contains('\t') {
            return Err(format!(
                "line {no}: tab characters are not allowed for indentation"
            ));
        }
        lines.push(Line {
            no,
            indent,
            text: t.trim_start(),
        });
    }
    let mut pos = 0;
    let root_line = lines.first().map(|l| l.no).unwrap_or(1);
    let root = if lines.is_empty() {
        Value::Map(vec![])
    } else {
        parse_map(&lines, &mut pos, lines[0].indent)?
    };
    if pos < lines.len() {
        return Err(format!(
            "line {}: unexpected indentation or content '{}'",
            lines[pos].no, lines[pos].text
        ));
    }
    Ok(Node {
        line: root_line,
        tag: None,
        value: root,
    })
}

/// Remove a `#` comment that is outside quotes and starts the line or follows whitespace.
fn strip_comment(s: &str) -> &str {
    let b = s.as_bytes();
    let mut quote: Option<u8> = None;
    for i in 0..b.len() {
        match quote {
            Some(q) if b[i] == q => quote = None,
            Some(_) => {}
            None if b[i] == b'"' || b[i] == b'\'' => quote = Some(b[i]),
            None if b[i] == b'#' && (i == 0 || b[i - 1].is_ascii_whitespace()) => return &s[..i],
            None => {}
        }
    }
    s
}

fn parse_map(lines: &[Line], pos: &mut usize, indent: usize) -> Result<Value, String> {
    let mut out: Vec<(String, Node)> = Vec::new();
    while *pos < lines.len() {
        let l = &lines[*pos];
        if l.indent < indent {
            break;
        }
        if l.indent > indent {
            return Err(format!("line {}: unexpected indentation", l.no));
        }
        let (key, rest) = split_key(l.text)
            .ok_or_else(|| format!("line {}: expected 'key: value', got '{}'", l.no, l.text))?;
        if out.iter().any(|(k, _)| *k == key) {
            return Err(format!("line {}: key '{key}' appears twice", l.no));
        }
        let no = l.no;
        *pos += 1;
        let (tag, rest) = split_tag(rest);
        let value = if rest.is_empty() {
            match lines.get(*pos) {
                Some(n) if n.indent > indent && n.text.starts_with('-') => {
                    parse_seq(lines, pos, n.indent)?
                }
                Some(n) if n.indent == indent && (n.text == "-" || n.text.starts_with("- ")) => {
                    parse_seq(lines, pos, n.indent)?
                }
                Some(n) if n.indent > indent => parse_map(lines, pos, n.indent)?,
                _ => Value::Scalar(String::new()),
            }
        } else if rest.starts_with('[') || rest.starts_with('{') {
            let mut buf = rest.to_string();
            while !brackets_balanced(&buf)? {
                let n = lines
                    .get(*pos)
                    .ok_or_else(|| format!("line {no}: '{key}': unterminated '{}'", &rest[..1]))?;
                buf.push(' ');
                buf.push_str(n.text);
                *pos += 1;
            }
            let mut p = 0;
            let v = parse_flow(buf.as_bytes(), &mut p, no)?;
            skip_ws(buf.as_bytes(), &mut p);
            if p != buf.len() {
                return Err(format!(
                    "line {no}: '{key}': unexpected text after the closing bracket"
                ));
            }
            v.value
        } else {
            Value::Scalar(unquote(rest))
        };
        out.push((
            key,
            Node {
                line: no,
                tag,
                value,
            },
        ));
    }
    Ok(Value::Map(out))
}

fn parse_seq(lines: &[Line], pos: &mut usize, indent: usize) -> Result<Value, String> {
    let mut out = Vec::new();
    while *pos < lines.len() {
        let l = &lines[*pos];
        if l.indent != indent || !(l.text == "-" || l.text.starts_with("- ")) {
            break;
        }
        let item = l.text[1..].trim();
        if item.contains(": ") || item.ends_with(':') {
            return Err(format!(
                "line {}: lists of mappings are not supported here",
                l.no
            ));
        }
        out.push(Node {
            line: l.no,
            tag: None,
            value: Value::Scalar(unquote(item)),
        });
        *pos += 1;
    }
    Ok(Value::Seq(out))
}

fn split_key(t: &str) -> Option<(String, &str)> {
    if let Some(q) = t.chars().next().filter(|c| *c == '"' || *c == '\'') {
        let end = t[1..].find(q)? + 1;
        let rest = t[end + 1..].trim_start().strip_prefix(':')?;
        return Some((t[1..end].to_string(), rest.trim()));
    }
    let i = t
        .find(": ")
        .or_else(|| t.strip_suffix(':').map(|s| s.len()))?;
    let key = t[..i].trim();
    if key.is_empty() || key.starts_with('-') || key.starts_with('[') || key.starts_with('{') {
        return None;
    }
    Some((key.to_string(), t[i + 1..].trim()))
}

fn split_tag(rest: &str) -> (Option<String>, &str) {
    if rest.starts_with('!') {
        let end = rest.find(char::is_whitespace).unwrap_or(rest.len());
        (Some(rest[..end].to_string()), rest[end..].trim())
    } else {
        (None, rest)
    }
}

fn unquote(s: &str) -> String {
    let s = s.trim();
    if s.len() >= 2
        && ((s.starts_with('"') && s.ends_with('"')) || (s.starts_with('\'') && s.ends_with('\'')))
    {
        s[1..s.len() - 1].to_string()
    } else {
        s.to_string()
    }
}

fn brackets_balanced(s: &str) -> Result<bool, String> {
    let mut depth = 0i32;
    let mut quote: Option<char> = None;
    for c in s.chars() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None => match c {
                '"' | '\'' => quote = Some(c),
                '[' | '{' => depth += 1,
                ']' | '}' => depth -= 1,
                _ => {}
            },
        }
        if depth < 0 {
            return Err("unbalanced closing bracket".into());
        }
    }
    Ok(depth == 0)
}

fn skip_ws(b: &[u8], p: &mut usize) {
    while *p < b.len() && b[*p].is_ascii_whitespace() {
        *p += 1;
    }
}

/// Flow collections: `[a, b, …]`, `{k: v, …}` and scalars, nested. Multi-line flows have
/// been joined into one string, so only the starting line is known for the pieces.
fn parse_flow(b: &[u8], p: &mut usize, line: usize) -> Result<Node, String> {
    skip_ws(b, p);
    let node = |value| Node {
        line,
        tag: None,
        value,
    };
    match b.get(*p) {
        Some(b'[') => {
            *p += 1;
            let mut items = Vec::new();
            loop {
                skip_ws(b, p);
                if b.get(*p) == Some(&b']') {
                    *p += 1;
                    return Ok(node(Value::Seq(items)));
                }
                items.push(parse_flow(b, p, line)?);
                skip_ws(b, p);
                match b.get(*p) {
                    Some(b',') => *p += 1,
                    Some(b']') => {}
                    _ => return Err(format!("line {line}: expected ',' or ']' in a list")),
                }
            }
        }
        Some(b'{') => {
            *p += 1;
            let mut items: Vec<(String, Node)> = Vec::new();
            loop {
                skip_ws(b, p);
                if b.get(*p) == Some(&b'}') {
                    *p += 1;
                    return Ok(node(Value::Map(items)));
                }
                let start = *p;
                while *p < b.len() && b[*p] != b':' && b[*p] != b'}' && b[*p] != b',' {
                    *p += 1;
                }
                if b.get(*p) != Some(&b':') {
                    return Err(format!(
                        "line {line}: expected 'key: value' in a {{…}} mapping"
                    ));
                }
                let key = unquote(std::str::from_utf8(&b[start..*p]).unwrap_or(""));
                *p += 1;
                let v = parse_flow(b, p, line)?;
                items.push((key, v));
                skip_ws(b, p);
                match b.get(*p) {
                    Some(b',') => *p += 1,
                    Some(b'}') => {}
                    _ => return Err(format!("line {line}: expected ',' or '}}' in a mapping")),
                }
            }
        }
        Some(_) => {
            let start = *p;
            let mut quote: Option<u8> = None;
            while *p < b.len() {
                let c = b[*p];
                match quote {
                    Some(q) if c == q => quote = None,
                    Some(_) => {}
                    None if c == b'"' || c == b'\'' => quote = Some(c),
                    None if c == b',' || c == b']' || c == b'}' => break,
                    None => {}
                }
                *p += 1;
            }
            Ok(node(Value::Scalar(unquote(
                std::str::from_utf8(&b[start..*p]).unwrap_or(""),
            ))))
        }
        None => Err(format!("line {line}: unexpected end of a list")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opencv_matrix_over_several_lines() {
        let t = "%YAML:1.0\n---\nw: 640 # comment\nm: !!opencv-matrix\n   rows: 1\n   cols: 3\n   dt: d\n   data: [ 1., 2.5,\n       -3e-2 ]\nname: \"a # b\"\n";
        let n = parse(t).unwrap();
        assert_eq!(n.get("w").unwrap().as_scalar(), Some("640"));
        let m = n.get("m").unwrap();
        assert_eq!(m.tag.as_deref(), Some("!!opencv-matrix"));
        assert_eq!(m.line, 4);
        match &m.get("data").unwrap().value {
            Value::Seq(v) => assert_eq!(
                v.iter().map(|x| x.as_scalar().unwrap()).collect::<Vec<_>>(),
                ["1.", "2.5", "-3e-2"]
            ),
            other => panic!("{other:?}"),
        }
        assert_eq!(n.get("name").unwrap().as_scalar(), Some("a # b"));
    }

    #[test]
    fn block_sequences_flow_maps_and_errors() {
        let n = parse("a:\n  - 1\n  - 2\nb:\n- x\nc: {rows: 1, data: [3, 4]}\n").unwrap();
        assert!(matches!(&n.get("a").unwrap().value, Value::Seq(v) if v.len() == 2));
        assert!(matches!(&n.get("b").unwrap().value, Value::Seq(v) if v.len() == 1));
        assert!(
            matches!(&n.get("c").unwrap().get("data").unwrap().value, Value::Seq(v) if v.len() == 2)
        );
        assert!(parse("a: [1, 2\n").unwrap_err().contains("line 1"));
        assert!(parse("a: 1\n  b: 2\n").unwrap_err().contains("line 2"));
        assert!(parse("a: 1\na: 2\n").unwrap_err().contains("twice"));
        assert!(parse("just text\n").unwrap_err().contains("line 1"));
    }
}
