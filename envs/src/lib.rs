//! # orla-envs: the five domains of ORLA (paper §4)
//!
//! Each domain is a parameterised family of environments named by a spec string
//! (`column-balls:balls=4,columns=random`, see [`EnvSpec`]). An instance is seeded per episode,
//! renders an RGB u8 frame on a fixed background with no grid lines ([`Env::render`]), lists the gold
//! objects (type, centre, box) of every frame ([`Env::objects`]) and ships a scripted oracle that
//! reads the gold state ([`Env::oracle_action`]). Oracle and uniform-random returns ([`baseline`])
//! are the two ends of the normalised score every later result is reported in; [`stats::median`]
//! is the one median the workspace uses.
//!
//! Any Gymnasium environment, OCAtari's and HackAtari's Atari games included, is an instance too
//! (`gym:ID`, `ocatari:GAME`, `hackatari:GAME`): it runs in a Python process behind the same
//! [`Env`] trait ([`external`]).
//!
//! This crate depends on neither candle nor zenoh: it is plain, fast, deterministic Rust, so that it
//! can be used from the learner, the actors, the extractor's data collection and the tests alike.
//!
//! Where the paper is silent (sizes, speeds, colours, step limits, action sets) the choices are
//! documented in each domain's module ([`balls`], [`navigation`], [`pizza`]) and are parameters of
//! the spec string.

pub mod balls;
pub mod baseline;
mod domain;
mod env;
pub mod external;
mod frame;
mod info;
pub mod navigation;
pub mod pizza;
mod spec;
pub mod stats;
pub mod symbolic;

pub use domain::{make, make_str, Domain};
pub use env::{Env, EnvError, Step};
pub use frame::{draw_objects, BBox, Frame, FrameSize, GoldObject, Rgb, Shape, Sprite};
pub use info::{DomainInfo, ParamDoc};
pub use spec::{EnvSpec, Params, SpecError};
