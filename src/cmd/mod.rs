//! The subcommands of `orla`, one module each.

pub mod bench;
pub mod envs;
mod images;
pub mod train;
