//! `skyframe run --config FILE [--record FILE] [--lockstep] [--max-ticks N]
//! [--measure-jitter SECONDS]`: the daemon.
//!
//! Flies the config's backend (`sim`) in real time over iceoryx2, records to
//! `--record` or the config's `[recorder] path`, tells systemd when it is
//! ready and feeds its watchdog from the loop; SIGTERM lands, then exits.
//! `--lockstep` runs the same loop on the simulated clock, as fast as the CPU
//! allows (its loop outputs equal the real-time run's). `--measure-jitter S`
//! runs S seconds in real time and prints the tick period jitter and the loop
//! compute percentiles instead of flying to the end. With `[live] address`
//! set it serves the live view there (docs/runtime.md "Live view") and prints
//! its URL first and its counts and frame latency at the end. A recorded
//! flight also writes `<recording stem>-summary.json` beside the recording:
//! ticks, final phase, the outcome, the photo's facts and where each photo
//! was saved (or why not).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use skyframe_msgs::Tick;
use skyframe_runtime::config::DaemonConfig;
use skyframe_runtime::daemon::{FlyOptions, fly};
use skyframe_runtime::live::LiveView;

#[derive(Debug, Args)]
pub struct RunArgs {
    /// The daemon's config (skyframe.toml).
    #[arg(long)]
    config: PathBuf,
    /// Record the flight to this MCAP file (overrides `[recorder] path`).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Run on the simulated clock instead of real time.
    #[arg(long)]
    lockstep: bool,
    /// Stop after this many ticks (30 a second).
    #[arg(long)]
    max_ticks: Option<u64>,
    /// Run this many seconds (1 to 86400) in real time and print timing percentiles.
    #[arg(long, value_name = "SECONDS")]
    measure_jitter: Option<u64>,
}

/// A run that ended without its photo (take-off refused, a failsafe
/// landing, a run cut short): the outcome line. `skyframe` exits with
/// [`NoPhoto::EXIT_CODE`], which the systemd unit does not restart on (a
/// restart would take off again).
#[derive(Debug)]
pub struct NoPhoto(pub String);

impl NoPhoto {
    pub const EXIT_CODE: u8 = 3;
}

impl std::fmt::Display for NoPhoto {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for NoPhoto {}

/// The longest `--measure-jitter`, seconds: a day, far beyond any timing run, and small
/// enough that its tick count (× 30) cannot overflow.
const MAX_MEASURE_JITTER_S: u64 = 86_400;

/// The `p`-th percentile (0–100) of `values`, by nearest rank.
fn percentile(values: &mut [f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * values.len() as f64).ceil() as usize;
    values[rank.clamp(1, values.len()) - 1]
}

pub fn run(args: RunArgs) -> Result<()> {
    if let Some(seconds) = args.measure_jitter
        && !(1..=MAX_MEASURE_JITTER_S).contains(&seconds)
    {
        bail!("--measure-jitter must be in 1..={MAX_MEASURE_JITTER_S} seconds, got {seconds}");
    }
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("cannot read config {}", args.config.display()))?;
    let config = DaemonConfig::from_toml_str(&text)
        .with_context(|| format!("config {} is invalid", args.config.display()))?;
    if args.lockstep && args.measure_jitter.is_some() {
        bail!("--measure-jitter needs real time; drop --lockstep");
    }
    let max_ticks = match args.measure_jitter {
        Some(seconds) => Some(seconds * Tick::RATE_HZ),
        None => args.max_ticks,
    };
    let record = config.record_path(args.record.clone());
    let live = match config.live.socket_addr() {
        Some(_) => Some(super::live::start(&config.live.address, "[live] address")?),
        None => None,
    };
    let flown = fly(
        &config,
        &FlyOptions {
            record: record.clone(),
            real_time: !args.lockstep,
            systemd: !args.lockstep,
            max_ticks,
            stop: None,
            run_past_finish: args.measure_jitter.is_some(),
            live: live.as_ref().map(LiveView::handle),
            // A lockstep flight watched live is paced in real time, as `sim --live`.
            paced: args.lockstep && live.is_some(),
        },
    );
    if let Some(live) = live {
        super::live::stop(live);
    }
    let summary = flown.context("the loop stopped with an error")?;

    if args.measure_jitter.is_some() {
        let nominal_ns = 1e9 / Tick::RATE_HZ as f64;
        let mut jitter_ms: Vec<f64> = summary
            .wake_ns
            .windows(2)
            .map(|w| ((w[1] as f64 - w[0] as f64) - nominal_ns).abs() * 1e-6)
            .collect();
        let mut compute_ms: Vec<f64> = summary
            .compute_ns
            .iter()
            .map(|&ns| ns as f64 * 1e-6)
            .collect();
        println!(
            "ticks {}  deadline misses {}",
            summary.ticks, summary.deadline_misses
        );
        println!(
            "tick period jitter |period - 33.333 ms|: p50 {:.3} ms  p99 {:.3} ms  max {:.3} ms",
            percentile(&mut jitter_ms, 50.0),
            percentile(&mut jitter_ms, 99.0),
            percentile(&mut jitter_ms, 100.0)
        );
        println!(
            "loop compute: p50 {:.3} ms  p99 {:.3} ms  max {:.3} ms",
            percentile(&mut compute_ms, 50.0),
            percentile(&mut compute_ms, 99.0),
            percentile(&mut compute_ms, 100.0)
        );
    } else {
        println!(
            "flew {} ticks ({:.1} s), final phase {:?}, {} deadline misses{}",
            summary.ticks,
            Tick::at_index(summary.ticks).t_s(),
            summary.final_phase,
            summary.deadline_misses,
            match &record {
                Some(path) => format!(", recorded to {}", path.display()),
                None => String::new(),
            }
        );
    }
    for photo in &summary.photos {
        match &photo.result {
            Ok(stored) => {
                for file in stored {
                    println!(
                        "photo saved to {} ({} bytes, {:.0} ms after the drone took it; metadata {}.json)",
                        file.path.display(),
                        file.bytes,
                        photo.event_to_saved_ms,
                        file.path.display()
                    );
                }
            }
            Err(error) => eprintln!(
                "photo not downloaded: {error} (the flight went on; `skyframe fetch-photos --config {}` tries again)",
                args.config.display()
            ),
        }
    }
    if let (Some(path), None) = (&record, args.measure_jitter) {
        let written = write_summary(path, &args, &summary)?;
        println!("summary: {}", written.display());
    }
    // Every run ends with its outcome; a run without a photo fails, except
    // a stop someone asked for (SIGTERM from systemd is not a failure) and a
    // timing run (it measures the loop, not the mission).
    match summary.outcome {
        Some(outcome)
            if outcome.photo_taken || summary.stop_requested || args.measure_jitter.is_some() =>
        {
            println!("{}", outcome.line);
        }
        Some(outcome) => return Err(NoPhoto(outcome.line).into()),
        None => {}
    }
    Ok(())
}

/// Writes `<recording stem>-summary.json` beside the recording: what the
/// flight did and where its photos went (the simulator's `summary.json` is
/// the same idea for `skyframe sim`).
fn write_summary(
    recording: &Path,
    args: &RunArgs,
    summary: &skyframe_runtime::runner::RunSummary,
) -> Result<PathBuf> {
    let stem = recording
        .file_stem()
        .map_or_else(|| "flight".into(), |s| s.to_string_lossy());
    let dir = match recording.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    };
    let mut saved = Vec::new();
    let mut errors = Vec::new();
    for photo in &summary.photos {
        match &photo.result {
            Ok(stored) => saved.extend(stored.iter().map(|file| {
                serde_json::json!({
                    "path": file.path,
                    "metadata": format!("{}.json", file.path.display()),
                    "bytes": file.bytes,
                    "sha256": file.sha256,
                    "event_to_saved_ms": photo.event_to_saved_ms,
                })
            })),
            Err(error) => errors.push(error.clone()),
        }
    }
    let outcome = summary.outcome.as_ref();
    let value = serde_json::json!({
        "config": args.config,
        "recording": recording,
        "lockstep": args.lockstep,
        "ticks": summary.ticks,
        "flight_time_s": Tick::at_index(summary.ticks).t_s(),
        "final_phase": format!("{:?}", summary.final_phase),
        "deadline_misses": summary.deadline_misses,
        "stop_requested": summary.stop_requested,
        "photo_taken": outcome.is_some_and(|o| o.photo_taken),
        "outcome": outcome.map(|o| o.line.clone()),
        "photo": outcome.and_then(|o| o.photo.clone()),
        "photos": saved,
        "photo_errors": errors,
    });
    super::write_json(dir, &format!("{stem}-summary.json"), &value)
}

#[cfg(test)]
mod tests {
    use super::percentile;

    #[test]
    fn nearest_rank_percentiles() {
        let mut values: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&mut values, 50.0), 50.0);
        assert_eq!(percentile(&mut values, 99.0), 99.0);
        assert_eq!(percentile(&mut values, 100.0), 100.0);
        assert!(percentile(&mut [], 50.0).is_nan());
    }
}
