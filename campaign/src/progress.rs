//! The campaign's progress in its report: for every cell of the campaign file, the seeds finished
//! against the seeds planned and what a finished seed cost (as the sweep recorded it), so that a
//! reader sees what is left and what finishing it would take on the machine that ran the rest.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use crate::results::CellResults;
use crate::spec::Cell;
use crate::stats;

/// One planned cell's progress.
#[derive(Debug, Clone, PartialEq)]
pub struct CellProgress {
    /// The cell's name.
    pub name: String,
    /// Seeds the campaign file plans.
    pub planned: usize,
    /// Planned seeds with a finished job.
    pub finished: usize,
    /// Frames a finished job trained (the first one's), if any finished.
    pub frames: Option<u64>,
    /// Training wall-clock seconds of each finished job whose time is known
    /// ([`crate::results::JobResults::train_s`]).
    pub train_s: Vec<f64>,
    /// Finished jobs that were resumed, with their time in `train_s` (summed over processes).
    pub resumed: usize,
    /// Finished jobs that were resumed without metrics to sum, so not in `train_s`.
    pub uncounted: usize,
    /// Threads of the finished jobs (the largest).
    pub threads: usize,
}

impl CellProgress {
    /// Core-hours the unfinished seeds would take at the median training time of the finished ones
    /// whose time is known (seconds × threads); `None` when there is none (nothing measured),
    /// `Some(0.0)` when no seed is left.
    pub fn core_hours_left(&self) -> Option<f64> {
        let left = self.planned.saturating_sub(self.finished);
        if left == 0 {
            return Some(0.0);
        }
        let median = stats::median(&self.train_s)?;
        Some(median * self.threads.max(1) as f64 * left as f64 / 3600.0)
    }
}

/// Each of `planned` (the campaign file's cells, in order) against the finished jobs in `cells`.
pub fn progress(planned: &[Cell], cells: &BTreeMap<String, CellResults>) -> Vec<CellProgress> {
    planned
        .iter()
        .map(|cell| {
            let jobs: Vec<_> = cells
                .get(&cell.name)
                .map(|c| c.jobs.iter().filter(|j| cell.seeds.contains(&j.job.seed)).collect())
                .unwrap_or_default();
            CellProgress {
                name: cell.name.clone(),
                planned: cell.seeds.len(),
                finished: jobs.len(),
                frames: jobs.first().map(|j| j.job.frames),
                train_s: jobs.iter().filter_map(|j| j.train_s()).collect(),
                resumed: jobs
                    .iter()
                    .filter(|j| !j.job.resumed_from.is_empty() && j.train_s().is_some())
                    .count(),
                uncounted: jobs.iter().filter(|j| j.train_s().is_none()).count(),
                threads: jobs.iter().map(|j| j.job.threads).max().unwrap_or(1),
            }
        })
        .collect()
}

/// The report's "Progress and cost" section for `rows`.
pub fn progress_section(page: &mut String, rows: &[CellProgress]) {
    let planned: usize = rows.iter().map(|r| r.planned).sum();
    let finished: usize = rows.iter().map(|r| r.finished).sum();
    let measured_left: f64 = rows.iter().filter_map(CellProgress::core_hours_left).sum();
    let unmeasured: Vec<&str> = rows
        .iter()
        .filter(|r| r.core_hours_left().is_none())
        .map(|r| r.name.as_str())
        .collect();
    let _ = writeln!(page, "## Progress and cost\n");
    let _ = writeln!(
        page,
        "{finished} of the campaign file's {planned} jobs are finished. Per cell: the seeds finished of \
         those planned, the frames a job trains, its training wall-clock time (median [min, max] over \
         the finished seeds, with the job's threads, as `orla sweep` recorded it on the machine that \
         ran it; for a seed resumed after a stop, summed over its training processes from its metrics \
         lines, which leaves out the work each stop lost) and what the unfinished seeds would take at \
         that median, in core-hours (seconds × threads). The unfinished seeds of cells with a measured \
         seed would take {measured_left:.1} core-hours; {} cells have no seed with a measured time, \
         so no cost measured here{}.\n",
        unmeasured.len(),
        if unmeasured.is_empty() {
            String::new()
        } else {
            format!(" ({})", unmeasured.join(", "))
        }
    );
    let _ = writeln!(
        page,
        "| cell | seeds | frames | training s per seed | threads | left (core-hours) |"
    );
    let _ = writeln!(page, "|---|---|---|---|---|---|");
    for r in rows {
        let time = match (
            stats::median(&r.train_s),
            r.train_s.iter().copied().reduce(f64::min),
            r.train_s.iter().copied().reduce(f64::max),
        ) {
            (Some(m), Some(lo), Some(hi)) => format!("{m:.0} [{lo:.0}, {hi:.0}]"),
            _ => "–".into(),
        };
        let time = match r.resumed {
            0 => time,
            n => format!("{time} ({n} resumed: summed)"),
        };
        let time = match r.uncounted {
            0 => time,
            n => format!("{time} ({n} resumed, not counted)"),
        };
        let left = r.core_hours_left().map_or("not measured".into(), |h| format!("{h:.2}"));
        let _ = writeln!(
            page,
            "| {} | {} / {} | {} | {time} | {} | {left} |",
            r.name,
            r.finished,
            r.planned,
            r.frames.map_or("–".into(), |f| f.to_string()),
            if r.finished == 0 {
                "–".to_string()
            } else {
                r.threads.to_string()
            },
        );
    }
    let _ = writeln!(page);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(planned: usize, train_s: &[f64], threads: usize) -> CellProgress {
        CellProgress {
            name: "d/c".into(),
            planned,
            finished: train_s.len(),
            frames: (!train_s.is_empty()).then_some(1000),
            train_s: train_s.to_vec(),
            resumed: 0,
            uncounted: 0,
            threads,
        }
    }

    #[test]
    fn what_is_left_costs_the_median_seed_times_threads() {
        // 2 of 5 left at a median of 1,800 s on 2 threads: 2 × 1800 × 2 / 3600 = 2 core-hours.
        let r = row(5, &[1000.0, 1800.0, 4000.0], 2);
        assert!((r.core_hours_left().unwrap() - 2.0).abs() < 1e-9);
        assert_eq!(row(3, &[10.0, 20.0, 30.0], 1).core_hours_left(), Some(0.0));
        assert_eq!(row(3, &[], 1).core_hours_left(), None, "nothing measured");
    }

    #[test]
    fn the_section_lists_every_planned_cell_and_names_the_unmeasured_ones() {
        let rows = vec![
            CellProgress {
                name: "a/done".into(),
                ..row(2, &[100.0, 300.0], 1)
            },
            CellProgress {
                name: "a/half".into(),
                ..row(4, &[3600.0, 3600.0], 1)
            },
            CellProgress {
                name: "b/cnn".into(),
                ..row(3, &[], 1)
            },
            CellProgress {
                name: "b/resumed".into(),
                finished: 1,
                frames: Some(1000),
                uncounted: 1,
                ..row(3, &[], 1)
            },
            CellProgress {
                name: "b/summed".into(),
                resumed: 1,
                ..row(3, &[7200.0], 1)
            },
        ];
        let mut page = String::new();
        progress_section(&mut page, &rows);
        for want in [
            "6 of the campaign file's 15 jobs are finished",
            "would take 6.0 core-hours; 2 cells have no seed with a measured time",
            "| b/summed | 1 / 3 | 1000 | 7200 [7200, 7200] (1 resumed: summed) | 1 | 4.00 |",
            "(b/cnn, b/resumed)",
            "| b/resumed | 1 / 3 | 1000 | – (1 resumed, not counted) | 1 | not measured |",
            "| a/done | 2 / 2 | 1000 | 200 [100, 300] | 1 | 0.00 |",
            "| a/half | 2 / 4 | 1000 | 3600 [3600, 3600] | 1 | 2.00 |",
            "| b/cnn | 0 / 3 | – | – | – | not measured |",
        ] {
            assert!(page.contains(want), "missing {want:?} in:\n{page}");
        }
    }
}
