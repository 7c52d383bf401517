//! The JSON topics: field values with their schema and message text, the writers of
//! `/estimate/state`, `/truth/state` and `/latency`, and the run's configuration as metadata.

use super::McapRun;
use crate::estimate::{PHI, PSI, PX, PY, PZ, THETA, VX, VY, VZ};
use std::collections::BTreeMap;

/// A JSON field value (`NaN` is written as `null`).
#[derive(Debug, Clone, Copy)]
pub enum Field {
    /// A number (`null` when not finite).
    Num(f64),
    /// A boolean.
    Bool(bool),
}

pub(super) fn json_schema(title: &str, fields: &[(&str, Field)]) -> String {
    let props: Vec<String> = fields
        .iter()
        .map(|(k, v)| {
            let ty = match v {
                Field::Num(_) => "[\"number\", \"null\"]",
                Field::Bool(_) => "\"boolean\"",
            };
            format!("\"{k}\": {{\"type\": {ty}}}")
        })
        .collect();
    format!(
        "{{\"title\": \"{title}\", \"type\": \"object\", \"properties\": {{{}}}}}",
        props.join(", ")
    )
}

/// The JSON text of `fields` into `out` (appended), without intermediate strings: numbers
/// in the shortest form that reads back to the same `f64` (Ryu, as serde_json writes them:
/// a run writes tens of thousands of these, and `{:?}` takes several times as long), `null`
/// for a non-finite one.
pub(super) fn json_message_into(out: &mut Vec<u8>, fields: &[(&str, Field)]) {
    let mut num = ryu::Buffer::new();
    out.push(b'{');
    for (i, (k, v)) in fields.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        out.push(b'"');
        out.extend_from_slice(k.as_bytes());
        out.extend_from_slice(b"\":");
        match *v {
            Field::Num(x) if x.is_finite() => {
                out.extend_from_slice(num.format_finite(x).as_bytes())
            }
            Field::Num(_) => out.extend_from_slice(b"null"),
            Field::Bool(true) => out.extend_from_slice(b"true"),
            Field::Bool(false) => out.extend_from_slice(b"false"),
        }
    }
    out.push(b'}');
}

/// The JSON fields of the 9-state relative estimate, through the estimator's index constants.
pub fn state_fields(
    x: &[f64; 9],
    prefix: &'static [&'static str; 9],
) -> [(&'static str, Field); 9] {
    let idx = [PX, PY, PZ, VX, VY, VZ, PHI, THETA, PSI];
    std::array::from_fn(|k| (prefix[k], Field::Num(x[idx[k]])))
}

const STATE_NAMES: [&str; 9] = [
    "p_x_m",
    "p_y_m",
    "p_z_m",
    "v_x_mps",
    "v_y_mps",
    "v_z_mps",
    "phi_rad",
    "theta_rad",
    "psi_rel_rad",
];
const SIGMA_NAMES: [&str; 9] = [
    "sigma_p_x_m",
    "sigma_p_y_m",
    "sigma_p_z_m",
    "sigma_v_x_mps",
    "sigma_v_y_mps",
    "sigma_v_z_mps",
    "sigma_phi_rad",
    "sigma_theta_rad",
    "sigma_psi_rel_rad",
];

/// `/estimate/state` and `/nis` of one estimate (shared by the sim and eval).
pub fn write_estimate(
    run: &mut McapRun,
    t_ns: u64,
    est_x: &[f64; 9],
    est_sigma: &[f64; 9],
    flags: &[(&'static str, Field)],
) {
    let mut f: Vec<(&str, Field)> = state_fields(est_x, &STATE_NAMES).to_vec();
    f.extend(state_fields(est_sigma, &SIGMA_NAMES));
    f.push(("height_above_tag_m", Field::Num(-est_x[PZ])));
    f.extend_from_slice(flags);
    run.write_json("/estimate/state", "tagloop.EstimateState", t_ns, &f);
}

/// `/truth/state` (relative state, plus any absolute fields).
pub fn write_truth(
    run: &mut McapRun,
    t_ns: u64,
    truth_x: &[f64; 9],
    extra: &[(&'static str, Field)],
) {
    let mut f: Vec<(&str, Field)> = state_fields(truth_x, &STATE_NAMES).to_vec();
    f.push(("height_above_tag_m", Field::Num(-truth_x[PZ])));
    f.extend_from_slice(extra);
    run.write_json("/truth/state", "tagloop.TruthState", t_ns, &f);
}

/// The run's configuration as metadata entries: every top-level key of `config`'s JSON.
pub fn config_entries(config: &impl serde::Serialize) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    match serde_json::to_value(config) {
        Ok(serde_json::Value::Object(m)) => {
            for (k, v) in m {
                let s = match v {
                    serde_json::Value::String(s) => s,
                    v => v.to_string(),
                };
                out.insert(k, s);
            }
        }
        Ok(v) => {
            out.insert("config".into(), v.to_string());
        }
        Err(e) => {
            out.insert("config_error".into(), e.to_string());
        }
    }
    out
}

/// `bench latency --mcap`: one `/latency` message per frame, stamped with its capture time
/// on the pipeline clock (stage busy times, queueing and end to end, us; `null` where the
/// frame never got).
pub fn write_latency(run: &mut McapRun, records: &[crate::pipeline::stats::FrameRecord]) {
    use crate::pipeline::stage::{CONTROL, DETECT, ESTIMATE};
    for r in records {
        let n = r.stages_reached();
        let busy = |i: usize| {
            Field::Num(if i < n {
                r.meta.stages[i].busy_ns() as f64 / 1e3
            } else {
                f64::NAN
            })
        };
        let us = |v: Option<u64>| Field::Num(v.map(|x| x as f64 / 1e3).unwrap_or(f64::NAN));
        run.write_json(
            "/latency",
            "tagloop.FrameLatency",
            r.meta.capture_ns,
            &[
                ("seq", Field::Num(r.meta.seq as f64)),
                ("completed", Field::Bool(r.e2e_ns().is_some())),
                ("detect_us", busy(DETECT)),
                ("estimate_us", busy(ESTIMATE)),
                ("control_us", busy(CONTROL)),
                ("queue_us", us(r.queue_ns())),
                ("e2e_us", us(r.e2e_ns())),
            ],
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_schema_and_message_name_the_same_fields() {
        let f = [
            ("p_x_m", Field::Num(1.5)),
            ("nan_m", Field::Num(f64::NAN)),
            ("ok", Field::Bool(true)),
        ];
        let mut text = b"old".to_vec();
        text.clear();
        json_message_into(&mut text, &f);
        assert_eq!(
            std::str::from_utf8(&text).unwrap(),
            r#"{"p_x_m":1.5,"nan_m":null,"ok":true}"#
        );
        let m: serde_json::Value = serde_json::from_slice(&text).unwrap();
        assert_eq!(m["p_x_m"], 1.5);
        assert!(m["nan_m"].is_null(), "NaN is null, not an invalid token");
        assert_eq!(m["ok"], true);
        // Every finite value reads back to the same bits (tiny, huge, negative zero,
        // subnormal, the largest).
        for x in [
            0.1,
            -0.0,
            1e-7,
            1e15,
            1e21,
            -123.456e-300,
            f64::MIN_POSITIVE / 8.0,
            f64::MAX,
            std::f64::consts::PI,
        ] {
            let mut text = Vec::new();
            json_message_into(&mut text, &[("x", Field::Num(x))]);
            let m: serde_json::Value = serde_json::from_slice(&text).unwrap();
            let back = m["x"].as_f64().unwrap();
            assert_eq!(
                back.to_bits(),
                x.to_bits(),
                "{x:e}: {}",
                String::from_utf8_lossy(&text)
            );
        }
        let s: serde_json::Value = serde_json::from_str(&json_schema("T", &f)).unwrap();
        let props = s["properties"].as_object().unwrap();
        assert_eq!(props.len(), 3);
        assert_eq!(s["properties"]["ok"]["type"], "boolean");
    }
}
