//! The paper's qualitative claims, checked against a campaign's records.
//!
//! A campaign file may list the claims it tests, each as relations between its cells:
//!
//! ```toml
//! [[claim]]
//! domain = "column-balls"
//! paper = "ORLA ≈ G-GAT ≫ CNN ≈ RND"       # the paper's words, quoted in the report
//! relations = [
//!     "column-balls/orla-dqn-agent-relative-auto ≈ column-balls/ggat-dqn-agent-relative",
//!     "column-balls/ggat-dqn-agent-relative > column-balls/cnn-dqn",
//! ]
//! ```
//!
//! `A > B` (also `≫`, `>>`: the records cannot tell "much better" from "better", so both are tested
//! the same way) holds when the 95% interval of the probability of improvement P(A > B) over the
//! test instances both cells share lies above 0.5, and is contradicted when it lies below;
//! `A ≈ B` (also `~`) holds when the interval contains 0.5 and is contradicted otherwise. A
//! relation with fewer than [`MIN_SEEDS`] finished seeds on either side (a bootstrap over one seed
//! gives a zero-width interval), or whose cells share no test instance, is "not measured". A claim
//! is reproduced when all its relations hold, contradicted when one is contradicted, and otherwise
//! not settled. An `A ≈ B` that holds while neither cell is better than its domain's random policy
//! (the cell `<domain>/random`) is flagged [`RelationCheck::neither_above_random`]: it holds only
//! because both fail, which the report says beside the verdict.

use std::collections::BTreeMap;
use std::fmt;

use serde::Deserialize;

use crate::results::CellResults;
use crate::stats::{self, Interval};

/// The fewest finished seeds a cell needs before a relation on it gets a verdict.
pub const MIN_SEEDS: usize = 3;

/// One claim of the paper (`[[claim]]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Claim {
    /// The domain the claim is about (for the report's grouping).
    pub domain: String,
    /// The paper's wording.
    pub paper: String,
    /// The relations that make it up, `cell OP cell` with OP one of `>`, `≫`, `>>`, `≈`, `~`.
    pub relations: Vec<String>,
}

/// How two cells are claimed to compare.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// The left cell scores higher.
    Better,
    /// The two are not distinguishable.
    Same,
}

/// A parsed relation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Relation {
    /// The left cell.
    pub left: String,
    /// The claimed order.
    pub order: Order,
    /// The right cell.
    pub right: String,
}

impl Relation {
    /// Parse `cell OP cell`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let ops: [(&str, Order); 5] = [
            ("≫", Order::Better),
            (">>", Order::Better),
            (">", Order::Better),
            ("≈", Order::Same),
            ("~", Order::Same),
        ];
        for (op, order) in ops {
            if let Some((l, r)) = text.split_once(op) {
                let (left, right) = (l.trim(), r.trim());
                if left.is_empty()
                    || right.is_empty()
                    || left.contains(char::is_whitespace)
                    || right.contains(char::is_whitespace)
                {
                    break;
                }
                return Ok(Self {
                    left: left.to_string(),
                    order,
                    right: right.to_string(),
                });
            }
        }
        Err(format!(
            "relation `{text}` is not `cell OP cell` with OP one of >, ≫, >>, ≈, ~"
        ))
    }
}

/// What the records say about a relation or a claim.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The records support it.
    Reproduced,
    /// The records show the opposite.
    Contradicted,
    /// Measured, but the interval does not settle it (a `>` whose interval contains 0.5).
    NotSettled,
    /// A cell has no finished job, or the cells share no test instance.
    NotMeasured,
}

impl fmt::Display for Verdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Verdict::Reproduced => "reproduced",
            Verdict::Contradicted => "contradicted",
            Verdict::NotSettled => "not distinguishable",
            Verdict::NotMeasured => "not measured",
        })
    }
}

/// One relation as measured.
#[derive(Debug, Clone, PartialEq)]
pub struct RelationCheck {
    /// The relation.
    pub relation: Relation,
    /// P(left > right) over the shared test instances, with its 95% interval.
    pub p: Option<Interval>,
    /// Seeds of the left and right cells.
    pub seeds: (usize, usize),
    /// The verdict.
    pub verdict: Verdict,
    /// An `≈` that holds with neither cell better than the domain's random policy (`<domain>/random`,
    /// measured with enough seeds): both fail alike.
    pub neither_above_random: bool,
}

/// Check `relation` against the cells' records.
pub fn check_relation(
    relation: &Relation,
    cells: &BTreeMap<String, CellResults>,
    reps: usize,
    seed: u64,
) -> RelationCheck {
    let not_measured = |seeds| RelationCheck {
        relation: relation.clone(),
        p: None,
        seeds,
        verdict: Verdict::NotMeasured,
        neither_above_random: false,
    };
    let (Some(l), Some(r)) = (cells.get(&relation.left), cells.get(&relation.right)) else {
        let n = |name: &str| cells.get(name).map_or(0, |c| c.jobs.len());
        return not_measured((n(&relation.left), n(&relation.right)));
    };
    let seeds = (l.jobs.len(), r.jobs.len());
    if seeds.0 < MIN_SEEDS || seeds.1 < MIN_SEEDS {
        return not_measured(seeds);
    }
    let right_instances = r.test_instances();
    let shared: Vec<String> = l
        .test_instances()
        .into_iter()
        .filter(|i| right_instances.contains(i))
        .collect();
    let (x, y) = (l.score_matrix(&shared), r.score_matrix(&shared));
    if shared.is_empty() || x.is_empty() || y.is_empty() {
        return not_measured(seeds);
    }
    let Ok(p) = stats::probability_of_improvement_interval(&x, &y, reps, seed) else {
        return not_measured(seeds);
    };
    let verdict = match relation.order {
        Order::Better if p.lo > 0.5 => Verdict::Reproduced,
        Order::Better if p.hi < 0.5 => Verdict::Contradicted,
        Order::Better => Verdict::NotSettled,
        Order::Same if p.contains(0.5) => Verdict::Reproduced,
        Order::Same => Verdict::Contradicted,
    };
    let neither_above_random = relation.order == Order::Same
        && verdict == Verdict::Reproduced
        && [&relation.left, &relation.right]
            .into_iter()
            .all(|cell| not_above_random(cell, cells, reps, seed));
    RelationCheck {
        relation: relation.clone(),
        p: Some(p),
        seeds,
        verdict,
        neither_above_random,
    }
}

/// Whether `cell` is measured not to be better than its domain's random policy: `cell > <domain>/random`
/// gets a verdict and it is not "reproduced". False when the random cell is `cell` itself or is
/// not measured.
fn not_above_random(cell: &str, cells: &BTreeMap<String, CellResults>, reps: usize, seed: u64) -> bool {
    let domain = cell.split('/').next().unwrap_or(cell);
    let random = format!("{domain}/random");
    if cell == random {
        return false;
    }
    let against = Relation {
        left: cell.to_string(),
        order: Order::Better,
        right: random,
    };
    let check = check_relation(&against, cells, reps, seed);
    !matches!(check.verdict, Verdict::Reproduced | Verdict::NotMeasured)
}

/// A claim's verdict from its relations': contradicted if one is, else not measured while one is, else
/// reproduced when all are, else not distinguishable.
pub fn claim_verdict(checks: &[RelationCheck]) -> Verdict {
    let all = |v: Verdict| checks.iter().all(|c| c.verdict == v);
    if checks.iter().any(|c| c.verdict == Verdict::Contradicted) {
        Verdict::Contradicted
    } else if !checks.is_empty() && all(Verdict::Reproduced) {
        Verdict::Reproduced
    } else if checks.iter().any(|c| c.verdict == Verdict::NotMeasured) {
        // A claim is no more measured than its least measured relation.
        Verdict::NotMeasured
    } else {
        Verdict::NotSettled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relations_parse_every_operator_and_refuse_the_rest() {
        let r = Relation::parse("d/a ≫ d/b").unwrap();
        assert_eq!(
            (r.left.as_str(), r.order, r.right.as_str()),
            ("d/a", Order::Better, "d/b")
        );
        assert_eq!(Relation::parse("d/a>>d/b").unwrap().order, Order::Better);
        assert_eq!(Relation::parse("d/a > d/b").unwrap().order, Order::Better);
        assert_eq!(Relation::parse("d/a ≈ d/b").unwrap().order, Order::Same);
        assert_eq!(Relation::parse("d/a ~ d/b").unwrap().order, Order::Same);
        for bad in ["d/a", "d/a < d/b", "> d/b", "d/a x > d/b"] {
            assert!(Relation::parse(bad).is_err(), "{bad}");
        }
    }

    fn check(verdicts: &[Verdict]) -> Verdict {
        let checks: Vec<RelationCheck> = verdicts
            .iter()
            .map(|&verdict| RelationCheck {
                relation: Relation::parse("a > b").unwrap(),
                p: None,
                seeds: (0, 0),
                verdict,
                neither_above_random: false,
            })
            .collect();
        claim_verdict(&checks)
    }

    /// A cell of four seeds, seed k scoring `score + 0.01 k` on one test instance.
    fn cell(name: &str, score: f64) -> (String, CellResults) {
        let jobs = (0..4u64)
            .map(|seed| {
                let record = orla_learner::records::EvalRecord {
                    frames: 1,
                    weights_version: 0,
                    env: "d:a=4".into(),
                    split: orla_learner::records::Split::Test,
                    episodes: 10,
                    mean: 0.0,
                    std: 0.0,
                    sem: 0.0,
                    median: 0.0,
                    normalised: Some(score + seed as f64 * 0.01),
                    oracle: 1.0,
                    random: 0.0,
                    action_counts: Vec::new(),
                };
                crate::results::JobResults {
                    job: serde_json::from_value(serde_json::json!({"cell": name, "seed": seed, "config": "c",
                        "set": [], "frames": 1, "threads": 1, "train_s": 1, "eval_s": 1, "final_episodes": 10}))
                    .unwrap(),
                    last: vec![record],
                    curve: vec![],
                    coverage: None,
                    extractor: None,
                    metrics_train_s: None,
                }
            })
            .collect();
        (
            name.to_string(),
            CellResults {
                name: name.into(),
                jobs,
            },
        )
    }

    #[test]
    fn two_cells_that_both_fail_are_alike_only_in_failing() {
        let cells: BTreeMap<String, CellResults> = [
            cell("d/random", 0.0),
            cell("d/fails", 0.0),
            cell("d/fails-too", 0.0),
            cell("d/learns", 0.8),
            cell("d/learns-too", 0.8),
        ]
        .into_iter()
        .collect();
        let check = |text: &str| check_relation(&Relation::parse(text).unwrap(), &cells, 500, 0);
        let failing = check("d/fails ≈ d/fails-too");
        assert_eq!(failing.verdict, Verdict::Reproduced);
        assert!(failing.neither_above_random);
        let learning = check("d/learns ≈ d/learns-too");
        assert_eq!(learning.verdict, Verdict::Reproduced);
        assert!(!learning.neither_above_random);
        assert!(!check("d/learns > d/fails").neither_above_random, "only `≈` is flagged");
        assert!(
            !check("d/fails ≈ d/random").neither_above_random,
            "a claim that a cell is like random is not flagged"
        );
        let mut without_random = cells.clone();
        without_random.remove("d/random");
        let unknown = check_relation(
            &Relation::parse("d/fails ≈ d/fails-too").unwrap(),
            &without_random,
            500,
            0,
        );
        assert!(!unknown.neither_above_random, "no random cell, no flag");
    }

    #[test]
    fn a_claim_needs_every_relation_and_falls_with_one() {
        use Verdict::*;
        assert_eq!(check(&[Reproduced, Reproduced]), Reproduced);
        assert_eq!(check(&[Reproduced, Contradicted, NotMeasured]), Contradicted);
        assert_eq!(check(&[Reproduced, NotMeasured]), NotMeasured);
        assert_eq!(check(&[NotSettled, NotMeasured]), NotMeasured);
        assert_eq!(check(&[NotMeasured, NotMeasured]), NotMeasured);
        assert_eq!(check(&[NotSettled, Reproduced]), NotSettled);
    }
}
