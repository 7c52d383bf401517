//! Monte Carlo results as Parquet (cargo feature `parquet`): one part file per shard, one row
//! per run, and the merge of a directory of parts with its summary.
//!
//! Consumes [`RunOutcome`]s and the batch's [`PartMeta`]; produces `part-IIIII-of-KKKKK.parquet`
//! files (zstd) whose columns are `run_index`, every field of [`super::Metrics`] (the metrics
//! of `sim --json`, NaN stored as null; vectors as `list<double>`), `param.NAME` for each
//! swept parameter and `rejections` (the estimator's rejection counters as JSON), and whose
//! key-value metadata holds the configuration hash, tagloop's version and git revision, the
//! shard and its run range, and the names of `nees_by_state`'s elements.
//! Column types come from the metrics' Rust types (a template run), so every part of a batch
//! has the same schema whatever its values, even an empty one.

use super::batch::RunOutcome;
use super::Scenario;
use crate::stats;
use arrow_array::types::Float64Type;
use arrow_array::{
    Array, ArrayRef, BooleanArray, Float64Array, ListArray, RecordBatch, StringArray, UInt64Array,
};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use thiserror::Error;

/// Errors writing, reading or merging results files.
#[derive(Debug, Error)]
pub enum ResultsError {
    /// Reading, writing or decoding a file fails, or its contents do not fit the batch.
    #[error("{path}: {message}")]
    File {
        /// The file or directory.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The results are inconsistent (a record batch that cannot be built, a run index outside
    /// the batch).
    #[error("{0}")]
    Invalid(String),
}

fn file_err(path: &Path, e: impl std::fmt::Display) -> ResultsError {
    ResultsError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// The file-level metadata of a part.
#[derive(Debug, Clone, PartialEq)]
pub struct PartMeta {
    /// The scenario's name.
    pub scenario: String,
    /// FNV-1a 64 of the scenario, models and sweep (hex): parts of one batch share it.
    pub config_hash: String,
    /// Runs in the whole batch.
    pub runs_total: u64,
    /// This part's shard, 0-based.
    pub shard_index: u32,
    /// Shards the batch is split into.
    pub shard_count: u32,
    /// First run index of the shard.
    pub run_start: u64,
    /// One past the shard's last run index.
    pub run_end: u64,
    /// tagloop's version.
    pub version: String,
    /// tagloop's git revision.
    pub git_rev: String,
}

const META_KEYS: &[&str] = &[
    "tagloop.scenario",
    "tagloop.config_hash",
    "tagloop.runs_total",
    "tagloop.shard",
    "tagloop.run_range",
    "tagloop.version",
    "tagloop.git_rev",
];

impl PartMeta {
    fn to_kv(&self) -> Vec<KeyValue> {
        let vals = [
            self.scenario.clone(),
            self.config_hash.clone(),
            self.runs_total.to_string(),
            format!("{}/{}", self.shard_index, self.shard_count),
            format!("{}..{}", self.run_start, self.run_end),
            self.version.clone(),
            self.git_rev.clone(),
        ];
        META_KEYS
            .iter()
            .zip(vals)
            .map(|(k, v)| KeyValue::new(k.to_string(), v))
            .collect()
    }

    fn from_kv(path: &Path, kv: &[KeyValue]) -> Result<Self, ResultsError> {
        let get = |k: &str| -> Result<String, ResultsError> {
            kv.iter()
                .find(|e| e.key == k)
                .and_then(|e| e.value.clone())
                .ok_or_else(|| file_err(path, format!("metadata key `{k}` missing")))
        };
        let num = |k: &str, v: &str| -> Result<u64, ResultsError> {
            v.parse()
                .map_err(|_| file_err(path, format!("metadata `{k}` = `{v}` is not a number")))
        };
        let shard = get("tagloop.shard")?;
        let range = get("tagloop.run_range")?;
        let (i, k) = shard
            .split_once('/')
            .ok_or_else(|| file_err(path, format!("metadata `tagloop.shard` = `{shard}`")))?;
        let (a, b) = range
            .split_once("..")
            .ok_or_else(|| file_err(path, format!("metadata `tagloop.run_range` = `{range}`")))?;
        Ok(Self {
            scenario: get("tagloop.scenario")?,
            config_hash: get("tagloop.config_hash")?,
            runs_total: num("tagloop.runs_total", &get("tagloop.runs_total")?)?,
            shard_index: num("tagloop.shard", i)? as u32,
            shard_count: num("tagloop.shard", k)? as u32,
            run_start: num("tagloop.run_range", a)?,
            run_end: num("tagloop.run_range", b)?,
            version: get("tagloop.version")?,
            git_rev: get("tagloop.git_rev")?,
        })
    }
}

/// FNV-1a, 64 bit, as 16 hex digits.
pub fn fnv1a_hex(parts: &[&str]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for p in parts {
        for b in p.bytes().chain([0u8]) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

/// One column of a results table.
#[derive(Debug, Clone, PartialEq)]
pub enum Column {
    /// Unsigned integers (counts, indices).
    U64(Vec<Option<u64>>),
    /// Numbers (NaN stored as null).
    F64(Vec<Option<f64>>),
    /// Strings.
    Str(Vec<Option<String>>),
    /// Booleans.
    Bool(Vec<Option<bool>>),
    /// Vectors of numbers (`list<double>`; a NaN element stored as null).
    List(Vec<Option<Vec<Option<f64>>>>),
}

/// The Arrow type of [`Column::List`].
fn list_type() -> DataType {
    DataType::List(Arc::new(Field::new("item", DataType::Float64, true)))
}

impl Column {
    fn len(&self) -> usize {
        match self {
            Column::U64(v) => v.len(),
            Column::F64(v) => v.len(),
            Column::Str(v) => v.len(),
            Column::Bool(v) => v.len(),
            Column::List(v) => v.len(),
        }
    }

    fn data_type(&self) -> DataType {
        match self {
            Column::U64(_) => DataType::UInt64,
            Column::F64(_) => DataType::Float64,
            Column::Str(_) => DataType::Utf8,
            Column::Bool(_) => DataType::Boolean,
            Column::List(_) => list_type(),
        }
    }

    fn push_json(&mut self, v: Option<&serde_json::Value>) {
        match self {
            Column::U64(c) => c.push(v.and_then(|x| x.as_u64())),
            Column::F64(c) => c.push(v.and_then(|x| x.as_f64())),
            Column::Str(c) => c.push(v.and_then(|x| x.as_str()).map(str::to_string)),
            Column::Bool(c) => c.push(v.and_then(|x| x.as_bool())),
            Column::List(c) => c.push(
                v.and_then(|x| x.as_array())
                    .map(|a| a.iter().map(|e| e.as_f64()).collect()),
            ),
        }
    }

    /// Row `i` as f64 (numbers only).
    pub(crate) fn f64_at(&self, i: usize) -> Option<f64> {
        match self {
            Column::U64(v) => v[i].map(|x| x as f64),
            Column::F64(v) => v[i],
            _ => None,
        }
    }

    fn permuted(&self, order: &[usize]) -> Column {
        fn p<T: Clone>(v: &[T], order: &[usize]) -> Vec<T> {
            order.iter().map(|&i| v[i].clone()).collect()
        }
        match self {
            Column::U64(v) => Column::U64(p(v, order)),
            Column::F64(v) => Column::F64(p(v, order)),
            Column::Str(v) => Column::Str(p(v, order)),
            Column::Bool(v) => Column::Bool(p(v, order)),
            Column::List(v) => Column::List(p(v, order)),
        }
    }

    fn append(&mut self, other: &Column) -> bool {
        match (self, other) {
            (Column::U64(a), Column::U64(b)) => a.extend_from_slice(b),
            (Column::F64(a), Column::F64(b)) => a.extend_from_slice(b),
            (Column::Str(a), Column::Str(b)) => a.extend_from_slice(b),
            (Column::Bool(a), Column::Bool(b)) => a.extend_from_slice(b),
            (Column::List(a), Column::List(b)) => a.extend_from_slice(b),
            _ => return false,
        }
        true
    }

    fn to_arrow(&self) -> ArrayRef {
        match self {
            Column::U64(v) => Arc::new(UInt64Array::from(v.clone())),
            Column::F64(v) => Arc::new(Float64Array::from(v.clone())),
            Column::Str(v) => Arc::new(StringArray::from(v.clone())),
            Column::Bool(v) => Arc::new(BooleanArray::from(v.clone())),
            Column::List(v) => Arc::new(ListArray::from_iter_primitive::<Float64Type, _, _>(
                v.iter().cloned(),
            )),
        }
    }

    fn from_arrow(a: &dyn Array) -> Option<Column> {
        let any = a.as_any();
        Some(match a.data_type() {
            DataType::UInt64 => Column::U64(any.downcast_ref::<UInt64Array>()?.iter().collect()),
            DataType::Float64 => Column::F64(any.downcast_ref::<Float64Array>()?.iter().collect()),
            DataType::Utf8 => Column::Str(
                any.downcast_ref::<StringArray>()?
                    .iter()
                    .map(|s| s.map(str::to_string))
                    .collect(),
            ),
            DataType::Boolean => Column::Bool(any.downcast_ref::<BooleanArray>()?.iter().collect()),
            t if *t == list_type() => {
                let l = any.downcast_ref::<ListArray>()?;
                let mut rows = Vec::with_capacity(l.len());
                for row in l.iter() {
                    rows.push(match row {
                        None => None,
                        Some(a) => {
                            Some(a.as_any().downcast_ref::<Float64Array>()?.iter().collect())
                        }
                    });
                }
                Column::List(rows)
            }
            _ => return None,
        })
    }
}

/// Rows of runs, column-wise.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// `(name, values)` of every column, all of the same length.
    pub columns: Vec<(String, Column)>,
}

/// Name of the run-index column.
pub const RUN_INDEX: &str = "run_index";
/// Prefix of the swept parameters' columns.
pub const PARAM_PREFIX: &str = "param.";

impl Table {
    /// The empty table of a batch: `run_index`, the metrics' fields (typed from a template
    /// `Metrics` of `scenario`), the swept parameters, `rejections`.
    pub fn empty(scenario: &Scenario, params: &[String]) -> Self {
        let mut template = super::metrics::compute(scenario, &[], 0, 0, 0, 1.0);
        // Optional fields are typed by their `Some` form: `None` serializes as null, which
        // would type a vector or a text as a double column.
        template.gyro_bias_est = Some([0.0; 3]);
        template.gyro_bias_true = Some([0.0; 3]);
        template.accel_bias_est = Some([0.0; 3]);
        template.accel_bias_true = Some([0.0; 3]);
        template.roi_hit_rate = Some(0.0);
        template.nan_causes.nan_first_t_s = Some(0.0);
        template.nan_causes.nan_first_cause = Some(String::new());
        let mut columns = vec![(RUN_INDEX.to_string(), Column::U64(vec![]))];
        if let Ok(serde_json::Value::Object(m)) = serde_json::to_value(&template) {
            for (k, v) in m {
                let col = match v {
                    serde_json::Value::String(_) => Column::Str(vec![]),
                    serde_json::Value::Bool(_) => Column::Bool(vec![]),
                    serde_json::Value::Array(_) => Column::List(vec![]),
                    serde_json::Value::Number(n) if n.is_u64() => Column::U64(vec![]),
                    _ => Column::F64(vec![]),
                };
                columns.push((k, col));
            }
        }
        for p in params {
            columns.push((format!("{PARAM_PREFIX}{p}"), Column::F64(vec![])));
        }
        columns.push(("rejections".into(), Column::Str(vec![])));
        Self { columns }
    }

    /// The batch's table with one row per outcome.
    pub fn from_outcomes(scenario: &Scenario, params: &[String], runs: &[RunOutcome]) -> Self {
        let mut t = Self::empty(scenario, params);
        for r in runs {
            let m = serde_json::to_value(&r.metrics).unwrap_or_default();
            let rej = serde_json::json!(r
                .rejections
                .iter()
                .map(|(s, why, n)| serde_json::json!({"source": s, "reason": why, "count": n}))
                .collect::<Vec<_>>())
            .to_string();
            for (name, col) in &mut t.columns {
                if name == RUN_INDEX {
                    col.push_json(Some(&serde_json::json!(r.index)));
                } else if name == "rejections" {
                    col.push_json(Some(&serde_json::json!(rej)));
                } else if let Some(p) = name.strip_prefix(PARAM_PREFIX) {
                    let v = r.values.iter().find(|(n, _)| n == p).map(|(_, v)| *v);
                    col.push_json(v.map(|v| serde_json::json!(v)).as_ref());
                } else {
                    col.push_json(m.get(name.as_str()));
                }
            }
        }
        t
    }

    /// Number of rows (runs).
    pub fn rows(&self) -> usize {
        self.columns.first().map_or(0, |(_, c)| c.len())
    }

    /// The columns' names, in order.
    pub fn column_names(&self) -> Vec<&str> {
        self.columns.iter().map(|(n, _)| n.as_str()).collect()
    }

    /// The column named `name`.
    pub fn column(&self, name: &str) -> Option<&Column> {
        self.columns.iter().find(|(n, _)| n == name).map(|(_, c)| c)
    }

    /// The run indices (the `run_index` column).
    pub fn run_indices(&self) -> Vec<u64> {
        match self.column(RUN_INDEX) {
            Some(Column::U64(v)) => v.iter().map(|x| x.unwrap_or(u64::MAX)).collect(),
            _ => vec![],
        }
    }

    /// The Arrow schema (every column nullable but `run_index`).
    pub fn schema(&self) -> Schema {
        Schema::new(
            self.columns
                .iter()
                .map(|(n, c)| Field::new(n, c.data_type(), n != RUN_INDEX))
                .collect::<Vec<_>>(),
        )
    }

    fn to_batch(&self) -> Result<RecordBatch, ResultsError> {
        RecordBatch::try_new(
            Arc::new(self.schema()),
            self.columns.iter().map(|(_, c)| c.to_arrow()).collect(),
        )
        .map_err(|e| ResultsError::Invalid(format!("building the record batch: {e}")))
    }

    /// The rows sorted by run index (stable).
    pub fn sorted(&self) -> Self {
        let idx = self.run_indices();
        let mut order: Vec<usize> = (0..idx.len()).collect();
        order.sort_by_key(|&i| idx[i]);
        Self {
            columns: self
                .columns
                .iter()
                .map(|(n, c)| (n.clone(), c.permuted(&order)))
                .collect(),
        }
    }
}

/// The part file name of a shard.
pub fn part_name(shard_index: u32, shard_count: u32) -> String {
    format!("part-{shard_index:05}-of-{shard_count:05}.parquet")
}

/// Key of the file metadata entry naming the elements of `nees_by_state` (a JSON list).
pub const STATE_NAMES_KEY: &str = "tagloop.nees_by_state.names";

/// The filter's state names for a state of `dim` entries: the 15-state bias filter's
/// (whose first 9 are `beard9`'s), or the 17-state scale filter's.
pub fn state_names(dim: usize) -> Vec<&'static str> {
    use crate::estimate::{imu_bias, imu_scale};
    if dim == imu_scale::NXS {
        imu_scale::STATE_NAMES.to_vec()
    } else {
        imu_bias::STATE_NAMES[..dim.min(imu_bias::NXB)].to_vec()
    }
}

/// Writes `table` with `meta` to `path` (Parquet, zstd, one row group); the file metadata
/// also names the `nees_by_state` elements ([`STATE_NAMES_KEY`]).
pub fn write_table(path: &Path, table: &Table, meta: &PartMeta) -> Result<(), ResultsError> {
    let batch = table.to_batch()?;
    let mut kv = meta.to_kv();
    let dim = table
        .column("state_dim")
        .and_then(|c| (0..table.rows()).find_map(|i| c.f64_at(i)));
    if let Some(dim) = dim {
        let names = serde_json::json!(state_names(dim as usize)).to_string();
        kv.push(KeyValue::new(STATE_NAMES_KEY.to_string(), names));
    }
    let props = WriterProperties::builder()
        .set_key_value_metadata(Some(kv))
        .set_created_by(format!("tagloop {}", meta.version))
        .set_compression(parquet::basic::Compression::ZSTD(
            parquet::basic::ZstdLevel::default(),
        ))
        .build();
    // Written to a temporary name and renamed, so a killed shard leaves no half part.
    let tmp = crate::limits::temp_sibling(path);
    let file = std::fs::File::create(&tmp).map_err(|e| file_err(&tmp, e))?;
    let mut w =
        ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(|e| file_err(path, e))?;
    w.write(&batch).map_err(|e| file_err(path, e))?;
    w.close().map_err(|e| file_err(path, e))?;
    std::fs::rename(&tmp, path).map_err(|e| file_err(path, e))
}

/// Reads a results file written by [`write_table`].
pub fn read_table(path: &Path) -> Result<(Table, PartMeta), ResultsError> {
    crate::limits::check_openable(path).map_err(|e| ResultsError::Invalid(e.to_string()))?;
    let file = std::fs::File::open(path).map_err(|e| file_err(path, e))?;
    let b = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| file_err(path, e))?;
    let kv = b
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .cloned()
        .unwrap_or_default();
    let meta = PartMeta::from_kv(path, &kv)?;
    let schema = b.schema().clone();
    let mut columns: Vec<(String, Column)> = Vec::new();
    for f in schema.fields() {
        let col = match f.data_type() {
            DataType::UInt64 => Column::U64(vec![]),
            DataType::Float64 => Column::F64(vec![]),
            DataType::Utf8 => Column::Str(vec![]),
            DataType::Boolean => Column::Bool(vec![]),
            t if *t == list_type() => Column::List(vec![]),
            other => {
                return Err(file_err(
                    path,
                    format!(
                        "column `{}` has type {other}, not a results column",
                        f.name()
                    ),
                ))
            }
        };
        columns.push((f.name().clone(), col));
    }
    let reader = b.build().map_err(|e| file_err(path, e))?;
    for batch in reader {
        let batch = batch.map_err(|e| file_err(path, e))?;
        for (i, (name, col)) in columns.iter_mut().enumerate() {
            let c = Column::from_arrow(batch.column(i).as_ref())
                .ok_or_else(|| file_err(path, format!("column `{name}` cannot be read")))?;
            col.append(&c);
        }
    }
    if !columns.iter().any(|(n, _)| n == RUN_INDEX) {
        return Err(file_err(path, format!("no `{RUN_INDEX}` column")));
    }
    Ok((Table { columns }, meta))
}

/// A directory of parts, merged.
#[derive(Debug, Clone)]
pub struct Merged {
    /// Every part's rows, sorted by run index.
    pub table: Table,
    /// The part files read and their metadata, in name order.
    pub parts: Vec<(PathBuf, PartMeta)>,
    /// Runs in the whole batch.
    pub runs_total: u64,
    /// Run indices in `0..runs_total` no part holds.
    pub missing: Vec<u64>,
    /// Run indices held more than once (each listed once); always empty, as
    /// [`merge_dir`] refuses such a batch, naming the parts.
    pub duplicates: Vec<u64>,
    /// Shards `i` of `k` with no part file.
    pub missing_shards: Vec<u32>,
}

/// Reads every `part-*.parquet` of `dir` (in name order), checks that they come from one
/// batch (same configuration hash, run count and shard count), and concatenates them sorted
/// by run index.
pub fn merge_dir(dir: &Path) -> Result<Merged, ResultsError> {
    let rd = std::fs::read_dir(dir).map_err(|e| file_err(dir, e))?;
    let mut paths: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("part-") && n.ends_with(".parquet"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(file_err(dir, "no part-*.parquet files"));
    }
    let mut table: Option<Table> = None;
    let mut parts = Vec::new();
    // Which part holds each run, to name both files of a duplicate.
    let mut holder: std::collections::BTreeMap<u64, Vec<PathBuf>> = Default::default();
    for p in &paths {
        let (t, meta) = read_table(p)?;
        for j in t.run_indices() {
            holder.entry(j).or_default().push(p.clone());
        }
        if let Some((first, m0)) = parts.first().map(|(f, m): &(PathBuf, PartMeta)| (f, m)) {
            for (what, a, b) in [
                ("configuration hash", &m0.config_hash, &meta.config_hash),
                ("scenario", &m0.scenario, &meta.scenario),
            ] {
                if a != b {
                    return Err(file_err(
                        p,
                        format!("{what} `{b}` differs from `{a}` of {}", first.display()),
                    ));
                }
            }
            if (m0.runs_total, m0.shard_count) != (meta.runs_total, meta.shard_count) {
                return Err(file_err(
                    p,
                    format!(
                        "{} runs in {} shards, but {} says {} runs in {} shards",
                        meta.runs_total,
                        meta.shard_count,
                        first.display(),
                        m0.runs_total,
                        m0.shard_count
                    ),
                ));
            }
        }
        match &mut table {
            None => table = Some(t),
            Some(acc) => {
                let same = acc.columns.len() == t.columns.len()
                    && acc
                        .columns
                        .iter()
                        .zip(&t.columns)
                        .all(|((a, ca), (b, cb))| a == b && ca.data_type() == cb.data_type());
                if !same {
                    return Err(file_err(p, "its columns differ from the first part's"));
                }
                for ((_, a), (_, b)) in acc.columns.iter_mut().zip(&t.columns) {
                    a.append(b);
                }
            }
        }
        parts.push((p.clone(), meta));
    }
    let table = table
        .map(|t| t.sorted())
        .unwrap_or(Table { columns: vec![] });
    let runs_total = parts[0].1.runs_total;
    let shard_count = parts[0].1.shard_count;
    let mut count = vec![0u32; runs_total as usize];
    let mut duplicates = Vec::new();
    for j in table.run_indices() {
        match count.get_mut(j as usize) {
            Some(c) => {
                *c += 1;
                if *c == 2 {
                    duplicates.push(j);
                }
            }
            None => {
                return Err(ResultsError::Invalid(format!(
                    "run index {j} is outside the batch's {runs_total} runs"
                )))
            }
        }
    }
    duplicates.sort_unstable();
    if !duplicates.is_empty() {
        // A part copied or run twice: which copy is right cannot be told, so nothing is merged.
        let shown: Vec<String> = duplicates
            .iter()
            .take(5)
            .map(|j| {
                let files: Vec<String> =
                    holder[j].iter().map(|f| f.display().to_string()).collect();
                format!("run {j} in {}", files.join(" and "))
            })
            .collect();
        return Err(ResultsError::Invalid(format!(
            "{}: {} runs are held by more than one part ({}{}); remove the extra part, nothing was written",
            dir.display(),
            duplicates.len(),
            shown.join("; "),
            if duplicates.len() > 5 { "; ..." } else { "" }
        )));
    }
    let missing = (0..runs_total)
        .filter(|&j| count[j as usize] == 0)
        .collect();
    let have: std::collections::BTreeSet<u32> = parts.iter().map(|(_, m)| m.shard_index).collect();
    let missing_shards = (0..shard_count).filter(|i| !have.contains(i)).collect();
    Ok(Merged {
        table,
        parts,
        runs_total,
        missing,
        duplicates,
        missing_shards,
    })
}

/// Summary statistics of one numeric column.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Stat {
    /// Runs with a value (null/NaN skipped).
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Median (nearest rank).
    pub p50: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// Largest value.
    pub max: f64,
}

/// Mean, p50, p95 ([`stats::Sorted::percentile`], nearest rank) and max of the finite values
/// of every numeric column but the run index, seed and swept parameters; columns without
/// any finite value are left out.
pub fn summarize(table: &Table) -> BTreeMap<String, Stat> {
    let mut out = BTreeMap::new();
    for (name, col) in &table.columns {
        if name == RUN_INDEX || name == "seed" || name.starts_with(PARAM_PREFIX) {
            continue;
        }
        let xs = stats::Sorted::finite((0..col.len()).filter_map(|i| col.f64_at(i)));
        let (Some(mean), Some(p50), Some(p95), Some(max)) =
            (xs.mean(), xs.percentile(0.5), xs.percentile(0.95), xs.max())
        else {
            continue;
        };
        out.insert(
            name.clone(),
            Stat {
                n: xs.len(),
                mean,
                p50,
                p95,
                max,
            },
        );
    }
    out
}

/// State dimension assumed for a table without a `state_dim` column (the 9-state `beard9` EKF).
pub const NEES_DOF: f64 = 9.0;

/// NEES over runs: each run's time-averaged NEES (`nees_mean`), its distribution over the
/// runs, and the ratio of the batch mean to the state dimension (1 for a consistent filter).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct NeesStats {
    /// Runs with a finite `nees_mean`.
    pub runs: usize,
    /// Mean over the runs of `nees_mean`.
    pub mean: f64,
    /// Median (nearest rank).
    pub p50: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// Largest `nees_mean`.
    pub max: f64,
    /// State dimension the NEES is over (the first run's `state_dim`).
    pub dof: f64,
    /// `mean / dof` (1 for a consistent filter).
    pub mean_over_dof: f64,
    /// Runs whose `nees_mean` is more than twice the state dimension.
    pub runs_above_2x_dof: usize,
}

/// The NEES over the runs of `table`; `None` without a finite `nees_mean`.
pub fn nees_stats(table: &Table) -> Option<NeesStats> {
    let s = summarize(table).remove("nees_mean")?;
    let col = table.column("nees_mean")?;
    // Each run's own state dimension (9 for `beard9`, 15 with the bias states); a part
    // without the column comes from a version without the bias states: 9 states.
    let dims = table.column("state_dim");
    let dof_at = |i: usize| {
        dims.and_then(|d| d.f64_at(i))
            .filter(|v| v.is_finite() && *v > 0.0)
            .unwrap_or(NEES_DOF)
    };
    let above = (0..col.len())
        .filter(|&i| {
            col.f64_at(i)
                .is_some_and(|v| v.is_finite() && v > 2.0 * dof_at(i))
        })
        .count();
    let dof = if col.len() > 0 { dof_at(0) } else { NEES_DOF };
    Some(NeesStats {
        runs: s.n,
        mean: s.mean,
        p50: s.p50,
        p95: s.p95,
        max: s.max,
        dof,
        mean_over_dof: s.mean / dof,
        runs_above_2x_dof: above,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nees_stats_use_the_runs_state_dimension() {
        let sc = Scenario::resolve("hover").unwrap();
        let run = |index: u64, nees: f64, dim: usize| {
            let mut m = super::super::metrics::compute(&sc, &[], 10, 9, 0, 2.0);
            m.nees_mean = nees;
            m.state_dim = dim;
            RunOutcome {
                index,
                values: vec![],
                metrics: m,
                rejections: vec![],
                settled_nees: vec![],
            }
        };
        // 15 states: 20 is consistent-ish, 40 is above 2 x dof = 30; with 9 states both
        // would be above 18, so a hard-coded 9 fails this.
        let t = Table::from_outcomes(&sc, &[], &[run(0, 20.0, 15), run(1, 40.0, 15)]);
        let n = nees_stats(&t).unwrap();
        assert_eq!(n.dof, 15.0);
        assert_eq!(n.runs_above_2x_dof, 1);
        assert!((n.mean_over_dof - 2.0).abs() < 1e-12, "{n:?}");
    }

    #[test]
    fn table_round_trips_through_parquet() {
        let sc = Scenario::resolve("hover").unwrap();
        let mut m = super::super::metrics::compute(&sc, &[], 10, 9, 0, 2.0);
        m.roi_hit_rate = Some(0.5);
        let runs = vec![
            RunOutcome {
                index: 3,
                values: vec![("latency_s".into(), 0.03)],
                metrics: m.clone(),
                rejections: vec![("camera".into(), "gate".into(), 2)],
                settled_nees: vec![],
            },
            RunOutcome {
                index: 1,
                values: vec![("latency_s".into(), 0.06)],
                metrics: m,
                rejections: vec![],
                settled_nees: vec![],
            },
        ];
        let t = Table::from_outcomes(&sc, &["latency_s".into()], &runs);
        let dir = std::env::temp_dir().join(format!("tagloop-results-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(part_name(0, 1));
        let meta = PartMeta {
            scenario: "hover".into(),
            config_hash: fnv1a_hex(&["x"]),
            runs_total: 4,
            shard_index: 0,
            shard_count: 1,
            run_start: 0,
            run_end: 4,
            version: "0".into(),
            git_rev: "r".into(),
        };
        write_table(&path, &t, &meta).unwrap();
        let (back, meta2) = read_table(&path).unwrap();
        assert_eq!(back, t);
        assert_eq!(meta2, meta);
        // NaN metrics (an empty log) are stored as null.
        assert_eq!(
            back.column("tracking_rms_m"),
            Some(&Column::F64(vec![None, None]))
        );
        let merged = merge_dir(&dir).unwrap();
        assert_eq!(merged.table.run_indices(), vec![1, 3]);
        assert_eq!(merged.missing, vec![0, 2]);
        assert!(merged.duplicates.is_empty());
        let s = summarize(&merged.table);
        assert_eq!(s["frames"].mean, 10.0);
        assert!(
            !s.contains_key("tracking_rms_m"),
            "no finite values, no statistic"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn summary_percentiles_are_nearest_rank() {
        let sc = Scenario::resolve("hover").unwrap();
        let runs: Vec<RunOutcome> = (1..=20u64)
            .rev()
            .map(|frames| RunOutcome {
                index: frames,
                values: vec![],
                metrics: super::super::metrics::compute(&sc, &[], frames, 0, 0, 2.0),
                rejections: vec![],
                settled_nees: vec![],
            })
            .collect();
        let s = summarize(&Table::from_outcomes(&sc, &[], &runs));
        let f = &s["frames"];
        // Of 1..=20: the 10th and the 19th smallest.
        assert_eq!((f.n, f.p50, f.p95, f.max), (20, 10.0, 19.0, 20.0));
        assert_eq!(f.mean, 10.5);
    }
}
