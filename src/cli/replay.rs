//! `skyframe replay FILE.mcap [--check] [--speed X]`: re-runs the loop on a
//! recording's input snapshots.
//!
//! `--live ADDR` serves the recording's view channels (camera, annotations,
//! transforms, scene, log) over the Foxglove WebSocket protocol as the
//! replay reaches them, paced at `--speed` (1, real time, unless given).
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
    /// Serve the recording's view channels over the Foxglove WebSocket protocol on IP:PORT
    /// (e.g. 127.0.0.1:8765) as the replay reaches them.
    #[arg(long, value_name = "ADDR")]
    live: Option<String>,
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
    let live = match &args.live {
        Some(address) => Some(super::live::start(address, "--live")?),
        None => None,
    };
    let mut views = match &live {
        Some(_) => Some(super::live::RecordedViews::open(&args.file)?),
        None => None,
    };
    // A live replay is watched: real time unless told otherwise.
    let speed = args.speed.or(live.as_ref().map(|_| 1.0));
    let mut live_error = None;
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
        if let Some(speed) = speed {
            // Pace on the recording's own tick times.
            let due = Duration::from_secs_f64(inputs.tick.t_s() / speed);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        if let (Some(views), Some(live)) = (&mut views, &live)
            && live_error.is_none()
            && let Err(error) = views.offer_until(inputs.tick.t_ns, live)
        {
            live_error = Some(error);
        }
    });
    bar.finish_and_clear();
    if let (Some(views), Some(live)) = (&mut views, live) {
        if live_error.is_none() {
            live_error = views.offer_until(u64::MAX, &live).err();
        }
        super::live::stop(live);
    }
    if let Some(error) = live_error {
        return Err(error.context("live view"));
    }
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
