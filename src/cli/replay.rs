//! `skyframe replay FILE.mcap [--check] [--speed X]`: re-runs the loop on a
//! recording's input snapshots.
//!
//! The logic is rebuilt from the config stored in the recording. With
//! `--check` it exits 0 only if every tick's outputs match the recorded ones
//! bit for bit, and otherwise names the first differing tick and field.
//! `--speed X` paces the replay at X times real time (default: as fast as
//! possible). A progress bar with ETA is drawn on a terminal (stderr), and
//! nothing when piped. A cut or damaged file fails with the byte where it
//! broke.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use skyframe_recorder::RecordingReader;
use skyframe_runtime::config::DaemonConfig;
use skyframe_runtime::mission::MissionLogic;
use skyframe_runtime::replay::ReplaySource;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording (from `skyframe run --record` or `skyframe sim --out`).
    file: PathBuf,
    /// Fail unless every output matches the recording bit for bit.
    #[arg(long)]
    check: bool,
    /// Pace the replay at this multiple of real time, in [1e-6, 1e6].
    #[arg(long)]
    speed: Option<f64>,
}

/// The `--speed` range. A tick time is a `u64` of nanoseconds (at most 1.8e10 s), so at
/// 1e-6 the pacing delay stays below 1.8e16 s, within `Duration` (1.8e19 s); slower than
/// 1e-6 (11.6 days of waiting per flight second) or faster than 1e6 (no pacing at all at
/// 30 ticks a second) is not a replay anyone means.
const MIN_SPEED: f64 = 1e-6;
const MAX_SPEED: f64 = 1e6;

pub fn run(args: ReplayArgs) -> Result<()> {
    if let Some(speed) = args.speed
        && !(MIN_SPEED..=MAX_SPEED).contains(&speed)
    {
        bail!("--speed must be in [{MIN_SPEED:e}, {MAX_SPEED:e}], got {speed:?}");
    }
    let reader = RecordingReader::open(&args.file)?;
    let length = std::fs::metadata(&args.file).map(|m| m.len()).unwrap_or(0);
    let source = ReplaySource::new(reader)
        .with_context(|| format!("cannot replay {}", args.file.display()))?;
    let config = DaemonConfig::from_toml_str(source.config_toml())
        .context("the recording's config is invalid for this skyframe")?;
    let mut logic = MissionLogic::new(config.mission_spec()?)?;

    // The tick count is not known before the end; the mission's time cap is.
    let expected_ticks = (config.mission.max_mission_s * 30.0).ceil() as u64;
    let bar = ProgressBar::new(expected_ticks);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos} ticks (ETA {eta}) {msg}",
        )
        .context("progress bar template")?,
    );
    bar.set_message(format!("{} bytes", length));
    let start = Instant::now();
    let report = source.replay(&mut logic, |inputs| {
        bar.set_position(inputs.tick.index + 1);
        if let Some(speed) = args.speed {
            // Pace on the recording's own tick times.
            let due = Duration::from_secs_f64(inputs.tick.t_s() / speed);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
    });
    bar.finish_and_clear();
    let report = report.with_context(|| format!("replay of {} failed", args.file.display()))?;
    let elapsed_s = start.elapsed().as_secs_f64();
    let flight_s = report.ticks as f64 / 30.0;
    match &report.first_mismatch {
        Some(mismatch) if args.check => bail!("outputs differ from the recording at {mismatch}"),
        Some(mismatch) => println!(
            "replayed {} ticks; first difference: {mismatch}",
            report.ticks
        ),
        None => println!(
            "replayed {} ticks ({flight_s:.1} s of flight) in {elapsed_s:.3} s ({:.0}x real time){}",
            report.ticks,
            flight_s / elapsed_s.max(1e-9),
            if args.check {
                ": every output matches bit for bit"
            } else {
                ""
            }
        ),
    }
    Ok(())
}
