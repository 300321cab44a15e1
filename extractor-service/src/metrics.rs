//! Evaluation of detections against the environments' gold objects.
//!
//! Why this module exists: the extractor learns without labels, so the only way to know whether a
//! detector or a typing is any good is to hold it against the gold objects every `orla_envs` frame
//! lists (used here to *measure*, never to train). One [`Report`] carries the paper's extractor
//! figures: precision, recall, centre error, type accuracy and count accuracy, and recall per gold
//! type (which objects a detector misses).
//!
//! Matching, per frame: all (prediction, gold) pairs whose centres are within `tol_px` are sorted by
//! distance (ties by index) and taken greedily, each prediction and each gold object at most once.
//! Cluster ids are arbitrary, so type accuracy first maps clusters to gold types: with at most as
//! many clusters as types, the one-to-one map maximising agreement over matched pairs (all
//! injective maps are tried; there are few types); with more clusters than types, each cluster to
//! its majority type. A matched prediction without a `type_id` never agrees. That map is fit on the
//! instance itself, so it says how well the clusters separate the gold types there; a policy reads
//! the clusters through the map of its training instances, so [`TypePairs`] lets an evaluation fit
//! the map there and score every instance with it (`type_accuracy_train_map`).

use std::collections::BTreeMap;

use orla_envs::GoldObject;
use serde::{Deserialize, Serialize};

use crate::error::ExtractorError;
use crate::types::Detection;

/// Result of this module.
pub type Result<T> = std::result::Result<T, ExtractorError>;

/// Above this many gold types (or clusters), the one-to-one search gives way to majority mapping.
const MAX_EXHAUSTIVE_TYPES: usize = 8;

/// The extractor's figures over a set of frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Frames evaluated.
    pub frames: usize,
    /// Predictions in all frames.
    pub predicted: usize,
    /// Gold objects in all frames.
    pub gold: usize,
    /// Matched (prediction, gold) pairs.
    pub matched: usize,
    /// `matched / predicted` (1 when nothing was predicted).
    pub precision: f64,
    /// `matched / gold` (1 when there is no gold object).
    pub recall: f64,
    /// Mean centre distance in px over matched pairs (`None` without matches).
    pub mean_center_error_px: Option<f64>,
    /// Fraction of matched pairs whose mapped cluster equals the gold type (`None` when no matched
    /// prediction carries a type).
    pub type_accuracy: Option<f64>,
    /// The cluster → gold type map used for `type_accuracy`, sorted by cluster.
    pub type_mapping: Vec<(u8, u8)>,
    /// Type accuracy under the map fit on the evaluation's training instances instead of this
    /// instance's own: what a policy trained there reads here. `None` when the evaluation had no
    /// training instances or no matched prediction carries a type.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub type_accuracy_train_map: Option<f64>,
    /// Fraction of frames with as many predictions as gold objects.
    pub count_accuracy: f64,
    /// Recall per gold type, sorted by type: which objects a detector finds and which it misses
    /// (absent from reports written before it).
    #[serde(default)]
    pub by_type: Vec<TypeRecall>,
}

/// One gold type's objects and how many of them were matched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TypeRecall {
    /// The gold type.
    pub gold_type: u8,
    /// Its objects in all frames.
    pub gold: usize,
    /// Of them, matched.
    pub matched: usize,
}

impl TypeRecall {
    /// `matched / gold` (1 without objects).
    pub fn recall(&self) -> f64 {
        if self.gold == 0 {
            1.0
        } else {
            self.matched as f64 / self.gold as f64
        }
    }
}

impl std::fmt::Display for Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let opt = |v: Option<f64>, digits: usize| v.map_or("n/a".to_string(), |v| format!("{v:.digits$}"));
        write!(
            f,
            "frames {} | precision {:.3} recall {:.3} | centre error {} px | type accuracy {}{} | count accuracy {:.3} \
             (predicted {}, gold {}, matched {})",
            self.frames,
            self.precision,
            self.recall,
            opt(self.mean_center_error_px, 2),
            opt(self.type_accuracy, 3),
            self.type_accuracy_train_map
                .map_or(String::new(), |a| format!(" (training map {a:.3})")),
            self.count_accuracy,
            self.predicted,
            self.gold,
            self.matched
        )?;
        for (k, t) in self.by_type.iter().enumerate() {
            let sep = if k == 0 { " | recall by type" } else { "," };
            write!(f, "{sep} {} {:.3}", t.gold_type, t.recall())?;
        }
        Ok(())
    }
}

/// Greedy one-to-one matching of one frame: `(pred index, gold index, distance)` per pair.
fn match_frame(pred: &[Detection], gold: &[GoldObject], tol_px: f32) -> Vec<(usize, usize, f32)> {
    let mut pairs: Vec<(f32, usize, usize)> = Vec::new();
    for (i, p) in pred.iter().enumerate() {
        for (j, g) in gold.iter().enumerate() {
            let d = (p.center[0] - g.center[0]).hypot(p.center[1] - g.center[1]);
            if d <= tol_px {
                pairs.push((d, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut used_p, mut used_g) = (vec![false; pred.len()], vec![false; gold.len()]);
    let mut out = Vec::new();
    for (d, i, j) in pairs {
        if !used_p[i] && !used_g[j] {
            used_p[i] = true;
            used_g[j] = true;
            out.push((i, j, d));
        }
    }
    out
}

/// Depth-first search over the injective maps clusters → types; `best` keeps the first maximum.
struct Injective<'a> {
    clusters: &'a [u8],
    types: &'a [u8],
    count: &'a dyn Fn(u8, u8) -> usize,
    used: Vec<bool>,
    cur: Vec<u8>,
    best: (usize, Vec<u8>),
}

impl Injective<'_> {
    fn run(&mut self, i: usize, score: usize) {
        if i == self.clusters.len() {
            if score > self.best.0 || self.best.1.is_empty() {
                self.best = (score, self.cur.clone());
            }
            return;
        }
        for j in 0..self.types.len() {
            if !self.used[j] {
                let t = self.types[j];
                self.used[j] = true;
                self.cur.push(t);
                self.run(i + 1, score + (self.count)(self.clusters[i], t));
                self.cur.pop();
                self.used[j] = false;
            }
        }
    }
}

/// The cluster → type map maximising agreement (see the module doc) over `counts[(cluster, type)]`.
fn map_types(counts: &BTreeMap<(u8, u8), usize>) -> Vec<(u8, u8)> {
    let clusters: Vec<u8> = counts
        .keys()
        .map(|k| k.0)
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let types: Vec<u8> = counts
        .keys()
        .map(|k| k.1)
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let count = |c: u8, t: u8| counts.get(&(c, t)).copied().unwrap_or(0);
    if clusters.len() <= types.len() && types.len() <= MAX_EXHAUSTIVE_TYPES {
        let mut search = Injective {
            clusters: &clusters,
            types: &types,
            count: &count,
            used: vec![false; types.len()],
            cur: Vec::new(),
            best: (0, Vec::new()),
        };
        search.run(0, 0);
        let best = search.best;
        return clusters.into_iter().zip(best.1).collect();
    }
    clusters
        .into_iter()
        .map(|c| {
            let t = types
                .iter()
                .copied()
                .max_by_key(|&t| (count(c, t), std::cmp::Reverse(t)))
                .unwrap_or(0);
            (c, t)
        })
        .collect()
}

/// The (cluster, gold type) of an evaluation's matched pairs: what a cluster → type map is fit on
/// and scored against. Pairs of several instances add up with [`TypePairs::add`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TypePairs {
    /// Matched pairs per (cluster, gold type), those whose prediction carries a type.
    counts: BTreeMap<(u8, u8), usize>,
    /// Every matched pair, typed or not (an untyped one never agrees).
    matched: usize,
}

impl TypePairs {
    /// Add `other`'s pairs (e.g. another training instance's).
    pub fn add(&mut self, other: &TypePairs) {
        for (&k, &n) in &other.counts {
            *self.counts.entry(k).or_insert(0) += n;
        }
        self.matched += other.matched;
    }

    /// The cluster → gold type map that agrees most with these pairs (the module doc's rule),
    /// sorted by cluster; empty without typed pairs.
    pub fn fit_map(&self) -> Vec<(u8, u8)> {
        if self.counts.is_empty() {
            Vec::new()
        } else {
            map_types(&self.counts)
        }
    }

    /// The fraction of pairs whose cluster `map` sends to their gold type (a cluster the map does
    /// not hold never agrees); `None` without typed pairs.
    pub fn accuracy(&self, map: &[(u8, u8)]) -> Option<f64> {
        if self.counts.is_empty() {
            return None;
        }
        let map: BTreeMap<u8, u8> = map.iter().copied().collect();
        let agree: usize = self
            .counts
            .iter()
            .filter(|((c, t), _)| map.get(c) == Some(t))
            .map(|(_, n)| n)
            .sum();
        Some(agree as f64 / self.matched as f64)
    }
}

/// Evaluates `pred` against `gold`, frame by frame (both lists in the same frame order); only
/// pairs whose centres are within `tol_px` can match. See the module doc.
pub fn evaluate(pred: &[Vec<Detection>], gold: &[Vec<GoldObject>], tol_px: f32) -> Result<Report> {
    evaluate_typed(pred, gold, tol_px).map(|(report, _)| report)
}

/// [`evaluate`], also returning the matched pairs' types, so that a type map fit elsewhere can
/// score them ([`TypePairs::accuracy`]).
pub fn evaluate_typed(pred: &[Vec<Detection>], gold: &[Vec<GoldObject>], tol_px: f32) -> Result<(Report, TypePairs)> {
    if pred.len() != gold.len() {
        return Err(ExtractorError::invalid(
            "pred",
            format!("{} frames of predictions for {} frames of gold", pred.len(), gold.len()),
        ));
    }
    if !(tol_px.is_finite() && tol_px >= 0.0) {
        return Err(ExtractorError::invalid(
            "tol_px",
            format!("{tol_px}: must be finite and >= 0"),
        ));
    }
    let (mut predicted, mut n_gold, mut matched, mut count_ok) = (0, 0, 0, 0);
    let mut err_sum = 0f64;
    let mut pairs = TypePairs::default();
    let mut per_type: BTreeMap<u8, TypeRecall> = BTreeMap::new();
    for (p, g) in pred.iter().zip(gold) {
        predicted += p.len();
        n_gold += g.len();
        for o in g {
            per_type
                .entry(o.type_id)
                .or_insert(TypeRecall {
                    gold_type: o.type_id,
                    gold: 0,
                    matched: 0,
                })
                .gold += 1;
        }
        count_ok += (p.len() == g.len()) as usize;
        for (i, j, d) in match_frame(p, g, tol_px) {
            matched += 1;
            err_sum += d as f64;
            pairs.matched += 1;
            if let Some(c) = p[i].type_id {
                *pairs.counts.entry((c, g[j].type_id)).or_insert(0) += 1;
            }
            if let Some(t) = per_type.get_mut(&g[j].type_id) {
                t.matched += 1;
            }
        }
    }
    let type_mapping = pairs.fit_map();
    let type_accuracy = pairs.accuracy(&type_mapping);
    let ratio = |a: usize, b: usize| if b == 0 { 1.0 } else { a as f64 / b as f64 };
    let report = Report {
        frames: pred.len(),
        predicted,
        gold: n_gold,
        matched,
        precision: ratio(matched, predicted),
        recall: ratio(matched, n_gold),
        mean_center_error_px: (matched > 0).then(|| err_sum / matched as f64),
        type_accuracy,
        type_mapping,
        type_accuracy_train_map: None,
        by_type: per_type.into_values().collect(),
        count_accuracy: ratio(count_ok, pred.len()),
    };
    Ok((report, pairs))
}

#[cfg(test)]
mod tests {
    use super::*;
    use orla_envs::BBox;

    fn bbox(c: [f32; 2]) -> BBox {
        BBox {
            x0: c[0] - 2.0,
            y0: c[1] - 2.0,
            x1: c[0] + 2.0,
            y1: c[1] + 2.0,
        }
    }

    fn det(c: [f32; 2], t: Option<u8>) -> Detection {
        Detection {
            center: c,
            bbox: bbox(c),
            type_id: t,
            score: 1.0,
        }
    }

    fn gold(c: [f32; 2], t: u8) -> GoldObject {
        GoldObject::new(t, bbox(c))
    }

    #[test]
    fn hand_made_frames() {
        // Frame 0: two gold, two predictions 1 px and 0 px off; clusters 5 -> type 0, 7 -> type 1.
        // Frame 1: three gold, one prediction 2 px off (cluster 7 on a type-1 object), one far off.
        // Frame 2: no gold, no predictions.
        let pred = vec![
            vec![det([10.0, 10.0], Some(5)), det([20.0, 21.0], Some(7))],
            vec![det([32.0, 30.0], Some(7)), det([0.0, 0.0], Some(5))],
            vec![],
        ];
        let golds = vec![
            vec![gold([10.0, 10.0], 0), gold([20.0, 20.0], 1)],
            vec![gold([30.0, 30.0], 1), gold([40.0, 40.0], 0), gold([5.0, 40.0], 0)],
            vec![],
        ];
        let r = evaluate(&pred, &golds, 3.0).unwrap();
        assert_eq!((r.frames, r.predicted, r.gold, r.matched), (3, 4, 5, 3));
        assert!((r.precision - 0.75).abs() < 1e-12);
        assert!((r.recall - 0.6).abs() < 1e-12);
        assert!((r.mean_center_error_px.unwrap() - 1.0).abs() < 1e-9); // (0 + 1 + 2) / 3
        assert_eq!(r.type_accuracy, Some(1.0));
        assert_eq!(r.type_mapping, vec![(5, 0), (7, 1)]);
        assert!((r.count_accuracy - 2.0 / 3.0).abs() < 1e-12);
        // Type 0: 3 objects, the one in frame 0 matched; type 1: both matched.
        let recall = |gold_type, gold, matched| TypeRecall {
            gold_type,
            gold,
            matched,
        };
        assert_eq!(r.by_type, vec![recall(0, 3, 1), recall(1, 2, 2)]);
        let line = r.to_string();
        assert!(
            line.contains("precision 0.750") && line.contains("recall 0.600"),
            "{line}"
        );
        assert!(line.ends_with("| recall by type 0 0.333, 1 1.000"), "{line}");
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["matched"], 3);
    }

    #[test]
    fn one_to_one_greedy_matching_and_tolerance() {
        // Two predictions near one gold object: only the nearer matches.
        let pred = vec![vec![det([10.5, 10.0], None), det([10.0, 10.0], None)]];
        let golds = vec![vec![gold([10.0, 10.0], 0)]];
        let r = evaluate(&pred, &golds, 2.0).unwrap();
        assert_eq!(r.matched, 1);
        assert_eq!(r.mean_center_error_px, Some(0.0));
        assert_eq!(r.type_accuracy, None);
        assert!(r.type_mapping.is_empty());
        assert_eq!(r.count_accuracy, 0.0);
        // Beyond the tolerance nothing matches.
        let r = evaluate(&[vec![det([15.0, 10.0], Some(0))]], &[vec![gold([10.0, 10.0], 0)]], 4.9).unwrap();
        assert_eq!((r.matched, r.precision, r.recall), (0, 0.0, 0.0));
        assert_eq!(r.mean_center_error_px, None);
        assert_eq!(r.count_accuracy, 1.0);
    }

    #[test]
    fn type_mapping_permutation_and_majority() {
        // Clusters swapped relative to gold ids, one mistake: 3 of 4 agree under the best map.
        let c = |i: f32| [10.0 * i + 5.0, 5.0];
        let pred = vec![vec![
            det(c(0.0), Some(1)),
            det(c(1.0), Some(1)),
            det(c(2.0), Some(0)),
            det(c(3.0), Some(1)),
        ]];
        let golds = vec![vec![gold(c(0.0), 0), gold(c(1.0), 0), gold(c(2.0), 1), gold(c(3.0), 1)]];
        let r = evaluate(&pred, &golds, 1.0).unwrap();
        assert_eq!(r.type_mapping, vec![(0, 1), (1, 0)]);
        assert_eq!(r.type_accuracy, Some(0.75));
        // Three clusters, two types: majority per cluster (clusters 0 and 2 both map to type 1).
        let pred = vec![vec![
            det(c(0.0), Some(0)),
            det(c(1.0), Some(1)),
            det(c(2.0), Some(2)),
            det(c(3.0), None),
        ]];
        let golds = vec![vec![gold(c(0.0), 1), gold(c(1.0), 0), gold(c(2.0), 1), gold(c(3.0), 1)]];
        let r = evaluate(&pred, &golds, 1.0).unwrap();
        assert_eq!(r.type_mapping, vec![(0, 1), (1, 0), (2, 1)]);
        assert_eq!(r.type_accuracy, Some(0.75)); // the untyped prediction counts as wrong
    }

    #[test]
    fn a_map_fit_on_training_pairs_scores_a_test_instance_the_policy_s_way() {
        let c = |i: f32| [10.0 * i + 5.0, 5.0];
        // Training instance: cluster 0 is type 0, cluster 1 is type 1.
        let train_pred = vec![vec![det(c(0.0), Some(0)), det(c(1.0), Some(1)), det(c(2.0), Some(1))]];
        let train_gold = vec![vec![gold(c(0.0), 0), gold(c(1.0), 1), gold(c(2.0), 1)]];
        // Test instance (e.g. recoloured): every object falls into cluster 0, and an untyped one.
        let test_pred = vec![vec![det(c(0.0), Some(0)), det(c(1.0), Some(0)), det(c(2.0), None)]];
        let test_gold = vec![vec![gold(c(0.0), 1), gold(c(1.0), 1), gold(c(2.0), 1)]];
        let (_, train) = evaluate_typed(&train_pred, &train_gold, 1.0).unwrap();
        let map = train.fit_map();
        assert_eq!(map, vec![(0, 0), (1, 1)]);
        let (own, test) = evaluate_typed(&test_pred, &test_gold, 1.0).unwrap();
        // Its own map sends cluster 0 to type 1: 2 of 3 agree; the training map: none.
        assert_eq!(own.type_mapping, vec![(0, 1)]);
        assert!((own.type_accuracy.unwrap() - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(test.accuracy(&map), Some(0.0));
        // A cluster the map does not hold never agrees; pooled pairs add up (3 + 0 of 6 agree).
        assert_eq!(test.accuracy(&[]), Some(0.0));
        let mut pooled = train.clone();
        pooled.add(&test);
        assert_eq!(pooled.accuracy(&map), Some(0.5));
        assert_eq!(TypePairs::default().accuracy(&map), None);
        let line = Report {
            type_accuracy_train_map: test.accuracy(&map),
            ..own
        }
        .to_string();
        assert!(line.contains("type accuracy 0.667 (training map 0.000)"), "{line}");
    }

    #[test]
    fn errors_on_bad_input() {
        assert!(evaluate(&[vec![]], &[], 1.0).is_err());
        assert!(evaluate(&[], &[], f32::NAN).is_err());
        assert!(evaluate(&[], &[], -1.0).is_err());
        let r = evaluate(&[], &[], 1.0).unwrap();
        assert_eq!((r.frames, r.precision, r.recall, r.count_accuracy), (0, 1.0, 1.0, 1.0));
    }
}
