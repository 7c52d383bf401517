//! Batches of closed-loop runs (Monte Carlo): the one function that `sim --runs` and `mc`
//! call, the per-run seed, and the split of a batch into shards.
//!
//! Consumes a list of [`RunSpec`] (scenario and models of each run, already overridden by
//! any sweep); produces one [`RunOutcome`] per run, in index order. Runs go over rayon's
//! pool; each run is single-run deterministic, so the outcomes do not depend on the thread
//! count, and since run `j`'s seed and sweep values are functions of `j` alone, not on how
//! a batch is split into shards either.

use super::{ChainError, Metrics, Models, Scenario, SimOptions, SimResult};
use crate::interrupt::StopFlag;
use rayon::prelude::*;
use thiserror::Error;

/// One run of a batch.
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// Index of the run in the whole batch (0-based, shard-independent).
    pub index: u64,
    /// The run's scenario, with its own seed and any swept values applied.
    pub scenario: Scenario,
    /// The run's models.
    pub models: Models,
    /// Swept parameters and their values for this run (empty without a sweep).
    pub values: Vec<(String, f64)>,
}

/// What one run of a batch produced.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Index of the run in the whole batch (0-based).
    pub index: u64,
    /// Swept parameters and their values for this run (empty without a sweep).
    pub values: Vec<(String, f64)>,
    /// The run's metrics.
    pub metrics: Metrics,
    /// Estimator rejection counters, `(source, reason, count)`.
    pub rejections: Vec<(String, String, u64)>,
    /// `(t_s, NEES)` at every logged step after the settling time, for the Monte Carlo
    /// consistency check ([`super::metrics::settled_nees`]).
    pub settled_nees: Vec<(f64, f64)>,
}

/// SplitMix64's finaliser: a bijective 64-bit mix (Steele, Lea, Flood 2014).
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The seed of run `index` of a batch whose scenario seed is `base`:
/// `mix64(mix64(base) ^ mix64(index + golden))`. A pure function of `(base, index)`, so a run
/// has the same seed whichever shard runs it; neighbouring indices give unrelated seeds.
pub fn run_seed(base: u64, index: u64) -> u64 {
    mix64(mix64(base) ^ mix64(index.wrapping_add(0x9e37_79b9_7f4a_7c15)))
}

/// Runs every spec (in parallel over rayon's pool) and returns the outcomes in the specs'
/// order. `on_done` is called once per finished run (from worker threads), e.g. to advance
/// a progress bar. The first failing run's error is returned.
pub fn run_batch(
    specs: Vec<RunSpec>,
    on_done: &(dyn Fn() + Sync),
) -> Result<Vec<RunOutcome>, ChainError> {
    run_batch_until(specs, on_done, &StopFlag::never())
}

/// [`run_batch`] that stops starting runs once `stop` is set, and ends the runs in progress
/// early; only the runs that finished in full are returned (in the specs' order). The caller
/// tells an interrupted batch by `stop.is_set()`.
pub fn run_batch_until(
    specs: Vec<RunSpec>,
    on_done: &(dyn Fn() + Sync),
    stop: &StopFlag,
) -> Result<Vec<RunOutcome>, ChainError> {
    let tables = crate::detect::apriltag::FamilyTables::new();
    let done: Vec<Option<RunOutcome>> = specs
        .into_par_iter()
        .map(|spec| {
            if stop.is_set() {
                return Ok(None);
            }
            let options = SimOptions {
                stop: stop.clone(),
                detector_tables: tables.clone(),
                ..SimOptions::default()
            };
            let res = super::Sim::new(spec.scenario, spec.models, options)?.run()?;
            if stop.is_set() {
                return Ok(None);
            }
            on_done();
            Ok(Some(RunOutcome::new(spec.index, spec.values, res)))
        })
        .collect::<Result<_, ChainError>>()?;
    Ok(done.into_iter().flatten().collect())
}

/// Runs every spec one after the other with `run` (a run that must have the machine to
/// itself, e.g. `sim --threaded`, whose measured stage times would otherwise include the
/// other runs' load) and returns the outcomes in the specs' order.
pub fn run_batch_serial(
    specs: Vec<RunSpec>,
    on_done: &dyn Fn(),
    run: &mut dyn FnMut(Scenario, Models) -> Result<SimResult, ChainError>,
) -> Result<Vec<RunOutcome>, ChainError> {
    specs
        .into_iter()
        .map(|spec| {
            let res = run(spec.scenario, spec.models)?;
            on_done();
            Ok(RunOutcome::new(spec.index, spec.values, res))
        })
        .collect()
}

impl RunOutcome {
    /// What the batch keeps of a finished run.
    pub fn new(index: u64, values: Vec<(String, f64)>, res: SimResult) -> Self {
        Self {
            index,
            values,
            settled_nees: super::metrics::settled_nees(&res.scenario, &res.log),
            metrics: res.metrics,
            rejections: res.rejections,
        }
    }
}

/// Which share of a batch this process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 0-based.
    pub index: u32,
    /// Number of shards the batch is split into (at least 1).
    pub count: u32,
}

/// A shard setting that cannot be used; the errors name the flag or variable.
#[derive(Debug, Error, PartialEq)]
pub enum ShardError {
    /// The value is not a number (environment) or not `I/K` (`--shard`).
    #[error("{source_name}: `{value}` is not a shard `I/K` with 0 <= I < K")]
    Malformed {
        /// The flag or environment variable.
        source_name: String,
        /// The value given.
        value: String,
    },
    /// The shard index is not below the shard count (or the count is 0 or too large).
    #[error("{source_name}: shard index {index} is not below the shard count {count}")]
    OutOfRange {
        /// The flag or environment variable.
        source_name: String,
        /// The index given.
        index: u64,
        /// The count given.
        count: u64,
    },
    /// `SLURM_ARRAY_TASK_ID` is below `SLURM_ARRAY_TASK_MIN`.
    #[error("SLURM_ARRAY_TASK_ID {id} is below SLURM_ARRAY_TASK_MIN {min}")]
    BelowMin {
        /// The task id.
        id: u64,
        /// The array's first id.
        min: u64,
    },
    /// Two sources give different shard counts.
    #[error("{flag} {given} disagrees with {var} {env}: give one of them (or make them agree)")]
    CountMismatch {
        /// The flag or variable that gave a count (`--shard-count`, `TAGLOOP_SHARD_COUNT`).
        flag: String,
        /// Its count.
        given: u64,
        /// The batch engine's variable.
        var: String,
        /// Its count.
        env: u64,
    },
    /// A batch engine's index variable is set but no shard count is known.
    #[error(
        "{index_var} is set but the shard count is not: pass --shard-count K (or set \
         TAGLOOP_SHARD_COUNT)"
    )]
    NoCount {
        /// The variable that gave the index.
        index_var: String,
    },
}

impl Shard {
    /// The whole batch as one shard.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Parses `I/K` (`source_name` names the flag or variable in errors).
    pub fn parse(value: &str, source_name: &str) -> Result<Self, ShardError> {
        let bad = || ShardError::Malformed {
            source_name: source_name.into(),
            value: value.into(),
        };
        let (i, k) = value.split_once('/').ok_or_else(bad)?;
        let i: u64 = i.trim().parse().map_err(|_| bad())?;
        let k: u64 = k.trim().parse().map_err(|_| bad())?;
        Self::checked(i, k, source_name)
    }

    fn checked(index: u64, count: u64, source_name: &str) -> Result<Self, ShardError> {
        if count == 0 || index >= count || count > u32::MAX as u64 {
            return Err(ShardError::OutOfRange {
                source_name: source_name.into(),
                index,
                count,
            });
        }
        Ok(Self {
            index: index as u32,
            count: count as u32,
        })
    }

    /// The shard from an explicit `--shard I/K`, else from a batch engine's environment:
    /// Slurm job arrays (`SLURM_ARRAY_TASK_ID` minus `SLURM_ARRAY_TASK_MIN` when set, of
    /// `SLURM_ARRAY_TASK_COUNT`), Kubernetes Indexed Jobs (`JOB_COMPLETION_INDEX`) or
    /// HyperQueue arrays (`HQ_TASK_ID`), whose count comes from `count` (`--shard-count`) or
    /// `TAGLOOP_SHARD_COUNT`; else the whole batch. `env` looks a variable up (the process
    /// environment in the binary, a map in tests).
    pub fn resolve(
        flag: Option<&str>,
        count: Option<u32>,
        env: &dyn Fn(&str) -> Option<String>,
    ) -> Result<Self, ShardError> {
        if let Some(v) = flag {
            return Self::parse(v, "--shard");
        }
        let num = |name: &str| -> Result<Option<u64>, ShardError> {
            match env(name) {
                None => Ok(None),
                Some(v) => v
                    .trim()
                    .parse::<u64>()
                    .map(Some)
                    .map_err(|_| ShardError::Malformed {
                        source_name: name.into(),
                        value: v,
                    }),
            }
        };
        let (given_count, count_name) = match count {
            Some(k) => (Some(k as u64), "--shard-count"),
            None => (num("TAGLOOP_SHARD_COUNT")?, "TAGLOOP_SHARD_COUNT"),
        };
        if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let index = id
                .checked_sub(min)
                .ok_or(ShardError::BelowMin { id, min })?;
            let slurm = num("SLURM_ARRAY_TASK_COUNT")?;
            let k = match (given_count, slurm) {
                (Some(k), Some(e)) if k != e => {
                    return Err(ShardError::CountMismatch {
                        flag: count_name.into(),
                        given: k,
                        var: "SLURM_ARRAY_TASK_COUNT".into(),
                        env: e,
                    })
                }
                (Some(k), _) | (None, Some(k)) => k,
                (None, None) => {
                    return Err(ShardError::NoCount {
                        index_var: "SLURM_ARRAY_TASK_ID (without SLURM_ARRAY_TASK_COUNT)".into(),
                    })
                }
            };
            return Self::checked(index, k, "SLURM_ARRAY_TASK_ID");
        }
        for var in ["JOB_COMPLETION_INDEX", "HQ_TASK_ID"] {
            if let Some(index) = num(var)? {
                let k = given_count.ok_or(ShardError::NoCount {
                    index_var: var.into(),
                })?;
                return Self::checked(index, k, var);
            }
        }
        match given_count {
            Some(_) => Err(ShardError::NoCount {
                index_var: "--shard-count without a shard index (--shard, SLURM_ARRAY_TASK_ID, \
                            JOB_COMPLETION_INDEX or HQ_TASK_ID)"
                    .into(),
            }),
            None => Ok(Self::WHOLE),
        }
    }

    /// The run indices `start..end` of this shard of `runs`: contiguous, balanced to one run,
    /// and together the shards cover `0..runs` once.
    pub fn range(&self, runs: u64) -> std::ops::Range<u64> {
        let at = |i: u64| (i as u128 * runs as u128 / self.count as u128) as u64;
        at(self.index as u64)..at(self.index as u64 + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env_of(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: HashMap<String, String> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn shards_cover_every_run_once() {
        for runs in [0u64, 1, 7, 100, 101] {
            for count in 1..=9u32 {
                let mut seen = vec![0u32; runs as usize];
                for index in 0..count {
                    for j in (Shard { index, count }).range(runs) {
                        seen[j as usize] += 1;
                    }
                }
                assert!(seen.iter().all(|&n| n == 1), "runs {runs} count {count}");
            }
        }
    }

    #[test]
    fn seeds_depend_on_base_and_index_only() {
        assert_eq!(run_seed(7, 3), run_seed(7, 3));
        assert_ne!(run_seed(7, 3), run_seed(7, 4));
        assert_ne!(run_seed(7, 3), run_seed(8, 3));
        // Not the naive base + index: run 1 of seed 7 differs from run 0 of seed 8.
        assert_ne!(run_seed(7, 1), run_seed(8, 0));
    }

    #[test]
    fn shard_from_flag_and_engines() {
        let none = env_of(&[]);
        assert_eq!(Shard::resolve(None, None, &none).unwrap(), Shard::WHOLE);
        assert_eq!(
            Shard::resolve(Some("2/4"), None, &none).unwrap(),
            Shard { index: 2, count: 4 }
        );
        assert!(matches!(
            Shard::resolve(Some("4/4"), None, &none),
            Err(ShardError::OutOfRange { .. })
        ));
        assert!(matches!(
            Shard::resolve(Some("x"), None, &none),
            Err(ShardError::Malformed { .. })
        ));
        let slurm = env_of(&[
            ("SLURM_ARRAY_TASK_ID", "11"),
            ("SLURM_ARRAY_TASK_MIN", "10"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]);
        assert_eq!(
            Shard::resolve(None, None, &slurm).unwrap(),
            Shard { index: 1, count: 3 }
        );
        let k8s = env_of(&[("JOB_COMPLETION_INDEX", "5")]);
        assert_eq!(
            Shard::resolve(None, Some(8), &k8s).unwrap(),
            Shard { index: 5, count: 8 }
        );
        assert!(matches!(
            Shard::resolve(None, None, &k8s),
            Err(ShardError::NoCount { .. })
        ));
        let hq = env_of(&[("HQ_TASK_ID", "0"), ("TAGLOOP_SHARD_COUNT", "2")]);
        assert_eq!(
            Shard::resolve(None, None, &hq).unwrap(),
            Shard { index: 0, count: 2 }
        );
        let bad = env_of(&[("HQ_TASK_ID", "one"), ("TAGLOOP_SHARD_COUNT", "2")]);
        let e = Shard::resolve(None, None, &bad).unwrap_err();
        assert!(e.to_string().contains("HQ_TASK_ID"), "{e}");
    }

    #[test]
    fn slurm_min_and_count_conflicts_are_named() {
        let below = env_of(&[
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_MIN", "5"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
        let e = Shard::resolve(None, None, &below).unwrap_err().to_string();
        assert_eq!(e, "SLURM_ARRAY_TASK_ID 3 is below SLURM_ARRAY_TASK_MIN 5");
        let four = env_of(&[
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
        let e = Shard::resolve(None, Some(3), &four)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--shard-count 3") && e.contains("SLURM_ARRAY_TASK_COUNT 4"),
            "{e}"
        );
        // Agreeing counts are fine.
        assert_eq!(
            Shard::resolve(None, Some(4), &four).unwrap(),
            Shard { index: 1, count: 4 }
        );
    }
}
