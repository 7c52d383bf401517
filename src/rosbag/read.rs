//! The storage layer: every message of a bag, in order, with its channel; damage is a
//! [`Problem`], never a panic. A bag is a rosbag2 folder ([`Bag::open`] reads its
//! `metadata.yaml` and every storage file it lists, in order: a split recording is one
//! bag), a bare MCAP file ([`scan`]) or a bare sqlite3 file ([`scan_sqlite`]).
//!
//! MCAP:
//! A chunk is delivered whole or not at all: its records are decoded (and its CRC checked)
//! before any of its messages is handed on, so a damaged chunk is named by its position and
//! log-time range and skipped. Damage outside a chunk (a record whose length runs past the
//! end, a truncated file) ends the scan there: what came before is kept. A file without the
//! trailing magic (a recording cut off) is read up to where it stops.

use super::BagError;
use crate::dataset::read::ROSBAG2_METADATA;
use crate::dataset::{detect_input, DatasetError, InputKind, Problem};
use crate::limits;
use ::mcap::read::{ChunkReader, LinearReader, Options};
use ::mcap::records::Record;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use yaml_rust2::YamlLoader;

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

/// How a bag stores its messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Storage {
    /// MCAP (`rosbag2_storage_mcap`, the default from Iron on).
    Mcap,
    /// SQLite 3 (`rosbag2_storage_default_plugins`' `sqlite3`, `.db3`; Humble's default).
    Sqlite3,
}

impl Storage {
    /// rosbag2's `storage_identifier`.
    pub fn identifier(self) -> &'static str {
        match self {
            Self::Mcap => "mcap",
            Self::Sqlite3 => "sqlite3",
        }
    }
}

/// Largest storage file read (each file is read whole; `ros2 bag record --max-bag-size`
/// splits larger recordings into several).
pub const MAX_STORAGE_FILE_BYTES: u64 = 8 << 30;

/// A bag as it lies on disk: a rosbag2 folder (its storage files in `metadata.yaml`'s order)
/// or one bare MCAP or sqlite3 file.
#[derive(Debug, Clone)]
pub struct Bag {
    /// The path as given (the folder, or the file).
    pub path: PathBuf,
    /// The storage files, in the order their messages were recorded.
    pub files: Vec<(PathBuf, Storage)>,
    /// `metadata.yaml`'s `custom_data` (empty for a bare file).
    pub custom_data: BTreeMap<String, String>,
    /// `metadata.yaml`'s `version` (`None` for a bare file).
    pub rosbag2_version: Option<u64>,
}

/// Prefix of tagloop's keys in a rosbag2 folder's `custom_data` (the same keys as the MCAP
/// metadata record [`super::METADATA_NAME`]).
pub const CUSTOM_DATA_PREFIX: &str = "tagloop.";

fn invalid(path: &Path, reason: String) -> BagError {
    BagError::Invalid {
        path: path.to_path_buf(),
        reason,
    }
}

impl Bag {
    /// Opens `path` by its content ([`detect_input`]): a rosbag2 folder, a bare `.mcap` or a
    /// bare sqlite3 `.db3`. A EuRoC directory or anything else is refused by name.
    pub fn open(path: &Path) -> Result<Self, BagError> {
        match detect_input(path)? {
            InputKind::Mcap => Ok(Self::bare(path, Storage::Mcap)),
            InputKind::Sqlite3 => Ok(Self::bare(path, Storage::Sqlite3)),
            InputKind::Rosbag2Folder => Self::open_folder(path),
            InputKind::Euroc => Err(invalid(
                path,
                "is a EuRoC sequence directory, not a ROS 2 bag (export it with `tagloop export`)"
                    .into(),
            )),
        }
    }

    fn bare(path: &Path, storage: Storage) -> Self {
        Self {
            path: path.to_path_buf(),
            files: vec![(path.to_path_buf(), storage)],
            custom_data: BTreeMap::new(),
            rosbag2_version: None,
        }
    }

    fn open_folder(dir: &Path) -> Result<Self, BagError> {
        let meta_path = dir.join(ROSBAG2_METADATA);
        let text = limits::read_text(&meta_path).map_err(DatasetError::from)?;
        let field = |f: &str, reason: String| {
            BagError::Dataset(DatasetError::Field {
                path: meta_path.clone(),
                field: format!("rosbag2_bagfile_information.{f}"),
                reason,
            })
        };
        let docs = YamlLoader::load_from_str(&text).map_err(|e| {
            BagError::Dataset(DatasetError::Yaml {
                path: meta_path.clone(),
                line: e.marker().line(),
                message: e.info().to_string(),
            })
        })?;
        let info = docs
            .first()
            .map(|d| &d["rosbag2_bagfile_information"])
            .filter(|v| v.as_hash().is_some())
            .ok_or_else(|| {
                BagError::Dataset(DatasetError::MissingField {
                    path: meta_path.clone(),
                    field: "rosbag2_bagfile_information".into(),
                })
            })?;
        let version = info["version"]
            .as_i64()
            .and_then(|v| u64::try_from(v).ok())
            .ok_or_else(|| field("version", "missing or not a non-negative integer".into()))?;
        let id = info["storage_identifier"].as_str().ok_or_else(|| {
            field(
                "storage_identifier",
                "missing or not a string (mcap or sqlite3)".into(),
            )
        })?;
        let storage = match id {
            "mcap" => Storage::Mcap,
            "sqlite3" => Storage::Sqlite3,
            other => {
                return Err(field(
                    "storage_identifier",
                    format!("`{other}` is not a storage tagloop reads (mcap, sqlite3)"),
                ))
            }
        };
        for key in ["compression_mode", "compression_format"] {
            if let Some(v) = info[key].as_str() {
                if !(v.is_empty() || v.eq_ignore_ascii_case("none")) {
                    return Err(field(
                        key,
                        format!(
                            "`{v}`: compressed bags are not read (`ros2 bag decompress` or \
                             `ros2 bag convert` writes an uncompressed copy)"
                        ),
                    ));
                }
            }
        }
        let rel = info["relative_file_paths"]
            .as_vec()
            .ok_or_else(|| field("relative_file_paths", "missing or not a list".into()))?;
        if rel.is_empty() {
            return Err(field("relative_file_paths", "lists no storage file".into()));
        }
        let mut files = Vec::with_capacity(rel.len());
        for (i, r) in rel.iter().enumerate() {
            let name = r.as_str().ok_or_else(|| {
                field("relative_file_paths", format!("entry {i} is not a string"))
            })?;
            // rosbag2 writes names relative to the folder (older versions: with the folder's
            // own name in front); the file is in the folder either way.
            let file_name = Path::new(name).file_name().ok_or_else(|| {
                field(
                    "relative_file_paths",
                    format!("entry {i} `{name}` names no file"),
                )
            })?;
            let file = dir.join(file_name);
            let kind = match detect_input(&file) {
                Ok(k) => k,
                Err(DatasetError::Missing { .. }) => {
                    return Err(field(
                        "relative_file_paths",
                        format!("entry {i}: {} is missing", file.display()),
                    ))
                }
                Err(e) => return Err(e.into()),
            };
            let found = match kind {
                InputKind::Mcap => Storage::Mcap,
                InputKind::Sqlite3 => Storage::Sqlite3,
                _ => {
                    return Err(field(
                        "relative_file_paths",
                        format!("entry {i}: {} is not a storage file", file.display()),
                    ))
                }
            };
            if found != storage {
                return Err(field(
                    "storage_identifier",
                    format!(
                        "says {} but {} is {}",
                        storage.identifier(),
                        file.display(),
                        found.identifier()
                    ),
                ));
            }
            files.push((file, storage));
        }
        let mut custom_data = BTreeMap::new();
        if let Some(h) = info["custom_data"].as_hash() {
            for (k, v) in h {
                let (Some(k), Some(v)) = (k.as_str(), yaml_text(v)) else {
                    continue;
                };
                custom_data.insert(k.to_string(), v);
            }
        }
        Ok(Self {
            path: dir.to_path_buf(),
            files,
            custom_data,
            rosbag2_version: Some(version),
        })
    }

    /// Calls `f` for every message of every storage file, file after file. tagloop's keys of
    /// `custom_data` come back as a [`super::METADATA_NAME`] metadata entry.
    pub fn scan(&self, mut f: impl FnMut(RawMessage<'_>)) -> Result<ScanSummary, BagError> {
        let mut out = ScanSummary::default();
        let ours: BTreeMap<String, String> = self
            .custom_data
            .iter()
            .filter_map(|(k, v)| {
                k.strip_prefix(CUSTOM_DATA_PREFIX)
                    .map(|k| (k.to_string(), v.clone()))
            })
            .collect();
        if !ours.is_empty() {
            out.metadata.push((super::METADATA_NAME.to_string(), ours));
        }
        for (file, storage) in &self.files {
            let name = file.display().to_string();
            let s = match storage {
                Storage::Mcap => {
                    let buf = limits::read_capped(file, MAX_STORAGE_FILE_BYTES, "bag storage")
                        .map_err(DatasetError::from)?;
                    scan(&buf, &name, &mut f)
                }
                Storage::Sqlite3 => scan_sqlite(file, &name, &mut f),
            };
            out.metadata.extend(s.metadata);
            out.chunks += s.chunks;
            out.chunks_skipped += s.chunks_skipped;
            out.messages += s.messages;
            out.problems.extend(s.problems);
        }
        Ok(out)
    }
}

/// A YAML scalar as text (`custom_data` values are strings, but a hand-written file may
/// hold numbers).
fn yaml_text(v: &yaml_rust2::Yaml) -> Option<String> {
    use yaml_rust2::Yaml as Y;
    match v {
        Y::String(s) | Y::Real(s) => Some(s.clone()),
        Y::Integer(i) => Some(i.to_string()),
        Y::Boolean(b) => Some(b.to_string()),
        _ => None,
    }
}

/// `file:` URI of `path` for SQLite (`?` `#` `%` escaped).
fn sqlite_uri(path: &Path) -> String {
    let mut s = String::from("file:");
    for c in path.display().to_string().chars() {
        match c {
            '?' => s.push_str("%3f"),
            '#' => s.push_str("%23"),
            '%' => s.push_str("%25"),
            c => s.push(c),
        }
    }
    s.push_str("?immutable=1");
    s
}

/// Calls `f` for every message of the sqlite3 bag at `path` in log-time order (rosbag2's
/// `topics` and `messages` tables); damage is a [`Problem`].
pub fn scan_sqlite(path: &Path, file: &str, mut f: impl FnMut(RawMessage<'_>)) -> ScanSummary {
    use rusqlite::{Connection, OpenFlags};
    let mut out = ScanSummary::default();
    let problem = |reason: String| Problem {
        file: file.to_string(),
        line: None,
        reason,
    };
    // Read-only and immutable: no journal, no lock, nothing written next to the bag.
    let flags = OpenFlags::SQLITE_OPEN_READ_ONLY
        | OpenFlags::SQLITE_OPEN_URI
        | OpenFlags::SQLITE_OPEN_NO_MUTEX;
    let res: Result<(), rusqlite::Error> = (|| {
        let conn = Connection::open_with_flags(sqlite_uri(path), flags)?;
        let has_defs: bool = conn.query_row(
            "SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = 'message_definitions'",
            [],
            |r| r.get::<_, i64>(0).map(|n| n > 0),
        )?;
        let mut encodings: HashMap<String, String> = HashMap::new();
        if has_defs {
            let mut st = conn.prepare("SELECT topic_type, encoding FROM message_definitions")?;
            let rows =
                st.query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?)))?;
            for r in rows {
                let (t, e) = r?;
                encodings.insert(t, e);
            }
        }
        let mut channels: HashMap<i64, ChannelInfo> = HashMap::new();
        {
            let mut st = conn.prepare("SELECT id, name, type, serialization_format FROM topics")?;
            let rows = st.query_map([], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                    r.get::<_, String>(3)?,
                ))
            })?;
            for r in rows {
                let (id, topic, ty, ser) = r?;
                let schema_encoding = encodings
                    .get(&ty)
                    .cloned()
                    .unwrap_or_else(|| "ros2msg".into());
                channels.insert(
                    id,
                    ChannelInfo {
                        topic,
                        schema_name: ty,
                        schema_encoding,
                        message_encoding: ser,
                    },
                );
            }
        }
        let mut unknown: HashMap<i64, usize> = HashMap::new();
        let mut bad_rows = 0usize;
        let mut st =
            conn.prepare("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id")?;
        let mut rows = st.query([])?;
        while let Some(r) = rows.next()? {
            let (Ok(topic_id), Ok(t)) = (r.get::<_, i64>(0), r.get::<_, i64>(1)) else {
                bad_rows += 1;
                continue;
            };
            let Ok(data) = r.get_ref(2).and_then(|v| Ok(v.as_blob()?)) else {
                bad_rows += 1;
                continue;
            };
            let Ok(t) = u64::try_from(t) else {
                bad_rows += 1;
                continue;
            };
            match channels.get(&topic_id) {
                Some(c) => {
                    out.messages += 1;
                    f(RawMessage {
                        channel: c,
                        log_time_ns: t,
                        publish_time_ns: t,
                        data,
                    });
                }
                None => *unknown.entry(topic_id).or_default() += 1,
            }
        }
        if bad_rows > 0 {
            out.problems.push(problem(format!(
                "{bad_rows} rows of table `messages` have a negative timestamp or a \
                 non-integer topic_id, timestamp or non-blob data; skipped"
            )));
        }
        let mut unknown: Vec<_> = unknown.into_iter().collect();
        unknown.sort_unstable();
        for (id, n) in unknown {
            out.problems.push(problem(format!(
                "{n} messages on topic id {id}, which table `topics` does not list; skipped"
            )));
        }
        Ok(())
    })();
    if let Err(e) = res {
        out.problems.push(problem(format!(
            "not a readable sqlite3 bag (rosbag2 tables `topics` and `messages`): {e}"
        )));
    }
    out
}
