//! The HTML pages: one self-contained file each, the charts inline as SVG, styles inline, no
//! script and no network, so a report can be mailed, archived next to the run, opened offline
//! and printed.
//!
//! The markup is also well-formed XML (every element closed, only the XML entities), so tests
//! and tools can read a report with any XML parser.

use std::borrow::Cow;
use std::fmt::Write as _;

/// Whether XML 1.0 allows `c` in text: not the control characters other than tab, newline and
/// carriage return, nor U+FFFE and U+FFFF.
fn xml_char(c: char) -> bool {
    matches!(c, '\t' | '\n' | '\r') || (c >= ' ' && !matches!(c, '\u{FFFE}' | '\u{FFFF}'))
}

/// `s` with every character XML 1.0 does not allow replaced by U+FFFD, so that names from
/// files we did not write cannot make a page or chart ill-formed; borrowed when there is none.
pub(crate) fn xml_safe(s: &str) -> Cow<'_, str> {
    if s.chars().all(xml_char) {
        Cow::Borrowed(s)
    } else {
        Cow::Owned(s.chars().map(|c| if xml_char(c) { c } else { '\u{FFFD}' }).collect())
    }
}

/// Escapes text for HTML element content and attribute values: every run, channel, group and
/// model name goes through here, since names come from files we did not write.
pub(crate) fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            // Not allowed in XML 1.0 (control characters): shown as a replacement char.
            c if !xml_char(c) => out.push('\u{FFFD}'),
            c => out.push(c),
        }
    }
    out
}

const STYLE: &str = "
body { font-family: system-ui, -apple-system, 'Segoe UI', Roboto, 'DejaVu Sans', sans-serif;
       color: #222; max-width: 1000px; margin: 24px auto; padding: 0 16px; line-height: 1.4; }
h1 { font-size: 1.6em; margin: 0 0 .2em 0; }
h2 { font-size: 1.2em; margin: 1.4em 0 .4em 0; border-bottom: 1px solid #ddd; }
.meta { color: #555; margin: 0 0 1em 0; }
.verdict { display: inline-block; padding: .25em .8em; border-radius: 4px; font-weight: bold;
           font-size: 1.4em; color: #fff; margin-right: .6em; }
.verdict.anomalous { background: #c62828; }
.verdict.normal { background: #2e7d32; }
.score { font-size: 1.15em; }
figure { margin: .8em 0 1.4em 0; break-inside: avoid; page-break-inside: avoid; }
figure svg { display: block; max-width: 100%; height: auto; }
figcaption { color: #444; font-size: .9em; margin-top: .3em; }
table { border-collapse: collapse; margin: .4em 0 1em 0; }
th, td { border-bottom: 1px solid #ddd; padding: .2em .8em; text-align: left; }
th { background: #f4f4f4; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.hl td { background: #fff3e0; }
.narrow { max-width: 520px; }
.row { display: flex; flex-wrap: wrap; gap: 0 40px; align-items: flex-start; }
.note { color: #555; font-size: .9em; }
footer { color: #777; font-size: .85em; margin-top: 2em; border-top: 1px solid #ddd; padding-top: .4em; }
@media print {
  body { max-width: none; margin: 0; }
  .verdict, th, tr.hl td { -webkit-print-color-adjust: exact; print-color-adjust: exact; }
  h2 { break-after: avoid; page-break-after: avoid; }
}
";

/// A whole page around `body` (already HTML).
pub(crate) fn page(title: &str, body: &str) -> String {
    let mut s = String::with_capacity(body.len() + 4096);
    s.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\"/>\n");
    s.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"/>\n");
    let _ = writeln!(s, "<title>{}</title>", escape(title));
    let _ = writeln!(s, "<style>{STYLE}</style>\n</head>\n<body>");
    s.push_str(body);
    let _ = writeln!(
        s,
        "<footer>Written by checkup {}. Self-contained: no network, no script.</footer>\n</body>\n</html>",
        env!("CARGO_PKG_VERSION")
    );
    s
}

/// A figure: the inline SVG and its caption (plain text, escaped here).
pub(crate) fn figure(svg: &str, caption: &str) -> String {
    format!("<figure>\n{}<figcaption>{}</figcaption>\n</figure>\n", svg, escape(caption))
}

/// A table cell: text escaped, numeric cells right-aligned.
pub(crate) enum Cell {
    Text(String),
    Num(String),
}

/// A table with `head` columns and `rows`; a row whose flag is set is highlighted (class
/// `hl`: a misclassified run, the best epoch).
pub(crate) fn table(head: &[&str], rows: &[(bool, Vec<Cell>)]) -> String {
    let mut s = String::from("<table>\n<thead><tr>");
    for h in head {
        let _ = write!(s, "<th>{}</th>", escape(h));
    }
    s.push_str("</tr></thead>\n<tbody>\n");
    for (flag, cells) in rows {
        s.push_str(if *flag { "<tr class=\"hl\">" } else { "<tr>" });
        for c in cells {
            match c {
                Cell::Text(t) => {
                    let _ = write!(s, "<td>{}</td>", escape(t));
                }
                Cell::Num(t) => {
                    let _ = write!(s, "<td class=\"num\">{}</td>", escape(t));
                }
            }
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</tbody>\n</table>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_markup_quotes_and_controls() {
        assert_eq!(escape(r#"<a href="x">&'b'</a>"#), "&lt;a href=&quot;x&quot;&gt;&amp;&#39;b&#39;&lt;/a&gt;");
        assert_eq!(escape("a\u{1}b\tc"), "a\u{FFFD}b\tc");
        assert_eq!(escape("Lenkwinkel °"), "Lenkwinkel °");
    }

    #[test]
    fn xml_safe_replaces_only_what_xml_forbids() {
        assert!(matches!(xml_safe("<a> & b\tc\n"), Cow::Borrowed(_)));
        assert_eq!(xml_safe("a\u{0}b\u{1b}[31mc\u{7f}\u{FFFF}"), "a\u{FFFD}b\u{FFFD}[31mc\u{7f}\u{FFFD}");
    }

    #[test]
    fn table_escapes_cells_and_marks_rows() {
        let t = table(&["run", "score"], &[(true, vec![Cell::Text("<r>".into()), Cell::Num("1.5".into())])]);
        assert!(t.contains("<tr class=\"hl\"><td>&lt;r&gt;</td><td class=\"num\">1.5</td></tr>"));
    }
}
