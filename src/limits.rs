//! Input limits and guarded file access, shared by every reader and writer.
//!
//! Consumes paths and user-supplied numbers; produces bytes, checked numbers or a named
//! error. Every limit a command enforces is a constant here (listed in docs/limits.md), so a
//! reader never blocks on a FIFO, never reads `/dev/zero` until the kernel steps in, and no
//! writer replaces a user's files without `--force`.

use std::io::Read;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Largest image file read (PNG, JPEG, GIF), bytes.
pub const MAX_IMAGE_FILE_BYTES: u64 = 256 << 20;
/// Largest parameter or metadata file read (TOML, YAML), bytes.
pub const MAX_TEXT_FILE_BYTES: u64 = 16 << 20;
/// Largest CSV file read (a 200 Hz IMU log of a full day is ~2 GB; a sequence of hours
/// stays far below this), bytes.
pub const MAX_CSV_FILE_BYTES: u64 = 2 << 30;
/// Largest decoded image, pixels (8192 x 8192, the CLI's largest camera resolution).
pub const MAX_IMAGE_PIXELS: u64 = 8192 * 8192;
/// Largest image side the AprilTag C library accepts (it asserts `w < 32768`), px.
pub const MAX_IMAGE_SIDE_PX: u32 = 32_767;
/// Longest simulated or recorded duration (the scenario files' `duration_s` limit), s.
pub const MAX_DURATION_S: f64 = 86_400.0;
/// Most Monte Carlo runs of one `sim --runs`.
pub const MAX_RUNS: u64 = 100_000;
/// Most frames of one benchmark (`--frames`).
pub const MAX_BENCH_FRAMES: u64 = 10_000_000;
/// Most distinct frames `bench detect` renders before timing (`--distinct`).
pub const MAX_DISTINCT_FRAMES: u64 = 10_000;
/// Camera rate range of `bench latency --rate` (the scenario files' `camera.rate_hz`), Hz.
pub const RATE_RANGE_HZ: (f64, f64) = (0.1, 1000.0);
/// Largest magnitude of a scenario's start position, m.
pub const MAX_START_POSITION_M: f64 = 10_000.0;
/// Truth beyond these bounds stops a simulation (position magnitude, m; speed, m/s).
pub const MAX_TRUTH_POSITION_M: f64 = 1e4;
/// Truth speed beyond which a simulation stops, m/s.
pub const MAX_TRUTH_SPEED_MPS: f64 = 1e3;

/// Largest robot acceleration `|u1|` a trajectory may ask for, m/s^2 (2 g: beyond the
/// traction of any wheeled ground robot).
pub const MAX_ROBOT_ACCEL_MPS2: f64 = 20.0;
/// Largest robot yaw rate `|u2|` a trajectory may ask for, rad/s.
pub const MAX_ROBOT_YAW_RATE_RADPS: f64 = 10.0;
/// Largest robot speed a trajectory may start with or cruise at, m/s.
pub const MAX_ROBOT_SPEED_MPS: f64 = 20.0;
/// Largest altimeter range a reading may have, m (far beyond any sonar or lidar
/// altimeter; a larger value is a corrupt reading).
pub const MAX_ALTIMETER_RANGE_M: f64 = 10_000.0;
/// Largest wind-gust force per axis, N (ten times the weight of the shipped airframe; a
/// larger one throws the quadrotor out of the simulated volume at once).
pub const MAX_GUST_FORCE_N: f64 = 100.0;
/// Magnitude from which [`readable`] prints a number in scientific notation.
pub const READABLE_LARGE: f64 = 1e6;

/// A number for an error message: plain below [`READABLE_LARGE`] in magnitude, scientific
/// (`1e300`) from there and for tiny non-zero values, so no message holds a 300-digit number.
pub fn readable(v: f64) -> String {
    let a = v.abs();
    if v.is_finite() && (a >= READABLE_LARGE || (a > 0.0 && a < 1e-6)) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// What went wrong reading an input file.
#[derive(Debug, Error)]
pub enum InputError {
    /// The file does not exist.
    #[error("{path}: not found")]
    NotFound {
        /// The file.
        path: PathBuf,
    },
    /// The path is a directory, FIFO, device or socket, not a regular file.
    #[error("{path}: not a regular file ({kind}); only regular files are read")]
    NotRegular {
        /// The path.
        path: PathBuf,
        /// What it is instead (`a directory`, `a FIFO`, ...).
        kind: &'static str,
    },
    /// The file is larger than the cap for its kind.
    #[error("{path}: {size} bytes is over the {cap}-byte limit for {what} files")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size (or the bytes read before stopping), bytes.
        size: u64,
        /// The cap, bytes.
        cap: u64,
        /// The kind of file, as the cap names it (`text`, `image`, ...).
        what: &'static str,
    },
    /// The file's metadata or contents cannot be read (text files: not UTF-8).
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

impl InputError {
    /// The file is absent (callers with optional files treat this as "not given").
    pub(crate) fn is_not_found(&self) -> bool {
        matches!(self, Self::NotFound { .. })
    }
}

fn file_kind(ft: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if ft.is_dir() {
        "a directory"
    } else if ft.is_fifo() {
        "a FIFO"
    } else if ft.is_char_device() {
        "a character device"
    } else if ft.is_block_device() {
        "a block device"
    } else if ft.is_socket() {
        "a socket"
    } else {
        "not a file"
    }
}

/// Refuses a path that exists but is neither a regular file nor a directory (symlinks
/// followed), naming what it is, without opening it: opening a FIFO blocks, and a device
/// reads without end. An absent path passes (the caller reports it in its own terms).
pub fn check_openable(path: &Path) -> Result<(), InputError> {
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() || m.is_dir() => Ok(()),
        Ok(m) => Err(InputError::NotRegular {
            path: path.to_path_buf(),
            kind: file_kind(&m.file_type()),
        }),
        Err(_) => Ok(()),
    }
}

/// Checks that `path` is a regular file (symlinks followed) of at most `cap` bytes, without
/// opening it (opening a FIFO blocks). Returns its size.
pub(crate) fn check_regular(path: &Path, cap: u64, what: &'static str) -> Result<u64, InputError> {
    let meta = std::fs::metadata(path).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            InputError::NotFound {
                path: path.to_path_buf(),
            }
        } else {
            InputError::Io {
                path: path.to_path_buf(),
                source,
            }
        }
    })?;
    let ft = meta.file_type();
    if !ft.is_file() {
        return Err(InputError::NotRegular {
            path: path.to_path_buf(),
            kind: file_kind(&ft),
        });
    }
    if meta.len() > cap {
        return Err(InputError::TooLarge {
            path: path.to_path_buf(),
            size: meta.len(),
            cap,
            what,
        });
    }
    Ok(meta.len())
}

/// Reads a regular file of at most `cap` bytes (`what` names the kind of file in the error).
/// The read itself is bounded too, so a file that grows while read cannot exceed `cap`.
pub(crate) fn read_capped(
    path: &Path,
    cap: u64,
    what: &'static str,
) -> Result<Vec<u8>, InputError> {
    let size = check_regular(path, cap, what)?;
    let io = |source| InputError::Io {
        path: path.to_path_buf(),
        source,
    };
    let f = std::fs::File::open(path).map_err(io)?;
    let mut out = Vec::with_capacity(size as usize);
    f.take(cap + 1).read_to_end(&mut out).map_err(io)?;
    if out.len() as u64 > cap {
        return Err(InputError::TooLarge {
            path: path.to_path_buf(),
            size: out.len() as u64,
            cap,
            what,
        });
    }
    Ok(out)
}

/// [`read_capped`] for text (TOML, YAML): at most [`MAX_TEXT_FILE_BYTES`], UTF-8.
pub(crate) fn read_text(path: &Path) -> Result<String, InputError> {
    let bytes = read_capped(path, MAX_TEXT_FILE_BYTES, "text")?;
    String::from_utf8(bytes).map_err(|e| InputError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, e.utf8_error()),
    })
}

/// Why an output directory was refused.
#[derive(Debug, Error)]
pub enum OutputError {
    /// The output directory's path exists and is not a directory.
    #[error("{flag} {path}: exists and is not a directory")]
    NotADirectory {
        /// The option naming the path (`--out`).
        flag: String,
        /// The path.
        path: PathBuf,
    },
    /// The output directory holds files and `--force` is not given.
    #[error("{flag} {path}: directory is not empty (its files would be overwritten); choose another directory or pass --force")]
    NotEmpty {
        /// The option naming the path (`--out`).
        flag: String,
        /// The directory.
        path: PathBuf,
    },
    /// The output file's path is a directory.
    #[error("{flag} {path}: is a directory, expected a file name")]
    IsADirectory {
        /// The option naming the path (`--out`, `--mcap`).
        flag: String,
        /// The path.
        path: PathBuf,
    },
    /// The output file exists and `--force` is not given.
    #[error(
        "{flag} {path}: file exists (it would be overwritten); choose another name or pass --force"
    )]
    FileExists {
        /// The option naming the path (`--out`, `--mcap`).
        flag: String,
        /// The file.
        path: PathBuf,
    },
    /// Another run holds the directory's lock file.
    #[error("{flag} {path}: in use by another run (lock file {lock}, held by {holder})")]
    InUse {
        /// The option naming the path (`--out`).
        flag: String,
        /// The directory.
        path: PathBuf,
        /// The lock file.
        lock: PathBuf,
        /// Who holds it.
        holder: String,
    },
    /// The output directory cannot be listed or created.
    #[error("{flag} {path}: cannot create: {source}")]
    Io {
        /// The option naming the path (`--out`).
        flag: String,
        /// The directory.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// Prepares an output directory: creates it when absent; refuses an existing non-directory,
/// and a non-empty directory unless `force` (then files in it are overwritten). `flag`
/// names the option in errors (`--out`).
pub fn prepare_output_dir(dir: &Path, force: bool, flag: &str) -> Result<(), OutputError> {
    let io = |source| OutputError::Io {
        flag: flag.to_string(),
        path: dir.to_path_buf(),
        source,
    };
    match std::fs::metadata(dir) {
        Ok(m) if !m.is_dir() => Err(OutputError::NotADirectory {
            flag: flag.to_string(),
            path: dir.to_path_buf(),
        }),
        Ok(_) => {
            let mut entries = std::fs::read_dir(dir).map_err(io)?;
            if !force && entries.next().is_some() {
                return Err(OutputError::NotEmpty {
                    flag: flag.to_string(),
                    path: dir.to_path_buf(),
                });
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            std::fs::create_dir_all(dir).map_err(io)
        }
        Err(e) => Err(io(e)),
    }
}

/// The temporary name every writer uses beside its final file: `.NAME.tmp` in the same
/// directory (so the final `rename` is atomic, and a killed run leaves only this hidden name).
pub fn temp_sibling(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp"))
}

/// [`temp_sibling`] for writers that pick the format from the extension (the plotting
/// backends): `dir/.NAME.tmp.EXT` for `dir/NAME.EXT`.
pub fn temp_sibling_keeping_extension(path: &Path) -> PathBuf {
    match (path.file_stem(), path.extension()) {
        (Some(stem), Some(ext)) => path.with_file_name(format!(
            ".{}.tmp.{}",
            stem.to_string_lossy(),
            ext.to_string_lossy()
        )),
        _ => temp_sibling(path),
    }
}

/// The lock file that claims an output directory for one run ([`claim_output_dir`]).
pub const OUTPUT_LOCK_NAME: &str = ".tagloop.lock";

/// An output directory claimed by this process: its lock file is created exclusively and
/// removed when the claim is dropped.
#[derive(Debug)]
pub struct OutputClaim {
    lock: PathBuf,
}

impl OutputClaim {
    /// The lock file.
    pub fn lock_path(&self) -> &Path {
        &self.lock
    }
}

impl Drop for OutputClaim {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.lock);
    }
}

/// Claims the exclusive lock file `name` in `dir` (which must exist): the exclusive create
/// is atomic, so of two runs at once exactly one gets it. `flag` names the option in errors.
pub fn claim_lock(dir: &Path, name: &str, flag: &str) -> Result<OutputClaim, OutputError> {
    let lock = dir.join(name);
    match std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&lock)
    {
        Ok(mut f) => {
            use std::io::Write;
            let _ = writeln!(f, "{}", std::process::id());
            Ok(OutputClaim { lock })
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            let pid = std::fs::read_to_string(&lock)
                .ok()
                .and_then(|t| t.trim().parse::<u32>().ok());
            let holder = match pid {
                Some(p) if Path::new(&format!("/proc/{p}")).exists() => {
                    format!("process {p}, still running")
                }
                Some(p) => format!("process {p}, no longer running: remove the lock file if no run is using the directory"),
                None => "an unknown process".to_string(),
            };
            Err(OutputError::InUse {
                flag: flag.to_string(),
                path: dir.to_path_buf(),
                lock,
                holder,
            })
        }
        Err(source) => Err(OutputError::Io {
            flag: flag.to_string(),
            path: lock,
            source,
        }),
    }
}

/// [`prepare_output_dir`], then claims the directory for this run ([`claim_lock`] of
/// [`OUTPUT_LOCK_NAME`]) before checking that it is empty, so a second run at once is refused
/// by name even with `force`. Hold the claim until the outputs are written.
pub fn claim_output_dir(dir: &Path, force: bool, flag: &str) -> Result<OutputClaim, OutputError> {
    match std::fs::metadata(dir) {
        Ok(m) if !m.is_dir() => {
            return Err(OutputError::NotADirectory {
                flag: flag.to_string(),
                path: dir.to_path_buf(),
            })
        }
        Ok(_) => {}
        Err(_) => std::fs::create_dir_all(dir).map_err(|source| OutputError::Io {
            flag: flag.to_string(),
            path: dir.to_path_buf(),
            source,
        })?,
    }
    let claim = claim_lock(dir, OUTPUT_LOCK_NAME, flag)?;
    let io = |source| OutputError::Io {
        flag: flag.to_string(),
        path: dir.to_path_buf(),
        source,
    };
    let others = std::fs::read_dir(dir)
        .map_err(io)?
        .filter_map(Result::ok)
        .any(|e| e.file_name() != OUTPUT_LOCK_NAME);
    if !force && others {
        return Err(OutputError::NotEmpty {
            flag: flag.to_string(),
            path: dir.to_path_buf(),
        });
    }
    Ok(claim)
}

/// Checks that an output file may be written: refuses an existing directory, and an existing
/// file unless `force`. `flag` names the option in errors (`--out`, `--mcap`).
pub fn prepare_output_file(path: &Path, force: bool, flag: &str) -> Result<(), OutputError> {
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => Err(OutputError::IsADirectory {
            flag: flag.to_string(),
            path: path.to_path_buf(),
        }),
        Ok(_) if !force => Err(OutputError::FileExists {
            flag: flag.to_string(),
            path: path.to_path_buf(),
        }),
        _ => Ok(()),
    }
}

/// A flag value out of its documented range.
#[derive(Debug, Error, PartialEq)]
#[error("{flag} must be in [{lo}, {hi}], got {value}")]
pub struct RangeError {
    /// The flag, as spelled on the command line.
    pub flag: String,
    /// The value given, formatted.
    pub value: String,
    /// Lower bound of the range, formatted.
    pub lo: String,
    /// Upper bound of the range, formatted.
    pub hi: String,
}

/// `value` (a float flag) must be finite and in `[lo, hi]`.
pub fn flag_in_range(flag: &str, value: f64, lo: f64, hi: f64) -> Result<f64, RangeError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(RangeError {
            flag: flag.into(),
            value: readable(value),
            lo: readable(lo),
            hi: readable(hi),
        })
    }
}

/// `value` (an integer flag) must be in `[lo, hi]`.
pub fn count_in_range(flag: &str, value: u64, lo: u64, hi: u64) -> Result<u64, RangeError> {
    if (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(RangeError::new(flag, value, lo, hi))
    }
}

impl RangeError {
    fn new<T: std::fmt::Display>(flag: &str, value: T, lo: T, hi: T) -> Self {
        Self {
            flag: flag.into(),
            value: value.to_string(),
            lo: lo.to_string(),
            hi: hi.to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("tagloop-limits-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn reads_only_regular_files_under_the_cap() {
        let d = tmp("read");
        let f = d.join("a.txt");
        std::fs::write(&f, b"hello").unwrap();
        assert_eq!(read_capped(&f, 5, "test").unwrap(), b"hello");
        let e = read_capped(&f, 4, "test").unwrap_err();
        assert!(
            matches!(
                e,
                InputError::TooLarge {
                    size: 5,
                    cap: 4,
                    ..
                }
            ),
            "{e}"
        );
        let e = read_capped(&d, 100, "test").unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
        let e = read_capped(Path::new("/dev/zero"), 100, "test")
            .unwrap_err()
            .to_string();
        assert!(e.contains("character device"), "{e}");
        assert!(read_capped(&d.join("nope"), 1, "test")
            .unwrap_err()
            .is_not_found());
    }

    #[test]
    fn output_dir_refuses_non_empty_without_force() {
        let d = tmp("out");
        let fresh = d.join("fresh");
        prepare_output_dir(&fresh, false, "--out").unwrap();
        assert!(fresh.is_dir());
        // Empty existing directory: fine.
        prepare_output_dir(&fresh, false, "--out").unwrap();
        std::fs::write(fresh.join("log.csv"), b"x").unwrap();
        let e = prepare_output_dir(&fresh, false, "--out")
            .unwrap_err()
            .to_string();
        assert!(e.contains("--out") && e.contains("--force"), "{e}");
        prepare_output_dir(&fresh, true, "--out").unwrap();
        let e = prepare_output_dir(&fresh.join("log.csv"), true, "--out")
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a directory"), "{e}");
    }

    #[test]
    fn ranges_name_the_flag_and_limits() {
        assert_eq!(flag_in_range("--rate", 30.0, 0.1, 1000.0), Ok(30.0));
        let e = flag_in_range("--rate", 1e-9, 0.1, 1000.0)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "--rate must be in [0.1, 1000], got 1e-9");
        assert!(flag_in_range("--rate", f64::NAN, 0.1, 1000.0).is_err());
        assert!(count_in_range("--runs", 0, 1, MAX_RUNS).is_err());
        assert_eq!(count_in_range("--runs", 3, 1, MAX_RUNS), Ok(3));
    }
}
