//! The registry of domains: names, static descriptions, train and test suites, and construction.

use crate::info::DomainInfo;
use crate::{Env, EnvSpec, SpecError};

/// The five domains of the paper's §4.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Domain {
    /// Balls move up and down in fixed columns; a paddle catches them.
    ColumnBalls,
    /// Balls move in any direction and bounce off the walls (a dynamics transfer from Column-Balls).
    DiagonalBalls,
    /// Green balls to catch and red balls to dodge, moving diagonally.
    MultitypeBalls,
    /// Reach a goal on an 11×11 grid from the centre.
    Navigation,
    /// Collect pizzas on a 6×6 grid before reaching the goal.
    Pizza,
}

impl Domain {
    /// Every domain, in the paper's order.
    pub const ALL: [Domain; 5] = [
        Domain::ColumnBalls,
        Domain::DiagonalBalls,
        Domain::MultitypeBalls,
        Domain::Navigation,
        Domain::Pizza,
    ];

    /// The domain's static description.
    pub fn info(self) -> &'static DomainInfo {
        match self {
            Domain::ColumnBalls => &crate::balls::COLUMN_BALLS,
            Domain::DiagonalBalls => &crate::balls::DIAGONAL_BALLS,
            Domain::MultitypeBalls => &crate::balls::MULTITYPE_BALLS,
            Domain::Navigation => &crate::navigation::NAVIGATION,
            Domain::Pizza => &crate::pizza::PIZZA,
        }
    }

    /// The name used in spec strings.
    pub fn name(self) -> &'static str {
        self.info().name
    }

    /// The domain called `name`.
    pub fn from_name(name: &str) -> Option<Domain> {
        Domain::ALL.into_iter().find(|d| d.name() == name)
    }

    /// The training instances, parsed.
    pub fn train_suite(self) -> Vec<EnvSpec> {
        parse_suite(self.info().train_suite)
    }

    /// The test instances, parsed.
    pub fn test_suite(self) -> Vec<EnvSpec> {
        parse_suite(self.info().test_suite)
    }
}

fn parse_suite(specs: &[&str]) -> Vec<EnvSpec> {
    specs
        .iter()
        .map(|s| EnvSpec::parse(s).unwrap_or_else(|e| panic!("built-in suite spec `{s}` is invalid: {e}")))
        .collect()
}

/// Build the environment a spec names.
pub fn make(spec: &EnvSpec) -> Result<Box<dyn Env>, SpecError> {
    match spec.domain() {
        Domain::ColumnBalls | Domain::DiagonalBalls | Domain::MultitypeBalls => crate::balls::make(spec),
        Domain::Navigation => Ok(Box::new(crate::navigation::Navigation::new(spec)?)),
        Domain::Pizza => Ok(Box::new(crate::pizza::Pizza::new(spec)?)),
    }
}

/// Parse a spec string and build its environment.
pub fn make_str(spec: &str) -> Result<Box<dyn Env>, SpecError> {
    make(&EnvSpec::parse(spec)?)
}
