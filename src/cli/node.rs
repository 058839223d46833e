//! `skyframe node perception|slam --config FILE [--instance NAME]`: one of
//! the loop's heavy nodes as its own process.
//!
//! Runs the node the config's `[perception]` or `[slam]` table describes on
//! the bus of `[runtime] instance` (or `--instance`), the same services a
//! thread of `skyframe run` would use, until SIGTERM or SIGINT; then prints
//! what it did. The table must say `enabled = true` and
//! `run_as = "process"`: then `skyframe run` leaves the node's topic to this
//! process instead of starting a thread or publishing the simulator's model.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use skyframe_runtime::bus::valid_instance;
use skyframe_runtime::config::DaemonConfig;
use skyframe_runtime::nodes::{
    BesideLoop, NodeCounters, PerceptionNode, RunAs, SlamNode, run_until_stopped,
};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum NodeName {
    /// Camera frames → person detections.
    Perception,
    /// Camera frames and telemetry → the body's pose (marker, visual odometry, filter).
    Slam,
}

#[derive(Debug, Args)]
pub struct NodeArgs {
    /// Which node to run.
    #[arg(value_enum)]
    name: NodeName,
    /// The daemon's config (skyframe.toml).
    #[arg(long)]
    config: PathBuf,
    /// Join this instance's topics instead of `[runtime] instance`.
    #[arg(long)]
    instance: Option<String>,
}

fn check_table(name: &str, enabled: bool, run_as: RunAs) -> Result<()> {
    if !enabled || run_as != RunAs::Process {
        bail!(
            "[{name}] must say enabled = true and run_as = \"process\", so that `skyframe run` leaves its topic to this process"
        );
    }
    Ok(())
}

pub fn run(args: NodeArgs) -> Result<()> {
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("cannot read config {}", args.config.display()))?;
    let config = DaemonConfig::from_toml_str(&text)
        .with_context(|| format!("config {} is invalid", args.config.display()))?;
    let instance = args.instance.unwrap_or(config.runtime.instance);
    if !valid_instance(&instance) {
        bail!("--instance {instance:?}: must be 1-64 characters of A-Z a-z 0-9 _ -");
    }
    let counters = NodeCounters::default();
    // Never set: the process stops on SIGTERM/SIGINT, which the bus watches.
    let stop = AtomicBool::new(false);
    let (label, status) = match args.name {
        NodeName::Perception => {
            check_table(
                "perception",
                config.perception.enabled,
                config.perception.run_as,
            )?;
            let (detector, tracker) = PerceptionNode::from_config(&config.perception)
                .context("cannot start the perception node")?;
            let (mut node, status) = PerceptionNode::new(&instance, detector, tracker)
                .context("cannot start the perception node")?;
            (
                node.name(),
                run_until_stopped(&mut node, &status, &counters, &stop, true),
            )
        }
        NodeName::Slam => {
            check_table("slam", config.slam.enabled, config.slam.run_as)?;
            let camera = config
                .slam
                .camera_model()
                .context("cannot start the slam node")?;
            let (mut node, status) = SlamNode::new(
                &instance,
                config.slam.tracker,
                config.slam.markers.clone(),
                camera,
            )
            .context("cannot start the slam node")?;
            (
                node.name(),
                run_until_stopped(&mut node, &status, &counters, &stop, true),
            )
        }
    };
    let status = status.with_context(|| format!("the {label} node stopped with an error"))?;
    println!(
        "{label} on instance {instance}: {} frames received, {} results published, {} stale frames dropped, {} frame errors",
        status.frames_received,
        status.results_published,
        status.frames_dropped,
        status.frame_errors
    );
    Ok(())
}
