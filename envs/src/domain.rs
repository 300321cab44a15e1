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
    /// Any Gymnasium environment, run in a Python process (`crate::external`).
    Gym,
    /// An Atari game through OCAtari, with its objects as gold (`crate::external`).
    OcAtari,
    /// A HackAtari variant of an Atari game (`crate::external`).
    HackAtari,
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

    /// The external families: environments run in a Python process.
    pub const EXTERNAL: [Domain; 3] = [Domain::Gym, Domain::OcAtari, Domain::HackAtari];

    /// Whether instances of this domain run in an external process (and take an id first).
    pub fn is_external(self) -> bool {
        Domain::EXTERNAL.contains(&self)
    }

    /// The domain's static description (for an external family, the family's: its instances'
    /// actions and types come from their servers, through [`crate::Env::info`]).
    pub fn info(self) -> &'static DomainInfo {
        match self {
            Domain::ColumnBalls => &crate::balls::COLUMN_BALLS,
            Domain::DiagonalBalls => &crate::balls::DIAGONAL_BALLS,
            Domain::MultitypeBalls => &crate::balls::MULTITYPE_BALLS,
            Domain::Navigation => &crate::navigation::NAVIGATION,
            Domain::Pizza => &crate::pizza::PIZZA,
            Domain::Gym => &crate::external::GYM,
            Domain::OcAtari => &crate::external::OCATARI,
            Domain::HackAtari => &crate::external::HACKATARI,
        }
    }

    /// The name used in spec strings.
    pub fn name(self) -> &'static str {
        self.info().name
    }

    /// The domain called `name`.
    pub fn from_name(name: &str) -> Option<Domain> {
        Domain::ALL
            .into_iter()
            .chain(Domain::EXTERNAL)
            .find(|d| d.name() == name)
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
        Domain::Gym | Domain::OcAtari | Domain::HackAtari => Ok(Box::new(crate::external::ExternalEnv::start(spec)?)),
    }
}

/// Parse a spec string and build its environment.
pub fn make_str(spec: &str) -> Result<Box<dyn Env>, SpecError> {
    make(&EnvSpec::parse(spec)?)
}
