//! How a bench prints its figures (a table, or JSON lines with `--json`), and the median every
//! bench reports.

use anyhow::{Context, Result};

/// Prints bench results as a table or as JSON lines.
pub struct Report {
    json: bool,
    /// Names starting with `.0` are printed starting with `.1` instead.
    rename: Option<(String, String)>,
}

impl Report {
    /// A report in the chosen format.
    pub fn new(json: bool) -> Self {
        Self { json, rename: None }
    }

    /// The same report, printing names that start with `from` as starting with `to` (one bench
    /// measured under another setting keeps its figures apart).
    pub fn renamed(&self, from: &str, to: &str) -> Self {
        Self {
            json: self.json,
            rename: Some((from.to_string(), to.to_string())),
        }
    }

    fn name<'a>(&self, bench: &'a str) -> std::borrow::Cow<'a, str> {
        match &self.rename {
            Some((from, to)) if bench.starts_with(from.as_str()) => format!("{to}{}", &bench[from.len()..]).into(),
            _ => bench.into(),
        }
    }

    /// Print one figure.
    pub fn figure(&self, bench: &str, value: f64, unit: &str) {
        let bench = &*self.name(bench);
        if self.json {
            println!("{}", serde_json::json!({"bench": bench, "value": value, "unit": unit}));
        } else {
            let digits = if value.abs() < 100.0 { 2 } else { 0 };
            println!("{bench:<58} {value:>14.digits$} {unit}");
        }
    }

    /// Print one figure measured once or more: the median, and with several values their range
    /// (JSON: every value under `values`). An error naming `bench` when there are no values.
    pub fn summary(&self, bench: &str, values: &[f64], unit: &str) -> Result<()> {
        let renamed = self.name(bench);
        let bench = &*renamed;
        let median = median_of(values, bench)?;
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        if sorted.len() == 1 {
            self.figure(bench, median, unit);
            return Ok(());
        }
        let (lo, hi) = (sorted[0], sorted[sorted.len() - 1]);
        if self.json {
            println!(
                "{}",
                serde_json::json!({"bench": bench, "value": median, "unit": unit, "values": values})
            );
        } else {
            let digits = if median.abs() < 100.0 { 2 } else { 0 };
            println!(
                "{bench:<58} {median:>14.digits$} {unit}  (median of {}; {lo:.digits$}-{hi:.digits$})",
                sorted.len()
            );
        }
        Ok(())
    }
}

/// The median of a bench's samples ([`orla_envs::stats::median`]); an error naming `what` when it
/// has none, so an empty measurement is reported rather than printed as a figure.
pub fn median_of(values: &[f64], what: &str) -> Result<f64> {
    orla_envs::stats::median(values).with_context(|| format!("{what}: no samples to take the median of"))
}

#[cfg(test)]
mod tests {
    use super::{median_of, Report};

    #[test]
    fn median_of_no_samples_is_an_error_that_names_the_bench() {
        assert_eq!(median_of(&[2.0, 1.0, 10.0], "envs/x").unwrap(), 2.0);
        let e = median_of(&[], "envs/x/step").unwrap_err().to_string();
        assert!(e.contains("envs/x/step") && e.contains("no samples"), "{e}");
        let e = Report::new(true)
            .summary("learner/y", &[], "acts/s")
            .unwrap_err()
            .to_string();
        assert!(e.contains("learner/y"), "{e}");
    }
}
