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
pub mod plots;
pub mod reference;
pub mod replay;
pub mod run;
pub mod score;
pub mod score_media;
pub mod sim;

use anyhow::Context;

/// Writes `value` as pretty JSON to `dir/name`; returns the path.
pub(crate) fn write_json(
    dir: &std::path::Path,
    name: &str,
    value: &impl serde::Serialize,
) -> anyhow::Result<std::path::PathBuf> {
    let path = dir.join(name);
    let json = serde_json::to_string_pretty(value).with_context(|| format!("encoding {name}"))?;
    std::fs::write(&path, json + "\n").with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}
