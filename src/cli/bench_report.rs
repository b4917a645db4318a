//! The `askact bench` report: rows of (figure, value, baseline, ratio, goal), written as
//! Markdown, JSON and a hand-drawn SVG plot of transport throughput against actors.

use std::fmt::Write as _;

use serde::Serialize;

/// How a goal compares a row's value (or ratio) with its threshold.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum Cmp {
    AtLeast,
    AtMost,
    Below,
}

/// What the goal is checked on.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum On {
    Value,
    Ratio,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Goal {
    pub on: On,
    pub cmp: Cmp,
    pub threshold: f64,
}

impl Goal {
    pub fn value(cmp: Cmp, threshold: f64) -> Self {
        Self {
            on: On::Value,
            cmp,
            threshold,
        }
    }

    pub fn ratio(cmp: Cmp, threshold: f64) -> Self {
        Self {
            on: On::Ratio,
            cmp,
            threshold,
        }
    }

    fn holds(&self, x: f64) -> bool {
        match self.cmp {
            Cmp::AtLeast => x >= self.threshold,
            Cmp::AtMost => x <= self.threshold,
            Cmp::Below => x < self.threshold,
        }
    }

    fn text(&self, unit: &str) -> String {
        let op = match self.cmp {
            Cmp::AtLeast => "≥",
            Cmp::AtMost => "≤",
            Cmp::Below => "<",
        };
        match self.on {
            On::Ratio => format!("ratio {op} {}", num(self.threshold)),
            On::Value => format!("{op} {} {unit}", num(self.threshold))
                .trim_end()
                .to_string(),
        }
    }
}

/// One figure, beside its baseline measured in the same run.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Row {
    pub figure: String,
    pub unit: String,
    pub value: f64,
    pub baseline: Option<String>,
    pub baseline_value: Option<f64>,
    /// value ÷ baseline_value (baseline ÷ value for cost rows built with `vs_cost`).
    pub ratio: Option<f64>,
    pub goal: Option<Goal>,
    pub pass: Option<bool>,
}

impl Row {
    pub fn new(figure: impl Into<String>, unit: &str, value: f64) -> Self {
        Self {
            figure: figure.into(),
            unit: unit.into(),
            value: finite(value),
            baseline: None,
            baseline_value: None,
            ratio: None,
            goal: None,
            pass: None,
        }
    }

    /// Sets the baseline and the ratio value ÷ baseline (none when the baseline is 0).
    pub fn vs(mut self, baseline: impl Into<String>, baseline_value: f64) -> Self {
        let b = finite(baseline_value);
        self.baseline = Some(baseline.into());
        self.baseline_value = Some(b);
        self.ratio = (b != 0.0).then(|| finite(self.value / b));
        self
    }

    /// A baseline whose ratio is defined the other way round (baseline ÷ value), for
    /// costs where smaller is better.
    pub fn vs_cost(mut self, baseline: impl Into<String>, baseline_value: f64) -> Self {
        let b = finite(baseline_value);
        self.baseline = Some(baseline.into());
        self.baseline_value = Some(b);
        // A zero cost on either side is below the clock's resolution, not a ratio.
        self.ratio = (self.value != 0.0 && b != 0.0).then(|| finite(b / self.value));
        self
    }

    pub fn goal(mut self, goal: Goal) -> Self {
        let x = match goal.on {
            On::Value => Some(self.value),
            On::Ratio => self.ratio,
        };
        self.pass = x.map(|x| goal.holds(x));
        self.goal = Some(goal);
        self
    }
}

/// NaN and ±inf would not survive JSON; a measurement that produced one reads as 0.
fn finite(x: f64) -> f64 {
    if x.is_finite() {
        x
    } else {
        0.0
    }
}

/// One target's part of the report.
#[derive(Debug, Clone, Serialize)]
pub struct Section {
    pub target: String,
    /// What was measured and how, in one paragraph.
    pub method: String,
    pub rows: Vec<Row>,
    pub notes: Vec<String>,
    /// The target's own report, every number it measured.
    pub raw: serde_json::Value,
}

/// Transport throughput at each actor count, for the plot.
#[derive(Debug, Clone, Serialize)]
pub struct Series {
    pub name: String,
    /// (actors, frames per second)
    pub points: Vec<(usize, f64)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub started_utc: String,
    pub cores: usize,
    pub targets: Vec<String>,
    pub sections: Vec<Section>,
    pub transport_sweep: Vec<Series>,
    /// Rows with a goal, and how many of them pass.
    pub goals_total: usize,
    pub goals_passed: usize,
}

impl Report {
    pub fn new(started_utc: String, targets: Vec<String>) -> Self {
        Self {
            started_utc,
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            targets,
            sections: Vec::new(),
            transport_sweep: Vec::new(),
            goals_total: 0,
            goals_passed: 0,
        }
    }

    pub fn push(&mut self, section: Section) {
        for row in &section.rows {
            if let Some(pass) = row.pass {
                self.goals_total += 1;
                self.goals_passed += usize::from(pass);
            }
        }
        self.sections.push(section);
    }

    pub fn markdown(&self, plot_file: Option<&str>) -> String {
        let mut md = String::new();
        let _ = writeln!(md, "# askact bench\n");
        let _ = writeln!(
            md,
            "Started {} UTC on {} cores. Every baseline is measured in the same run; \
             ratio = figure ÷ baseline unless a row says otherwise. Goals passed: {} of {}.\n",
            self.started_utc, self.cores, self.goals_passed, self.goals_total
        );
        for s in &self.sections {
            let _ = writeln!(md, "## {}\n\n{}\n", s.target, s.method);
            let _ = writeln!(
                md,
                "| figure | value | baseline | baseline value | ratio | goal | pass |"
            );
            let _ = writeln!(md, "|---|---:|---|---:|---:|---|:---:|");
            for r in &s.rows {
                let _ = writeln!(
                    md,
                    "| {} | {} {} | {} | {} | {} | {} | {} |",
                    r.figure,
                    num(r.value),
                    r.unit,
                    r.baseline.as_deref().unwrap_or("—"),
                    r.baseline_value.map_or("—".to_string(), |b| format!(
                        "{} {}",
                        num(b),
                        r.unit
                    )),
                    r.ratio.map_or("—".to_string(), |x| format!("{}×", num(x))),
                    r.goal.as_ref().map_or("—".to_string(), |g| g.text(&r.unit)),
                    match r.pass {
                        Some(true) => "pass",
                        Some(false) => "FAIL",
                        None => "—",
                    }
                );
            }
            for n in &s.notes {
                let _ = writeln!(md, "\n- {n}");
            }
            if s.target == "transport" {
                if let Some(file) = plot_file {
                    let _ = writeln!(md, "\n![transport throughput against actors]({file})");
                }
            }
            md.push('\n');
        }
        md
    }
}

/// A number with sensible digits for a table: 3 significant digits, thousands apart.
pub fn num(x: f64) -> String {
    let a = x.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 1000.0 {
        let s = format!("{:.0}", x.abs());
        let mut out = String::new();
        for (i, c) in s.chars().enumerate() {
            if i > 0 && (s.len() - i).is_multiple_of(3) {
                out.push(',');
            }
            out.push(c);
        }
        if x < 0.0 {
            format!("-{out}")
        } else {
            out
        }
    } else if a >= 100.0 {
        format!("{x:.0}")
    } else if a >= 10.0 {
        format!("{x:.1}")
    } else if a >= 0.01 {
        format!("{x:.2}")
    } else {
        format!("{x:.2e}")
    }
}

const COLOURS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
];

/// A line plot of frames/s (log scale) against actors, one polyline per series.
pub fn svg_plot(title: &str, series: &[Series]) -> String {
    let (w, h) = (640.0, 400.0);
    let (left, right, top, bottom) = (70.0, 190.0, 40.0, 50.0);
    let pw = w - left - right;
    let ph = h - top - bottom;
    let xs: Vec<usize> = {
        let mut v: Vec<usize> = series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0))
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let ys: Vec<f64> = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .filter(|y| *y > 0.0 && y.is_finite())
        .collect();
    let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ys.iter().copied().fold(0.0f64, f64::max);
    let (dec_lo, dec_hi) = if ys.is_empty() {
        (0, 1)
    } else {
        let a = lo.log10().floor() as i32;
        let b = hi.log10().ceil() as i32;
        (a, b.max(a + 1))
    };
    let y_of = |y: f64| {
        let t =
            (y.max(10f64.powi(dec_lo)).log10() - f64::from(dec_lo)) / f64::from(dec_hi - dec_lo);
        top + ph * (1.0 - t)
    };
    let x_of = |x: usize| match xs.iter().position(|v| *v == x) {
        Some(i) if xs.len() > 1 => left + pw * i as f64 / (xs.len() - 1) as f64,
        _ => left + pw / 2.0,
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="14">{}</text>"#,
        left + pw / 2.0,
        escape(title)
    );
    for d in dec_lo..=dec_hi {
        let y = y_of(10f64.powi(d));
        let _ = writeln!(
            s,
            r##"<line x1="{left}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            left + pw,
            left - 6.0,
            y + 4.0,
            decade_label(d)
        );
    }
    for &x in &xs {
        let px = x_of(x);
        let _ = writeln!(
            s,
            r##"<line x1="{px:.1}" y1="{top}" x2="{px:.1}" y2="{:.1}" stroke="#eee"/><text x="{px:.1}" y="{:.1}" text-anchor="middle">{x}</text>"##,
            top + ph,
            top + ph + 16.0
        );
    }
    let _ = writeln!(
        s,
        r#"<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="black"/>"#
    );
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">actor processes</text>"#,
        left + pw / 2.0,
        h - 12.0
    );
    let _ = writeln!(
        s,
        r#"<text x="16" y="{:.1}" text-anchor="middle" transform="rotate(-90 16 {:.1})">frames/s (log scale)</text>"#,
        top + ph / 2.0,
        top + ph / 2.0
    );
    for (i, series) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let points: Vec<String> = series
            .points
            .iter()
            .filter(|p| p.1 > 0.0 && p.1.is_finite())
            .map(|&(x, y)| format!("{:.1},{:.1}", x_of(x), y_of(y)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{colour}" stroke-width="2" points="{}"/>"#,
            points.join(" ")
        );
        for p in &points {
            let (cx, cy) = p.split_once(',').unwrap_or(("0", "0"));
            let _ = writeln!(s, r#"<circle cx="{cx}" cy="{cy}" r="3" fill="{colour}"/>"#);
        }
        let ly = top + 14.0 + 18.0 * i as f64;
        let lx = left + pw + 12.0;
        let _ = writeln!(
            s,
            r#"<line x1="{lx:.1}" y1="{ly:.1}" x2="{:.1}" y2="{ly:.1}" stroke="{colour}" stroke-width="2"/><text x="{:.1}" y="{:.1}">{}</text>"#,
            lx + 18.0,
            lx + 24.0,
            ly + 4.0,
            escape(&series.name)
        );
    }
    s.push_str("</svg>\n");
    s
}

/// 10^d as an axis label: 1, 10, 100, 1k, 10k, 100k, 1M, ...
fn decade_label(d: i32) -> String {
    match d {
        d if d < 0 => format!("1e{d}"),
        d if d < 3 => 10u64.pow(d as u32).to_string(),
        d if d < 6 => format!("{}k", 10u64.pow((d - 3) as u32)),
        d if d < 9 => format!("{}M", 10u64.pow((d - 6) as u32)),
        d => format!("1e{d}"),
    }
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratios_and_goals() {
        let r = Row::new("fps", "frames/s", 50.0)
            .vs("socket", 10.0)
            .goal(Goal::ratio(Cmp::AtLeast, 10.0));
        assert_eq!(r.ratio, Some(5.0));
        assert_eq!(r.pass, Some(false));
        let r = Row::new("p99", "us", 80.0).goal(Goal::value(Cmp::Below, 100.0));
        assert_eq!(r.pass, Some(true));
        let r = Row::new("x", "", 1.0).vs("zero", 0.0);
        assert_eq!(r.ratio, None);
        let r = Row::new("cost", "ms", 2.0).vs_cost("full", 30.0);
        assert_eq!(r.ratio, Some(15.0));
        assert_eq!(Row::new("nan", "", f64::NAN).value, 0.0);
    }

    #[test]
    fn markdown_counts_goals_and_lists_rows() {
        let mut rep = Report::new("now".into(), vec!["env".into()]);
        rep.push(Section {
            target: "env".into(),
            method: "m".into(),
            rows: vec![
                Row::new("steps/s", "steps/s", 25_000.0).goal(Goal::value(Cmp::AtLeast, 20_000.0)),
                Row::new("other", "", 1.0),
            ],
            notes: vec![],
            raw: serde_json::Value::Null,
        });
        let md = rep.markdown(None);
        assert_eq!((rep.goals_passed, rep.goals_total), (1, 1));
        assert!(md.contains("| steps/s | 25,000 steps/s |"), "{md}");
        assert!(md.contains("pass"), "{md}");
    }

    #[test]
    fn svg_has_one_polyline_per_series_and_escapes() {
        let series = vec![
            Series {
                name: "a<b".into(),
                points: vec![(1, 100.0), (2, 1000.0), (4, 5000.0)],
            },
            Series {
                name: "c".into(),
                points: vec![(1, 10.0), (2, 0.0)],
            },
        ];
        let svg = svg_plot("t", &series);
        assert!(svg.starts_with("<svg"));
        assert!(svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("a&lt;b"));
        assert!(!svg.contains("NaN"));
    }

    #[test]
    fn axis_labels_are_short() {
        let labels: Vec<String> = [0, 2, 3, 5, 6, 9].map(decade_label).to_vec();
        assert_eq!(labels, ["1", "100", "1k", "100k", "1M", "1e9"]);
    }

    #[test]
    fn numbers_read_well() {
        assert_eq!(num(1_234_567.0), "1,234,567");
        assert_eq!(num(12.345), "12.3");
        assert_eq!(num(0.5), "0.50");
        assert_eq!(num(-2500.0), "-2,500");
    }
}
