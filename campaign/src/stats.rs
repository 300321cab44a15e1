//! Aggregate statistics for reporting RL results, as `rliable` computes them.
//!
//! Implements the estimators of Agarwal et al., "Deep RL at the Edge of the Statistical Precipice"
//! (NeurIPS 2021), following the `rliable` 1.2 Python package (`rliable/metrics.py`,
//! `rliable/library.py`) and the numpy / scipy functions it calls:
//!
//! - [`mean`], [`median`], [`percentile`], [`std_dev`], [`trim_mean`] and [`iqm`] on one sample.
//!   [`iqm`] is `scipy.stats.trim_mean(x, 0.25)`: sort, drop `floor(0.25 · n)` values from *each*
//!   end, average the rest (so n = 1..3 drop nothing, n = 4..7 drop one per side, …).
//!   [`median`] and [`percentile`] are numpy's (`linear` interpolation, the average of the two middle
//!   values for an even n).
//! - [`Aggregate`] over a score matrix `scores[run][task]` (runs = seeds, tasks = test instances):
//!   [`Aggregate::Mean`] is the mean over tasks of the per-task mean over runs
//!   (`aggregate_mean`), [`Aggregate::Median`] the median over tasks of the per-task means
//!   (`aggregate_median`, *not* the median of all scores), [`Aggregate::Iqm`] the IQM of all
//!   run × task scores (`aggregate_iqm`).
//! - [`interval_estimate`]: the point estimate with a stratified-bootstrap percentile interval
//!   (`StratifiedBootstrap` + `conf_int(method="percentile")`): each resample draws, *independently
//!   for every task*, as many runs as there are, with replacement, from that task's runs; the
//!   interval is the (α/2, 1 − α/2) percentiles of the resampled aggregates (2.5 % and 97.5 % for
//!   the default 95 %).
//! - [`probability_of_improvement`] P(X > Y): per task the Mann–Whitney U statistic of X's runs
//!   against Y's divided by N · M (a tie counts ½), averaged over tasks; and
//!   [`probability_of_improvement_interval`], which bootstraps it resampling X's runs and Y's runs
//!   independently within each task (`StratifiedIndependentBootstrap`).
//! - [`task_summary`] / [`task_summaries`]: mean, median and IQM over the seeds of one task, each
//!   with a plain percentile bootstrap interval over seeds.
//!
//! # Reproducibility
//!
//! Resampling uses [`SplitMix64`], implemented here and seeded by the caller, so the same inputs
//! and seed give the same intervals on every platform and every build. rliable draws from numpy's
//! global Mersenne Twister instead: the *method* is the same, the exact interval endpoints are not
//! (they agree to within Monte-Carlo error, which shrinks as `reps` grows; rliable's default is
//! 50 000 repetitions, the paper recommends at least 2 000).
//!
//! # Inputs
//!
//! Nothing here panics. Empty inputs, NaN or infinite scores, ragged matrices, `reps == 0` and
//! confidences outside (0, 1) give `None` (single-sample functions) or a [`StatsError`].
//! A percentile interval need not contain its point estimate in general (a skewed bootstrap
//! distribution can exclude it); with a handful of seeds it usually does.

#![forbid(unsafe_code)]

use std::cmp::Ordering;
use std::fmt;

/// The default coverage of the intervals: 95 %, rliable's `confidence_interval_size` default.
pub const DEFAULT_CONFIDENCE: f64 = 0.95;

/// The proportion [`iqm`] cuts from each end of the sorted scores (the interquartile mean).
pub const IQM_PROPORTION: f64 = 0.25;

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// Why a statistic could not be computed.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum StatsError {
    /// The scores are empty: no runs, or runs with no tasks.
    Empty,
    /// Row `run` of the score matrix has `found` tasks where row 0 has `expected`.
    Ragged {
        /// The index of the offending row (run).
        run: usize,
        /// The number of tasks in row 0.
        expected: usize,
        /// The number of tasks in row `run`.
        found: usize,
    },
    /// The score of `run` on `task` is NaN or infinite (`task` is 0 for a single task's sample).
    NonFinite {
        /// The run (row, seed) index.
        run: usize,
        /// The task (column) index.
        task: usize,
    },
    /// Zero bootstrap repetitions were asked for.
    ZeroReps,
    /// The bootstrap repetitions' results could not be allocated.
    TooManyReps(usize),
    /// The interval coverage is not strictly between 0 and 1.
    InvalidConfidence(f64),
    /// The two algorithms compared by [`probability_of_improvement`] have different task counts.
    TaskCountMismatch {
        /// The number of tasks of X.
        x: usize,
        /// The number of tasks of Y.
        y: usize,
    },
}

impl fmt::Display for StatsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Empty => write!(f, "no scores: the score matrix needs at least one run and one task"),
            Self::Ragged { run, expected, found } => {
                write!(
                    f,
                    "ragged score matrix: run {run} has {found} tasks, run 0 has {expected}"
                )
            }
            Self::NonFinite { run, task } => write!(f, "the score of run {run} on task {task} is not finite"),
            Self::ZeroReps => write!(f, "the bootstrap needs at least one repetition"),
            Self::TooManyReps(reps) => write!(f, "cannot allocate the results of {reps} bootstrap repetitions"),
            Self::InvalidConfidence(c) => write!(f, "confidence {c} is not strictly between 0 and 1"),
            Self::TaskCountMismatch { x, y } => {
                write!(f, "X has {x} tasks and Y has {y}: compare algorithms on the same tasks")
            }
        }
    }
}

impl std::error::Error for StatsError {}

// ---------------------------------------------------------------------------------------------
// The pinned random number generator
// ---------------------------------------------------------------------------------------------

/// SplitMix64 (Steele, Lea & Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014),
/// the generator behind every bootstrap here.
///
/// State `s` advances by `0x9E3779B97F4A7C15` per draw and the output is `s` mixed by
/// `z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9; z = (z ^ (z >> 27)) * 0x94D049BB133111EB; z ^ (z >> 31)`
/// (all wrapping). The stream for a seed is fixed by this definition: it will not change between
/// versions of this module, so reported intervals stay reproducible.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator whose first output is the mix of `seed + 0x9E3779B97F4A7C15`.
    #[must_use]
    pub const fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next 64 uniformly distributed bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform integer in `0..n`, without modulo bias (Lemire's multiply-and-reject method);
    /// 0 when `n` is 0.
    pub fn below(&mut self, n: u64) -> u64 {
        if n == 0 {
            return 0;
        }
        let mut m = u128::from(self.next_u64()) * u128::from(n);
        if (m as u64) < n {
            let threshold = n.wrapping_neg() % n;
            while (m as u64) < threshold {
                m = u128::from(self.next_u64()) * u128::from(n);
            }
        }
        (m >> 64) as u64
    }

    /// A uniform index into a slice of length `len` (0 when `len` is 0).
    fn index(&mut self, len: usize) -> usize {
        // usize is at most 64 bits on every supported target, so both casts are lossless.
        self.below(len as u64) as usize
    }
}

// ---------------------------------------------------------------------------------------------
// Statistics of one sample
// ---------------------------------------------------------------------------------------------

/// Compensated (Neumaier) sum: exact to within an ulp or two of the true sum for the sample sizes
/// of RL reports, whatever the order of the terms. An overflowing sum returns ±∞.
fn sum(values: impl IntoIterator<Item = f64>) -> f64 {
    let mut s = 0.0_f64;
    let mut c = 0.0_f64;
    for x in values {
        let t = s + x;
        if s.abs() >= x.abs() {
            c += (s - t) + x;
        } else {
            c += (x - t) + s;
        }
        s = t;
    }
    if s.is_finite() {
        s + c
    } else {
        s
    }
}

/// The mean of a non-empty sample (callers check emptiness).
fn mean_of(values: &[f64]) -> f64 {
    sum(values.iter().copied()) / values.len() as f64
}

/// `(a + b) / 2` as numpy's median computes it, without overflowing for huge finite values.
fn midpoint(a: f64, b: f64) -> f64 {
    let s = a + b;
    if s.is_finite() {
        s / 2.0
    } else {
        a / 2.0 + b / 2.0
    }
}

/// The median of a non-empty sample, reordering it.
fn median_in_place(values: &mut [f64]) -> f64 {
    let n = values.len();
    let (_, &mut upper, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        return upper;
    }
    // After the selection everything left of n / 2 is <= `upper`; the lower middle is their max.
    let lower = values[..n / 2].iter().copied().fold(f64::NEG_INFINITY, f64::max);
    midpoint(lower, upper)
}

/// scipy's `trim_mean` of a non-empty sample with `0 <= proportion < 0.5`, reordering it.
fn trim_mean_in_place(values: &mut [f64], proportion: f64) -> f64 {
    let n = values.len();
    // Python's int() truncates towards zero; the product is non-negative, so floor is the same.
    let cut = (proportion * n as f64).floor() as usize;
    let kept = n - 2 * cut; // >= 1, because cut < n / 2
    if cut == 0 {
        return mean_of(values);
    }
    values.select_nth_unstable_by(cut, f64::total_cmp);
    let rest = &mut values[cut..];
    if kept < rest.len() {
        rest.select_nth_unstable_by(kept - 1, f64::total_cmp);
    }
    mean_of(&rest[..kept])
}

/// numpy's `linear` quantile (`p` in [0, 1]) of a sorted, non-empty sample.
fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    let virtual_index = (n - 1) as f64 * p;
    if virtual_index >= (n - 1) as f64 {
        return sorted[n - 1];
    }
    if virtual_index <= 0.0 {
        return sorted[0];
    }
    let below = virtual_index.floor();
    let i = below as usize; // 0 <= i < n - 1
    let gamma = virtual_index - below;
    let (a, b) = (sorted[i], sorted[i + 1]);
    // numpy's `_lerp`: interpolate from the nearer end so that gamma = 1 gives b exactly.
    let diff = b - a;
    if gamma >= 0.5 {
        b - diff * (1.0 - gamma)
    } else {
        a + diff * gamma
    }
}

/// A finite, non-empty copy of `values`, or `None`.
fn finite_copy(values: &[f64]) -> Option<Vec<f64>> {
    (!values.is_empty() && values.iter().all(|x| x.is_finite())).then(|| values.to_vec())
}

/// The arithmetic mean (`numpy.mean`); `None` if `values` is empty or holds a NaN or infinity.
#[must_use]
pub fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty() && values.iter().all(|x| x.is_finite())).then(|| mean_of(values))
}

/// The median (`numpy.median`: the mean of the two middle values for an even length); `None` if
/// `values` is empty or holds a NaN or infinity.
#[must_use]
pub fn median(values: &[f64]) -> Option<f64> {
    finite_copy(values).map(|mut v| median_in_place(&mut v))
}

/// The `q`-th percentile, `q` in [0, 100] (`numpy.percentile`, default `linear` method); `None`
/// if `values` is empty, holds a NaN or infinity, or `q` is outside [0, 100].
#[must_use]
pub fn percentile(values: &[f64], q: f64) -> Option<f64> {
    if !(0.0..=100.0).contains(&q) {
        return None;
    }
    let mut v = finite_copy(values)?;
    v.sort_unstable_by(f64::total_cmp);
    Some(quantile_sorted(&v, q / 100.0))
}

/// The sample standard deviation with Bessel's correction (`numpy.std(x, ddof=1)`); `None` for
/// fewer than two values or a NaN or infinity.
#[must_use]
pub fn std_dev(values: &[f64]) -> Option<f64> {
    if values.len() < 2 {
        return None;
    }
    let m = mean(values)?;
    let ss = sum(values.iter().map(|x| (x - m) * (x - m)));
    Some((ss / (values.len() - 1) as f64).sqrt())
}

/// The trimmed mean `scipy.stats.trim_mean(values, proportion)`: sort, drop
/// `floor(proportion · n)` values from each end, average the rest. `None` if `values` is empty,
/// holds a NaN or infinity, or `proportion` is outside [0, 0.5).
#[must_use]
pub fn trim_mean(values: &[f64], proportion: f64) -> Option<f64> {
    if !(0.0..0.5).contains(&proportion) {
        return None;
    }
    finite_copy(values).map(|mut v| trim_mean_in_place(&mut v, proportion))
}

/// The interquartile mean, `scipy.stats.trim_mean(values, 0.25)` as rliable computes it: the mean
/// of the values left after dropping `floor(n / 4)` from each end of the sorted sample. `None` if
/// `values` is empty or holds a NaN or infinity.
#[must_use]
pub fn iqm(values: &[f64]) -> Option<f64> {
    trim_mean(values, IQM_PROPORTION)
}

// ---------------------------------------------------------------------------------------------
// Score matrices
// ---------------------------------------------------------------------------------------------

/// A validated score matrix stored task by task: `tasks[task][run]`.
struct Columns {
    tasks: Vec<Vec<f64>>,
}

impl Columns {
    /// Validates `scores[run][task]` (non-empty, rectangular, finite) and transposes it.
    fn new<R: AsRef<[f64]>>(scores: &[R]) -> Result<Self, StatsError> {
        let first = scores.first().ok_or(StatsError::Empty)?.as_ref();
        let num_tasks = first.len();
        if num_tasks == 0 {
            return Err(StatsError::Empty);
        }
        let mut tasks = vec![Vec::with_capacity(scores.len()); num_tasks];
        for (run, row) in scores.iter().enumerate() {
            let row = row.as_ref();
            if row.len() != num_tasks {
                return Err(StatsError::Ragged {
                    run,
                    expected: num_tasks,
                    found: row.len(),
                });
            }
            for (task, (&x, column)) in row.iter().zip(&mut tasks).enumerate() {
                if !x.is_finite() {
                    return Err(StatsError::NonFinite { run, task });
                }
                column.push(x);
            }
        }
        Ok(Self { tasks })
    }

    /// One task's sample as a one-column matrix.
    fn single(values: &[f64]) -> Result<Self, StatsError> {
        if values.is_empty() {
            return Err(StatsError::Empty);
        }
        if let Some(run) = values.iter().position(|x| !x.is_finite()) {
            return Err(StatsError::NonFinite { run, task: 0 });
        }
        Ok(Self {
            tasks: vec![values.to_vec()],
        })
    }

    /// Fills `into` (same shape) with a stratified resample: for each task, as many runs as it
    /// has, drawn with replacement from that task's runs. Draw order: task 0's slots, task 1's, ….
    fn resample_into(&self, into: &mut Self, rng: &mut SplitMix64) {
        for (source, target) in self.tasks.iter().zip(&mut into.tasks) {
            for slot in target.iter_mut() {
                *slot = source[rng.index(source.len())];
            }
        }
    }
}

/// How the run × task scores are summarised into one number (rliable's `aggregate_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Aggregate {
    /// The mean over tasks of the per-task mean over runs (`metrics.aggregate_mean`); equal to the
    /// mean of all scores for a rectangular matrix.
    Mean,
    /// The median over tasks of the per-task mean over runs (`metrics.aggregate_median`).
    Median,
    /// The interquartile mean of all run × task scores together (`metrics.aggregate_iqm`).
    Iqm,
}

impl Aggregate {
    /// Every aggregate, in report order.
    pub const ALL: [Self; 3] = [Self::Mean, Self::Median, Self::Iqm];

    /// A short label for tables: `"mean"`, `"median"` or `"IQM"`.
    #[must_use]
    pub const fn label(self) -> &'static str {
        match self {
            Self::Mean => "mean",
            Self::Median => "median",
            Self::Iqm => "IQM",
        }
    }

    /// Applies the aggregate to validated columns, using `scratch` as working space.
    fn apply(self, columns: &Columns, scratch: &mut Vec<f64>) -> f64 {
        scratch.clear();
        match self {
            Self::Mean | Self::Median => {
                scratch.extend(columns.tasks.iter().map(|runs| mean_of(runs)));
                if self == Self::Mean {
                    mean_of(scratch)
                } else {
                    median_in_place(scratch)
                }
            }
            Self::Iqm => {
                scratch.extend(columns.tasks.iter().flatten().copied());
                trim_mean_in_place(scratch, IQM_PROPORTION)
            }
        }
    }
}

impl fmt::Display for Aggregate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.label())
    }
}

/// The aggregate of a score matrix `scores[run][task]` (the point estimate, no interval).
///
/// # Errors
/// [`StatsError::Empty`], [`StatsError::Ragged`] or [`StatsError::NonFinite`] for an invalid
/// matrix.
pub fn aggregate<R: AsRef<[f64]>>(scores: &[R], aggregate: Aggregate) -> Result<f64, StatsError> {
    Ok(aggregate.apply(&Columns::new(scores)?, &mut Vec::new()))
}

// ---------------------------------------------------------------------------------------------
// Intervals and the bootstrap
// ---------------------------------------------------------------------------------------------

/// A point estimate with its bootstrap confidence interval `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    /// The statistic on the observed scores.
    pub point: f64,
    /// The lower percentile of the bootstrap distribution (2.5 % for a 95 % interval).
    pub lo: f64,
    /// The upper percentile of the bootstrap distribution (97.5 % for a 95 % interval).
    pub hi: f64,
}

impl Interval {
    /// `hi − lo`.
    #[must_use]
    pub fn width(&self) -> f64 {
        self.hi - self.lo
    }

    /// Whether `value` lies in `[lo, hi]`.
    #[must_use]
    pub fn contains(&self, value: f64) -> bool {
        self.lo <= value && value <= self.hi
    }

    /// Whether the two intervals share a point: overlapping intervals are "not distinguishable".
    #[must_use]
    pub fn overlaps(&self, other: &Self) -> bool {
        self.lo <= other.hi && other.lo <= self.hi
    }
}

impl fmt::Display for Interval {
    /// `point [lo, hi]`, each number formatted with the formatter's precision when one is given
    /// (`format!("{iv:.3}")` gives `0.378 [0.267, 0.528]`).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match f.precision() {
            Some(p) => write!(f, "{:.p$} [{:.p$}, {:.p$}]", self.point, self.lo, self.hi),
            None => write!(f, "{} [{}, {}]", self.point, self.lo, self.hi),
        }
    }
}

/// Bootstrap settings: repetitions, seed and coverage.
///
/// The free functions ([`interval_estimate`], …) are this with [`DEFAULT_CONFIDENCE`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bootstrap {
    /// The number of resamples (rliable defaults to 50 000; use at least 2 000).
    pub reps: usize,
    /// The seed of the [`SplitMix64`] stream the resamples are drawn from.
    pub seed: u64,
    /// The interval coverage, strictly between 0 and 1 (0.95 gives the 2.5 % and 97.5 %
    /// percentiles).
    pub confidence: f64,
}

impl Bootstrap {
    /// `reps` resamples from `seed`, at 95 % coverage.
    #[must_use]
    pub const fn new(reps: usize, seed: u64) -> Self {
        Self {
            reps,
            seed,
            confidence: DEFAULT_CONFIDENCE,
        }
    }

    /// The same settings with another coverage.
    #[must_use]
    pub const fn with_confidence(self, confidence: f64) -> Self {
        Self { confidence, ..self }
    }

    /// Checks the settings and allocates room for the results.
    fn results(&self) -> Result<Vec<f64>, StatsError> {
        if self.reps == 0 {
            return Err(StatsError::ZeroReps);
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(StatsError::InvalidConfidence(self.confidence));
        }
        let mut results = Vec::new();
        results
            .try_reserve_exact(self.reps)
            .map_err(|_| StatsError::TooManyReps(self.reps))?;
        Ok(results)
    }

    /// The percentile interval of the bootstrap `results` around `point`.
    fn interval(&self, point: f64, mut results: Vec<f64>) -> Interval {
        results.sort_unstable_by(f64::total_cmp);
        let alpha = (1.0 - self.confidence) / 2.0;
        Interval {
            point,
            lo: quantile_sorted(&results, alpha),
            hi: quantile_sorted(&results, 1.0 - alpha),
        }
    }

    /// [`interval_estimate`] at this coverage.
    ///
    /// # Errors
    /// As [`interval_estimate`], plus [`StatsError::InvalidConfidence`].
    pub fn interval_estimate<R: AsRef<[f64]>>(
        &self,
        scores: &[R],
        aggregate: Aggregate,
    ) -> Result<Interval, StatsError> {
        let mut results = self.results()?;
        let columns = Columns::new(scores)?;
        let mut scratch = Vec::new();
        let point = aggregate.apply(&columns, &mut scratch);
        let mut resample = Columns {
            tasks: columns.tasks.clone(),
        };
        let mut rng = SplitMix64::new(self.seed);
        for _ in 0..self.reps {
            columns.resample_into(&mut resample, &mut rng);
            results.push(aggregate.apply(&resample, &mut scratch));
        }
        Ok(self.interval(point, results))
    }

    /// [`probability_of_improvement_interval`] at this coverage.
    ///
    /// # Errors
    /// As [`probability_of_improvement_interval`], plus [`StatsError::InvalidConfidence`].
    pub fn probability_of_improvement<X: AsRef<[f64]>, Y: AsRef<[f64]>>(
        &self,
        x: &[X],
        y: &[Y],
    ) -> Result<Interval, StatsError> {
        let mut results = self.results()?;
        let (x, y) = poi_columns(x, y)?;
        let point = poi_of(&x, &y);
        let mut x_resample = Columns { tasks: x.tasks.clone() };
        let mut y_resample = Columns { tasks: y.tasks.clone() };
        let mut rng = SplitMix64::new(self.seed);
        for _ in 0..self.reps {
            x.resample_into(&mut x_resample, &mut rng);
            y.resample_into(&mut y_resample, &mut rng);
            results.push(poi_of(&x_resample, &y_resample));
        }
        Ok(self.interval(point, results))
    }

    /// [`task_summary`] at this coverage.
    ///
    /// # Errors
    /// As [`task_summary`], plus [`StatsError::InvalidConfidence`].
    pub fn task_summary(&self, scores: &[f64]) -> Result<TaskSummary, StatsError> {
        let mut results = [self.results()?, self.results()?, self.results()?];
        let sample = Columns::single(scores)?;
        let observed = &sample.tasks[0];
        let mut scratch = observed.clone();
        let points = summary_stats(observed, &mut scratch);
        let mut resample = Columns {
            tasks: sample.tasks.clone(),
        };
        let mut rng = SplitMix64::new(self.seed);
        for _ in 0..self.reps {
            sample.resample_into(&mut resample, &mut rng);
            let stats = summary_stats(&resample.tasks[0], &mut scratch);
            for (result, stat) in results.iter_mut().zip(stats) {
                result.push(stat);
            }
        }
        let [mean_results, median_results, iqm_results] = results;
        Ok(TaskSummary {
            runs: observed.len(),
            mean: self.interval(points[0], mean_results),
            median: self.interval(points[1], median_results),
            iqm: self.interval(points[2], iqm_results),
            std_dev: std_dev(observed),
        })
    }

    /// [`task_summaries`] at this coverage.
    ///
    /// # Errors
    /// As [`task_summaries`], plus [`StatsError::InvalidConfidence`].
    pub fn task_summaries<R: AsRef<[f64]>>(&self, scores: &[R]) -> Result<Vec<TaskSummary>, StatsError> {
        let columns = Columns::new(scores)?;
        let mut seeds = SplitMix64::new(self.seed);
        columns
            .tasks
            .iter()
            .map(|runs| {
                Self {
                    seed: seeds.next_u64(),
                    ..*self
                }
                .task_summary(runs)
            })
            .collect()
    }
}

/// The point estimate of `aggregate` over `scores[run][task]` with its 95 % stratified-bootstrap
/// percentile interval, as rliable's `get_interval_estimates(..., method="percentile")`.
///
/// Each of the `reps` resamples draws, for every task independently, as many runs as there are,
/// with replacement, from that task's runs (stratified over tasks), and applies `aggregate` to the
/// resampled matrix; the interval is the 2.5th and 97.5th percentiles (numpy's `linear` method) of
/// those values. Resamples come from [`SplitMix64`] seeded with `seed`, drawn repetition by
/// repetition, task by task, run slot by run slot.
///
/// # Errors
/// [`StatsError::ZeroReps`], [`StatsError::TooManyReps`], or [`StatsError::Empty`],
/// [`StatsError::Ragged`] or [`StatsError::NonFinite`] for an invalid matrix.
pub fn interval_estimate<R: AsRef<[f64]>>(
    scores: &[R],
    aggregate: Aggregate,
    reps: usize,
    seed: u64,
) -> Result<Interval, StatsError> {
    Bootstrap::new(reps, seed).interval_estimate(scores, aggregate)
}

// ---------------------------------------------------------------------------------------------
// Probability of improvement
// ---------------------------------------------------------------------------------------------

/// Validates the two matrices of a comparison.
fn poi_columns<X: AsRef<[f64]>, Y: AsRef<[f64]>>(x: &[X], y: &[Y]) -> Result<(Columns, Columns), StatsError> {
    let (x, y) = (Columns::new(x)?, Columns::new(y)?);
    if x.tasks.len() != y.tasks.len() {
        return Err(StatsError::TaskCountMismatch {
            x: x.tasks.len(),
            y: y.tasks.len(),
        });
    }
    Ok((x, y))
}

/// P(X_m > Y_m) for one task: the Mann–Whitney U of `x` against `y` over `x.len() · y.len()`.
fn task_poi(x: &[f64], y: &[f64]) -> f64 {
    // Count in half points so the sum is an exact integer; 2U / 2NM rounds exactly as U / NM.
    let mut half_points: u64 = 0;
    for a in x {
        for b in y {
            // Scores are finite here; partial_cmp (unlike total_cmp) ties -0.0 with +0.0, as
            // scipy's ranks do.
            half_points += match a.partial_cmp(b) {
                Some(Ordering::Greater) => 2,
                Some(Ordering::Equal) | None => 1,
                Some(Ordering::Less) => 0,
            };
        }
    }
    half_points as f64 / (2.0 * x.len() as f64 * y.len() as f64)
}

/// The mean over tasks of the per-task probabilities of improvement.
fn poi_of(x: &Columns, y: &Columns) -> f64 {
    sum(x.tasks.iter().zip(&y.tasks).map(|(xs, ys)| task_poi(xs, ys))) / x.tasks.len() as f64
}

/// The probability of improvement P(X > Y) of algorithm X over Y (`metrics.probability_of_improvement`).
///
/// `x[run][task]` and `y[run][task]` score the two algorithms on the same tasks, possibly with
/// different numbers of runs N and M. For each task m, `P(X_m > Y_m) = (1 / NM) Σ_i Σ_j S(x_im, y_jm)`
/// with S = 1 if x > y, ½ if equal, 0 otherwise (the Mann–Whitney U statistic over NM); the result
/// is the mean over tasks. 0.5 means no difference; P(X > Y) + P(Y > X) = 1.
///
/// # Errors
/// [`StatsError::TaskCountMismatch`], or [`StatsError::Empty`], [`StatsError::Ragged`] or
/// [`StatsError::NonFinite`] for an invalid matrix.
pub fn probability_of_improvement<X: AsRef<[f64]>, Y: AsRef<[f64]>>(x: &[X], y: &[Y]) -> Result<f64, StatsError> {
    let (x, y) = poi_columns(x, y)?;
    Ok(poi_of(&x, &y))
}

/// [`probability_of_improvement`] with its 95 % stratified-bootstrap percentile interval
/// (rliable's `StratifiedIndependentBootstrap`): each resample redraws, within every task, X's
/// runs and Y's runs independently with replacement. Draw order per repetition: all of X's slots
/// task by task, then all of Y's.
///
/// # Errors
/// As [`probability_of_improvement`], plus [`StatsError::ZeroReps`] and [`StatsError::TooManyReps`].
pub fn probability_of_improvement_interval<X: AsRef<[f64]>, Y: AsRef<[f64]>>(
    x: &[X],
    y: &[Y],
    reps: usize,
    seed: u64,
) -> Result<Interval, StatsError> {
    Bootstrap::new(reps, seed).probability_of_improvement(x, y)
}

// ---------------------------------------------------------------------------------------------
// Per-task summaries
// ---------------------------------------------------------------------------------------------

/// One task's scores over seeds, summarised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskSummary {
    /// The number of runs (seeds).
    pub runs: usize,
    /// The mean over runs, with its bootstrap interval.
    pub mean: Interval,
    /// The median over runs, with its bootstrap interval.
    pub median: Interval,
    /// The interquartile mean over runs, with its bootstrap interval.
    pub iqm: Interval,
    /// The sample standard deviation over runs (`ddof = 1`); `None` for a single run.
    pub std_dev: Option<f64>,
}

/// Mean, median and IQM of a finite, non-empty sample, using `scratch` as working space.
fn summary_stats(values: &[f64], scratch: &mut Vec<f64>) -> [f64; 3] {
    let mean = mean_of(values);
    scratch.clear();
    scratch.extend_from_slice(values);
    let median = median_in_place(scratch);
    let iqm = trim_mean_in_place(scratch, IQM_PROPORTION);
    [mean, median, iqm]
}

/// The mean, median and IQM of one task's scores over seeds, each with a 95 % plain percentile
/// bootstrap interval over seeds, and the standard deviation.
///
/// Each of the `reps` resamples draws `scores.len()` seeds with replacement (from
/// [`SplitMix64`] seeded with `seed`); the three statistics share the resamples.
///
/// # Errors
/// [`StatsError::ZeroReps`], [`StatsError::TooManyReps`], [`StatsError::Empty`] for no scores,
/// [`StatsError::NonFinite`] (with `task` 0) for a NaN or infinite score.
pub fn task_summary(scores: &[f64], reps: usize, seed: u64) -> Result<TaskSummary, StatsError> {
    Bootstrap::new(reps, seed).task_summary(scores)
}

/// [`task_summary`] for every task (column) of `scores[run][task]`.
///
/// Task t is bootstrapped with its own seed, the t-th output (0-based) of `SplitMix64::new(seed)`,
/// so each task's summary equals `task_summary(column_t, reps, that_seed)`.
///
/// # Errors
/// As [`task_summary`], plus [`StatsError::Ragged`] for a ragged matrix.
pub fn task_summaries<R: AsRef<[f64]>>(scores: &[R], reps: usize, seed: u64) -> Result<Vec<TaskSummary>, StatsError> {
    Bootstrap::new(reps, seed).task_summaries(scores)
}

// ---------------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;

    // Expected values: `campaign/tests/reference_stats.py` (numpy 2.4.6, scipy 1.17.1, and rliable
    // 1.2.0 for the cross-checks), printed with repr() so the literals are the same f64s.

    /// Table A of reference_stats.py: 5 runs x 3 tasks, ties, an outlier run (3.0 on task 1).
    const A: [[f64; 3]; 5] = [
        [0.10, 0.50, 0.30],
        [0.20, 0.50, 0.90],
        [0.20, 0.40, 0.35],
        [0.40, 3.00, 0.30],
        [0.15, 0.45, 0.60],
    ];
    /// Table B of reference_stats.py: 4 runs x 3 tasks, with values tied to A's.
    const B: [[f64; 3]; 4] = [
        [0.10, 0.45, 0.30],
        [0.25, 0.50, 0.20],
        [0.05, 0.40, 0.35],
        [0.20, 0.60, 0.30],
    ];
    /// Sample V of reference_stats.py; its prefixes of length 1..=10 are checked.
    const V: [f64; 10] = [0.7, -0.2, 1.9, 0.7, 5.5, 0.3, 0.3, 2.2, -4.0, 1.1];

    const TOL: f64 = 1e-12;

    fn close(actual: f64, expected: f64) -> bool {
        (actual - expected).abs() <= TOL
    }

    #[track_caller]
    fn assert_close(actual: Option<f64>, expected: f64) {
        let actual = actual.expect("a value");
        assert!(close(actual, expected), "{actual} != {expected}");
    }

    fn column(m: &[[f64; 3]], task: usize) -> Vec<f64> {
        m.iter().map(|row| row[task]).collect()
    }

    #[test]
    fn one_sample_statistics_match_numpy_and_scipy() {
        // (n, mean, median, trim_mean(., 0.25), std(ddof=1)) for V[..n].
        let expected: [(usize, f64, f64, f64, Option<f64>); 10] = [
            (1, 0.7, 0.7, 0.7, None),
            (
                2,
                0.24999999999999997,
                0.24999999999999997,
                0.24999999999999997,
                Some(0.6363961030678927),
            ),
            (3, 0.7999999999999999, 0.7, 0.7999999999999999, Some(1.0535653752852738)),
            (4, 0.7749999999999999, 0.7, 0.7, Some(0.8616843969807043)),
            (5, 1.72, 0.7, 1.0999999999999999, Some(2.240981927637972)),
            (6, 1.4833333333333334, 0.7, 0.8999999999999999, Some(2.086544192358903)),
            (7, 1.3142857142857145, 0.7, 0.78, Some(1.9565518746241402)),
            (8, 1.425, 0.7, 0.8999999999999999, Some(1.8382833607161095)),
            (9, 0.8222222222222223, 0.7, 0.7799999999999999, Some(2.4953846285581798)),
            (10, 0.85, 0.7, 0.8333333333333334, Some(2.354310467584464)),
        ];
        for (n, m, med, trimmed, sd) in expected {
            let v = &V[..n];
            assert_close(mean(v), m);
            assert_close(median(v), med);
            assert_close(iqm(v), trimmed);
            assert_close(trim_mean(v, 0.25), trimmed);
            match sd {
                Some(sd) => assert_close(std_dev(v), sd),
                None => assert_eq!(std_dev(v), None),
            }
        }
        assert_close(trim_mean(&V, 0.1), 0.875);
        assert_close(trim_mean(&V, 0.4), 0.7);
        assert_close(trim_mean(&V, 0.0), 0.85);
        for (q, p) in [
            (0.0, -4.0),
            (2.5, -3.145),
            (25.0, 0.3),
            (50.0, 0.7),
            (97.5, 4.757500000000001),
            (100.0, 5.5),
        ] {
            assert_close(percentile(&V, q), p);
        }
        // A task column with an even length and an odd one.
        assert_close(median(&column(&B, 0)), 0.15000000000000002);
        assert_close(iqm(&column(&A, 1)), 0.48333333333333334);
    }

    #[test]
    fn aggregates_match_rliable() {
        // reference_stats.py: the scipy/numpy values, asserted equal to rliable's aggregate_*.
        for (scores, iqm_, mean_, median_) in [
            (&A[..], 0.37777777777777777, 0.5566666666666668, 0.48999999999999994),
            (&B[..], 0.30000000000000004, 0.30833333333333335, 0.2875),
        ] {
            assert_close(aggregate(scores, Aggregate::Iqm).ok(), iqm_);
            assert_close(aggregate(scores, Aggregate::Mean).ok(), mean_);
            assert_close(aggregate(scores, Aggregate::Median).ok(), median_);
        }
        // The flattened IQM is the plain IQM of all 15 scores (3 cut from each end).
        let flat: Vec<f64> = A.iter().flatten().copied().collect();
        assert_close(iqm(&flat), 0.37777777777777777);
        assert_close(median(&flat), 0.4);
    }

    #[test]
    fn probability_of_improvement_matches_rliable() {
        assert_close(probability_of_improvement(&A, &B).ok(), 0.65);
        assert_close(probability_of_improvement(&B, &A).ok(), 0.35000000000000003);
        assert_close(probability_of_improvement(&A, &A).ok(), 0.5);
        // Per task (reference_stats.py's per-task list).
        for (task, p) in [0.625, 0.55, 0.775].into_iter().enumerate() {
            assert!(close(task_poi(&column(&A, task), &column(&B, task)), p));
        }
        // -0.0 and +0.0 tie (scipy ranks them equal).
        assert_eq!(probability_of_improvement(&[[0.0]], &[[-0.0]]), Ok(0.5));
        assert_eq!(
            probability_of_improvement(&[[1.0, 2.0]], &[[1.0]]),
            Err(StatsError::TaskCountMismatch { x: 2, y: 1 })
        );
    }

    #[test]
    fn splitmix64_matches_the_reference_stream() {
        let mut rng = SplitMix64::new(1_234_567);
        let expected = [
            6457827717110365317,
            3203168211198807973,
            9817491932198370423,
            4593380528125082431,
            16408922859458223821,
        ];
        assert_eq!(expected.map(|_| rng.next_u64()), expected);
        let mut rng = SplitMix64::new(0);
        assert_eq!(
            [0; 3].map(|_| rng.next_u64()),
            [16294208416658607535, 7960286522194355700, 487617019471545679]
        );
        // below() stays in range and reaches every value.
        let mut seen = [0_u32; 7];
        for _ in 0..7000 {
            seen[rng.below(7) as usize] += 1;
        }
        assert!(seen.iter().all(|&c| (800..1200).contains(&c)), "{seen:?}");
        assert_eq!(rng.below(0), 0);
        assert_eq!(rng.below(1), 0);
    }

    /// A 10-run x 4-task table of uniform [0, 1) scores: bootstrap distributions with many atoms.
    fn uniform_table() -> Vec<Vec<f64>> {
        let mut rng = SplitMix64::new(2021);
        (0..10)
            .map(|_| {
                (0..4)
                    .map(|_| (rng.next_u64() >> 11) as f64 / (1_u64 << 53) as f64)
                    .collect()
            })
            .collect()
    }

    #[test]
    fn intervals_contain_the_point_and_are_reproducible() {
        let uniform = uniform_table();
        for agg in Aggregate::ALL {
            for table in [&A.map(Vec::from)[..], &uniform[..]] {
                let iv = interval_estimate(table, agg, 2000, 7).unwrap();
                assert!(iv.lo < iv.hi, "{agg}: {iv}");
                assert!(iv.contains(iv.point), "{agg}: {iv}");
                assert_eq!(iv.point, aggregate(table, agg).unwrap());
                assert_eq!(
                    interval_estimate(table, agg, 2000, 7).unwrap(),
                    iv,
                    "{agg}: same seed, same interval"
                );
            }
            // Another seed: another interval, of about the same width. (On the tiny table A the
            // bootstrap distribution has few atoms, so an endpoint there can repeat exactly.)
            let iv = interval_estimate(&uniform, agg, 2000, 7).unwrap();
            let other = interval_estimate(&uniform, agg, 2000, 8).unwrap();
            assert_eq!(other.point, iv.point);
            assert!(other.lo != iv.lo && other.hi != iv.hi, "{agg}: {other} vs {iv}");
            assert!(
                (other.width() - iv.width()).abs() < 0.1 * iv.width(),
                "{agg}: {other} vs {iv}"
            );
        }
        let poi = probability_of_improvement_interval(&A, &B, 2000, 7).unwrap();
        assert!(poi.contains(poi.point) && poi.point == 0.65, "{poi}");
        assert_eq!(probability_of_improvement_interval(&A, &B, 2000, 7).unwrap(), poi);
        assert!(0.0 <= poi.lo && poi.lo < poi.hi && poi.hi <= 1.0, "{poi}");
        let other = probability_of_improvement_interval(&uniform, &uniform[..6], 2000, 8).unwrap();
        let again = probability_of_improvement_interval(&uniform, &uniform[..6], 2000, 9).unwrap();
        assert!(
            other.contains(other.point) && (other.lo, other.hi) != (again.lo, again.hi),
            "{other} vs {again}"
        );
    }

    #[test]
    fn equal_scores_collapse_the_interval() {
        let same = vec![vec![0.25; 4]; 6];
        for agg in Aggregate::ALL {
            let iv = interval_estimate(&same, agg, 500, 1).unwrap();
            assert_eq!(
                iv,
                Interval {
                    point: 0.25,
                    lo: 0.25,
                    hi: 0.25
                },
                "{agg}"
            );
        }
        let poi = probability_of_improvement_interval(&same, &same, 500, 1).unwrap();
        assert_eq!(
            poi,
            Interval {
                point: 0.5,
                lo: 0.5,
                hi: 0.5
            }
        );
        let summary = task_summary(&[3.0; 5], 500, 1).unwrap();
        for iv in [summary.mean, summary.median, summary.iqm] {
            assert_eq!(
                iv,
                Interval {
                    point: 3.0,
                    lo: 3.0,
                    hi: 3.0
                }
            );
        }
        assert_eq!(summary.std_dev, Some(0.0));
    }

    #[test]
    fn a_larger_spread_gives_a_wider_interval() {
        let spread = |k: f64| A.iter().map(|row| row.map(|x| 0.5 + k * (x - 0.5))).collect::<Vec<_>>();
        for agg in Aggregate::ALL {
            let narrow = interval_estimate(&spread(1.0), agg, 2000, 3).unwrap();
            let wide = interval_estimate(&spread(3.0), agg, 2000, 3).unwrap();
            // Same seed, same resampled indices: the affine map scales the interval exactly by 3.
            assert!(close(wide.width(), 3.0 * narrow.width()), "{agg}: {wide} vs {narrow}");
            assert!(wide.width() > narrow.width());
        }
        let narrow = task_summary(&[1.0, 1.1, 0.9, 1.05, 0.95], 2000, 3).unwrap();
        let wide = task_summary(&[1.0, 2.0, 0.0, 1.5, 0.5], 2000, 3).unwrap();
        assert!(wide.mean.width() > narrow.mean.width() && wide.iqm.width() > narrow.iqm.width());
    }

    #[test]
    fn invalid_inputs_give_typed_errors() {
        let empty: [Vec<f64>; 0] = [];
        assert_eq!(interval_estimate(&A, Aggregate::Iqm, 0, 1), Err(StatsError::ZeroReps));
        assert_eq!(interval_estimate(&empty, Aggregate::Iqm, 10, 1), Err(StatsError::Empty));
        assert_eq!(
            interval_estimate(&[Vec::<f64>::new()], Aggregate::Mean, 10, 1),
            Err(StatsError::Empty)
        );
        let ragged = vec![vec![1.0, 2.0], vec![3.0]];
        assert_eq!(
            interval_estimate(&ragged, Aggregate::Mean, 10, 1),
            Err(StatsError::Ragged {
                run: 1,
                expected: 2,
                found: 1
            })
        );
        let nan = vec![vec![1.0, 2.0], vec![3.0, f64::NAN]];
        assert_eq!(
            aggregate(&nan, Aggregate::Median),
            Err(StatsError::NonFinite { run: 1, task: 1 })
        );
        assert_eq!(
            Bootstrap::new(10, 1)
                .with_confidence(1.0)
                .interval_estimate(&A, Aggregate::Mean),
            Err(StatsError::InvalidConfidence(1.0))
        );
        assert!(matches!(
            Bootstrap::new(10, 1).with_confidence(f64::NAN).interval_estimate(&A, Aggregate::Mean),
            Err(StatsError::InvalidConfidence(c)) if c.is_nan()
        ));
        assert_eq!(
            probability_of_improvement_interval(&A, &B, 0, 1),
            Err(StatsError::ZeroReps)
        );
        assert_eq!(probability_of_improvement(&empty, &B), Err(StatsError::Empty));
        assert_eq!(task_summary(&[], 10, 1), Err(StatsError::Empty));
        assert_eq!(
            task_summary(&[1.0, f64::INFINITY], 10, 1),
            Err(StatsError::NonFinite { run: 1, task: 0 })
        );
        assert_eq!(task_summary(&[1.0], 0, 1), Err(StatsError::ZeroReps));
        assert_eq!(
            task_summaries(&ragged, 10, 1),
            Err(StatsError::Ragged {
                run: 1,
                expected: 2,
                found: 1
            })
        );
        // The Option functions.
        for f in [mean, median, iqm] {
            assert_eq!(f(&[]), None);
            assert_eq!(f(&[1.0, f64::NAN]), None);
        }
        assert_eq!(percentile(&V, 100.5), None);
        assert_eq!(percentile(&V, f64::NAN), None);
        assert_eq!(trim_mean(&V, 0.5), None);
        assert_eq!(trim_mean(&V, -0.1), None);
        assert_eq!(std_dev(&[1.0]), None);
        // Huge finite values overflow to infinity rather than panicking.
        assert_eq!(mean(&[f64::MAX, f64::MAX]), Some(f64::INFINITY));
        assert_eq!(median(&[f64::MAX, f64::MAX]), Some(f64::MAX));
        assert!(!StatsError::Ragged {
            run: 1,
            expected: 2,
            found: 1
        }
        .to_string()
        .is_empty());
    }

    #[test]
    fn task_summaries_match_numpy_and_use_derived_seeds() {
        // reference_stats.py, "task t:" lines of table A.
        let expected = [
            (0.21000000000000002, 0.2, 0.18333333333333335, 0.1140175425099138),
            (0.9700000000000001, 0.5, 0.48333333333333334, 1.135561535100586),
            (0.48999999999999994, 0.35, 0.4166666666666667, 0.260768096208106),
        ];
        let summaries = task_summaries(&A, 1000, 11).unwrap();
        let mut seeds = SplitMix64::new(11);
        for (task, (summary, (m, med, q, sd))) in summaries.iter().zip(expected).enumerate() {
            assert_eq!(summary.runs, 5);
            assert!(close(summary.mean.point, m) && close(summary.median.point, med) && close(summary.iqm.point, q));
            assert_close(summary.std_dev, sd);
            for iv in [summary.mean, summary.median, summary.iqm] {
                assert!(iv.contains(iv.point), "task {task}: {iv}");
            }
            assert_eq!(
                *summary,
                task_summary(&column(&A, task), 1000, seeds.next_u64()).unwrap()
            );
        }
    }

    #[test]
    fn bootstrap_widths_agree_with_rliable() {
        // rliable 1.2.0 `get_interval_estimates(..., reps=50000)` (10000 for P(A>B)) after
        // `np.random.seed(0)`, from reference_stats.py (seeds 1 and 2 are within 1 % of these).
        // Different random streams, so the brief asks for widths within 10 %; the endpoints are
        // also checked to within 10 % of rliable's width.
        let rliable: [(&str, Interval, [f64; 2]); 4] = [
            (
                "IQM(A)",
                interval_estimate(&A, Aggregate::Iqm, 50_000, 0).unwrap(),
                [0.3222222222222222, 0.5055555555555555],
            ),
            (
                "mean(A)",
                interval_estimate(&A, Aggregate::Mean, 50_000, 0).unwrap(),
                [0.3333333333333333, 0.9066666666666666],
            ),
            (
                "median(A)",
                interval_estimate(&A, Aggregate::Median, 50_000, 0).unwrap(),
                [0.31, 0.67],
            ),
            (
                "P(A>B)",
                probability_of_improvement_interval(&A, &B, 50_000, 0).unwrap(),
                [0.43333333333333335, 0.8416666666666667],
            ),
        ];
        for (label, iv, [lo, hi]) in rliable {
            let width = hi - lo;
            let ratio = iv.width() / width;
            assert!((0.9..=1.1).contains(&ratio), "{label}: {iv} vs rliable [{lo}, {hi}]");
            assert!(
                (iv.lo - lo).abs() <= 0.1 * width && (iv.hi - hi).abs() <= 0.1 * width,
                "{label}: {iv} vs [{lo}, {hi}]"
            );
        }
    }

    #[test]
    fn display_formats() {
        let iv = Interval {
            point: 0.377_777,
            lo: 0.266_666,
            hi: 0.527_777,
        };
        assert_eq!(format!("{iv:.3}"), "0.378 [0.267, 0.528]");
        assert_eq!(Aggregate::Iqm.to_string(), "IQM");
        assert!(iv.overlaps(&Interval {
            point: 0.6,
            lo: 0.5,
            hi: 0.7
        }));
        assert!(!iv.overlaps(&Interval {
            point: 0.8,
            lo: 0.7,
            hi: 0.9
        }));
    }
}
