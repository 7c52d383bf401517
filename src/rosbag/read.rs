//! Every message of an MCAP file, in file order, with its channel; damage is a
//! [`Problem`], never a panic.
//!
//! A chunk is delivered whole or not at all: its records are decoded (and its CRC checked)
//! before any of its messages is handed on, so a damaged chunk is named by its position and
//! log-time range and skipped. Damage outside a chunk (a record whose length runs past the
//! end, a truncated file) ends the scan there: what came before is kept. A file without the
//! trailing magic (a recording cut off) is read up to where it stops.

use crate::dataset::Problem;
use ::mcap::read::{ChunkReader, LinearReader, Options};
use ::mcap::records::Record;
use std::collections::HashMap;

/// A channel as the messages need it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// The channel's topic name.
    pub topic: String,
    /// Schema name (`sensor_msgs/msg/Image`), empty without a schema.
    pub schema_name: String,
    /// Schema encoding (`ros2msg`), empty without a schema.
    pub schema_encoding: String,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
}

/// One message.
#[derive(Debug, Clone, Copy)]
pub struct RawMessage<'m> {
    /// The channel the message was published on.
    pub channel: &'m ChannelInfo,
    /// When the recorder logged it, ns since the epoch.
    pub log_time_ns: u64,
    /// When it was published, ns since the epoch.
    pub publish_time_ns: u64,
    /// The serialized message (CDR for ROS 2 bags).
    pub data: &'m [u8],
}

/// What [`scan`] found besides the messages.
#[derive(Debug, Clone, Default)]
pub struct ScanSummary {
    /// `(name, key -> value)` of every metadata record.
    pub metadata: Vec<(String, std::collections::BTreeMap<String, String>)>,
    /// Chunks found.
    pub chunks: usize,
    /// Damaged chunks skipped whole.
    pub chunks_skipped: usize,
    /// Messages handed on.
    pub messages: usize,
    /// What was damaged or skipped, and where.
    pub problems: Vec<Problem>,
}

#[derive(Default)]
struct Channels {
    schemas: HashMap<u16, (String, String)>,
    channels: HashMap<u16, ChannelInfo>,
}

impl Channels {
    fn schema(&mut self, id: u16, name: &str, encoding: &str) {
        self.schemas
            .insert(id, (name.to_string(), encoding.to_string()));
    }
    fn channel(&mut self, c: &::mcap::records::Channel) {
        let (schema_name, schema_encoding) =
            self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
        self.channels.insert(
            c.id,
            ChannelInfo {
                topic: c.topic.clone(),
                schema_name,
                schema_encoding,
                message_encoding: c.message_encoding.clone(),
            },
        );
    }
}

/// Calls `f` for every message of the MCAP file `buf` (`file` names it in problems).
pub fn scan(buf: &[u8], file: &str, mut f: impl FnMut(RawMessage<'_>)) -> ScanSummary {
    let mut out = ScanSummary::default();
    let problem = |reason: String| Problem {
        file: file.to_string(),
        line: None,
        reason,
    };
    let reader = match LinearReader::new_with_options(buf, Options::IgnoreEndMagic.into()) {
        Ok(r) => r,
        Err(e) => {
            out.problems.push(problem(format!("not an MCAP file: {e}")));
            return out;
        }
    };
    let mut ch = Channels::default();
    let mut unknown_channels: HashMap<u16, usize> = HashMap::new();
    // Schema, channel and message records, in or out of a chunk; `false` for other records.
    let mut basic = |ch: &mut Channels, rec: &Record<'_>, n: &mut usize| -> bool {
        match rec {
            Record::Schema { header, .. } => ch.schema(header.id, &header.name, &header.encoding),
            Record::Channel(c) => ch.channel(c),
            Record::Message { header, data } => match ch.channels.get(&header.channel_id) {
                Some(c) => {
                    *n += 1;
                    f(RawMessage {
                        channel: c,
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        data,
                    })
                }
                None => *unknown_channels.entry(header.channel_id).or_default() += 1,
            },
            _ => return false,
        }
        true
    };
    for rec in reader {
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                out.problems.push(problem(format!(
                    "damaged after chunk {} ({e}); the rest of the file is skipped",
                    out.chunks
                )));
                break;
            }
        };
        if basic(&mut ch, &rec, &mut out.messages) {
            continue;
        }
        match rec {
            Record::Metadata(m) => out.metadata.push((m.name, m.metadata)),
            Record::Chunk { header, data } => {
                out.chunks += 1;
                let (t0, t1) = (header.message_start_time, header.message_end_time);
                let reader = match ChunkReader::new(header, &data) {
                    Ok(r) => r,
                    Err(e) => {
                        out.chunks_skipped += 1;
                        out.problems.push(problem(format!(
                            "chunk {} (log time {t0}..{t1} ns): {e}; chunk skipped",
                            out.chunks
                        )));
                        continue;
                    }
                };
                // Decode the whole chunk first: its CRC is only known at its end.
                let mut records = Vec::new();
                let mut failed = None;
                for r in reader {
                    match r {
                        Ok(r) => records.push(r),
                        Err(e) => {
                            failed = Some(e);
                            break;
                        }
                    }
                }
                if let Some(e) = failed {
                    out.chunks_skipped += 1;
                    out.problems.push(problem(format!(
                        "chunk {} (log time {t0}..{t1} ns) is damaged: {e}; chunk skipped",
                        out.chunks
                    )));
                    continue;
                }
                for r in &records {
                    basic(&mut ch, r, &mut out.messages);
                }
            }
            Record::DataEnd(_) => break,
            _ => {}
        }
    }
    let mut unknown: Vec<_> = unknown_channels.into_iter().collect();
    unknown.sort_unstable();
    for (id, n) in unknown {
        out.problems.push(problem(format!(
            "{n} messages on channel {id}, which has no channel record; skipped"
        )));
    }
    out
}
