//! `tagloop mc` through the binary: four shards run in parallel and merged equal the
//! unsharded batch (every column but the wall-clock ones, bit for bit), a missing shard is
//! reported by run index, and the Parquet parts are read back by arrow's reader (schema and
//! metadata checked) and by pyarrow when the `.venv` of `.ci/setup.sh` has it (required under
//! `CI=true`).
#![cfg(feature = "parquet")]

use arrow_schema::DataType;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use tagloop::sim::results::{merge_dir, read_table, Column, Table};

const BIN: &str = env!("CARGO_BIN_EXE_tagloop");
const RUNS: &str = "8";

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tagloop-mc-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sweep_file(dir: &Path) -> PathBuf {
    let p = dir.join("sweep.toml");
    std::fs::write(
        &p,
        "sampling = \"grid\"\n[params.latency_s]\nvalues = [0.02, 0.05]\n",
    )
    .unwrap();
    p
}

/// `tagloop mc hover` for 1.5 s per run, with the sweep, into `out`.
fn mc(out: &Path, sweep: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(BIN);
    c.args([
        "mc",
        "hover",
        "--runs",
        RUNS,
        "--duration",
        "1.5",
        "--json",
        "--out",
    ])
    .arg(out)
    .arg("--sweep")
    .arg(sweep)
    .args(extra)
    .env_remove("SLURM_ARRAY_TASK_ID")
    .env_remove("JOB_COMPLETION_INDEX")
    .env_remove("HQ_TASK_ID")
    .env_remove("TAGLOOP_SHARD_COUNT");
    c
}

fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "status {:?}\nstdout {}\nstderr {}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// The table without the wall-clock columns (the only ones that may differ between runs).
fn deterministic(t: &Table) -> Vec<(String, Column)> {
    t.columns
        .iter()
        .filter(|(n, _)| n != "wall_s" && n != "real_time_factor")
        .map(|(n, c)| {
            // Compare floats by their bits (NaN-safe, and exact).
            let c = match c {
                Column::F64(v) => Column::U64(v.iter().map(|x| x.map(f64::to_bits)).collect()),
                other => other.clone(),
            };
            (n.clone(), c)
        })
        .collect()
}

#[test]
fn four_shards_merge_to_the_unsharded_batch() {
    let root = tmp("shards");
    let sweep = sweep_file(&root);
    let (whole, sharded) = (root.join("whole"), root.join("sharded"));
    ok(mc(&whole, &sweep, &[]).output().unwrap());
    // The four shards at once, one through each batch engine's variables and one by flag.
    let mut kids = Vec::new();
    for i in 0..4 {
        let mut c = mc(&sharded, &sweep, &[]);
        match i {
            0 => {
                c.args(["--shard", "0/4"]);
            }
            1 => {
                c.env("SLURM_ARRAY_TASK_ID", "2")
                    .env("SLURM_ARRAY_TASK_MIN", "1")
                    .env("SLURM_ARRAY_TASK_COUNT", "4");
            }
            2 => {
                c.env("JOB_COMPLETION_INDEX", "2")
                    .args(["--shard-count", "4"]);
            }
            _ => {
                c.env("HQ_TASK_ID", "3").env("TAGLOOP_SHARD_COUNT", "4");
            }
        }
        kids.push(c.spawn().unwrap());
    }
    for k in kids {
        ok(k.wait_with_output().unwrap());
    }
    let parts: Vec<String> = std::fs::read_dir(&sharded)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    for i in 0..4 {
        assert!(
            parts.contains(&format!("part-{i:05}-of-00004.parquet")),
            "{parts:?}"
        );
    }
    let o = ok(Command::new(BIN)
        .args(["mc", "merge", "--json"])
        .arg(&sharded)
        .output()
        .unwrap());
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["runs"], 8);
    assert_eq!(report["missing"], serde_json::json!([]));
    assert_eq!(report["duplicates"], serde_json::json!([]));
    assert!(
        report["summary"]["tracking_rms_m"]["p95"].is_f64(),
        "{report}"
    );
    assert!(report["nees"]["mean"].is_f64(), "{report}");

    let (merged, meta) = read_table(&sharded.join("merged.parquet")).unwrap();
    let (single, _) = read_table(&whole.join("part-00000-of-00001.parquet")).unwrap();
    assert_eq!(merged.run_indices(), (0..8).collect::<Vec<u64>>());
    assert_eq!(deterministic(&merged), deterministic(&single));
    assert_eq!((meta.run_start, meta.run_end, meta.runs_total), (0, 8, 8));
    // The sweep's grid alternates the latency, whichever shard ran the run.
    assert_eq!(
        merged.column("param.latency_s"),
        Some(&Column::F64(
            (0..8).map(|j| Some([0.02, 0.05][j % 2])).collect()
        ))
    );
    // Seeds are hashed per run: all different, none the naive base + j.
    let Some(Column::U64(seeds)) = merged.column("seed") else {
        panic!("no seed column");
    };
    let mut s: Vec<u64> = seeds.iter().map(|v| v.unwrap()).collect();
    s.sort_unstable();
    s.dedup();
    assert_eq!(s.len(), 8);

    // A missing shard: its runs are reported by index, and the exit status says so.
    std::fs::remove_file(sharded.join("part-00002-of-00004.parquet")).unwrap();
    let o = Command::new(BIN)
        .args(["mc", "merge", "--force", "--json"])
        .arg(&sharded)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["missing"], serde_json::json!([4, 5]));
    assert_eq!(report["missing_shards"], serde_json::json!([2]));
    let o = Command::new(BIN)
        .args(["mc", "merge", "--force"])
        .arg(&sharded)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("MISSING runs: 4, 5"), "{text}");

    // A duplicated run (the same shard twice under another name) is refused, naming both.
    std::fs::copy(
        sharded.join("part-00001-of-00004.parquet"),
        sharded.join("part-00001-of-00004-copy.parquet"),
    )
    .unwrap();
    let e = merge_dir(&sharded).unwrap_err().to_string();
    assert!(
        e.contains("run 2 in ")
            && e.contains("part-00001-of-00004-copy.parquet and ")
            && e.contains("part-00001-of-00004.parquet;"),
        "{e}"
    );
    std::fs::remove_file(sharded.join("part-00001-of-00004-copy.parquet")).unwrap();

    // Existing parts are not overwritten without --force.
    let o = mc(&sharded, &sweep, &["--shard", "0/4"]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn parts_are_read_by_independent_readers() {
    let root = tmp("readers");
    let sweep = sweep_file(&root);
    let out = root.join("runs");
    ok(mc(&out, &sweep, &["--shard", "1/3"]).output().unwrap());
    let part = out.join("part-00001-of-00003.parquet");

    // arrow's own reader: schema and metadata.
    let b = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&part).unwrap()).unwrap();
    let schema = b.schema().clone();
    let want = [
        ("run_index", DataType::UInt64, false),
        ("scenario", DataType::Utf8, true),
        ("seed", DataType::UInt64, true),
        ("frames", DataType::UInt64, true),
        ("tracking_rms_m", DataType::Float64, true),
        ("nees_mean", DataType::Float64, true),
        ("roi_hit_rate", DataType::Float64, true),
        ("real_time_factor", DataType::Float64, true),
        ("param.latency_s", DataType::Float64, true),
        ("rejections", DataType::Utf8, true),
    ];
    for (name, ty, nullable) in want {
        let f = schema
            .field_with_name(name)
            .unwrap_or_else(|_| panic!("no column {name}"));
        assert_eq!(
            (f.data_type(), f.is_nullable()),
            (&ty, nullable),
            "column {name}"
        );
    }
    let kv = b.metadata().file_metadata().key_value_metadata().unwrap();
    let get = |k: &str| {
        kv.iter()
            .find(|e| e.key == k)
            .and_then(|e| e.value.clone())
            .unwrap_or_else(|| panic!("no metadata {k}"))
    };
    assert_eq!(get("tagloop.shard"), "1/3");
    assert_eq!(get("tagloop.run_range"), "2..5");
    assert_eq!(get("tagloop.version"), env!("CARGO_PKG_VERSION"));
    assert_eq!(get("tagloop.config_hash").len(), 16);
    assert!(!get("tagloop.git_rev").is_empty());
    let rows: usize = b.build().unwrap().map(|r| r.unwrap().num_rows()).sum();
    assert_eq!(rows, 3);

    // pyarrow, an independent implementation, from the venv .ci/setup.sh makes.
    // Skipped with a message on a machine without it; a failure under `CI=true`.
    if let Some(py) = crate::support::checkers::venv_python(&["pyarrow"]) {
        let script = r#"
import sys, pyarrow.parquet as pq
t = pq.read_table(sys.argv[1])
s = t.schema
assert t.num_rows == 3, t.num_rows
assert str(s.field("run_index").type) == "uint64" and not s.field("run_index").nullable
assert str(s.field("seed").type) == "uint64"
assert str(s.field("tracking_rms_m").type) == "double"
assert str(s.field("scenario").type) in ("string", "large_string")
assert t.column("run_index").to_pylist() == [2, 3, 4]
assert t.column("param.latency_s").to_pylist() == [0.02, 0.05, 0.02]
assert set(t.column("scenario").to_pylist()) == {"hover"}
md = pq.read_metadata(sys.argv[1]).metadata
assert md[b"tagloop.run_range"] == b"2..5", md
print("pyarrow ok", t.num_rows)
"#;
        let o = Command::new(&py)
            .arg("-c")
            .arg(script)
            .arg(&part)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "pyarrow: {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
    }
    std::fs::remove_dir_all(&root).unwrap();
}

/// The Dask job file (`docs/mc/dask-shards.py`) on a `distributed.LocalCluster` bound to
/// 127.0.0.1: its shards, merged by `tagloop mc merge`, equal the unsharded batch (every
/// column but the wall-clock ones, bit for bit). Skipped with a message without dask in the
/// `.venv`; a failure under `CI=true`.
#[test]
fn dask_job_file_shards_merge_to_the_unsharded_batch() {
    let Some(py) = crate::support::checkers::venv_python(&["dask", "distributed"]) else {
        return;
    };
    let root = tmp("dask");
    let sweep = sweep_file(&root);
    let (whole, sharded) = (root.join("whole"), root.join("dask"));
    ok(mc(&whole, &sweep, &[]).output().unwrap());
    let job = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/mc/dask-shards.py");
    let o = ok(Command::new(py)
        .arg(job)
        .args(["--shards", "3", "--workers", "2", "--tagloop", BIN, "--out"])
        .arg(&sharded)
        .args([
            "--",
            "hover",
            "--runs",
            RUNS,
            "--duration",
            "1.5",
            "--sweep",
        ])
        .arg(&sweep)
        .output()
        .unwrap());
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["runs"], 8, "{report}");
    assert_eq!(report["parts"], 3, "{report}");
    assert_eq!(report["missing"], serde_json::json!([]));
    let (merged, meta) = read_table(&sharded.join("merged.parquet")).unwrap();
    let (single, _) = read_table(&whole.join("part-00000-of-00001.parquet")).unwrap();
    assert_eq!(merged.run_indices(), (0..8).collect::<Vec<u64>>());
    assert_eq!(deterministic(&merged), deterministic(&single));
    assert_eq!((meta.run_start, meta.run_end, meta.runs_total), (0, 8, 8));
    std::fs::remove_dir_all(&root).unwrap();
}

/// `mc merge --envelope X,Y` on a swept landing batch draws `landing_envelope.png` beside the
/// merged file (written under a temporary name with the image's extension, then renamed) and
/// reports the envelope in `--json`.
#[test]
fn merge_draws_the_landing_envelope() {
    let root = tmp("envelope");
    let sweep = root.join("sweep.toml");
    std::fs::write(
        &sweep,
        "sampling = \"grid\"\n[params.robot_speed_mps]\nvalues = [0.5, 1.0]\n\
         [params.wind_speed_mps]\nvalues = [0.0, 1.0]\n",
    )
    .unwrap();
    let out = root.join("batch");
    ok(Command::new(BIN)
        .args([
            "mc",
            "land-moving",
            "--runs",
            "4",
            "--detector",
            "truth",
            "--duration",
            "2",
        ])
        .arg("--sweep")
        .arg(&sweep)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap());
    let o = ok(Command::new(BIN)
        .args([
            "mc",
            "merge",
            "--json",
            "--envelope",
            "robot_speed_mps,wind_speed_mps",
        ])
        .arg(&out)
        .output()
        .unwrap());
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(report["landing_envelope"].is_object(), "{report}");
    let png = out.join("landing_envelope.png");
    let img = image::open(&png).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
    assert!(img.width() > 100 && img.height() > 100);
    let names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names.iter().any(|n| n.contains(".tmp")),
        "a temporary file is left: {names:?}"
    );
}
