//! A minimal PDF 1.4 writer: pages sized in points, filled rectangles and Helvetica text.
//!
//! Written by hand rather than with a crate because a printable sheet needs only three PDF
//! operators (`re f`, `Tj`) and the built-in Helvetica font (no embedding); the PDF crates
//! (printpdf, lopdf) add font shaping, compression and image stacks — many dependencies for
//! the Pi build — for nothing we use. Content streams are left uncompressed so tests (and
//! people) can read the rectangle sizes directly.

use std::fmt::Write as _;

/// Points per millimetre (1 in = 72 pt = 25.4 mm).
pub const PT_PER_MM: f64 = 72.0 / 25.4;

/// One page's drawing commands in PDF user space (points, origin bottom-left).
#[derive(Default, Clone, Debug)]
pub struct PageContent {
    width_pt: f64,
    height_pt: f64,
    ops: String,
}

impl PageContent {
    pub fn new(width_pt: f64, height_pt: f64) -> Self {
        Self {
            width_pt,
            height_pt,
            ops: String::new(),
        }
    }

    /// A filled black rectangle given from the top-left in millimetres (the sheet's frame);
    /// converted to PDF's bottom-left origin in points.
    pub fn rect_mm(&mut self, x_mm: f64, y_mm: f64, w_mm: f64, h_mm: f64) {
        let x = x_mm * PT_PER_MM;
        let w = w_mm * PT_PER_MM;
        let h = h_mm * PT_PER_MM;
        let y = self.height_pt - (y_mm * PT_PER_MM) - h;
        let _ = writeln!(self.ops, "{} {} {} {} re f", n(x), n(y), n(w), n(h));
    }

    /// Helvetica text, baseline at `baseline_mm` from the top, left edge at `x_mm`.
    pub fn text_mm(&mut self, x_mm: f64, baseline_mm: f64, size_pt: f64, text: &str) {
        let x = x_mm * PT_PER_MM;
        let y = self.height_pt - baseline_mm * PT_PER_MM;
        let _ = writeln!(
            self.ops,
            "BT /F1 {} Tf {} {} Td ({}) Tj ET",
            n(size_pt),
            n(x),
            n(y),
            escape_text(text)
        );
    }
}

/// Assemble pages into a complete PDF file.
pub fn write_pdf(pages: &[PageContent], title: &str) -> Vec<u8> {
    // Object numbers: 1 catalog, 2 page tree, 3 font, 4 info, then (page, content) pairs.
    let mut objects: Vec<String> = Vec::new();
    let kids: Vec<String> = (0..pages.len())
        .map(|i| format!("{} 0 R", 5 + 2 * i))
        .collect();
    objects.push("<< /Type /Catalog /Pages 2 0 R >>".into());
    objects.push(format!(
        "<< /Type /Pages /Kids [{}] /Count {} >>",
        kids.join(" "),
        pages.len()
    ));
    objects.push(
        "<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>".into(),
    );
    objects.push(format!(
        "<< /Title ({}) /Producer (markerloc) >>",
        escape_text(title)
    ));
    for (i, p) in pages.iter().enumerate() {
        objects.push(format!(
            "<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {} {}] /Resources << /Font << /F1 3 0 R >> >> /Contents {} 0 R >>",
            n(p.width_pt),
            n(p.height_pt),
            6 + 2 * i
        ));
        // Black fill colour is the PDF default; set it anyway so the page does not depend on it.
        let body = format!("0 g\n{}", p.ops);
        objects.push(format!(
            "<< /Length {} >>\nstream\n{}endstream",
            body.len(),
            body
        ));
    }
    let mut out = Vec::new();
    out.extend_from_slice(b"%PDF-1.4\n%\xE2\xE3\xCF\xD3\n");
    let mut offsets = Vec::with_capacity(objects.len());
    for (i, o) in objects.iter().enumerate() {
        offsets.push(out.len());
        out.extend_from_slice(format!("{} 0 obj\n{}\nendobj\n", i + 1, o).as_bytes());
    }
    let xref = out.len();
    let mut x = format!("xref\n0 {}\n0000000000 65535 f \n", objects.len() + 1);
    for off in offsets {
        let _ = writeln!(x, "{off:010} 00000 n ");
    }
    let _ = write!(
        x,
        "trailer\n<< /Size {} /Root 1 0 R /Info 4 0 R >>\nstartxref\n{xref}\n%%EOF\n",
        objects.len() + 1
    );
    out.extend_from_slice(x.as_bytes());
    out
}

/// Numbers with 4 decimals (1e-4 pt = 35 nm) and no trailing zeros.
fn n(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// A PDF literal string body: escape `\ ( )`, replace non-ASCII (Helvetica's WinAnsi would
/// need a mapping we do not carry) and control characters with '?'.
fn escape_text(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '\\' | '(' | ')' => {
                o.push('\\');
                o.push(ch);
            }
            c if c.is_ascii() && !c.is_ascii_control() => o.push(c),
            _ => o.push('?'),
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One char per byte so string offsets are file offsets (the header has 4 binary bytes).
    fn ascii(b: &[u8]) -> String {
        b.iter()
            .map(|&c| if c < 128 { c as char } else { '?' })
            .collect()
    }

    #[test]
    fn xref_offsets_point_at_objects() {
        let mut p = PageContent::new(595.2756, 841.8898);
        p.rect_mm(10.0, 10.0, 50.0, 50.0);
        p.text_mm(10.0, 70.0, 9.0, "DICT_4X4_50 (7)");
        let s = ascii(&write_pdf(&[p.clone(), p], "t"));
        let sx: usize = s[s.rfind("startxref\n").unwrap() + 10..]
            .lines()
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(s[sx..].starts_with("xref\n0 9\n"));
        let entries: Vec<&str> = s[sx..].lines().skip(3).take(8).collect();
        for (i, e) in entries.iter().enumerate() {
            let off: usize = e[..10].parse().unwrap();
            assert!(
                s[off..].starts_with(&format!("{} 0 obj", i + 1)),
                "object {}",
                i + 1
            );
        }
        assert!(s.contains("(DICT_4X4_50 \\(7\\)) Tj"));
        // 50 mm = 141.7323 pt; y from the bottom: 841.8898 - 28.346457 - 141.732283 = 671.81106.
        assert!(s.contains("28.3465 671.8111 141.7323 141.7323 re f"), "{s}");
    }

    #[test]
    fn stream_length_is_exact() {
        let mut p = PageContent::new(100.0, 100.0);
        p.rect_mm(1.0, 1.0, 1.0, 1.0);
        let s = ascii(&write_pdf(&[p], "x"));
        let i = s.find("/Length ").unwrap() + 8;
        let len: usize = s[i..]
            .split_whitespace()
            .next()
            .unwrap()
            .trim_end_matches('>')
            .parse()
            .unwrap();
        let start = s.find("stream\n").unwrap() + 7;
        let end = s.find("endstream").unwrap();
        assert_eq!(end - start, len);
    }
}
