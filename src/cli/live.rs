//! The live view on the command line (`[live] address` of `skyframe run`,
//! `--live ADDR` of `sim` and `replay`): start it, say where, stream a
//! recording's view channels into it (replay), say what it did.

use std::iter::Peekable;
use std::path::Path;

use anyhow::{Context, Result};
use skyframe_recorder::live::{LiveStats, parse_address};
use skyframe_recorder::{RecordingReader, ViewMessage, ViewTopic};
use skyframe_runtime::live::LiveView;

/// Starts the live view on `address` (`IP:PORT`; `what` names the flag or
/// key in errors) and prints its URL on stderr.
pub fn start(address: &str, what: &str) -> Result<LiveView> {
    let socket = parse_address(address).with_context(|| what.to_string())?;
    let live = LiveView::start(socket).with_context(|| what.to_string())?;
    eprintln!("live view: {} (Foxglove: Open connection)", live.url());
    Ok(live)
}

/// Stops the live view and prints what it did, and the frames' capture →
/// send latency.
pub fn stop(live: LiveView) {
    let clients_at_end = live.client_count();
    print_stats(&live.stop(), clients_at_end);
}

fn print_stats(stats: &LiveStats, clients_at_end: usize) {
    println!(
        "live view: {} messages sent, {} dropped of {} offered, {} client(s) connected at the end",
        stats.sent, stats.dropped, stats.offered, clients_at_end
    );
    let ms = |value: Option<f64>| value.map_or("-".to_string(), |ms| format!("{ms:.3} ms"));
    if !stats.frame_latency_ns.is_empty() {
        println!(
            "live frame latency capture -> send: p50 {}  p99 {}  max {}  ({} frames; of it after the recorder took the frame: p50 {}  max {})",
            ms(stats.frame_latency_percentile_ms(50.0)),
            ms(stats.frame_latency_percentile_ms(99.0)),
            ms(stats.frame_latency_percentile_ms(100.0)),
            stats.frame_latency_ns.len(),
            ms(stats.frame_since_taken_percentile_ms(50.0)),
            ms(stats.frame_since_taken_percentile_ms(100.0)),
        );
    }
}

/// A recording's view-channel messages, handed to a live view in log-time
/// order as the replay reaches them.
pub struct RecordedViews {
    messages: Peekable<RecordingReader<std::io::BufReader<std::fs::File>>>,
}

impl RecordedViews {
    pub fn open(path: &Path) -> Result<Self> {
        let reader = RecordingReader::open(path)?;
        Ok(Self {
            messages: reader.peekable(),
        })
    }

    /// Offers every view message logged at or before `t_ns` (the file's
    /// order: the recorder wrote them tick by tick).
    pub fn offer_until(&mut self, t_ns: u64, live: &LiveView) -> Result<()> {
        let feed = live.handle().feed();
        while let Some(next) = self
            .messages
            .next_if(|message| message.as_ref().map_or(true, |m| m.log_time_ns <= t_ns))
        {
            let message = next.context("reading the recording's view channels")?;
            if let Some(topic) = ViewTopic::from_topic(&message.channel.topic) {
                feed.offer(ViewMessage {
                    topic,
                    t_ns: message.log_time_ns,
                    data: message.data,
                });
            }
        }
        Ok(())
    }
}
