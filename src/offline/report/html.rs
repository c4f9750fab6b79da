//! `index.html`: the figures and the summary table of a run. The page is well-formed
//! XML (XHTML syntax), so that it can be read back by an XML parser (tests do).

use std::fmt::Write as _;

use super::Figure;
use super::summary::{SegmentSummary, Stats};

/// `&`, `<`, `>`, `"` escaped.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A mean ± sd cell: `0.200000 ± 9.4e-16`, `-` for none.
pub fn stats_cell(s: Option<Stats>) -> String {
    s.map_or("-".into(), |s| format!("{:.6} \u{b1} {:.1e}", s.mean, s.sd))
}

/// A sample cell relative to a segment start: `k=201 (+1)`.
pub fn sample_cell(k: Option<u64>, start: u64, none: &str) -> String {
    k.map_or(none.into(), |k| format!("k={k} (+{})", k - start))
}

/// The cells of one summary row, in the order of [`HEADER`].
pub fn row_cells(s: &SegmentSummary) -> Vec<String> {
    let seg = &s.segment;
    let fault = seg.fault();
    vec![
        format!("[{}, {})", seg.start, seg.end),
        match fault {
            None => "?".into(),
            Some((d, _)) => d.unwrap_or("none").to_string(),
        },
        fault.map_or("?".into(), |(_, d)| format!("{d}")),
        stats_cell(s.delta_model),
        stats_cell(s.delta_ann),
        if s.after_change {
            sample_cell(s.detected_at, seg.start, "not detected")
        } else {
            "-".into()
        },
        if fault.is_some() {
            sample_cell(s.settled_at, seg.start, "never")
        } else {
            "-".into()
        },
        s.false_alarms.map_or("-".into(), |n| n.to_string()),
    ]
}

/// The table's column names.
pub const HEADER: [&str; 8] = [
    "segment",
    "fault",
    "true \u{3b4}",
    "\u{3b4}\u{302} model (mean \u{b1} sd, settled part)",
    "\u{3b4}\u{302} network (mean \u{b1} sd, settled part)",
    "detected at (delay)",
    "settled at",
    "false alarms",
];

/// The page.
pub fn page(
    plant: &str,
    summary: &[SegmentSummary],
    figures: &[Figure],
    notes: &[String],
    settle_tolerance: f64,
) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html xmlns=\"http://www.w3.org/1999/xhtml\" lang=\"en\">\n<head>\n\
         <meta charset=\"utf-8\"/>\n<title>markov-fdi report: {p}</title>\n<style>\n\
         body {{ font-family: sans-serif; max-width: 1000px; margin: 1em auto; }}\n\
         table {{ border-collapse: collapse; }}\n\
         td, th {{ border: 1px solid #bbb; padding: 0.2em 0.5em; text-align: right; }}\n\
         td {{ white-space: nowrap; }}\n\
         figure {{ margin: 1.5em 0; }} img {{ max-width: 100%; }}\n</style>\n</head>\n<body>\n\
         <h1>markov-fdi report: {p}</h1>\n",
        p = escape(plant)
    );
    h.push_str("<ul id=\"notes\">\n");
    for n in notes {
        let _ = writeln!(h, "<li>{}</li>", escape(n));
    }
    h.push_str("</ul>\n<h2>Segments</h2>\n<table id=\"summary\">\n<tr>");
    for c in HEADER {
        let _ = write!(h, "<th>{}</th>", escape(c));
    }
    h.push_str("</tr>\n");
    for s in summary {
        h.push_str("<tr>");
        for c in row_cells(s) {
            let _ = write!(h, "<td>{}</td>", escape(&c));
        }
        h.push_str("</tr>\n");
    }
    let _ = write!(
        h,
        "</table>\n<p>The settled part of a segment starts T \u{2212} 1 samples after its \
         start, where the window first holds its samples only. Detected at: the first \
         window after the change that is not healthy. Settled at: the first sample from \
         which |\u{3b4}\u{302} model \u{2212} \u{3b4}| \u{2264} {settle_tolerance} to the end \
         of the segment. False alarms (segments without fault): windows not healthy that \
         hold no change.</p>\n"
    );
    for f in figures {
        let _ = write!(
            h,
            "<figure>\n<img src=\"{file}\" alt=\"{alt}\"/>\n<figcaption>{caption}</figcaption>\n</figure>\n",
            file = escape(f.file),
            alt = escape(&f.caption),
            caption = escape(&f.caption)
        );
    }
    h.push_str("</body>\n</html>\n");
    h
}
