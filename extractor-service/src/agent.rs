//! Which object type is the agent: the type whose motion the actions explain.
//!
//! From random play — the objects found before and after each step, and the action taken — every
//! object is matched to the nearest object of its type in the next frame (as the graph builder
//! matches history), giving one displacement per object and step. For each type, the displacement
//! is predicted by its mean for the last two actions taken (the step's and the one before: Atari
//! games answer an action a frame or more late; on Pong with frame skip 4 and OCAtari's objects,
//! the action alone explains 0.29 of the player's moves, the one before 0.40, both 0.70), and the
//! share of its variance that explains
//! (R²) is compared with the same fit after the actions are shuffled (a control that carries the
//! fit's own bias from few samples per action). The agent is the type with the largest margin,
//! provided the margin is clear; when no type's motion follows the actions the fit refuses, naming
//! every type's figures. No gold object is read: the types are whatever the finder assigns (the
//! extractor's k-means clusters), so the answer is in the extractor's own numbering.

use serde::{Deserialize, Serialize};

use crate::types::Detection;
use crate::ExtractorError;

/// The smallest R² margin over the shuffled control that names a type the agent.
pub const MIN_MARGIN: f64 = 0.2;

/// The share of each type's moves, the largest, left out of its fit. A detection the mutual match
/// still pairs with another object (the agent missed in one frame, a false detection of its type
/// nearby) jumps, and a few jumps swamp the variance: on Freeway 30 jumps of more than 6 px in
/// 2,592 chicken-cluster moves (1.2%) took its R² from 0.69 (the moves on the gold chicken; gold
/// itself 0.70) to 0.04. The fit and its shuffled control leave out the same moves.
pub const JUMP_SHARE: f64 = 0.02;

/// One step of random play: what the finder saw before and after, and the action between.
#[derive(Debug, Clone, PartialEq)]
pub struct PlayStep {
    /// Objects in the frame the action was taken in.
    pub before: Vec<Detection>,
    /// Objects in the next frame.
    pub after: Vec<Detection>,
    /// The action.
    pub action: usize,
    /// The action of the step before, when it was in the same episode.
    pub previous_action: Option<usize>,
}

impl PlayStep {
    /// The step's last two actions as one of `num_actions² + num_actions` keys (the second part
    /// for a step that opens an episode).
    pub fn action_key(&self, num_actions: usize) -> usize {
        let n = num_actions.max(1);
        let action = self.action.min(n - 1);
        match self.previous_action {
            Some(p) => p.min(n - 1) * n + action,
            None => n * n + action,
        }
    }
}

/// How well the actions explain one type's motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TypeFit {
    /// The type.
    pub type_id: u8,
    /// Displacements measured.
    pub samples: usize,
    /// R² of the per-action mean displacement.
    pub r2: f64,
    /// The same with the actions shuffled.
    pub control_r2: f64,
}

impl TypeFit {
    /// `r2 − control_r2`.
    pub fn margin(&self) -> f64 {
        self.r2 - self.control_r2
    }
}

/// The fit's answer, saved with the extractor as `agent.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentFit {
    /// The type the actions move.
    pub agent_type: u8,
    /// Every type's figures.
    pub types: Vec<TypeFit>,
}

/// Fit the agent's type from `steps` of play with `num_actions` actions; `seed` shuffles the
/// control's actions.
pub fn fit_agent(steps: &[PlayStep], num_actions: usize, seed: u64) -> Result<AgentFit, ExtractorError> {
    let keys = num_actions.max(1) * (num_actions.max(1) + 1);
    let mut by_type: std::collections::BTreeMap<u8, Vec<([f32; 2], usize)>> = Default::default();
    for s in steps {
        for (type_id, d) in displacements(s) {
            by_type.entry(type_id).or_default().push((d, s.action_key(num_actions)));
        }
    }
    for samples in by_type.values_mut() {
        drop_largest_moves(samples, JUMP_SHARE);
    }
    let types: Vec<TypeFit> = by_type
        .iter()
        .map(|(&type_id, samples)| {
            let r2 = explained(samples, keys);
            let mut shuffled: Vec<usize> = samples.iter().map(|s| s.1).collect();
            shuffle(&mut shuffled, seed ^ u64::from(type_id));
            let control: Vec<([f32; 2], usize)> = samples.iter().zip(shuffled).map(|(s, a)| (s.0, a)).collect();
            TypeFit {
                type_id,
                samples: samples.len(),
                r2,
                control_r2: explained(&control, keys),
            }
        })
        .collect();
    let best = types.iter().max_by(|a, b| a.margin().total_cmp(&b.margin())).copied();
    match best {
        Some(b) if b.margin() >= MIN_MARGIN => Ok(AgentFit {
            agent_type: b.type_id,
            types,
        }),
        _ => {
            let figures: Vec<String> = types
                .iter()
                .map(|t| {
                    format!(
                        "type {}: R² {:.3} vs shuffled {:.3} ({} moves)",
                        t.type_id, t.r2, t.control_r2, t.samples
                    )
                })
                .collect();
            Err(ExtractorError::invalid(
                "agent",
                format!(
                    "no object type's motion follows the actions (needs an R² margin of {MIN_MARGIN} over shuffled actions): {}",
                    if figures.is_empty() { "no object was matched across frames".into() } else { figures.join("; ") }
                ),
            ))
        }
    }
}

/// Each typed object of `before` matched to the nearest object of its type in `after`, kept when
/// the match is mutual (`before`'s object is also the nearest of its type to it): `(index in
/// before, index in after)`. Untyped objects and types absent after the step are skipped. Without
/// the mutual check an object the finder missed after the step is matched to another of its type
/// across the frame (Pong's paddle to its score digit, which k-means types alike), and a few such
/// jumps swamp the variance the actions explain.
pub fn matched_moves(s: &PlayStep) -> Vec<(usize, usize)> {
    let nearest = |to: &Detection, among: &[Detection]| -> Option<usize> {
        among
            .iter()
            .enumerate()
            .filter(|(_, d)| d.type_id == to.type_id)
            .min_by(|x, y| dist2(x.1.center, to.center).total_cmp(&dist2(y.1.center, to.center)))
            .map(|(i, _)| i)
    };
    s.before
        .iter()
        .enumerate()
        .filter(|(_, b)| b.type_id.is_some())
        .filter_map(|(i, b)| {
            let j = nearest(b, &s.after)?;
            (nearest(&s.after[j], &s.before) == Some(i)).then_some((i, j))
        })
        .collect()
}

/// [`matched_moves`] as `(type, displacement)`.
fn displacements(s: &PlayStep) -> Vec<(u8, [f32; 2])> {
    matched_moves(s)
        .into_iter()
        .filter_map(|(i, j)| {
            let (b, a) = (&s.before[i], &s.after[j]);
            Some((b.type_id?, [a.center[0] - b.center[0], a.center[1] - b.center[1]]))
        })
        .collect()
}

/// Leave out the `share` of `samples` with the largest moves (rounded down, so that a type with
/// few samples keeps them all; ties go by order), keeping the order of the rest.
fn drop_largest_moves(samples: &mut Vec<([f32; 2], usize)>, share: f64) {
    let drop = (samples.len() as f64 * share) as usize;
    let size = |d: [f32; 2]| d[0] * d[0] + d[1] * d[1];
    let mut largest_first: Vec<usize> = (0..samples.len()).collect();
    largest_first.sort_by(|&a, &b| size(samples[b].0).total_cmp(&size(samples[a].0)));
    let mut keep = vec![true; samples.len()];
    for &i in &largest_first[..drop] {
        keep[i] = false;
    }
    let mut kept = keep.into_iter();
    samples.retain(|_| kept.next().unwrap_or(true));
}

fn dist2(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// R² of predicting each displacement by the mean displacement of its key, one of `num_keys` (0
/// when the displacements do not vary).
pub fn explained(samples: &[([f32; 2], usize)], num_keys: usize) -> f64 {
    if samples.is_empty() {
        return 0.0;
    }
    let n = samples.len() as f64;
    let mut sum = [0f64; 2];
    let mut per_key = vec![([0f64; 2], 0usize); num_keys.max(1)];
    for (d, a) in samples {
        let slot = &mut per_key[(*a).min(num_keys.max(1) - 1)];
        for k in 0..2 {
            sum[k] += f64::from(d[k]);
            slot.0[k] += f64::from(d[k]);
        }
        slot.1 += 1;
    }
    let mean = [sum[0] / n, sum[1] / n];
    let (mut total, mut residual) = (0f64, 0f64);
    for (d, a) in samples {
        let (s, c) = per_key[(*a).min(num_keys.max(1) - 1)];
        for k in 0..2 {
            let x = f64::from(d[k]);
            total += (x - mean[k]).powi(2);
            residual += (x - s[k] / c as f64).powi(2);
        }
    }
    if total <= 1e-12 {
        0.0
    } else {
        1.0 - residual / total
    }
}

/// Fisher–Yates with a SplitMix64 stream from `seed`.
fn shuffle(v: &mut [usize], seed: u64) {
    let mut state = seed;
    let mut next = || {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    for i in (1..v.len()).rev() {
        let j = (next() % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use orla_envs::{Domain, GoldObject};

    /// Random play on `spec` with the gold objects standing in for the finder (typed by gold).
    fn play(spec: &str, steps: usize) -> (Vec<PlayStep>, usize) {
        let mut env = orla_envs::make_str(spec).unwrap();
        let actions = env.num_actions();
        let mut rng = 12345u64;
        let mut objects: Vec<GoldObject> = Vec::new();
        let detections = |o: &[GoldObject]| -> Vec<Detection> {
            o.iter()
                .map(|g| Detection {
                    type_id: Some(g.type_id),
                    ..Detection::untyped(g)
                })
                .collect()
        };
        env.reset(1).unwrap();
        env.objects(&mut objects);
        let mut before = detections(&objects);
        let mut out = Vec::new();
        let mut previous = None;
        for k in 0..steps {
            rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let action = ((rng >> 33) % actions as u64) as usize;
            let step = env.step(action).unwrap();
            objects.clear();
            env.objects(&mut objects);
            let after = detections(&objects);
            out.push(PlayStep {
                before: std::mem::replace(&mut before, after.clone()),
                after,
                action,
                previous_action: previous,
            });
            previous = Some(action);
            if step.done() {
                previous = None;
                env.reset(2 + k as u64).unwrap();
                objects.clear();
                env.objects(&mut objects);
                before = detections(&objects);
            }
        }
        (out, actions)
    }

    #[test]
    fn on_gold_objects_the_fit_names_each_domains_agent() {
        for domain in Domain::ALL {
            let info = domain.info();
            for spec in info.train_suite {
                let (steps, actions) = play(spec, 1500);
                let fit = fit_agent(&steps, actions, 7).unwrap_or_else(|e| panic!("{spec}: {e}"));
                assert_eq!(fit.agent_type, info.agent_type, "{spec}: {:?}", fit.types);
            }
        }
    }

    #[test]
    fn with_no_controllable_type_the_fit_refuses_and_says_why() {
        // Only the balls: their motion does not depend on the action.
        let (mut steps, actions) = play("column-balls:balls=3", 1500);
        let agent = Domain::ColumnBalls.info().agent_type;
        for s in &mut steps {
            s.before.retain(|d| d.type_id != Some(agent));
            s.after.retain(|d| d.type_id != Some(agent));
        }
        let e = fit_agent(&steps, actions, 7).unwrap_err().to_string();
        assert!(
            e.contains("no object type's motion follows the actions") && e.contains("shuffled"),
            "{e}"
        );
        let e = fit_agent(&[], actions, 7).unwrap_err().to_string();
        assert!(e.contains("no object was matched"), "{e}");
    }

    #[test]
    fn a_few_jumps_do_not_hide_an_agent_and_are_the_moves_left_out() {
        // 1,000 moves of an agent stepping ±1 px by its action, 12 of them (1.2%) replaced by
        // jumps across the frame, as a missed agent matched to a false detection makes.
        let mut samples: Vec<([f32; 2], usize)> = (0..1000)
            .map(|i| {
                let key = i % 3;
                ([0.0, key as f32 - 1.0], key)
            })
            .collect();
        for i in 0..12 {
            samples[i * 80 + 7].0 = [if i % 2 == 0 { 60.0 } else { -55.0 }, 30.0];
        }
        assert!(
            explained(&samples, 3) < 0.05,
            "jumps swamp the fit: {}",
            explained(&samples, 3)
        );
        let mut kept = samples.clone();
        drop_largest_moves(&mut kept, JUMP_SHARE);
        assert_eq!(kept.len(), 980);
        assert!(kept.iter().all(|(d, _)| d[0] == 0.0), "every jump is left out");
        assert!(explained(&kept, 3) > 0.99, "{}", explained(&kept, 3));
        let mut few = samples[..40].to_vec();
        drop_largest_moves(&mut few, JUMP_SHARE);
        assert_eq!(few.len(), 40, "under 50 samples none is left out");
    }

    #[test]
    fn explained_variance_is_one_for_action_determined_moves_and_zero_for_constant_ones() {
        let moves: Vec<([f32; 2], usize)> = (0..30).map(|i| ([i as f32 % 3.0 - 1.0, 0.0], i % 3)).collect();
        assert!((explained(&moves, 3) - 1.0).abs() < 1e-12);
        let still: Vec<([f32; 2], usize)> = (0..30).map(|i| ([0.0, 0.0], i % 3)).collect();
        assert_eq!(explained(&still, 3), 0.0);
    }

    fn at(type_id: u8, x: f32, y: f32) -> Detection {
        Detection {
            center: [x, y],
            bbox: orla_envs::BBox {
                x0: x - 1.0,
                y0: y - 1.0,
                x1: x + 1.0,
                y1: y + 1.0,
            },
            type_id: Some(type_id),
            score: 1.0,
        }
    }

    /// An agent that answers an action one step late (as Atari games do) moves by the action
    /// before; a second object of its type sits still across the frame (a score digit), and on
    /// every fifth step the finder misses the agent. The fit names the agent, and a missed agent
    /// is not matched to the digit (mutual nearest neighbours only).
    #[test]
    fn a_late_answering_agent_is_found_and_a_missed_one_is_not_matched_across_the_frame() {
        let moves = [0.0f32, -3.0, 3.0];
        let mut steps = Vec::new();
        let (mut y, mut previous) = (40.0f32, None::<usize>);
        for k in 0..600usize {
            let action = (k * 7 + k / 3) % 3;
            let dy = previous.map_or(0.0, |p| moves[p]);
            let next = (y + dy).clamp(10.0, 70.0);
            let digit = at(0, 5.0, 2.0);
            let mut after = vec![digit, at(1, 30.0 + (k % 5) as f32, 30.0)];
            if k % 5 != 4 {
                after.push(at(0, 44.0, next));
            }
            steps.push(PlayStep {
                before: vec![digit, at(1, 30.0, 30.0), at(0, 44.0, y)],
                after,
                action,
                previous_action: previous,
            });
            (y, previous) = (next, Some(action));
        }
        let jumps = steps
            .iter()
            .flat_map(displacements)
            .filter(|(t, d)| *t == 0 && d[0].abs() > 10.0)
            .count();
        assert_eq!(jumps, 0, "a missed agent was matched to the digit");
        let fit = fit_agent(&steps, 3, 7).unwrap();
        assert_eq!(fit.agent_type, 0, "{:?}", fit.types);
        let agent = fit.types.iter().find(|t| t.type_id == 0).unwrap();
        assert!(agent.margin() > 0.3, "{agent:?}");
    }
}
