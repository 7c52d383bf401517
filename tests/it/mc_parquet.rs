//! The Parquet parts of `tagloop mc`: vector metrics as `list<double>` with the state names in
//! the file metadata, zstd compression, and no column null by type, checked with arrow's
//! reader and by pyarrow and DuckDB when the `.venv` of `.ci/setup.sh` has them (required
//! under `CI=true`).
#![cfg(feature = "parquet")]

use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::Path;
use std::process::Command;
use tagloop::sim::results::{read_table, state_names, Column, STATE_NAMES_KEY};

fn mc_part(out: &Path) -> std::path::PathBuf {
    let o = Command::new(env!("CARGO_BIN_EXE_tagloop"))
        .args([
            "mc",
            "hover",
            "--runs",
            "2",
            "--duration",
            "1.5",
            "--json",
            "--out",
        ])
        .arg(out)
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("JOB_COMPLETION_INDEX")
        .env_remove("HQ_TASK_ID")
        .env_remove("TAGLOOP_SHARD_COUNT")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "mc: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out.join("part-00000-of-00001.parquet")
}

#[test]
fn vector_metrics_are_lists_named_in_the_metadata_and_no_column_is_null_by_type() {
    let d = crate::support::hostile::scratch("mc_parquet", "lists");
    let part = mc_part(&d.join("runs"));
    let (t, _) = read_table(&part).unwrap();
    assert_eq!(t.rows(), 2);
    let dim = match t.column("state_dim") {
        Some(Column::U64(v)) => v[0].unwrap() as usize,
        other => panic!("state_dim: {other:?}"),
    };
    for (name, len) in [
        ("nees_bounds", 2),
        ("nees_by_state", dim),
        ("gyro_bias_est", 3),
        ("gyro_bias_true", 3),
        ("accel_bias_est", 3),
        ("accel_bias_true", 3),
    ] {
        let Some(Column::List(rows)) = t.column(name) else {
            panic!("{name} is not a list column: {:?}", t.column(name));
        };
        for r in rows {
            let r = r.as_ref().unwrap_or_else(|| panic!("{name} is null"));
            assert_eq!(r.len(), len, "{name}");
            assert!(r.iter().all(|v| v.is_some()), "{name}: {r:?}");
        }
    }
    // The only columns without a value in a clean run are the first non-finite event's.
    let nan_events: u64 = match t.column("nan") {
        Some(Column::U64(v)) => v.iter().map(|x| x.unwrap()).sum(),
        other => panic!("nan: {other:?}"),
    };
    assert_eq!(nan_events, 0);
    let all_null: Vec<&str> = t
        .columns
        .iter()
        .filter(|(_, c)| (0..t.rows()).all(|i| is_null(c, i)))
        .map(|(n, _)| n.as_str())
        .collect();
    assert_eq!(all_null, ["nan_first_cause", "nan_first_t_s"]);

    let b = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&part).unwrap()).unwrap();
    let md = b.metadata();
    let kv = md.file_metadata().key_value_metadata().unwrap();
    let names = kv
        .iter()
        .find(|e| e.key == STATE_NAMES_KEY)
        .and_then(|e| e.value.clone())
        .expect("state names in the metadata");
    let names: Vec<String> = serde_json::from_str(&names).unwrap();
    assert_eq!(names, state_names(dim));
    for rg in md.row_groups() {
        for c in rg.columns() {
            assert_eq!(
                c.compression(),
                parquet::basic::Compression::ZSTD(Default::default()),
                "{}",
                c.column_path()
            );
        }
    }

    let Some(py) = crate::support::checkers::venv_python(&["pyarrow", "duckdb"]) else {
        return;
    };
    let script = r#"
import json, sys, duckdb, pyarrow.parquet as pq
p = sys.argv[1]
t = pq.read_table(p)
s = t.schema
assert str(s.field("nees_by_state").type) == "list<item: double>", s.field("nees_by_state").type
names = json.loads(pq.read_metadata(p).metadata[b"tagloop.nees_by_state.names"])
assert all(len(v) == len(names) for v in t.column("nees_by_state").to_pylist())
n = duckdb.sql(f"SELECT count(*) FROM (SELECT unnest(gyro_bias_est) FROM '{p}')").fetchall()[0][0]
assert n == 3 * t.num_rows, n
lo, hi = duckdb.sql(f"SELECT nees_bounds[1], nees_bounds[2] FROM '{p}' LIMIT 1").fetchall()[0]
assert 0 < lo < hi, (lo, hi)
print("ok")
"#;
    let o = Command::new(&py)
        .args(["-c", script])
        .arg(&part)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "pyarrow/duckdb: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn is_null(c: &Column, i: usize) -> bool {
    match c {
        Column::U64(v) => v[i].is_none(),
        Column::F64(v) => v[i].is_none(),
        Column::Str(v) => v[i].is_none(),
        Column::Bool(v) => v[i].is_none(),
        Column::List(v) => v[i].is_none(),
    }
}
