//! The registry of domains: names, static descriptions, train and test suites, and construction.

use crate::{Env, EnvSpec, Rgb, SpecError, Sprite};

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

/// One declared parameter of a domain.
#[derive(Debug, Clone, Copy)]
pub struct ParamDoc {
    /// The key in a spec string.
    pub key: &'static str,
    /// The default, as text.
    pub default: &'static str,
    /// What it means and which values it takes.
    pub doc: &'static str,
}

/// The static description of a domain.
#[derive(Debug)]
pub struct DomainInfo {
    /// The name used in spec strings.
    pub name: &'static str,
    /// One line on what the domain tests.
    pub summary: &'static str,
    /// Action names, by index.
    pub action_names: &'static [&'static str],
    /// Object type names, by type id.
    pub type_names: &'static [&'static str],
    /// The type id of the object the agent moves (the paddle, the robot): what agent-relative node
    /// features are measured from (`symbolic::GraphConfig::relative_to`).
    pub agent_type: u8,
    /// How each type is drawn, by type id.
    pub sprites: &'static [Sprite],
    /// The fixed background colour.
    pub background: Rgb,
    /// Declared parameters (every other key is refused).
    pub params: &'static [ParamDoc],
    /// The instances a policy trains on, as spec strings (possibly of another domain: Diagonal-Balls
    /// is tested on a policy trained on Column-Balls).
    pub train_suite: &'static [&'static str],
    /// The unseen instances of the zero-shot test, as spec strings.
    pub test_suite: &'static [&'static str],
}

/// The `width` and `height` parameters every domain takes.
pub(crate) const FRAME_PARAMS: [ParamDoc; 2] = [
    ParamDoc {
        key: "width",
        default: "48",
        doc: "frame width in pixels, a multiple of 16",
    },
    ParamDoc {
        key: "height",
        default: "48",
        doc: "frame height in pixels, a multiple of 16",
    },
];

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
