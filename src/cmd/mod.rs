//! The subcommands of `orla`, one module each.

pub mod bench;
pub mod cluster;
pub mod curves;
pub mod envs;
pub mod extractor;
mod flags;
mod images;
pub mod keys;
mod print;
pub mod report;
mod signals;
pub mod sweep;
pub mod train;
pub mod watch;
