//! One module per subcommand. Each declares its clap arguments and a `run`
//! that wires library crates; none holds algorithm code.

#![allow(clippy::disallowed_methods)] // the CLI is a shell: it owns the files, the terminal and the clock it reports with

pub mod emulate;
pub mod fetch_photos;
pub mod live;
pub mod locate;
pub mod marker;
pub mod node;
pub mod plan;
pub mod reference;
pub mod replay;
pub mod run;
pub mod score;
pub mod score_media;
pub mod sim;
