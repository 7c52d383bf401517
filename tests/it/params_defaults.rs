//! One source of defaults: for every parameter struct with a shipped file in `models/`,
//! `Default` is what that file parses to, a partial user file takes the shipped value of every
//! key it leaves out, and the struct's own serde defaults never disagree with the shipped file
//! (a key left out of a file deserialized without the shipped base either has the shipped
//! value or is refused by name).

use serde::de::DeserializeOwned;
use std::fmt::Debug;
use std::path::Path;
use tagloop::camera::{CameraParams, TargetParams};
use tagloop::control::GainsFile;
use tagloop::detect::DetectorConfig;
use tagloop::dynamics::Airframe;
use tagloop::estimate::EstimatorParams;
use tagloop::params::{self, Shipped};
use tagloop::sensors::SensorParams;

/// Every leaf key of a TOML table as a path of keys (arrays count as leaves).
fn leaf_paths(t: &toml::Table, prefix: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    for (k, v) in t {
        prefix.push(k.clone());
        match v {
            toml::Value::Table(sub) => leaf_paths(sub, prefix, out),
            _ => out.push(prefix.clone()),
        }
        prefix.pop();
    }
}

/// The shipped table without the key at `path` (and without tables left empty by it).
fn without(t: &toml::Table, path: &[String]) -> toml::Table {
    let mut t = t.clone();
    fn remove(t: &mut toml::Table, path: &[String]) {
        if path.len() == 1 {
            t.remove(&path[0]);
            return;
        }
        if let Some(toml::Value::Table(sub)) = t.get_mut(&path[0]) {
            remove(sub, &path[1..]);
            if sub.is_empty() {
                t.remove(&path[0]);
            }
        }
    }
    remove(&mut t, path);
    t
}

fn check<T: Shipped + DeserializeOwned + PartialEq + Debug>() -> usize {
    let shipped = T::shipped();
    let text = params::embedded(T::FILE).expect("embedded file");
    let table: toml::Table = toml::from_str(text).expect("shipped TOML");
    let origin = Path::new("user.toml");

    // An empty file is the shipped file.
    let empty: T = params::parse("", origin).expect("empty file");
    assert_eq!(empty, shipped, "{}: an empty file", T::FILE);

    let mut paths = Vec::new();
    leaf_paths(&table, &mut Vec::new(), &mut paths);
    assert!(!paths.is_empty(), "{} has keys", T::FILE);
    for path in &paths {
        let name = path.join(".");
        let leaf = path.last().expect("non-empty path");
        let partial = toml::to_string(&without(&table, path)).expect("TOML");

        // Read over the shipped file: the shipped value, or (a table replaced whole) refused
        // with the key's name.
        match params::parse::<T>(&partial, origin) {
            Ok(v) => assert_eq!(v, shipped, "{}: file without `{name}`", T::FILE),
            Err(e) => assert!(
                T::WHOLE_TABLES.contains(&path[0].as_str()) && e.to_string().contains(leaf),
                "{}: file without `{name}` refused but not for that key: {e}",
                T::FILE
            ),
        }

        // Deserialized alone, by serde: a default the struct carries must be the shipped value.
        match toml::from_str::<T>(&partial) {
            // A table of alternatives (the intrinsics) leaves the choice to validation.
            Ok(v) if T::WHOLE_TABLES.contains(&path[0].as_str()) && v != shipped => {
                let e = v
                    .validate()
                    .expect_err("an incomplete table of alternatives");
                assert!(
                    e.reason.contains(leaf.as_str()) || e.field.contains(leaf.as_str()),
                    "{}: without `{name}` refused for another reason: {e:?}",
                    T::FILE
                );
            }
            Ok(v) => assert_eq!(
                v,
                shipped,
                "{}: the serde default of `{name}` differs from the shipped value",
                T::FILE
            ),
            Err(e) => assert!(
                e.to_string().contains(leaf),
                "{}: without `{name}` serde fails for another reason: {e}",
                T::FILE
            ),
        }
    }
    paths.len()
}

#[test]
fn every_shipped_file_is_the_default_of_its_struct() {
    assert_eq!(Airframe::default(), Airframe::shipped());
    assert_eq!(SensorParams::default(), SensorParams::shipped());
    assert_eq!(CameraParams::default(), CameraParams::shipped());
    assert_eq!(TargetParams::default(), TargetParams::shipped());
    assert_eq!(GainsFile::default(), GainsFile::shipped());
    assert_eq!(EstimatorParams::default(), EstimatorParams::shipped());
    assert_eq!(DetectorConfig::default(), DetectorConfig::shipped());
}

#[test]
fn sub_struct_defaults_are_the_shipped_sections() {
    let c = CameraParams::shipped();
    assert_eq!(c.distortion, Default::default());
    assert_eq!(c.mount, Default::default());
    assert_eq!(c.render, Default::default());
    assert_eq!(c.scene, Default::default());
    assert_eq!(c.sensor, Default::default());
    assert_eq!(c.sensor.exposure, Default::default());
    assert_eq!(c.sensor.read_noise, Default::default());
    assert_eq!(c.sensor.shot_noise, Default::default());
    assert_eq!(c.sensor.vignetting, Default::default());
    assert_eq!(c.sensor.motion_blur, Default::default());
    let d = DetectorConfig::shipped();
    assert_eq!(d.apriltag, Default::default());
    assert_eq!(d.opencv, Default::default());
    let e = EstimatorParams::shipped();
    assert_eq!(e.imu_bias, Default::default());
    assert_eq!(e.imu_scale, Default::default());
    assert_eq!(GainsFile::shipped().overrides, Default::default());
}

#[test]
fn a_partial_file_takes_the_shipped_value_of_every_key_it_leaves_out() {
    let keys = check::<Airframe>()
        + check::<SensorParams>()
        + check::<CameraParams>()
        + check::<TargetParams>()
        + check::<GainsFile>()
        + check::<EstimatorParams>()
        + check::<DetectorConfig>();
    // The shipped files hold well over a hundred keys; fewer means the walk lost some.
    assert!(keys > 150, "{keys} keys checked");
}

#[test]
fn off_unsets_an_optional_value_the_shipped_file_sets() {
    let text = "[camera]\nnoise_by_size = \"off\"\n";
    let p: EstimatorParams = params::parse(text, Path::new("user.toml")).expect("off");
    assert_eq!(p.camera.noise_by_size, None);
    let mut want = EstimatorParams::shipped();
    want.camera.noise_by_size = None;
    assert_eq!(p, want);
    let e = params::parse::<EstimatorParams>(
        "[camera]\nnoise_by_size = \"of\"\n",
        Path::new("user.toml"),
    )
    .expect_err("a misspelt off");
    assert!(
        e.to_string().contains("user.toml") && e.to_string().contains("noise_by_size"),
        "{e}"
    );
}

#[test]
fn intrinsics_are_replaced_whole() {
    let text = "[intrinsics]\nwidth = 320\nheight = 240\nfx = 200.0\nfy = 200.0\ncx = 160.0\n\
                cy = 120.0\n";
    let c: CameraParams = params::parse(text, Path::new("cam.toml")).expect("focal lengths");
    assert_eq!(c.intrinsics.hfov_deg, None);
    assert_eq!(c.intrinsics.fx, Some(200.0));
    assert_eq!(c.render, CameraParams::shipped().render);
}
