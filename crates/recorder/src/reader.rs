//! The streaming MCAP reader replay uses.
//!
//! Contract: reads a recording front to back from any `Read`, with memory
//! bounded by the largest chunk; yields every message of every complete,
//! CRC-valid chunk, in file order, with its channel's topic; collects the
//! metadata records as it passes them. It never panics on bad bytes: a cut
//! file gives every message before the cut and then
//! [`ReadError::Truncated`]; damaged bytes give [`ReadError::Corrupt`]. Both
//! name the byte offset reading had reached and how many messages came before.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::de::DeserializeOwned;

/// The most the reader buffers for one read request (the reader asks again
/// for the rest).
const MAX_READ_BYTES: usize = 1024 * 1024;
/// The largest record (and decompressed chunk) accepted: far above what the
/// recorder writes, low enough that a corrupt length cannot exhaust memory.
const RECORD_LIMIT_BYTES: usize = 256 * 1024 * 1024;

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot open recording {path}: {source}")]
    Open {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot read recording at byte {offset}: {source}")]
    Io { offset: u64, source: std::io::Error },
    #[error(
        "recording is truncated: it ends at byte {offset} in the middle of a record or before its footer, after {messages_read} complete messages{}",
        last_time(*last_log_time_ns)
    )]
    Truncated {
        offset: u64,
        messages_read: u64,
        last_log_time_ns: Option<u64>,
    },
    #[error(
        "recording is corrupt in the record ending at or before byte {offset}, after {messages_read} complete messages{}: {source}",
        last_time(*last_log_time_ns)
    )]
    Corrupt {
        offset: u64,
        messages_read: u64,
        last_log_time_ns: Option<u64>,
        source: mcap::McapError,
    },
    #[error(
        "recording is corrupt at byte {offset}: a message names channel {channel_id}, which no channel record defined"
    )]
    UnknownChannel { offset: u64, channel_id: u16 },
    #[error(
        "recording is corrupt at byte {offset}: an attachment record, which skyframe never writes"
    )]
    UnexpectedAttachment { offset: u64 },
}

fn last_time(t_ns: Option<u64>) -> String {
    match t_ns {
        Some(t_ns) => format!(" (the last at t = {:.3} s)", t_ns as f64 * 1e-9),
        None => String::new(),
    }
}

/// A message that does not decode as the loop type it should be.
#[derive(Debug, thiserror::Error)]
#[error("message {sequence} on `{topic}` at t = {t_ns} ns does not decode: {source}")]
pub struct DecodeError {
    pub topic: Arc<str>,
    pub sequence: u32,
    pub t_ns: u64,
    pub source: postcard::Error,
}

/// A channel as its record declared it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    pub topic: Arc<str>,
    pub message_encoding: String,
    /// The schema's name, `None` for a schemaless channel.
    pub schema_name: Option<String>,
    pub metadata: BTreeMap<String, String>,
}

/// One message read back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedMessage {
    pub channel: Arc<ChannelInfo>,
    pub sequence: u32,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

impl RecordedMessage {
    /// The message as the exact (postcard) value the loop channels hold.
    pub fn decode_exact<T: DeserializeOwned>(&self) -> Result<T, DecodeError> {
        postcard::from_bytes(&self.data).map_err(|source| DecodeError {
            topic: self.channel.topic.clone(),
            sequence: self.sequence,
            t_ns: self.log_time_ns,
            source,
        })
    }
}

/// Reads a recording front to back; an iterator of messages.
pub struct RecordingReader<R> {
    input: R,
    reader: LinearReader,
    /// Bytes handed to the MCAP reader so far.
    offset: u64,
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    messages_read: u64,
    last_log_time_ns: Option<u64>,
    /// Set after the first error: the iterator then ends.
    failed: bool,
}

impl RecordingReader<std::io::BufReader<std::fs::File>> {
    /// Opens a recording file.
    #[expect(
        clippy::disallowed_methods,
        reason = "the recorder owns the MCAP files"
    )]
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let open_error = |source| ReadError::Open {
            path: path.display().to_string(),
            source,
        };
        let file = std::fs::File::open(path).map_err(open_error)?;
        Ok(Self::new(std::io::BufReader::new(file)))
    }
}

impl<R: Read> RecordingReader<R> {
    /// Reads a recording from any byte source.
    pub fn new(input: R) -> Self {
        let options = LinearReaderOptions::default()
            .with_emit_chunks(false)
            // Check a chunk's CRC before yielding any of its records, so a
            // damaged chunk yields nothing rather than garbage.
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LIMIT_BYTES);
        Self {
            input,
            reader: LinearReader::new_with_options(options),
            offset: 0,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            metadata: BTreeMap::new(),
            messages_read: 0,
            last_log_time_ns: None,
            failed: false,
        }
    }

    /// The metadata records read so far, by name. skyframe writes them
    /// before any message, so they are all here once a message was read.
    pub fn metadata(&self) -> &BTreeMap<String, BTreeMap<String, String>> {
        &self.metadata
    }

    /// The channels declared so far, by id.
    pub fn channels(&self) -> impl Iterator<Item = &Arc<ChannelInfo>> {
        self.channels.values()
    }

    /// Reads up to the first message (or the end), so that the metadata
    /// written before it is available; returns that message, if any.
    pub fn next_message(&mut self) -> Option<Result<RecordedMessage, ReadError>> {
        if self.failed {
            return None;
        }
        let result = self.advance();
        if matches!(result, Some(Err(_))) {
            self.failed = true;
        }
        result
    }

    fn corrupt(&self, source: mcap::McapError) -> ReadError {
        if matches!(source, mcap::McapError::UnexpectedEof) {
            ReadError::Truncated {
                offset: self.offset,
                messages_read: self.messages_read,
                last_log_time_ns: self.last_log_time_ns,
            }
        } else {
            ReadError::Corrupt {
                offset: self.offset,
                messages_read: self.messages_read,
                last_log_time_ns: self.last_log_time_ns,
                source,
            }
        }
    }

    fn advance(&mut self) -> Option<Result<RecordedMessage, ReadError>> {
        loop {
            let event = match self.reader.next_event()? {
                Ok(event) => event,
                Err(error) => return Some(Err(self.corrupt(error))),
            };
            let (opcode, body) = match event {
                LinearReadEvent::ReadRequest(need) => {
                    let want = need.clamp(1, MAX_READ_BYTES);
                    let buffer = self.reader.insert(want);
                    let read = match read_retrying(&mut self.input, buffer) {
                        Ok(read) => read,
                        Err(source) => {
                            return Some(Err(ReadError::Io {
                                offset: self.offset,
                                source,
                            }));
                        }
                    };
                    self.reader.notify_read(read);
                    self.offset += read as u64;
                    continue;
                }
                LinearReadEvent::Record { data, opcode } => (opcode, data),
            };
            // mcap's attachment parser slices its body unchecked; skyframe
            // never writes attachments, so one is damage, not data.
            if opcode == mcap::records::op::ATTACHMENT {
                return Some(Err(ReadError::UnexpectedAttachment {
                    offset: self.offset,
                }));
            }
            let record = match mcap::parse_record(opcode, body) {
                Ok(record) => record,
                Err(error) => return Some(Err(self.corrupt(error))),
            };
            match record {
                Record::Schema { header, .. } => {
                    self.schemas.insert(header.id, header.name);
                }
                Record::Channel(channel) => {
                    let schema_name = self.schemas.get(&channel.schema_id).cloned();
                    self.channels.insert(
                        channel.id,
                        Arc::new(ChannelInfo {
                            topic: channel.topic.into(),
                            message_encoding: channel.message_encoding,
                            schema_name,
                            metadata: channel.metadata,
                        }),
                    );
                }
                Record::Metadata(metadata) => {
                    self.metadata.insert(metadata.name, metadata.metadata);
                }
                Record::Message { header, data } => {
                    let Some(channel) = self.channels.get(&header.channel_id) else {
                        return Some(Err(ReadError::UnknownChannel {
                            offset: self.offset,
                            channel_id: header.channel_id,
                        }));
                    };
                    self.messages_read += 1;
                    self.last_log_time_ns = Some(header.log_time);
                    return Some(Ok(RecordedMessage {
                        channel: channel.clone(),
                        sequence: header.sequence,
                        log_time_ns: header.log_time,
                        data: data.into_owned(),
                    }));
                }
                // Indexes, statistics, footers: the summary is for seeking
                // readers; a front-to-back read does not need it.
                _ => {}
            }
        }
    }
}

impl<R: Read> Iterator for RecordingReader<R> {
    type Item = Result<RecordedMessage, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_message()
    }
}

/// `read`, retried on `Interrupted`.
fn read_retrying(input: &mut impl Read, buffer: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match input.read(buffer) {
            Err(error) if error.kind() == std::io::ErrorKind::Interrupted => continue,
            other => return other,
        }
    }
}
