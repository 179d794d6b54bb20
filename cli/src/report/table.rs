//! A small table model and its two renderings: Markdown (report.md) and LaTeX booktabs
//! (tables.tex, in the style of the paper's Tables 1–3: `$94.56{\pm}1.08$`, bold best mean).

use serde::Serialize;

use crate::report::stats::MeanSd;

/// One cell.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Cell {
    /// mean ± s.d. over `n` seeds; `n` is shown when it is below `expected_n`.
    Stat {
        mean: f64,
        sd: Option<f64>,
        n: usize,
        expected_n: usize,
        decimals: usize,
        bold: bool,
    },
    /// A 95 % interval.
    Interval {
        lo: f64,
        hi: f64,
        decimals: usize,
    },
    Text {
        text: String,
    },
    /// No data for this cell at all (every run of the column is missing).
    Missing,
    /// The statistic is undefined (e.g. no collisions in the evaluation), with the reason.
    Undefined {
        reason: String,
    },
}

impl Cell {
    pub fn stat(m: MeanSd, expected_n: usize, decimals: usize) -> Cell {
        Cell::Stat { mean: m.mean, sd: m.sd, n: m.n, expected_n, decimals, bold: false }
    }

    pub fn text(t: impl Into<String>) -> Cell {
        Cell::Text { text: t.into() }
    }

    fn markdown(&self) -> String {
        match self {
            Cell::Stat { mean, sd, n, expected_n, decimals, bold } => {
                let mut s = match sd {
                    Some(sd) => format!("{mean:.decimals$} ± {sd:.decimals$}"),
                    None => format!("{mean:.decimals$}"),
                };
                if *bold {
                    s = format!("**{s}**");
                }
                if n < expected_n {
                    s.push_str(&format!(" (n={n})"));
                }
                s
            }
            Cell::Interval { lo, hi, decimals } => format!("[{lo:.decimals$}, {hi:.decimals$}]"),
            Cell::Text { text } => text.clone(),
            Cell::Missing => "MISSING".into(),
            Cell::Undefined { .. } => "undefined".into(),
        }
    }

    fn latex(&self) -> String {
        match self {
            Cell::Stat { mean, sd, n, expected_n, decimals, bold } => {
                let body = match sd {
                    Some(sd) => format!("{mean:.decimals$}{{\\pm}}{sd:.decimals$}"),
                    None => format!("{mean:.decimals$}"),
                };
                let mut s =
                    if *bold { format!("$\\mathbf{{{body}}}$") } else { format!("${body}$") };
                if n < expected_n {
                    s.push_str(&format!("\\textsuperscript{{n={n}}}"));
                }
                s
            }
            Cell::Interval { lo, hi, decimals } => format!("$[{lo:.decimals$},{hi:.decimals$}]$"),
            Cell::Text { text } => latex_escape(text),
            Cell::Missing => "\\textsc{missing}".into(),
            Cell::Undefined { .. } => "undefined".into(),
        }
    }
}

/// One row; `group` starts a new block (e.g. "Clean" / "Noise") when it changes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub group: Option<String>,
    pub label: String,
    pub cells: Vec<Cell>,
}

/// A titled table with notes (missing runs, flags) printed under it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    /// LaTeX label suffix and summary.json key.
    pub id: String,
    pub title: String,
    pub caption: String,
    /// Header of the row-label column, then of each cell column.
    pub corner: String,
    pub columns: Vec<String>,
    pub rows: Vec<Row>,
    pub notes: Vec<String>,
}

impl Table {
    /// Bold the highest mean of each row among its `Stat` cells in `cols`.
    pub fn bold_row_maxima(&mut self, cols: std::ops::Range<usize>) {
        for row in &mut self.rows {
            bold_max(row.cells.iter_mut().skip(cols.start).take(cols.len()));
        }
    }

    /// Bold the highest mean of column `col` over all rows.
    pub fn bold_column_max(&mut self, col: usize) {
        bold_max(self.rows.iter_mut().filter_map(|r| r.cells.get_mut(col)));
    }

    pub fn markdown(&self) -> String {
        let has_group = self.rows.iter().any(|r| r.group.is_some());
        let mut head = Vec::new();
        if has_group {
            head.push(String::new());
        }
        head.push(self.corner.clone());
        head.extend(self.columns.iter().cloned());
        let mut s = format!("### {}\n\n{}\n\n", self.title, self.caption);
        s.push_str(&format!("| {} |\n", head.join(" | ")));
        s.push_str(&format!("|{}\n", "---|".repeat(head.len())));
        let mut last_group: Option<&str> = None;
        for r in &self.rows {
            let mut cells = Vec::new();
            if has_group {
                let g = r.group.as_deref();
                cells.push(if g != last_group {
                    g.unwrap_or("").to_string()
                } else {
                    String::new()
                });
                last_group = g;
            }
            cells.push(r.label.clone());
            cells.extend(r.cells.iter().map(Cell::markdown));
            s.push_str(&format!("| {} |\n", cells.join(" | ")));
        }
        if !self.notes.is_empty() {
            s.push('\n');
            for n in &self.notes {
                s.push_str(&format!("- {n}\n"));
            }
        }
        s
    }

    pub fn latex(&self) -> String {
        let has_group = self.rows.iter().any(|r| r.group.is_some());
        let lead = if has_group { "ll" } else { "l" };
        let mut s = String::from("\\begin{table}[t]\n\\centering\n");
        s.push_str(&format!("\\caption{{{}}}\n", latex_escape(&self.caption)));
        s.push_str(&format!("\\label{{tab:psc_{}}}\n\\small\n", self.id));
        s.push_str(&format!(
            "\\begin{{tabular}}{{@{{}}{lead}{}@{{}}}}\n\\toprule\n",
            "c".repeat(self.columns.len())
        ));
        let mut head = Vec::new();
        if has_group {
            head.push(String::new());
        }
        head.push(latex_escape(&self.corner));
        head.extend(self.columns.iter().map(|c| latex_escape(c)));
        s.push_str(&format!("{} \\\\\n\\midrule\n", head.join(" & ")));
        let mut last_group: Option<&str> = None;
        for (i, r) in self.rows.iter().enumerate() {
            let mut cells = Vec::new();
            if has_group {
                let g = r.group.as_deref();
                if g != last_group {
                    if i > 0 {
                        s.push_str("\\midrule\n");
                    }
                    let span =
                        self.rows[i..].iter().take_while(|x| x.group.as_deref() == g).count();
                    cells.push(format!(
                        "\\multirow{{{span}}}{{*}}{{\\rotatebox[origin=c]{{90}}{{{}}}}}",
                        latex_escape(g.unwrap_or(""))
                    ));
                } else {
                    cells.push(String::new());
                }
                last_group = g;
            }
            cells.push(latex_escape(&r.label));
            cells.extend(r.cells.iter().map(Cell::latex));
            s.push_str(&format!("{} \\\\\n", cells.join(" & ")));
        }
        s.push_str("\\bottomrule\n\\end{tabular}\n");
        if !self.notes.is_empty() {
            s.push_str("\\par\\smallskip\\footnotesize\n");
            for n in &self.notes {
                s.push_str(&format!("{}\\\\\n", latex_escape(n)));
            }
        }
        s.push_str("\\end{table}\n");
        s
    }
}

fn bold_max<'a>(cells: impl Iterator<Item = &'a mut Cell>) {
    let mut cells: Vec<&mut Cell> = cells.collect();
    let best = cells
        .iter()
        .filter_map(|c| match c {
            Cell::Stat { mean, .. } => Some(*mean),
            _ => None,
        })
        .fold(f64::NEG_INFINITY, f64::max);
    if !best.is_finite() {
        return;
    }
    for c in cells.iter_mut() {
        if let Cell::Stat { mean, bold, .. } = &mut **c {
            *bold = *mean == best;
        }
    }
}

/// Escape text for LaTeX, writing the few symbols the tables use as math.
pub fn latex_escape(s: &str) -> String {
    let mut out = String::new();
    let mut chars = s.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\\' => out.push_str("\\textbackslash{}"),
            '&' | '%' | '$' | '#' | '_' | '{' | '}' => {
                out.push('\\');
                out.push(c);
            }
            '~' => out.push_str("\\textasciitilde{}"),
            '^' => out.push_str("\\textasciicircum{}"),
            'μ' => {
                if chars.peek() == Some(&'\u{0302}') {
                    chars.next();
                    out.push_str("$\\widehat{\\mu}$");
                } else {
                    out.push_str("$\\mu$");
                }
            }
            'α' => out.push_str("$\\alpha$"),
            'Δ' => out.push_str("$\\Delta$"),
            '±' => out.push_str("$\\pm$"),
            '↑' => out.push_str("$\\uparrow$"),
            '†' => out.push_str("\\textdagger{}"),
            '—' => out.push_str("---"),
            '–' => out.push_str("--"),
            '·' => out.push_str("$\\cdot$"),
            '−' => out.push('-'),
            _ => out.push(c),
        }
    }
    // `G_t^c` in a metric name reads better as math than escaped.
    out.replace("G\\_t\\textasciicircum{}c", "$G_t^c$")
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn stat(mean: f64, sd: f64) -> Cell {
        Cell::Stat { mean, sd: Some(sd), n: 6, expected_n: 6, decimals: 2, bold: false }
    }

    #[test]
    fn renders_markdown_and_latex_with_bold_best() {
        let mut t = Table {
            id: "x".into(),
            title: "T".into(),
            caption: "Success (%)".into(),
            corner: "Occupancy".into(),
            columns: vec!["LP".into(), "PSC".into()],
            rows: vec![
                Row {
                    group: Some("Clean".into()),
                    label: "v1".into(),
                    cells: vec![stat(94.40, 0.95), stat(94.56, 1.08)],
                },
                Row {
                    group: Some("Noise".into()),
                    label: "v1".into(),
                    cells: vec![
                        Cell::Stat {
                            mean: 92.27,
                            sd: Some(1.78),
                            n: 5,
                            expected_n: 6,
                            decimals: 2,
                            bold: false,
                        },
                        Cell::Missing,
                    ],
                },
            ],
            notes: vec!["MISSING: PSC seed 19 — no eval/summary.json".into()],
        };
        t.bold_row_maxima(0..2);
        let md = t.markdown();
        assert!(md.contains("| Clean | v1 | 94.40 ± 0.95 | **94.56 ± 1.08** |"), "{md}");
        assert!(md.contains("| Noise | v1 | **92.27 ± 1.78** (n=5) | MISSING |"), "{md}");
        assert!(md.contains("- MISSING: PSC seed 19"), "{md}");
        let tex = t.latex();
        assert!(tex.contains("$94.40{\\pm}0.95$ & $\\mathbf{94.56{\\pm}1.08}$ \\\\"), "{tex}");
        assert!(tex.contains("\\multirow{1}{*}{\\rotatebox[origin=c]{90}{Clean}}"), "{tex}");
        assert!(tex.contains("\\textsuperscript{n=5} & \\textsc{missing}"), "{tex}");
        assert!(tex.contains("\\caption{Success (\\%)}"), "{tex}");
    }

    #[test]
    fn latex_escapes() {
        assert_eq!(latex_escape("psc_alpha0.01 & 5%"), "psc\\_alpha0.01 \\& 5\\%");
        assert_eq!(latex_escape("Spearman(μ̂, G_t^c)"), "Spearman($\\widehat{\\mu}$, $G_t^c$)");
        assert_eq!(latex_escape("PSC (α = 0.01)"), "PSC ($\\alpha$ = 0.01)");
    }
}
