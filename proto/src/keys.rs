//! Every Zenoh key expression orla uses, built in one place.
//!
//! | key expression | payload | who puts / answers |
//! |---|---|---|
//! | `orla/<run>/experience/<instance>/<actor>` | [`crate::ExperienceChunk`] | actors |
//! | `orla/<run>/weights` | [`crate::Weights`] | learner (publisher) |
//! | `orla/<run>/weights/latest` | [`crate::Weights`] | learner (queryable, for late joiners) |
//! | `orla/<run>/credit` | [`crate::Credit`] | learner |
//! | `orla/<run>/eval/<actor>` | [`crate::EvalResult`] | eval actors |
//! | `orla/<run>/metrics/<role>/<id>` | JSON object | the learner (`metrics/learner/0`, each metrics.jsonl line), actors, eval actors, extractors |
//! | `orla/<run>/metrics/router/<zid>` | JSON object | routers started with the run's id (their sessions and links) |
//! | `orla/<run>/alive/<role>/<id>` | liveliness token | actors, eval actors, extractors |
//! | `orla/<run>/alive/learner/<incarnation>` | liveliness token | the learner (see [`crate::Credit::incarnation`]) |
//! | `orla/<run>/heartbeat/<role>/<id>` | [`crate::Heartbeat`] | reserved (unused) |
//! | `orla/<run>/extractor/detect` | [`crate::FrameBatch`] → [`crate::DetectionBatch`] | extractor (queryable) |
//!
//! A run id is one chunk of `[A-Za-z0-9_.-]`, so two runs on one router can never match each
//! other's keys, and no id can inject wildcards (`*`, `**`, `$*`) or extra chunks.

use std::fmt;

use crate::Role;

/// The root chunk of every key.
pub const ROOT: &str = "orla";

/// Why a run id was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// Empty or longer than 64 bytes.
    #[error("run id `{0}` must be 1..=64 characters")]
    Length(String),
    /// A character outside `[A-Za-z0-9_.-]`.
    #[error("run id `{id}` has `{bad}`: only letters, digits, `_`, `.` and `-` are allowed")]
    Character {
        /// The id.
        id: String,
        /// The first bad character.
        bad: char,
    },
}

/// A validated run id: one key chunk.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RunId(String);

impl RunId {
    /// Validate `id`.
    pub fn new(id: &str) -> Result<Self, KeyError> {
        if id.is_empty() || id.len() > 64 {
            return Err(KeyError::Length(id.to_string()));
        }
        if let Some(bad) = id
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-')))
        {
            return Err(KeyError::Character {
                id: id.to_string(),
                bad,
            });
        }
        if id == "." || id == ".." {
            return Err(KeyError::Character {
                id: id.to_string(),
                bad: '.',
            });
        }
        Ok(Self(id.to_string()))
    }

    /// The id.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// `orla/<run>/experience/<instance>/<actor>`.
    pub fn experience(&self, instance: u32, actor: u32) -> String {
        format!("{ROOT}/{self}/experience/{instance}/{actor}")
    }

    /// All experience of the run.
    pub fn experience_all(&self) -> String {
        format!("{ROOT}/{self}/experience/**")
    }

    /// Weight publications.
    pub fn weights(&self) -> String {
        format!("{ROOT}/{self}/weights")
    }

    /// The latest-weights queryable.
    pub fn weights_latest(&self) -> String {
        format!("{ROOT}/{self}/weights/latest")
    }

    /// The learner's flow-control messages.
    pub fn credit(&self) -> String {
        format!("{ROOT}/{self}/credit")
    }

    /// `orla/<run>/eval/<actor>`.
    pub fn eval(&self, actor: u32) -> String {
        format!("{ROOT}/{self}/eval/{actor}")
    }

    /// All eval results of the run.
    pub fn eval_all(&self) -> String {
        format!("{ROOT}/{self}/eval/**")
    }

    /// `orla/<run>/metrics/<role>/<id>`.
    pub fn metrics(&self, role: Role, id: u32) -> String {
        format!("{ROOT}/{self}/metrics/{}/{id}", role.as_str())
    }

    /// `orla/<run>/metrics/router/<zid>`: a router's own line (a router has a Zenoh id, not an
    /// orla one).
    pub fn router_metrics(&self, zid: &str) -> String {
        format!("{ROOT}/{self}/metrics/router/{zid}")
    }

    /// All metrics of the run.
    pub fn metrics_all(&self) -> String {
        format!("{ROOT}/{self}/metrics/**")
    }

    /// `orla/<run>/alive/<role>/<id>` (a liveliness token).
    pub fn alive(&self, role: Role, id: u32) -> String {
        format!("{ROOT}/{self}/alive/{}/{id}", role.as_str())
    }

    /// `orla/<run>/alive/learner/<incarnation>`: the learner's liveliness token.
    pub fn learner_alive(&self, incarnation: u64) -> String {
        format!("{ROOT}/{self}/alive/learner/{incarnation}")
    }

    /// Every learner token of the run (one while a learner is up).
    pub fn learner_alive_all(&self) -> String {
        format!("{ROOT}/{self}/alive/learner/*")
    }

    /// Parse `orla/<run>/alive/learner/<incarnation>` back into the incarnation.
    pub fn parse_learner_alive(&self, key: &str) -> Option<u64> {
        let n: u64 = key
            .strip_prefix(&format!("{ROOT}/{self}/alive/learner/"))?
            .parse()
            .ok()?;
        (self.learner_alive(n) == key).then_some(n)
    }

    /// All liveliness tokens of the run.
    pub fn alive_all(&self) -> String {
        format!("{ROOT}/{self}/alive/**")
    }

    /// Parse `orla/<run>/eval/<actor>` back into the eval actor's id (exactly that key: no
    /// further chunks, no other run).
    pub fn parse_eval(&self, key: &str) -> Option<u32> {
        let id: u32 = key.strip_prefix(&format!("{ROOT}/{self}/eval/"))?.parse().ok()?;
        (self.eval(id) == key).then_some(id)
    }

    /// Parse `orla/<run>/alive/<role>/<id>` back into role and id.
    pub fn parse_alive(&self, key: &str) -> Option<(Role, u32)> {
        let rest = key.strip_prefix(&format!("{ROOT}/{self}/alive/"))?;
        let (role, id) = rest.split_once('/')?;
        let role = [Role::Learner, Role::Actor, Role::EvalActor, Role::Extractor]
            .into_iter()
            .find(|r| r.as_str() == role)?;
        Some((role, id.parse().ok()?))
    }

    /// `orla/<run>/heartbeat/<role>/<id>`.
    pub fn heartbeat(&self, role: Role, id: u32) -> String {
        format!("{ROOT}/{self}/heartbeat/{}/{id}", role.as_str())
    }

    /// The extractor's detection queryable.
    pub fn extractor(&self) -> String {
        format!("{ROOT}/{self}/extractor/detect")
    }

    /// Everything of the run (for tests and watchers).
    pub fn all(&self) -> String {
        format!("{ROOT}/{self}/**")
    }
}

impl fmt::Display for RunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_have_the_documented_shapes() {
        let r = RunId::new("cb-1").unwrap();
        assert_eq!(r.experience(2, 7), "orla/cb-1/experience/2/7");
        assert_eq!(r.experience_all(), "orla/cb-1/experience/**");
        assert_eq!(r.weights(), "orla/cb-1/weights");
        assert_eq!(r.weights_latest(), "orla/cb-1/weights/latest");
        assert_eq!(r.credit(), "orla/cb-1/credit");
        assert_eq!(r.eval(0), "orla/cb-1/eval/0");
        assert_eq!(r.eval_all(), "orla/cb-1/eval/**");
        assert_eq!(r.metrics(Role::Learner, 0), "orla/cb-1/metrics/learner/0");
        assert_eq!(r.metrics_all(), "orla/cb-1/metrics/**");
        assert_eq!(r.router_metrics("a1b2"), "orla/cb-1/metrics/router/a1b2");
        assert_eq!(r.alive(Role::EvalActor, 3), "orla/cb-1/alive/eval/3");
        assert_eq!(r.alive_all(), "orla/cb-1/alive/**");
        assert_eq!(r.heartbeat(Role::Actor, 1), "orla/cb-1/heartbeat/actor/1");
        assert_eq!(r.extractor(), "orla/cb-1/extractor/detect");
        assert_eq!(r.all(), "orla/cb-1/**");
    }

    #[test]
    fn alive_keys_parse_back() {
        let r = RunId::new("run_2.a").unwrap();
        for role in [Role::Learner, Role::Actor, Role::EvalActor, Role::Extractor] {
            assert_eq!(r.parse_alive(&r.alive(role, 42)), Some((role, 42)));
        }
        assert_eq!(r.parse_alive("orla/other/alive/actor/1"), None);
        assert_eq!(r.parse_eval(&r.eval(7)), Some(7));
        for bad in [
            format!("orla/{r}/eval/7/x"),
            format!("orla/{r}/eval/07"),
            "orla/other/eval/7".into(),
            format!("orla/{r}/eval/-1"),
        ] {
            assert_eq!(r.parse_eval(&bad), None, "{bad}");
        }
        assert_eq!(r.parse_alive(&format!("orla/{r}/alive/ghost/1")), None);
        let learner = r.learner_alive(1_765_000_000_123);
        assert_eq!(learner, "orla/run_2.a/alive/learner/1765000000123");
        assert_eq!(r.parse_learner_alive(&learner), Some(1_765_000_000_123));
        assert_eq!(r.parse_learner_alive(&r.alive(Role::Actor, 1)), None);
        assert_eq!(r.parse_learner_alive(&format!("orla/{r}/alive/learner/01")), None);
        assert_eq!(r.learner_alive_all(), "orla/run_2.a/alive/learner/*");
        assert_eq!(r.parse_alive(&format!("orla/{r}/alive/actor/x")), None);
    }

    #[test]
    fn run_ids_cannot_inject_chunks_or_wildcards() {
        for bad in ["", "a/b", "*", "**", "$*", "a b", "..", "é", &"x".repeat(65)] {
            assert!(RunId::new(bad).is_err(), "{bad:?} accepted");
        }
        assert!(RunId::new("Exp_01.seed-3").is_ok());
    }
}
