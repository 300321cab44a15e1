//! What the binary prints about runs and evaluations.

use orla_learner::harness::RunSummary;
use orla_learner::records::EvalRecord;

/// Print a finished run's frames, speed and final evaluation.
pub fn report(summary: &RunSummary) {
    let here = summary.frames - summary.resumed_from;
    let resumed = if summary.resumed_from > 0 {
        format!(" (resumed at {})", summary.resumed_from)
    } else {
        String::new()
    };
    println!(
        "run {} finished: {} frames{resumed}, {here} in {:.0} s ({:.0} frames/s)",
        summary.dir.display(),
        summary.frames,
        summary.seconds,
        here as f64 / summary.seconds.max(1e-9)
    );
    print_records(&summary.final_eval, false);
}

/// Print evaluation records as a table, or as JSON lines with `json`.
pub fn print_records(records: &[EvalRecord], json: bool) {
    if !json {
        println!(
            "{:<40} {:<5} {:>9} {:>7} {:>9} {:>9} {:>10}  actions (% by index)",
            "env", "split", "mean", "±sem", "oracle", "random", "normalised"
        );
    }
    for r in records {
        if json {
            println!("{}", serde_json::to_string(r).unwrap_or_default());
        } else {
            println!(
                "{:<40} {:<5} {:>9.2} {:>7.2} {:>9.2} {:>9.2} {:>10}  {}",
                r.env,
                r.split,
                r.mean,
                r.sem,
                r.oracle,
                r.random,
                r.normalised.map(|v| format!("{v:.3}")).unwrap_or_else(|| "-".into()),
                action_percentages(r)
            );
        }
    }
}

/// `r`'s action shares as whole percentages, `90/4/6`; `-` where not counted.
fn action_percentages(r: &EvalRecord) -> String {
    let shares = r.action_shares();
    if shares.is_empty() {
        return "-".into();
    }
    shares
        .iter()
        .map(|s| format!("{:.0}", s * 100.0))
        .collect::<Vec<_>>()
        .join("/")
}
