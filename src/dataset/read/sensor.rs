//! `sensor.yaml` and `dataset.yaml`: typed fields, errors naming the file and field.

use super::*;

pub(super) fn fatal_yaml(path: &Path, e: yaml::YamlError) -> DatasetError {
    DatasetError::Yaml {
        path: path.to_path_buf(),
        line: e.line,
        message: e.message,
    }
}

/// Typed access to a parsed YAML mapping; errors name the file and field.
pub(super) struct Fields<'a> {
    path: &'a Path,
    map: &'a [Entry],
}

impl<'a> Fields<'a> {
    fn entry(&self, field: &str) -> Result<&'a Entry, DatasetError> {
        yaml::get(self.map, field).ok_or_else(|| DatasetError::MissingField {
            path: self.path.to_path_buf(),
            field: field.to_string(),
        })
    }

    fn bad(&self, field: &str, line: usize, reason: String) -> DatasetError {
        DatasetError::Field {
            path: self.path.to_path_buf(),
            field: field.to_string(),
            reason: format!("line {line}: {reason}"),
        }
    }

    fn get<T>(
        &self,
        field: &str,
        conv: impl Fn(&'a Yaml) -> Result<T, String>,
    ) -> Result<T, DatasetError> {
        let e = self.entry(field)?;
        conv(&e.value).map_err(|r| self.bad(field, e.line, r))
    }

    fn opt<T>(
        &self,
        field: &str,
        conv: impl Fn(&'a Yaml) -> Result<T, String>,
    ) -> Result<Option<T>, DatasetError> {
        match yaml::get(self.map, field) {
            None => Ok(None),
            Some(e) => conv(&e.value)
                .map(Some)
                .map_err(|r| self.bad(field, e.line, r)),
        }
    }

    /// A string field that must be one of `allowed`.
    fn one_of(&self, field: &str, allowed: &[&str]) -> Result<String, DatasetError> {
        let e = self.entry(field)?;
        let s = yaml::as_str(&e.value).map_err(|r| self.bad(field, e.line, r))?;
        if allowed.contains(&s) {
            Ok(s.to_string())
        } else {
            Err(self.bad(
                field,
                e.line,
                format!(
                    "`{}` is not supported (expected {})",
                    clip(s),
                    allowed.join(" or ")
                ),
            ))
        }
    }
}

pub(super) fn read_text(path: &Path) -> Result<String, DatasetError> {
    // Regular files only, at most `limits::MAX_TEXT_FILE_BYTES`.
    let bytes = limits::read_capped(path, limits::MAX_TEXT_FILE_BYTES, "YAML")?;
    String::from_utf8(bytes).map_err(|_| DatasetError::Yaml {
        path: path.to_path_buf(),
        line: 0,
        message: "not UTF-8 text".into(),
    })
}

pub(super) fn check_sensor<T>(
    path: &Path,
    v: T,
    check: impl Fn(&T) -> Result<(), (&'static str, String)>,
) -> Result<T, DatasetError> {
    check(&v).map_err(|(field, reason)| DatasetError::Field {
        path: path.to_path_buf(),
        field: field.to_string(),
        reason,
    })?;
    Ok(v)
}

/// Parses `cam0/sensor.yaml` text (EuRoC fields; `comment` optional).
pub fn parse_camera_sensor(text: &str, path: &Path) -> Result<CameraSensor, DatasetError> {
    let map = yaml::parse(text).map_err(|e| fatal_yaml(path, e))?;
    let f = Fields { path, map: &map };
    f.one_of("sensor_type", &["camera"])?;
    f.one_of("camera_model", &["pinhole"])?;
    f.one_of("distortion_model", &["radial-tangential", "radtan"])?;
    let res: [f64; 2] = f.get("resolution", yaml::as_f64_array)?;
    let resolution = {
        let e = f.entry("resolution")?;
        let mut r = [0u32; 2];
        for (k, x) in res.iter().enumerate() {
            let max = limits::MAX_IMAGE_SIDE_PX;
            if !(x.fract() == 0.0 && *x >= 1.0 && *x <= max as f64) {
                return Err(f.bad(
                    "resolution",
                    e.line,
                    format!("element {k}: expected an integer in [1, {max}], got {x}"),
                ));
            }
            r[k] = *x as u32;
        }
        r
    };
    let s = CameraSensor {
        comment: f
            .opt("comment", |v| yaml::as_str(v).map(str::to_string))?
            .unwrap_or_default(),
        t_bs: f.get("T_BS", yaml::as_matrix4)?,
        rate_hz: f.get("rate_hz", yaml::as_f64)?,
        resolution,
        intrinsics: f.get("intrinsics", yaml::as_f64_array)?,
        distortion_coefficients: f.get("distortion_coefficients", yaml::as_f64_array)?,
    };
    check_sensor(path, s, CameraSensor::check)
}

/// Parses `imu0/sensor.yaml` text (`sensor_type`, `T_BS`, `rate_hz` required; noise optional).
pub fn parse_imu_sensor(text: &str, path: &Path) -> Result<ImuSensor, DatasetError> {
    let map = yaml::parse(text).map_err(|e| fatal_yaml(path, e))?;
    let f = Fields { path, map: &map };
    f.one_of("sensor_type", &["imu"])?;
    let s = ImuSensor {
        comment: f
            .opt("comment", |v| yaml::as_str(v).map(str::to_string))?
            .unwrap_or_default(),
        t_bs: f.get("T_BS", yaml::as_matrix4)?,
        rate_hz: f.get("rate_hz", yaml::as_f64)?,
        gyroscope_noise_density: f.opt("gyroscope_noise_density", yaml::as_f64)?,
        gyroscope_random_walk: f.opt("gyroscope_random_walk", yaml::as_f64)?,
        accelerometer_noise_density: f.opt("accelerometer_noise_density", yaml::as_f64)?,
        accelerometer_random_walk: f.opt("accelerometer_random_walk", yaml::as_f64)?,
    };
    check_sensor(path, s, ImuSensor::check)
}

/// `extra_tags: [[id, size_m, forward_m, right_m], ...]`.
fn parse_extra_tags(v: &Yaml) -> Result<Vec<crate::camera::PlateTag>, String> {
    let Yaml::Seq(items) = v else {
        return Err("expected a list of [id, size_m, forward_m, right_m]".into());
    };
    items
        .iter()
        .enumerate()
        .map(|(k, item)| {
            let at = |e: String| format!("tag {k}: {e}");
            let Yaml::Seq(f) = item else {
                return Err(at("expected [id, size_m, forward_m, right_m]".into()));
            };
            if f.len() != 4 {
                return Err(at(format!(
                    "expected 4 numbers [id, size_m, forward_m, right_m], got {}",
                    f.len()
                )));
            }
            let id = yaml::as_u32(&f[0]).map_err(at)?;
            let size_m = yaml::as_f64(&f[1]).map_err(at)?;
            let offset_m = [
                yaml::as_f64(&f[2]).map_err(at)?,
                yaml::as_f64(&f[3]).map_err(at)?,
            ];
            if !(size_m > 0.0 && size_m.is_finite()) {
                return Err(at(format!("size_m must be > 0, got {size_m}")));
            }
            if !offset_m.iter().all(|v| v.is_finite()) {
                return Err(at(format!("offset must be finite, got {offset_m:?}")));
            }
            Ok(crate::camera::PlateTag {
                id,
                size_m,
                offset_m,
            })
        })
        .collect()
}

/// Parses `dataset.yaml` text (every field required but `comment`).
pub fn parse_dataset_meta(text: &str, path: &Path) -> Result<DatasetMeta, DatasetError> {
    let map = yaml::parse(text).map_err(|e| fatal_yaml(path, e))?;
    let f = Fields { path, map: &map };
    let format_version = f.get("format_version", yaml::as_u32)?;
    if format_version == 0 || format_version > FORMAT_VERSION {
        let e = f.entry("format_version")?;
        return Err(f.bad(
            "format_version",
            e.line,
            format!("version {format_version} is not supported (this tagloop reads 1..={FORMAT_VERSION})"),
        ));
    }
    let world_frame = f.one_of("world_frame", &["NED"])?;
    let positive = |field: &str| -> Result<f64, DatasetError> {
        let v = f.get(field, yaml::as_f64)?;
        if v > 0.0 {
            Ok(v)
        } else {
            let e = f.entry(field)?;
            Err(f.bad(field, e.line, format!("must be > 0, got {v}")))
        }
    };
    let tag_size_m = positive("tag_size_m")?;
    let gravity_mps2 = positive("gravity_mps2")?;
    let plate_height_m = f.get("plate_height_m", yaml::as_f64)?;
    if plate_height_m < 0.0 {
        let e = f.entry("plate_height_m")?;
        return Err(f.bad(
            "plate_height_m",
            e.line,
            format!("must be >= 0, got {plate_height_m}"),
        ));
    }
    Ok(DatasetMeta {
        format_version,
        world_frame,
        tag_family: f.get("tag_family", |v| yaml::as_str(v).map(str::to_string))?,
        tag_id: f.get("tag_id", yaml::as_u32)?,
        tag_size_m,
        plate_height_m,
        gravity_mps2,
        extra_tags: f.opt("extra_tags", parse_extra_tags)?.unwrap_or_default(),
        comment: f
            .opt("comment", |v| yaml::as_str(v).map(str::to_string))?
            .unwrap_or_default(),
    })
}
