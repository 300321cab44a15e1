//! What a domain declares about itself: its static description and its parameters. The domains
//! fill these in and the registry (`domain.rs`) hands them out, so both depend on this module and
//! not on each other.

use crate::{Rgb, Sprite};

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
