//! Plain-text tables of an [`EvalReport`]: the paper's Table 1 layout (SR and ARS in
//! percent, QR as a ratio) and a per-task-type breakdown.

use sim::metrics::Summary;
use sim::{Split, TaskType};

use super::EvalReport;

/// Column groups of Table 1: the two evaluation splits always, train in front when present.
fn groups(report: &EvalReport) -> Vec<Split> {
    let mut out = Vec::new();
    if report.split(Split::Train).is_some() {
        out.push(Split::Train);
    }
    out.extend([Split::UnseenScenes, Split::UnseenTasks]);
    out
}

fn title(split: Split) -> &'static str {
    match split {
        Split::Train => "Train",
        Split::UnseenScenes => "Unseen Scenes",
        Split::UnseenTasks => "Unseen Tasks",
    }
}

const GROUP_W: usize = 22;

fn cells(s: Option<&Summary>) -> String {
    match s {
        Some(s) => format!("{:>6.1} {:>6.1} {:>6.2}", s.sr * 100.0, s.ars * 100.0, s.qr),
        None => format!("{:>6} {:>6} {:>6}", "-", "-", "-"),
    }
}

/// Table 1: `Method | Full obs | <split> SR ARS QR | ...`.
pub fn table1(report: &EvalReport) -> String {
    let groups = groups(report);
    let method_w = report.policy.len().max("Method".len());
    let mut head1 = format!("{:<method_w$} | {:^8} |", "", "");
    let mut head2 = format!("{:<method_w$} | {:^8} |", "Method", "Full obs");
    let mut row = format!(
        "{:<method_w$} | {:^8} |",
        report.policy,
        if report.full_obs { "✓" } else { "✗" }
    );
    for split in &groups {
        head1.push_str(&format!(" {:^GROUP_W$} |", title(*split)));
        head2.push_str(&format!(" {:>6} {:>6} {:>6}  |", "SR", "ARS", "QR"));
        let summary = report.split(*split).map(|s| &s.summary);
        row.push_str(&format!(" {}  |", cells(summary)));
    }
    let rule = "-".repeat(head2.len());
    format!("{head1}\n{head2}\n{rule}\n{row}\n")
}

/// One row per task type, the Table 1 columns per split, plus episode counts.
pub fn per_task(report: &EvalReport) -> String {
    let groups: Vec<Split> = report.splits.iter().map(|s| s.split).collect();
    let task_w = 14;
    let mut head1 = format!("{:<task_w$} |", "");
    let mut head2 = format!("{:<task_w$} |", "Task type");
    for split in &groups {
        head1.push_str(&format!(" {:^29} |", title(*split)));
        head2.push_str(&format!(
            " {:>5} {:>6} {:>6} {:>6} {:>4} |",
            "n", "SR", "ARS", "QR", "K"
        ));
    }
    let rule = "-".repeat(head2.len());
    let mut out = format!("{head1}\n{head2}\n{rule}\n");
    let line = |label: &str, get: &dyn Fn(Split) -> Option<Summary>| {
        let mut l = format!("{label:<task_w$} |");
        for split in &groups {
            match get(*split) {
                Some(s) => l.push_str(&format!(
                    " {:>5} {} {:>4.2} |",
                    s.episodes,
                    cells(Some(&s)),
                    s.mean_k
                )),
                None => l.push_str(&format!(" {:>5} {} {:>4} |", 0, cells(None), "-")),
            }
        }
        l.push('\n');
        l
    };
    for t in TaskType::ALL {
        let get = |split: Split| {
            report
                .split(split)?
                .per_task
                .iter()
                .find(|r| r.task_type == t)
                .map(|r| r.summary.clone())
        };
        out.push_str(&line(t.as_str(), &get));
    }
    out.push_str(&rule);
    out.push('\n');
    out.push_str(&line("all", &|split| {
        report.split(split).map(|s| s.summary.clone())
    }));
    out
}

/// The counted failures, one line (for react policies).
pub fn failures_line(report: &EvalReport) -> String {
    let f = &report.failures;
    format!(
        "policy requests: {}, parse failures: {}, http failures: {}, http retries: {}, invalid actions: {}\n",
        f.requests, f.parse_failures, f.http_failures, f.http_retries, f.invalid_actions
    )
}

#[cfg(test)]
mod tests {
    use super::super::{FailureCounts, SplitResult};
    use super::*;

    fn report() -> EvalReport {
        let summary = Summary {
            episodes: 10,
            sr: 0.97,
            ars: 0.9,
            qr: 1.02,
            ..Summary::default()
        };
        EvalReport {
            policy: "expert".into(),
            model: None,
            full_obs: true,
            seed: 0,
            episodes_per_split: 10,
            splits: vec![SplitResult {
                split: Split::UnseenScenes,
                summary,
                per_task: vec![],
            }],
            failures: FailureCounts::default(),
        }
    }

    #[test]
    fn table1_shows_percentages_and_dashes_for_missing_splits() {
        let t = table1(&report());
        assert!(t.contains("Unseen Scenes") && t.contains("Unseen Tasks"));
        assert!(t.contains("97.0") && t.contains("90.0") && t.contains("1.02"));
        assert!(t.lines().nth(3).unwrap().contains('-'));
    }
}
