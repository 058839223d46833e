//! One module per subcommand. Each declares its clap arguments and a `run`
//! that wires library crates; none holds algorithm code.

pub mod emulate;
pub mod locate;
pub mod node;
pub mod plan;
pub mod replay;
pub mod run;
pub mod score;
pub mod score_media;
pub mod sim;
