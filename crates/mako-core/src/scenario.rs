//! Scenarios: what changes while an episode runs (issue 19). They wrap the closed loop's
//! plant input, parameters and measurement, so they apply to every plant and policy.
//!
//! - `param_step`: Θ jumps from the setting to `to` at step ⌊at·T⌋ (T the episode length).
//! - `param_drift`: Θ moves linearly from the setting to `to`: Θ_k = Θ + (to − Θ)·k/T.
//! - `measurement_noise`: the policy sees x + v, v_i ~ N(0, (σ·s_i)²) with s the state's
//!   normalization scale (the model's x_std, set by the harness); the plant, the stage cost
//!   and the recorded states use the true x.
//! - `cold_start`: the policy starts every episode from scratch (the MAKO controller: the
//!   mean operators), instead of carrying its state over.
//! - `input_disturbance`: `offset` is added to the applied input from step ⌊at·T⌋ on
//!   (`at` = 0: from the start).
//!
//! Combinations apply in the order given: parameter schedules in turn (each one's "setting"
//! is the previous one's output), then the input offsets (summed), then the measurement
//! noise (summed variances are not formed: each noise scenario adds its own draw).

use serde_json::Value;

use crate::error::{MakoError, Result};
use crate::rng::Rng;

#[derive(Clone, Debug, PartialEq)]
pub enum Scenario {
    ParamStep { to: Vec<f64>, at: f64 },
    ParamDrift { to: Vec<f64> },
    MeasurementNoise { sigma: f64 },
    ColdStart,
    InputDisturbance { offset: Vec<f64>, at: f64 },
}

pub const SCENARIO_NAMES: [&str; 5] = ["param_step", "param_drift", "measurement_noise", "cold_start", "input_disturbance"];

fn bad(what: &str, reason: impl Into<String>) -> MakoError {
    MakoError::InvalidConfig { what: format!("scenario {what}"), reason: reason.into() }
}

fn numbers(v: &Value, name: &str, key: &str) -> Result<Vec<f64>> {
    let arr = match v {
        Value::Array(a) => a.clone(),
        Value::Number(_) => vec![v.clone()],
        _ => return Err(bad(name, format!("`{key}` must be a number or a list of numbers"))),
    };
    let out: Vec<f64> =
        arr.iter().map(|x| x.as_f64().ok_or_else(|| bad(name, format!("`{key}` must hold numbers")))).collect::<Result<_>>()?;
    if out.iter().any(|x| !x.is_finite()) {
        return Err(bad(name, format!("`{key}` must be finite")));
    }
    Ok(out)
}

fn fraction(t: &serde_json::Map<String, Value>, name: &str, default: Option<f64>) -> Result<f64> {
    let at = match t.get("at") {
        Some(v) => v.as_f64().ok_or_else(|| bad(name, "`at` must be a number"))?,
        None => default.ok_or_else(|| bad(name, "needs `at` (a fraction of the episode in [0, 1])"))?,
    };
    if !(0.0..=1.0).contains(&at) {
        return Err(bad(name, format!("`at` = {at} must lie in [0, 1]")));
    }
    Ok(at)
}

impl Scenario {
    /// One table `{"name": ..., parameters}`; unknown names and keys are refused.
    pub fn from_json(v: &Value) -> Result<Scenario> {
        let t = v.as_object().ok_or_else(|| bad("", "each scenario is a table with a `name`"))?;
        let name = t.get("name").and_then(Value::as_str).ok_or_else(|| bad("", "a scenario table needs `name`"))?;
        let allowed: &[&str] = match name {
            "param_step" => &["name", "to", "at"],
            "param_drift" => &["name", "to"],
            "measurement_noise" => &["name", "sigma"],
            "cold_start" => &["name"],
            "input_disturbance" => &["name", "offset", "at"],
            _ => return Err(bad(name, format!("unknown scenario; valid: {}", SCENARIO_NAMES.join(", ")))),
        };
        if let Some(k) = t.keys().find(|k| !allowed.contains(&k.as_str())) {
            return Err(bad(name, format!("unknown key `{k}`; valid: {}", allowed[1..].join(", "))));
        }
        let need = |key: &str| t.get(key).ok_or_else(|| bad(name, format!("needs `{key}`")));
        Ok(match name {
            "param_step" => Scenario::ParamStep { to: numbers(need("to")?, name, "to")?, at: fraction(t, name, None)? },
            "param_drift" => Scenario::ParamDrift { to: numbers(need("to")?, name, "to")? },
            "measurement_noise" => {
                let sigma = need("sigma")?.as_f64().ok_or_else(|| bad(name, "`sigma` must be a number"))?;
                if !(sigma.is_finite() && sigma >= 0.0) {
                    return Err(bad(name, format!("`sigma` = {sigma} must be finite and >= 0")));
                }
                Scenario::MeasurementNoise { sigma }
            }
            "cold_start" => Scenario::ColdStart,
            _ => Scenario::InputDisturbance { offset: numbers(need("offset")?, name, "offset")?, at: fraction(t, name, Some(0.0))? },
        })
    }

    pub fn to_json(&self) -> Value {
        match self {
            Scenario::ParamStep { to, at } => serde_json::json!({"name": "param_step", "to": to, "at": at}),
            Scenario::ParamDrift { to } => serde_json::json!({"name": "param_drift", "to": to}),
            Scenario::MeasurementNoise { sigma } => serde_json::json!({"name": "measurement_noise", "sigma": sigma}),
            Scenario::ColdStart => serde_json::json!({"name": "cold_start"}),
            Scenario::InputDisturbance { offset, at } => serde_json::json!({"name": "input_disturbance", "offset": offset, "at": at}),
        }
    }
}

/// The scenarios of a run, in the order they apply, with the measurement scale.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scenarios {
    pub list: Vec<Scenario>,
    /// The states' normalization scale (σ of `measurement_noise` is relative to it).
    pub scale: Vec<f64>,
}

impl Scenarios {
    /// A table or a list of tables.
    pub fn from_json(v: &Value) -> Result<Scenarios> {
        let list = match v {
            Value::Null => vec![],
            Value::Array(a) => a.iter().map(Scenario::from_json).collect::<Result<_>>()?,
            other => vec![Scenario::from_json(other)?],
        };
        Ok(Scenarios { list, scale: vec![] })
    }

    pub fn to_json(&self) -> Value {
        Value::Array(self.list.iter().map(Scenario::to_json).collect())
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    /// Shapes against the plant (p parameters, n states, m inputs).
    pub fn check(&self, p: usize, n: usize, m: usize) -> Result<()> {
        for s in &self.list {
            match s {
                Scenario::ParamStep { to, .. } | Scenario::ParamDrift { to } if to.len() != p => {
                    return Err(bad(
                        if matches!(s, Scenario::ParamStep { .. }) { "param_step" } else { "param_drift" },
                        format!("`to` has {} values, the plant has {p} parameters", to.len()),
                    ));
                }
                Scenario::InputDisturbance { offset, .. } if offset.len() != m && offset.len() != 1 => {
                    return Err(bad("input_disturbance", format!("`offset` has {} values, the plant has {m} inputs", offset.len())));
                }
                Scenario::MeasurementNoise { .. } if self.scale.len() != n => {
                    return Err(bad("measurement_noise", format!("needs the {n} states' scales (got {})", self.scale.len())));
                }
                _ => {}
            }
        }
        Ok(())
    }

    pub fn cold_start(&self) -> bool {
        self.list.iter().any(|s| matches!(s, Scenario::ColdStart))
    }

    /// Θ in force at step k of T, from the setting's `base`, into `out`.
    pub fn theta(&self, k: usize, steps: usize, base: &[f64], out: &mut [f64]) {
        out.copy_from_slice(base);
        for s in &self.list {
            match s {
                Scenario::ParamStep { to, at } if k >= (at * steps as f64).floor() as usize => out.copy_from_slice(to),
                Scenario::ParamDrift { to } => {
                    let f = k as f64 / steps.max(1) as f64;
                    out.iter_mut().zip(to).for_each(|(o, t)| *o += (t - *o) * f);
                }
                _ => {}
            }
        }
    }

    /// The input the plant gets at step k: `u` plus the offsets in force.
    pub fn input(&self, k: usize, steps: usize, u: &[f64], out: &mut [f64]) {
        out.copy_from_slice(u);
        for s in &self.list {
            if let Scenario::InputDisturbance { offset, at } = s {
                if k >= (at * steps as f64).floor() as usize {
                    for (i, o) in out.iter_mut().enumerate() {
                        *o += if offset.len() == 1 { offset[0] } else { offset[i] };
                    }
                }
            }
        }
    }

    /// What the policy measures: the true `x` plus the noise draws, into `out`.
    pub fn measure(&self, x: &[f64], rng: &mut Rng, out: &mut [f64]) {
        out.copy_from_slice(x);
        for s in &self.list {
            if let Scenario::MeasurementNoise { sigma } = s {
                for (i, o) in out.iter_mut().enumerate() {
                    *o += sigma * self.scale[i] * rng.normal();
                }
            }
        }
    }

    pub fn has_noise(&self) -> bool {
        self.list.iter().any(|s| matches!(s, Scenario::MeasurementNoise { .. }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(v: Value) -> Result<Scenarios> {
        Scenarios::from_json(&v)
    }

    #[test]
    fn round_trip_and_refusals() {
        let v = serde_json::json!([{"name": "param_step", "to": [400.0, 400.0], "at": 0.5},
                                   {"name": "measurement_noise", "sigma": 0.01}, {"name": "cold_start"},
                                   {"name": "input_disturbance", "offset": [0.1]}, {"name": "param_drift", "to": 2.0}]);
        let s = parse(v).unwrap();
        assert_eq!(s.list.len(), 5);
        assert_eq!(Scenarios::from_json(&s.to_json()).unwrap(), s);
        for bad in [
            serde_json::json!({"name": "param_jump", "to": [1.0]}),
            serde_json::json!({"name": "param_step", "to": [1.0]}),
            serde_json::json!({"name": "param_step", "to": [1.0], "at": 1.5}),
            serde_json::json!({"name": "measurement_noise", "sigma": -1.0}),
            serde_json::json!({"name": "cold_start", "extra": 1}),
            serde_json::json!({"to": [1.0]}),
        ] {
            assert!(parse(bad.clone()).is_err(), "{bad}");
        }
    }

    #[test]
    fn schedules_apply_in_order() {
        let s = parse(serde_json::json!([{"name": "param_step", "to": [4.0], "at": 0.5}, {"name": "param_drift", "to": [0.0]}])).unwrap();
        let mut th = [0.0];
        s.theta(0, 10, &[1.0], &mut th);
        assert_eq!(th, [1.0]);
        s.theta(4, 10, &[1.0], &mut th);
        assert!((th[0] - 0.6).abs() < 1e-12); // drift of the setting 1 towards 0, 40 %
        s.theta(5, 10, &[1.0], &mut th);
        assert!((th[0] - 2.0).abs() < 1e-12); // the step to 4, then drifted 50 % towards 0
        let d = parse(serde_json::json!({"name": "input_disturbance", "offset": [1.0, -1.0], "at": 0.2})).unwrap();
        let mut u = [0.0; 2];
        d.input(1, 10, &[0.5, 0.5], &mut u);
        assert_eq!(u, [0.5, 0.5]);
        d.input(2, 10, &[0.5, 0.5], &mut u);
        assert_eq!(u, [1.5, -0.5]);
    }

    #[test]
    fn noise_is_scaled_and_shapes_are_checked() {
        let mut s = parse(serde_json::json!({"name": "measurement_noise", "sigma": 0.1})).unwrap();
        assert!(s.check(2, 2, 1).is_err(), "needs the scales");
        s.scale = vec![1.0, 1000.0];
        s.check(2, 2, 1).unwrap();
        let mut rng = Rng::new(1);
        let (mut sum, mut big) = (0.0, 0.0);
        let mut y = [0.0; 2];
        for _ in 0..2000 {
            s.measure(&[0.0, 0.0], &mut rng, &mut y);
            sum += y[0] * y[0];
            big += y[1] * y[1];
        }
        let (sd0, sd1) = ((sum / 2000.0f64).sqrt(), (big / 2000.0f64).sqrt());
        assert!((sd0 - 0.1).abs() < 0.01 && (sd1 - 100.0).abs() < 10.0, "{sd0} {sd1}");
        let p = parse(serde_json::json!({"name": "param_step", "to": [1.0], "at": 0.5})).unwrap();
        assert!(p.check(2, 2, 1).is_err());
    }
}
