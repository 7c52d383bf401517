//! ROS 2 bags in every layout `ros2 bag record` and rosbags write (rosbag2 folders with MCAP
//! or sqlite3 storage, split bags, bare files), the folders `export` writes for Humble and
//! Jazzy, and the hostile bag, import and export inputs (`caseNN_*`), each refused naming
//! the input and what was found. The PyPI checks (rosbags) are skipped with a message
//! without `.venv` and fail under `CI=true`.
#![cfg(feature = "mcap")]

use crate::support::checkers::venv_python;
use crate::support::dataset::{copy_dir, same_filter};
use crate::support::hostile::{sample, scratch, tagloop, Run};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;
use tagloop::dataset::eval::{evaluate, EvalReport, NoEvalObserver};
use tagloop::dataset::Sequence;
use tagloop::rosbag::export::{export, ExportOptions, Layout};
use tagloop::rosbag::import::{evaluate_bag, import, ImportOptions};
use tagloop::rosbag::msgs::Distro;
use tagloop::rosbag::read::{scan, Bag, Storage};

/// Refusals happen before any real work; an export of the sample takes a second or two.
const T: Duration = Duration::from_secs(120);

fn dir(name: &str) -> PathBuf {
    scratch("regress_bags", name)
}

fn run(args: &[&str], cwd: &Path) -> Run {
    let r = tagloop(args, cwd, T);
    assert!(r.exited(), "died or hung: {r:#?}");
    r
}

/// The sample's tag geometry as flags (a bag written by another tool has no tagloop
/// metadata).
fn flags() -> ImportOptions {
    let m = Sequence::open(sample()).unwrap().meta.unwrap();
    ImportOptions {
        tag_id: Some(m.tag_id),
        tag_size_m: Some(m.tag_size_m),
        plate_height_m: Some(m.plate_height_m),
        ..Default::default()
    }
}

fn euroc_report() -> EvalReport {
    let seq = Sequence::open(sample()).unwrap();
    evaluate(&seq, &same_filter()).unwrap().report
}

fn bag_report(bag: &Path, opts: &ImportOptions) -> EvalReport {
    evaluate_bag(bag, opts, &same_filter(), &mut NoEvalObserver)
        .unwrap_or_else(|e| panic!("{}: {e}", bag.display()))
        .0
        .report
}

/// Same frames and detections, position RMSE to 1e-6 m: Range carries the altimeter as
/// float32 (~2e-7 m at 3 m) and Odometry no acceleration (the target's feedforward is the
/// speed's finite difference); measured difference 3e-8 m.
fn assert_same_metrics(what: &str, a: &EvalReport, b: &EvalReport) {
    assert_eq!(a.frames, b.frames, "{what}");
    assert_eq!(a.detections, b.detections, "{what}");
    let (x, y) = (a.pos_rmse_m.unwrap(), b.pos_rmse_m.unwrap());
    assert!((x - y).abs() < 1e-6, "{what}: EuRoC {x} m vs bag {y} m");
}

/// One message to write: topic, schema name, message encoding, log time, data.
type Msg = (String, String, String, u64, Vec<u8>);

/// Every message of an MCAP file.
/// A metadata record: its name and key-value pairs.
type Metadata = (String, BTreeMap<String, String>);

fn read_mcap(path: &Path) -> (Vec<Msg>, Vec<Metadata>) {
    let buf = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let s = scan(&buf, "bag", |m| {
        out.push((
            m.channel.topic.clone(),
            m.channel.schema_name.clone(),
            m.channel.message_encoding.clone(),
            m.log_time_ns,
            m.data.to_vec(),
        ))
    });
    assert!(s.problems.is_empty(), "{:?}", s.problems);
    (out, s.metadata)
}

/// Writes `msgs` as an MCAP file (one channel per topic, schema and encoding), with the
/// metadata records `meta`.
fn write_mcap(path: &Path, msgs: &[Msg], meta: &[(String, BTreeMap<String, String>)]) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new().profile("ros2").create(f).unwrap();
    let mut channels: BTreeMap<(String, String, String), u16> = BTreeMap::new();
    for (topic, ty, enc, t, data) in msgs {
        let key = (topic.clone(), ty.clone(), enc.clone());
        let c = match channels.get(&key) {
            Some(&c) => c,
            None => {
                let def = tagloop::rosbag::msgs::definition(ty).unwrap_or_default();
                let s = w.add_schema(ty, "ros2msg", def.as_bytes()).unwrap();
                let c = w.add_channel(s, topic, enc, &BTreeMap::new()).unwrap();
                channels.insert(key, c);
                c
            }
        };
        let h = mcap::records::MessageHeader {
            channel_id: c,
            sequence: 0,
            log_time: *t,
            publish_time: *t,
        };
        w.write_to_known_channel(&h, data).unwrap();
    }
    for (name, m) in meta {
        w.write_metadata(&mcap::records::Metadata {
            name: name.clone(),
            metadata: m.clone(),
        })
        .unwrap();
    }
    w.finish().unwrap();
}

/// The sample exported as one bare MCAP file in `d`.
fn sample_mcap(d: &Path) -> PathBuf {
    let seq = Sequence::open(sample()).unwrap();
    let out = d.join("sample.mcap");
    export(&seq, &out, &ExportOptions::default()).unwrap();
    out
}

#[test]
fn input_kinds_are_told_by_content_and_anything_else_names_what_was_looked_for() {
    use tagloop::dataset::{detect_input, InputKind};
    let d = dir("kinds");
    let bag = sample_mcap(&d);
    // Renamed: content, not extension, decides.
    let renamed = d.join("bag.bin");
    std::fs::copy(&bag, &renamed).unwrap();
    assert_eq!(detect_input(&renamed).unwrap(), InputKind::Mcap);
    assert_eq!(detect_input(&sample()).unwrap(), InputKind::Euroc);
    let text = d.join("notes.mcap");
    std::fs::write(&text, "hello, world").unwrap();
    let e = detect_input(&text).unwrap_err().to_string();
    for needle in [
        "12-byte file starting with 68 65 6C",
        "EuRoC",
        "metadata.yaml",
        "MCAP",
        "sqlite3",
    ] {
        assert!(e.contains(needle), "`{needle}` missing: {e}");
    }
    let empty_dir = d.join("empty");
    std::fs::create_dir(&empty_dir).unwrap();
    let e = detect_input(&empty_dir).unwrap_err().to_string();
    assert!(
        e.contains("an empty directory") && e.contains("mav0/"),
        "{e}"
    );
    // eval says the same, once.
    let r = run(&["eval", text.to_str().unwrap()], &d);
    r.assert_error("12-byte file starting with");
}

#[test]
fn a_split_rosbag2_folder_reads_every_file_in_order_like_the_whole_bag() {
    let d = dir("split");
    let whole = sample_mcap(&d);
    let (msgs, meta) = read_mcap(&whole);
    let folder = d.join("split_bag");
    std::fs::create_dir(&folder).unwrap();
    // Split at the middle log time, as --max-bag-duration would; the metadata record (the
    // tag geometry) goes with the first file.
    let mid = msgs[msgs.len() / 2].3;
    let (a, b): (Vec<Msg>, Vec<Msg>) = msgs.into_iter().partition(|m| m.3 < mid);
    write_mcap(&folder.join("split_bag_0.mcap"), &a, &meta);
    write_mcap(&folder.join("split_bag_1.mcap"), &b, &[]);
    // rosbag2 metadata with only the keys the reader needs, and the files listed out of
    // name order would be wrong: list them in recording order.
    std::fs::write(
        folder.join("metadata.yaml"),
        "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n  \
         relative_file_paths:\n    - split_bag_0.mcap\n    - split_bag_1.mcap\n  \
         compression_format: \"\"\n  compression_mode: \"\"\n",
    )
    .unwrap();
    let opened = Bag::open(&folder).unwrap();
    assert_eq!(opened.files.len(), 2);
    assert!(opened.files.iter().all(|f| f.1 == Storage::Mcap));
    let seq_whole = d.join("seq_whole");
    let seq_split = d.join("seq_split");
    let sw = import(&whole, &seq_whole, &ImportOptions::default()).unwrap();
    let ss = import(&folder, &seq_split, &ImportOptions::default()).unwrap();
    assert_eq!(sw.written.frames, ss.written.frames);
    assert_eq!(sw.written.imu, ss.written.imu);
    for f in [
        "mav0/imu0/data.csv",
        "mav0/cam0/data.csv",
        "mav0/state_groundtruth_estimate0/data.csv",
    ] {
        assert_eq!(
            std::fs::read(seq_whole.join(f)).unwrap(),
            std::fs::read(seq_split.join(f)).unwrap(),
            "{f}"
        );
    }
    // A listed file that is missing is named with the field that lists it.
    std::fs::remove_file(folder.join("split_bag_1.mcap")).unwrap();
    let e = Bag::open(&folder).unwrap_err().to_string();
    assert!(
        e.contains("relative_file_paths") && e.contains("split_bag_1.mcap"),
        "{e}"
    );
}

/// rosbags (PyPI) rewrites the raw messages of `src` as rosbag2 folders with its `Writer`,
/// one with MCAP and one with sqlite3 storage, under `out`.
fn rosbags_rewrite(py: &Path, src: &Path, out: &Path) {
    let script = r#"
import sys
from pathlib import Path
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Writer, StoragePlugin
from rosbags.typesys import Stores, get_typestore
src, out = Path(sys.argv[1]), Path(sys.argv[2])
ts = get_typestore(Stores.ROS2_JAZZY)
for name, plugin in [("rb_mcap", StoragePlugin.MCAP), ("rb_sqlite", StoragePlugin.SQLITE3)]:
    with AnyReader([src]) as reader, Writer(out / name, version=8, storage_plugin=plugin) as w:
        conns = {}
        for c in reader.connections:
            conns[c.id] = w.add_connection(c.topic, c.msgtype, typestore=ts)
        for c, t, raw in reader.messages():
            w.write(conns[c.id], t, raw)
print("ok")
"#;
    let o = Command::new(py)
        .args(["-c", script, src.to_str().unwrap(), out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "rosbags rewrite failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn rosbags_written_folders_mcap_and_sqlite3_evaluate_like_the_euroc_folder() {
    let Some(py) = venv_python(&["rosbags"]) else {
        return;
    };
    let d = dir("rosbags_writer");
    let bare = sample_mcap(&d);
    rosbags_rewrite(&py, &bare, &d);
    let euroc = euroc_report();
    for (name, storage) in [("rb_mcap", Storage::Mcap), ("rb_sqlite", Storage::Sqlite3)] {
        let folder = d.join(name);
        let b = Bag::open(&folder).unwrap();
        assert_eq!(b.files.len(), 1, "{name}");
        assert_eq!(b.files[0].1, storage, "{name}");
        // rosbags' bag has no tagloop metadata record: the geometry comes from flags.
        let report = bag_report(&folder, &flags());
        assert_same_metrics(name, &euroc, &report);
    }
    // The sqlite3 file alone is a bag too.
    let db3 = std::fs::read_dir(d.join("rb_sqlite"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|e| e == "db3"))
        .expect("a .db3 file");
    let report = bag_report(&db3, &flags());
    assert_same_metrics("bare .db3", &euroc, &report);
}

#[test]
fn exported_folders_open_in_rosbags_with_both_type_stores() {
    let d = dir("export_distros");
    let seq = Sequence::open(sample()).unwrap();
    let mut counts = BTreeMap::new();
    for distro in [Distro::Humble, Distro::Jazzy] {
        let out = d.join(format!("bag_{}", distro.name()));
        let opts = ExportOptions {
            distro,
            ..Default::default()
        };
        let s = export(&seq, &out, &opts).unwrap();
        assert_eq!(s.layout, Layout::Rosbag2Folder);
        assert!(out.join("metadata.yaml").is_file());
        assert!(s.problems.is_empty(), "{:?}", s.problems);
        // import reads both: the same altimeter (Humble's Range has no variance field).
        let imported = d.join(format!("seq_{}", distro.name()));
        import(&out, &imported, &ImportOptions::default()).unwrap();
        counts.insert(distro.name(), s.messages.clone());
    }
    assert_eq!(
        std::fs::read(d.join("seq_humble/mav0/altimeter0/data.csv")).unwrap(),
        std::fs::read(d.join("seq_jazzy/mav0/altimeter0/data.csv")).unwrap()
    );
    let Some(py) = venv_python(&["rosbags"]) else {
        return;
    };
    let script = r#"
import json, sys
from pathlib import Path
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
out = {}
for name, store in [("humble", Stores.ROS2_HUMBLE), ("jazzy", Stores.ROS2_JAZZY)]:
    ts = get_typestore(store)
    counts, meta = {}, {}
    with Reader(Path(sys.argv[1]) / f"bag_{name}") as r:
        for c in r.connections:
            meta[c.topic] = c.msgcount
        for c, t, raw in r.messages():
            m = ts.deserialize_cdr(raw, c.msgtype)
            counts[c.topic] = counts.get(c.topic, 0) + 1
            if c.msgtype == "sensor_msgs/msg/Range":
                assert hasattr(m, "variance") == (name == "jazzy"), name
        out[name] = {"counts": counts, "metadata_counts": meta}
print(json.dumps(out))
"#;
    let o = Command::new(&py)
        .args(["-c", script, d.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "rosbags refused an exported folder: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for name in ["humble", "jazzy"] {
        let got: BTreeMap<String, u64> = serde_json::from_value(v[name]["counts"].clone()).unwrap();
        let listed: BTreeMap<String, u64> =
            serde_json::from_value(v[name]["metadata_counts"].clone()).unwrap();
        assert_eq!(&got, &counts[name], "{name}: every message deserialises");
        assert_eq!(&listed, &counts[name], "{name}: metadata.yaml counts");
    }
}

#[test]
fn export_replaces_only_a_bag_and_only_with_force() {
    let d = dir("export_force");
    let seq = Sequence::open(sample()).unwrap();
    let out = d.join("bag");
    export(&seq, &out, &ExportOptions::default()).unwrap();
    let e = export(&seq, &out, &ExportOptions::default()).unwrap_err();
    assert!(e.to_string().contains("--force"), "{e}");
    let forced = ExportOptions {
        force: true,
        ..Default::default()
    };
    export(&seq, &out, &forced).unwrap();
    // A user's directory that is not a bag is never replaced.
    let mine = d.join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), "keep").unwrap();
    let e = export(&seq, &mine, &forced).unwrap_err().to_string();
    assert!(e.contains("not a rosbag2 folder"), "{e}");
    assert!(mine.join("notes.txt").is_file());
    // Nothing temporary is left beside the outputs.
    let left: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// The sample as a bare MCAP with its messages and metadata rewritten by `edit_msg` and
/// `edit_meta`.
fn edited_bag(
    d: &Path,
    name: &str,
    edit_msg: impl Fn(&mut Msg),
    edit_meta: impl Fn(&mut BTreeMap<String, String>),
) -> PathBuf {
    let src = d.join("src.mcap");
    if !src.exists() {
        let seq = Sequence::open(sample()).unwrap();
        export(&seq, &src, &ExportOptions::default()).unwrap();
    }
    let (mut msgs, mut meta) = read_mcap(&src);
    msgs.iter_mut().for_each(&edit_msg);
    for (n, m) in meta.iter_mut() {
        if n == "tagloop" {
            edit_meta(m);
        }
    }
    let out = d.join(name);
    write_mcap(&out, &msgs, &meta);
    out
}

fn import_error(bag: &Path, d: &Path) -> String {
    let out = d.join(format!(
        "seq_{}",
        bag.file_name().unwrap().to_string_lossy()
    ));
    let e = import(bag, &out, &ImportOptions::default()).unwrap_err();
    e.to_string()
}

#[test]
fn case01_unknown_tag_family_in_the_bag_is_refused_naming_the_bags_field() {
    let d = dir("case01");
    let bag = edited_bag(
        &d,
        "family.mcap",
        |_| {},
        |m| {
            m.insert("tag_family".into(), "tag99h99".into());
        },
    );
    let e = import_error(&bag, &d);
    assert!(e.contains("family.mcap"), "names the bag: {e}");
    assert!(e.contains("`tag_family`") && e.contains("tag99h99"), "{e}");
    assert!(!e.contains("dataset.yaml"), "not the output's file: {e}");
}

#[test]
fn case02_bad_tag_size_in_the_bag_is_blamed_on_the_bag() {
    let d = dir("case02");
    for (name, v) in [
        ("neg.mcap", "-0.2"),
        ("text.mcap", "big"),
        ("nan.mcap", "NaN"),
    ] {
        let bag = edited_bag(
            &d,
            name,
            |_| {},
            |m| {
                m.insert("tag_size_m".into(), v.into());
            },
        );
        let e = import_error(&bag, &d);
        assert!(
            e.contains(name) && e.contains("`tag_size_m`") && e.contains(v),
            "{e}"
        );
        assert!(!e.contains("dataset.yaml"), "not the output's file: {e}");
    }
}

#[test]
fn case03_export_json_reports_a_truncated_png_in_problems() {
    let d = dir("case03");
    let seq = d.join("seq");
    copy_dir(&sample(), &seq);
    let data = seq.join("mav0/cam0/data");
    let mut names: Vec<_> = std::fs::read_dir(&data)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    names.sort();
    let victim = data.join(&names[10]);
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap();
    let r = run(&["export", "seq", "--ros2", "out.mcap", "--json"], &d);
    assert_eq!(r.code, Some(0), "{r:#?}");
    let v = &r.json_lines()[0];
    let problems = v["problems"].as_array().unwrap();
    let victim_name = names[10].to_string_lossy().into_owned();
    assert!(
        problems
            .iter()
            .any(|p| p["file"].as_str().unwrap_or("").contains(&victim_name)),
        "the truncated frame is named: {v}"
    );
    assert_eq!(
        v["messages"]["/camera/image_raw"],
        names.len() as u64 - 1,
        "{v}"
    );
}

#[test]
fn case04_export_refuses_an_empty_topic_and_two_types_on_one_topic() {
    let d = dir("case04");
    let s = sample();
    let s = s.to_str().unwrap();
    let r = run(&["export", s, "--ros2", "a.mcap", "--image-topic", ""], &d);
    r.assert_error("--image-topic is empty");
    let r = run(
        &[
            "export",
            s,
            "--ros2",
            "b",
            "--imu-topic",
            "/camera/image_raw",
        ],
        &d,
    );
    r.assert_error("--imu-topic and --image-topic are both `/camera/image_raw`");
    assert!(!d.join("a.mcap").exists() && !d.join("b").exists());
}

#[test]
fn case05_empty_bag_and_wrong_channels_say_what_was_found() {
    let d = dir("case05");
    // A 0-byte bag.
    let empty = d.join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let e = import_error(&empty, &d);
    assert!(
        e.contains("empty.mcap") && e.contains("empty file (0 bytes)"),
        "{e}"
    );
    // The image channel in JSON encoding.
    let bag = edited_bag(
        &d,
        "json.mcap",
        |m| {
            if m.0 == "/camera/image_raw" {
                m.2 = "json".into();
            }
        },
        |_| {},
    );
    let e = import_error(&bag, &d);
    assert!(e.contains("`/camera/image_raw` has 105 messages"), "{e}");
    assert!(
        e.contains("`json`") && e.contains("sensor_msgs/msg/Image"),
        "{e}"
    );
    // The IMU channel in ros1 encoding.
    let bag = edited_bag(
        &d,
        "ros1.mcap",
        |m| {
            if m.0 == "/imu/data" {
                m.2 = "ros1".into();
            }
        },
        |_| {},
    );
    let e = import_error(&bag, &d);
    assert!(e.contains("`/imu/data` has") && e.contains("`ros1`"), "{e}");
    assert!(e.contains("is not cdr"), "{e}");
    // The IMU topic carrying another type.
    let bag = edited_bag(
        &d,
        "type.mcap",
        |m| {
            if m.0 == "/imu/data" {
                m.1 = "geometry_msgs/msg/Vector3".into();
            }
        },
        |_| {},
    );
    let e = import_error(&bag, &d);
    assert!(
        e.contains("`geometry_msgs/msg/Vector3`") && e.contains("is not sensor_msgs/msg/Imu"),
        "{e}"
    );
    // A topic that is absent lists what the bag has.
    let bag = edited_bag(
        &d,
        "renamed.mcap",
        |m| {
            if m.0 == "/imu/data" {
                m.0 = "/imu/raw".into();
            }
        },
        |_| {},
    );
    let e = import_error(&bag, &d);
    assert!(
        e.contains("`/imu/data` is absent") && e.contains("`/imu/raw` ("),
        "{e}"
    );
}
