//! What one extractor pipeline is built for: its training and test instances, and the counts the
//! stages read from them (object types for k-means, actions for `fit-agent`, collection episodes).
//!
//! Why this file exists: a pipeline is either a domain's own (its suites and [`orla_envs::DomainInfo`])
//! or explicit specs such as `ocatari:Pong` for an environment orla did not draw, whose type and
//! action counts are known only once its server has said hello. The stages take a [`Suite`] and
//! never ask which.

use orla_envs::{Domain, EnvSpec};

use crate::dataset::CollectOptions;
use crate::ExtractorError;

/// The instances and counts of one pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct Suite {
    name: String,
    train: Vec<EnvSpec>,
    test: Vec<EnvSpec>,
    types: usize,
    actions: usize,
    collect: CollectOptions,
}

impl Suite {
    /// A domain's training and test suites and counts, with the paper's collection episodes.
    pub fn of_domain(domain: Domain) -> Self {
        let info = domain.info();
        Self {
            name: domain.name().to_string(),
            train: domain.train_suite(),
            test: domain.test_suite(),
            types: info.type_names.len(),
            actions: info.action_names.len(),
            collect: CollectOptions::paper_defaults(domain),
        }
    }

    /// Explicit training and test specs (any family, `ocatari:Pong` included). Every training
    /// instance is started once to read its type and action counts, which must agree; test specs
    /// are only parsed here (the final evaluation starts them).
    pub fn from_specs(name: &str, train: &[String], test: &[String]) -> Result<Self, ExtractorError> {
        if train.is_empty() {
            return Err(ExtractorError::invalid(
                "train",
                "an explicit suite needs a training instance",
            ));
        }
        let parse = |text: &String| {
            EnvSpec::parse(text).map_err(|e| ExtractorError::invalid("env spec", format!("`{text}`: {e}")))
        };
        let train: Vec<EnvSpec> = train.iter().map(parse).collect::<Result<_, _>>()?;
        let test: Vec<EnvSpec> = test.iter().map(parse).collect::<Result<_, _>>()?;
        let mut counts: Option<(usize, usize, &EnvSpec)> = None;
        for spec in &train {
            let (types, actions) = counts_of(spec)?;
            match counts {
                None => counts = Some((types, actions, spec)),
                Some((t, a, first)) if (t, a) != (types, actions) => {
                    return Err(ExtractorError::invalid(
                        "train",
                        format!(
                            "`{spec}` has {types} object types and {actions} actions but `{first}` has {t} and {a}: \
                             one extractor serves instances of one kind"
                        ),
                    ))
                }
                Some(_) => {}
            }
        }
        let (types, actions, _) = counts.expect("train is not empty");
        if types == 0 {
            return Err(ExtractorError::invalid(
                "train",
                format!("`{}` names no object types, so k-means has nothing to fit", train[0]),
            ));
        }
        // The paper's counts: 25 + 10 episodes, Pizza's ten times as many; an external game gets 25 + 10.
        let collect = CollectOptions::paper_defaults(train[0].domain());
        Ok(Self {
            name: name.to_string(),
            train,
            test,
            types,
            actions,
            collect,
        })
    }

    /// The name written into the dataset (the domain's, or the one given with explicit specs).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The training instances, in order (instance `i<k>` is the k-th).
    pub fn train(&self) -> &[EnvSpec] {
        &self.train
    }

    /// The test instances the final evaluation adds to the training ones.
    pub fn test(&self) -> &[EnvSpec] {
        &self.test
    }

    /// Object types, the k of k-means.
    pub fn types(&self) -> usize {
        self.types
    }

    /// Actions of every training instance.
    pub fn actions(&self) -> usize {
        self.actions
    }

    /// Default collection episodes and frame cap.
    pub fn collect_defaults(&self) -> CollectOptions {
        self.collect
    }
}

/// A short directory name for a spec: `ocatari:Pong` → `ocatari-pong`.
pub fn slug(spec: &str) -> String {
    let mut out = String::new();
    for c in spec.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') {
            out.push('-');
        }
    }
    out.trim_matches('-').to_string()
}

/// `(types, actions)` of `spec`: a drawn domain's from its info, an external one's from its
/// server's hello.
fn counts_of(spec: &EnvSpec) -> Result<(usize, usize), ExtractorError> {
    let domain = spec.domain();
    if !domain.is_external() {
        let info = domain.info();
        return Ok((info.type_names.len(), info.action_names.len()));
    }
    let env = orla_envs::make(spec).map_err(|e| ExtractorError::invalid("env spec", e.to_string()))?;
    Ok((env.info().type_names.len(), env.num_actions()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_domain_suite_has_its_info_counts() {
        let s = Suite::of_domain(Domain::MultitypeBalls);
        assert_eq!(s.types(), Domain::MultitypeBalls.info().type_names.len());
        assert_eq!(s.train(), Domain::MultitypeBalls.train_suite().as_slice());
        assert_eq!(s.name(), "multitype-balls");
        assert_eq!(Suite::of_domain(Domain::Pizza).collect_defaults().train_episodes, 250);
    }

    #[test]
    fn explicit_specs_keep_their_order_and_read_the_counts() {
        let train = vec!["column-balls:balls=2".to_string(), "column-balls:balls=1".to_string()];
        let test = vec!["column-balls:balls=6".to_string()];
        let s = Suite::from_specs("cb-custom", &train, &test).unwrap();
        assert_eq!(s.train()[0].to_string(), "column-balls:balls=2");
        assert_eq!(s.test().len(), 1);
        assert_eq!(
            (s.types(), s.actions()),
            (2, Domain::ColumnBalls.info().action_names.len())
        );
        assert_eq!(s.collect_defaults().train_episodes, 25);
    }

    #[test]
    fn explicit_specs_of_different_kinds_or_none_are_refused() {
        let mixed = vec!["column-balls:balls=2".to_string(), "multitype-balls".to_string()];
        let e = Suite::from_specs("x", &mixed, &[]).unwrap_err().to_string();
        assert!(e.contains("one extractor serves instances of one kind"), "{e}");
        let e = Suite::from_specs("x", &[], &[]).unwrap_err().to_string();
        assert!(e.contains("needs a training instance"), "{e}");
        let e = Suite::from_specs("x", &["no-such-domain".into()], &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no-such-domain"), "{e}");
    }

    #[test]
    fn slugs_are_short_lowercase_names() {
        assert_eq!(slug("ocatari:Pong"), "ocatari-pong");
        assert_eq!(
            slug("hackatari:Freeway,modifs=stop_all_cars"),
            "hackatari-freeway-modifs-stop-all-cars"
        );
    }
}
