//! Replay: feed a recording's input snapshots back through a freshly built
//! loop logic and compare its outputs with the recorded ones, bit for bit.
//!
//! Contract: outputs match when their exact encodings (postcard, floats as
//! their IEEE bytes) are equal. The first tick that differs is named with the
//! first field that differs (a JSON path into the outputs). A recording that
//! is cut or damaged ends the replay with the reader's error, which names the
//! byte where it broke; the ticks before it have been checked.

use std::collections::VecDeque;
use std::io::Read;

use serde::Serialize;
use skyframe_recorder::reader::{DecodeError, RecordedMessage};
use skyframe_recorder::{LOOP_FORMAT_VERSION, ReadError, RecordingReader, channels, metadata};

use crate::logic::LoopLogic;
use skyframe_msgs::LoopInputs;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(transparent)]
    Decode(#[from] DecodeError),
    #[error(
        "recording has no `{0}` metadata: it was not written by `skyframe run` or `skyframe sim`"
    )]
    MissingMetadata(&'static str),
    #[error(
        "recording's loop format version is {found}, this skyframe reads {LOOP_FORMAT_VERSION}"
    )]
    Version { found: String },
    #[error("recording's tick {sequence} has outputs but no inputs (or the reverse)")]
    Unpaired { sequence: u32 },
    #[error("loop logic failed at tick {tick}: {source}")]
    Logic {
        tick: u64,
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("cannot encode the replayed outputs of tick {tick}: {reason}")]
    Encode { tick: u64, reason: String },
}

/// The first difference between recorded and replayed outputs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mismatch {
    pub tick: u64,
    pub t_ns: u64,
    /// A JSON path into the outputs, e.g. `command.roll_pct`; empty when the
    /// values print the same but their bits differ (a NaN payload).
    pub field: String,
    pub recorded: String,
    pub replayed: String,
}

impl std::fmt::Display for Mismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let field = if self.field.is_empty() {
            "(bits)"
        } else {
            &self.field
        };
        write!(
            f,
            "tick {} (t = {:.3} s): field `{}` recorded {} but replayed {}",
            self.tick,
            self.t_ns as f64 * 1e-9,
            field,
            self.recorded,
            self.replayed
        )
    }
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReplayReport {
    pub ticks: u64,
    /// The first mismatch, if any (the replay stops there).
    pub first_mismatch: Option<Mismatch>,
}

/// A recording opened for replay: its config read, its messages pending.
pub struct ReplaySource<R> {
    reader: RecordingReader<R>,
    pending: VecDeque<RecordedMessage>,
    config_toml: String,
}

impl<R: Read> ReplaySource<R> {
    /// Reads up to the first message, so the metadata written before it is
    /// known, and checks the format version.
    pub fn new(mut reader: RecordingReader<R>) -> Result<Self, ReplayError> {
        let mut pending = VecDeque::new();
        if let Some(first) = reader.next_message() {
            pending.push_back(first?);
        }
        let recording = reader
            .metadata()
            .get(metadata::RECORDING)
            .ok_or(ReplayError::MissingMetadata(metadata::RECORDING))?;
        let found = recording
            .get("loop_format_version")
            .cloned()
            .unwrap_or_default();
        if found != LOOP_FORMAT_VERSION {
            return Err(ReplayError::Version { found });
        }
        let config_toml = reader
            .metadata()
            .get(metadata::CONFIG)
            .and_then(|config| config.get("toml"))
            .cloned()
            .ok_or(ReplayError::MissingMetadata(metadata::CONFIG))?;
        Ok(Self {
            reader,
            pending,
            config_toml,
        })
    }

    /// The resolved config the recording was made with (TOML).
    pub fn config_toml(&self) -> &str {
        &self.config_toml
    }

    fn next_loop_message(&mut self) -> Option<Result<RecordedMessage, ReadError>> {
        loop {
            let message = match self.pending.pop_front() {
                Some(message) => Ok(message),
                None => self.reader.next_message()?,
            };
            match message {
                Ok(message)
                    if !matches!(
                        &*message.channel.topic,
                        channels::LOOP_INPUTS | channels::LOOP_OUTPUTS
                    ) => {}
                other => return Some(other),
            }
        }
    }

    /// The next tick's (inputs, recorded outputs message).
    fn next_tick(&mut self) -> Option<Result<(LoopInputs, RecordedMessage), ReplayError>> {
        let inputs = match self.next_loop_message()? {
            Ok(message) => message,
            Err(error) => return Some(Err(error.into())),
        };
        let outputs = match self.next_loop_message() {
            Some(Ok(message)) => message,
            Some(Err(error)) => return Some(Err(error.into())),
            None => {
                return Some(Err(ReplayError::Unpaired {
                    sequence: inputs.sequence,
                }));
            }
        };
        if &*inputs.channel.topic != channels::LOOP_INPUTS
            || &*outputs.channel.topic != channels::LOOP_OUTPUTS
            || inputs.sequence != outputs.sequence
        {
            return Some(Err(ReplayError::Unpaired {
                sequence: inputs.sequence,
            }));
        }
        Some(
            inputs
                .decode_exact::<LoopInputs>()
                .map(|decoded| (decoded, outputs))
                .map_err(ReplayError::from),
        )
    }

    /// Replays every tick through `logic`, calling `on_tick` with each
    /// tick's inputs after it was checked; stops at the first mismatch.
    pub fn replay<L: LoopLogic>(
        mut self,
        logic: &mut L,
        mut on_tick: impl FnMut(&LoopInputs),
    ) -> Result<ReplayReport, ReplayError> {
        let mut ticks = 0;
        while let Some(next) = self.next_tick() {
            let (inputs, recorded) = next?;
            let tick = inputs.tick.index;
            let replayed = logic.step(&inputs).map_err(|source| ReplayError::Logic {
                tick,
                source: Box::new(source),
            })?;
            let replayed_bytes =
                postcard::to_stdvec(&replayed).map_err(|error| ReplayError::Encode {
                    tick,
                    reason: error.to_string(),
                })?;
            ticks += 1;
            if replayed_bytes != recorded.data {
                let recorded_value: L::Outputs = recorded.decode_exact()?;
                let (field, recorded_text, replayed_text) =
                    first_difference(&recorded_value, &replayed);
                return Ok(ReplayReport {
                    ticks,
                    first_mismatch: Some(Mismatch {
                        tick,
                        t_ns: inputs.tick.t_ns,
                        field,
                        recorded: recorded_text,
                        replayed: replayed_text,
                    }),
                });
            }
            on_tick(&inputs);
        }
        Ok(ReplayReport {
            ticks,
            first_mismatch: None,
        })
    }
}

/// The first differing field of two values, as (JSON path, a, b).
pub fn first_difference<T: Serialize>(a: &T, b: &T) -> (String, String, String) {
    let to_json = |value: &T| serde_json::to_value(value).unwrap_or(serde_json::Value::Null);
    let (a, b) = (to_json(a), to_json(b));
    let mut path = Vec::new();
    match diff(&a, &b, &mut path) {
        Some((a, b)) => (path.join("."), a.to_string(), b.to_string()),
        None => (String::new(), a.to_string(), b.to_string()),
    }
}

fn diff<'a>(
    a: &'a serde_json::Value,
    b: &'a serde_json::Value,
    path: &mut Vec<String>,
) -> Option<(&'a serde_json::Value, &'a serde_json::Value)> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (key, value) in x {
                path.push(key.clone());
                match y.get(key) {
                    Some(other) => {
                        if let Some(found) = diff(value, other, path) {
                            return Some(found);
                        }
                    }
                    None => return Some((value, &Value::Null)),
                }
                path.pop();
            }
            None
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            for (i, (value, other)) in x.iter().zip(y).enumerate() {
                path.push(i.to_string());
                if let Some(found) = diff(value, other, path) {
                    return Some(found);
                }
                path.pop();
            }
            None
        }
        _ if a == b => None,
        _ => Some((a, b)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Inner {
        roll_pct: i8,
        values: Vec<f64>,
    }

    #[derive(Serialize)]
    struct Outer {
        phase: u8,
        command: Inner,
    }

    #[test]
    fn names_the_first_differing_field() {
        let a = Outer {
            phase: 3,
            command: Inner {
                roll_pct: 5,
                values: vec![1.0, 2.0],
            },
        };
        let b = Outer {
            phase: 3,
            command: Inner {
                roll_pct: 5,
                values: vec![1.0, 2.0000000000000004],
            },
        };
        let (field, recorded, replayed) = first_difference(&a, &b);
        assert_eq!(field, "command.values.1");
        assert_eq!(recorded, "2.0");
        assert_eq!(replayed, "2.0000000000000004");
    }
}
