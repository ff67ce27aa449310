//! What the controller needs to know of a plant, and nothing else (SPEC §4–5): the state
//! and input dimensions, the input box ū_lo ≤ ū ≤ ū_hi in physical units, the set point
//! x_ref (r̄ = (x_ref − x_mean)/x_std), the diagonal weights Q, R on normalized
//! coordinates, and this plant's defaults of every other controller option
//! ([`ControllerOptions`]: the adaptation law's α, ε_w, ε_v, the MPC's H, terminal mode and
//! components, e_w, first-move penalty, the solver and guard settings).
//!
//! The three shipped plants are instances ([`System::control_spec`]), so a user's own
//! system and the benchmarks go through one code path: the controller depends on a spec and
//! a model, never on a plant. A spec is data: it round-trips through JSON (the model file's
//! optional `spec` metadata and the dataset's `spec` key, docs/model_format.md), the options
//! flattened beside the plant's keys under their own names.

use serde_json::{json, Map, Value};

use crate::error::{check_finite, check_len, MakoError, Result};
use crate::mpc::{TerminalMode, MAX_HORIZON};
use crate::options::{unknown_option, ControllerOptions};
use crate::plant::System;

/// A plant as the controller sees it. Build with [`SystemSpec::new`] (defaults for the
/// options) and check with [`SystemSpec::validate`]; the shipped plants' come from
/// [`System::control_spec`].
#[derive(Clone, Debug, PartialEq)]
pub struct SystemSpec {
    /// A name safe as a file stem: `[A-Za-z0-9_.-]+`.
    pub name: String,
    pub n: usize,
    pub m: usize,
    /// The input box, physical units (low < high in every component).
    pub u_low: Vec<f64>,
    pub u_high: Vec<f64>,
    /// The set point, physical units.
    pub x_ref: Vec<f64>,
    /// The input held before an episode's first step (physical units): the first move is
    /// penalized against it. `None` keeps the last applied input of the previous episode
    /// (the training data's mean input before the first episode), as for the shipped plants.
    pub u_ref: Option<Vec<f64>>,
    /// This plant's controller options, diag Q (length n) and diag R (length m) among them.
    pub options: ControllerOptions,
    /// Labels for tables and plots (default x0…, u0…); `param_names` may be empty.
    pub state_names: Vec<String>,
    pub input_names: Vec<String>,
    pub param_names: Vec<String>,
    /// The states that are angles in radians (indices, ascending): the controller takes
    /// such a state modulo 2π, within π of its set point (`wrap_periodic`), before it
    /// normalizes, encodes, adapts or plans.
    pub periodic: Vec<usize>,
}

/// The keys of a spec's JSON that are facts of the plant (the rest are option names).
const PLANT_KEYS: [&str; 11] =
    ["name", "state_dim", "input_dim", "u_low", "u_high", "x_ref", "u_ref", "state_names", "input_names", "param_names", "periodic"];

/// `x[i]` for each periodic `i` replaced by the angle equal to it modulo 2π that lies in
/// (x_ref[i] − π, x_ref[i] + π]; the other states unchanged.
pub fn wrap_periodic(periodic: &[usize], x_ref: &[f64], x: &mut [f64]) {
    use std::f64::consts::PI;
    for &i in periodic {
        let d = x[i] - x_ref[i];
        if d > PI || d <= -PI {
            // (−π, π]: rem_euclid gives [0, 2π) of d + π, shifted back
            let w = (d + PI).rem_euclid(2.0 * PI) - PI;
            x[i] = x_ref[i] + if w == -PI { PI } else { w };
        }
    }
}

fn invalid(what: &str, reason: impl Into<String>) -> MakoError {
    MakoError::InvalidConfig { what: format!("system spec {what}"), reason: reason.into() }
}

impl SystemSpec {
    /// A spec with this plant's facts and the default options; validated.
    pub fn new(
        name: &str,
        n: usize,
        m: usize,
        u_low: Vec<f64>,
        u_high: Vec<f64>,
        x_ref: Vec<f64>,
        q: Vec<f64>,
        r: Vec<f64>,
    ) -> Result<Self> {
        let mut s = SystemSpec { u_low, u_high, x_ref, ..SystemSpec::unchecked(name, n, m) };
        (s.options.q, s.options.r) = (q, r);
        s.validate()?;
        Ok(s)
    }

    /// Every rule a spec obeys; each failure names the field.
    pub fn validate(&self) -> Result<()> {
        if self.name.is_empty() || !self.name.chars().all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c)) {
            return Err(invalid("name", format!("{:?} must be non-empty and use only letters, digits, '_', '.', '-'", self.name)));
        }
        if self.n == 0 || self.m == 0 {
            return Err(invalid("dimensions", format!("state_dim and input_dim must be >= 1, got {} and {}", self.n, self.m)));
        }
        let (n, m, o) = (self.n, self.m, &self.options);
        for (what, v, len) in
            [("u_low", &self.u_low, m), ("u_high", &self.u_high, m), ("x_ref", &self.x_ref, n), ("q", &o.q, n), ("r", &o.r, m)]
        {
            check_len(&format!("spec.{what}"), v, len)?;
            check_finite(&format!("spec.{what}"), v)?;
        }
        if let Some(i) = (0..m).find(|&i| self.u_low[i] >= self.u_high[i]) {
            return Err(invalid("input box", format!("u_low[{i}] = {} must be < u_high[{i}] = {}", self.u_low[i], self.u_high[i])));
        }
        // A number out of its range is InvalidParameter, as from the adaptation law and the
        // MPC (mk.adapt, mk.solve_mpc, mk.Controller): one exception class per kind.
        let out_of_range = |name: String, value: f64, reason: &str| MakoError::InvalidParameter { name, value, reason: reason.into() };
        for (what, w) in [("q", &o.q), ("r", &o.r)] {
            if let Some(i) = w.iter().position(|&v| v < 0.0) {
                return Err(out_of_range(format!("system spec {what}[{i}]"), w[i], "is negative (weights are >= 0)"));
            }
        }
        if !o.rls_q.is_empty() {
            check_len("spec.rls_q", &o.rls_q, n)?;
            check_finite("spec.rls_q", &o.rls_q)?;
            if let Some(i) = o.rls_q.iter().position(|&v| v < 0.0) {
                return Err(out_of_range(format!("system spec rls_q[{i}]"), o.rls_q[i], "is negative (weights are >= 0)"));
            }
        }
        if let Some(u) = &self.u_ref {
            check_len("spec.u_ref", u, m)?;
            check_finite("spec.u_ref", u)?;
            if let Some(i) = (0..m).find(|&i| u[i] < self.u_low[i] || u[i] > self.u_high[i]) {
                return Err(invalid("u_ref", format!("u_ref[{i}] = {} lies outside [{}, {}]", u[i], self.u_low[i], self.u_high[i])));
            }
        }
        // State bounds (either side may be omitted) and rate limits: checked before any work.
        let cfg = o.mpc_config(self.u_low.clone(), self.u_high.clone());
        cfg.validate_limits(n, m)?;
        if !cfg.x_low.is_empty() {
            if let Some(i) = (0..n).find(|&i| self.x_ref[i] < cfg.x_low[i] || self.x_ref[i] > cfg.x_high[i]) {
                return Err(invalid(
                    "x_ref",
                    format!(
                        "the set point x_ref[{i}] = {} lies outside the state bounds [{}, {}]",
                        self.x_ref[i], cfg.x_low[i], cfg.x_high[i]
                    ),
                ));
            }
        }
        if !(o.alpha > 0.0 && o.alpha < 2.0) {
            return Err(out_of_range("system spec alpha".into(), o.alpha, "must lie in (0, 2) (SPEC §4)"));
        }
        for (what, v) in [("eps_w", o.eps_w), ("eps_v", o.eps_v)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(out_of_range(format!("system spec {what}"), v, "must be finite and >= 0"));
            }
        }
        if o.horizon == 0 || o.horizon > MAX_HORIZON {
            return Err(invalid("horizon", format!("{} must lie in 1..={MAX_HORIZON}", o.horizon)));
        }
        if !(o.end_weight.is_finite() && o.end_weight >= 0.0) {
            return Err(out_of_range("system spec end_weight".into(), o.end_weight, "must be finite and >= 0"));
        }
        for (what, v, len) in [("state_names", &self.state_names, n), ("input_names", &self.input_names, m)] {
            if v.len() != len {
                return Err(invalid(what, format!("has {} names, expected {len}", v.len())));
            }
        }
        if let Some(&i) = self.periodic.iter().find(|&&i| i >= n) {
            return Err(invalid("periodic", format!("state index {i} is not a state (state_dim {n})")));
        }
        if self.periodic.windows(2).any(|w| w[0] >= w[1]) {
            return Err(invalid("periodic", format!("{:?}: state indices, ascending, each once", self.periodic)));
        }
        Ok(())
    }

    /// The spec as a JSON object (the keys of the Python `SystemSpec`): the plant's keys and
    /// every option under its name.
    pub fn to_json(&self) -> Value {
        let mut obj = self.options.to_json();
        let plant = json!({
            "name": self.name,
            "state_dim": self.n,
            "input_dim": self.m,
            "u_low": self.u_low,
            "u_high": self.u_high,
            "x_ref": self.x_ref,
            "u_ref": self.u_ref,
            "state_names": self.state_names,
            "input_names": self.input_names,
            "param_names": self.param_names,
            "periodic": self.periodic,
        });
        obj.extend(plant.as_object().expect("a JSON object").clone());
        Value::Object(obj)
    }

    /// Every key of a spec's JSON: the plant's and the options'.
    pub fn json_keys() -> Vec<&'static str> {
        PLANT_KEYS.iter().chain(ControllerOptions::NAMES).copied().collect()
    }

    /// Inverse of [`Self::to_json`]. name, state_dim, input_dim, u_low, u_high, x_ref, q
    /// and r are required; the other keys take their defaults when absent or null; unknown
    /// keys are an error (a typo is not ignored).
    pub fn from_json(v: &Value) -> Result<Self> {
        let obj = v.as_object().ok_or_else(|| invalid("", "must be a JSON object"))?;
        let keys = Self::json_keys();
        if let Some(k) = obj.keys().find(|k| !keys.contains(&k.as_str())) {
            return Err(unknown_option(k, &keys));
        }
        let req = |k: &str| obj.get(k).filter(|v| !v.is_null()).ok_or_else(|| invalid(k, "is required"));
        let name = req("name")?.as_str().ok_or_else(|| invalid("name", "must be a string"))?;
        let dim =
            |k: &str| -> Result<usize> { req(k)?.as_u64().map(|d| d as usize).ok_or_else(|| invalid(k, "must be a non-negative integer")) };
        let vec = |k: &str, v: &Value| -> Result<Vec<f64>> {
            let arr = v.as_array().ok_or_else(|| invalid(k, "must be a list of numbers"))?;
            arr.iter().map(|x| x.as_f64().ok_or_else(|| invalid(k, format!("entry {x} is not a number")))).collect()
        };
        let mut s = SystemSpec::unchecked(name, dim("state_dim")?, dim("input_dim")?);
        s.u_low = vec("u_low", req("u_low")?)?;
        s.u_high = vec("u_high", req("u_high")?)?;
        s.x_ref = vec("x_ref", req("x_ref")?)?;
        req("q")?;
        req("r")?;
        s.apply_options(obj)?;
        s.validate()?;
        Ok(s)
    }

    /// [`Self::from_json`] of a JSON text.
    pub fn from_json_str(text: &str) -> Result<Self> {
        let v: Value = serde_json::from_str(text).map_err(|e| invalid("", format!("is not JSON: {e}")))?;
        Self::from_json(&v)
    }

    pub fn to_json_string(&self) -> String {
        self.to_json().to_string()
    }

    /// Set the optional fields present (and not null) in `obj`, options included; the rest
    /// keep their values. The plant's required keys are skipped (`from_json` reads them).
    pub fn apply_options(&mut self, obj: &Map<String, Value>) -> Result<()> {
        let get = |k: &str| obj.get(k).filter(|v| !v.is_null());
        let num = |k: &str, v: &Value| v.as_f64().ok_or_else(|| invalid(k, format!("{v} is not a number")));
        let names = |k: &str, v: &Value| -> Result<Vec<String>> {
            let arr = v.as_array().ok_or_else(|| invalid(k, "must be a list of strings"))?;
            arr.iter().map(|x| x.as_str().map(String::from).ok_or_else(|| invalid(k, format!("entry {x} is not a string")))).collect()
        };
        for (k, v) in obj.iter().filter(|(_, v)| !v.is_null()) {
            if !PLANT_KEYS.contains(&k.as_str()) && !self.options.set(k, v)? {
                return Err(unknown_option(k, &Self::json_keys()));
            }
        }
        if let Some(v) = get("u_ref") {
            let arr = v.as_array().ok_or_else(|| invalid("u_ref", "must be a list of numbers or null"))?;
            self.u_ref = Some(arr.iter().map(|x| num("u_ref", x)).collect::<Result<_>>()?);
        }
        if let Some(v) = get("state_names") {
            self.state_names = names("state_names", v)?;
        }
        if let Some(v) = get("input_names") {
            self.input_names = names("input_names", v)?;
        }
        if let Some(v) = get("param_names") {
            self.param_names = names("param_names", v)?;
        }
        if let Some(v) = get("periodic") {
            let arr = v.as_array().ok_or_else(|| invalid("periodic", "must be a list of state indices"))?;
            self.periodic = arr
                .iter()
                .map(|x| x.as_u64().map(|i| i as usize).ok_or_else(|| invalid("periodic", format!("entry {x} is not a state index"))))
                .collect::<Result<_>>()?;
        }
        Ok(())
    }

    /// Default options and placeholder vectors, not validated (for builders that fill in
    /// the facts next).
    fn unchecked(name: &str, n: usize, m: usize) -> Self {
        SystemSpec {
            name: name.to_string(),
            n,
            m,
            u_low: vec![-1.0; m],
            u_high: vec![1.0; m],
            x_ref: vec![0.0; n],
            u_ref: None,
            // A user's plant gets the one Default (soft terminal problem, docs/spec.md §5 —
            // hard-then-soft is the paper's form and stays the shipped plants' default, set
            // in `control_spec`).
            options: ControllerOptions { q: vec![1.0; n], r: vec![1.0; m], ..ControllerOptions::default() },
            state_names: (0..n).map(|i| format!("x{i}")).collect(),
            input_names: (0..m).map(|i| format!("u{i}")).collect(),
            param_names: Vec::new(),
            periodic: Vec::new(),
        }
    }
}

impl System {
    /// The shipped plant as the controller sees it: SPEC §1's box and set point, §4's
    /// α and ε, §5's weights and e_w.
    pub fn control_spec(self) -> SystemSpec {
        let info = self.info();
        let (q, r, alpha, eps_w, eps_v, end_weight) = match self {
            System::Cartpole => (vec![0.01, 0.0, 1.0, 0.2], vec![0.01], 1.995, 1e-6, 1e-4, 1.0),
            System::Grn => (vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0], vec![0.01; 3], 1.1, 1e-6, 1e-4, 10.0),
            System::ReactorSeparator => (vec![1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 0.0], vec![1e-3; 3], 1.98, 1e-8, 1e-8, 1.0),
        };
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect();
        let base = SystemSpec::unchecked(info.name, info.n, info.m);
        SystemSpec {
            u_low: info.u_low.clone(),
            u_high: info.u_high.clone(),
            x_ref: info.x_s.clone(),
            options: ControllerOptions {
                q,
                r,
                alpha,
                eps_w,
                eps_v,
                end_weight,
                terminal: TerminalMode::HardThenSoft,
                rls_q: match self {
                    // the temperatures weighted like the fractions: without it the rls law's
                    // plan heats into a region past the training data where its lifted model
                    // says heat makes product (runaway episodes; the study's rls_qT rows)
                    System::ReactorSeparator => vec![1.0; 9],
                    _ => Vec::new(),
                },
                ..base.options.clone()
            },
            state_names: names(&info.state_names),
            param_names: names(&info.param_names),
            ..base
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn wrap_periodic_lands_within_pi_of_the_set_point() {
        use std::f64::consts::PI;
        for &r in &[0.0, 1.0, -2.5, PI] {
            for k in -40..=40 {
                let v = r + 0.37 * k as f64;
                let mut x = [v, v];
                wrap_periodic(&[0], &[r, r], &mut x);
                assert!(x[0] - r <= PI + 1e-12 && x[0] - r > -PI - 1e-12, "{v} -> {}", x[0]);
                let turns = (x[0] - v) / (2.0 * PI);
                assert!((turns - turns.round()).abs() < 1e-9, "{v} -> {}: not a whole number of turns", x[0]);
                assert_eq!(x[1], v); // not periodic: unchanged
            }
        }
        let mut x = [-PI];
        wrap_periodic(&[0], &[0.0], &mut x);
        assert_eq!(x, [PI]); // (−π, π]
    }

    #[test]
    fn periodic_round_trips_and_is_validated() {
        let mut s = SystemSpec::new("p", 2, 1, vec![-1.0], vec![1.0], vec![0.0; 2], vec![1.0; 2], vec![0.1]).unwrap();
        s.periodic = vec![0];
        let back = SystemSpec::from_json(&s.to_json()).unwrap();
        assert_eq!(back.periodic, vec![0]);
        for bad in [vec![2], vec![1, 0], vec![0, 0]] {
            s.periodic = bad.clone();
            assert!(s.validate().unwrap_err().to_string().contains("periodic"), "{bad:?}");
        }
    }

    use super::*;

    #[test]
    fn shipped_specs_are_valid_and_round_trip() {
        for sys in System::ALL {
            let s = sys.control_spec();
            s.validate().unwrap();
            assert_eq!(SystemSpec::from_json(&s.to_json()).unwrap(), s);
        }
    }

    #[test]
    fn custom_spec_rules() {
        let ok = || SystemSpec::new("tank", 2, 1, vec![0.0], vec![1.0], vec![0.5, 0.5], vec![1.0, 0.0], vec![0.1]);
        let s = ok().unwrap();
        assert_eq!(s.options, ControllerOptions { q: vec![1.0, 0.0], r: vec![0.1], ..Default::default() });
        assert_eq!(s.options.terminal, TerminalMode::SoftOnly, "a user's plant defaults to the soft terminal problem");
        assert!(System::ALL.iter().all(|sys| sys.control_spec().options.terminal == TerminalMode::HardThenSoft));
        // Every option is a key of the spec's JSON, under its own name.
        let j = s.to_json();
        assert!(ControllerOptions::NAMES.iter().all(|k| j.get(*k) == s.options.to_json().get(*k)));
        let mut j = s.to_json();
        j["tol_gap"] = json!(1e-7);
        j["terminal"] = json!("hard");
        let s2 = SystemSpec::from_json(&j).unwrap();
        assert_eq!((s2.options.tol_gap, s2.options.terminal), (1e-7, TerminalMode::HardOnly));
        let mut j = s.to_json();
        j.as_object_mut().unwrap().remove("q");
        assert!(SystemSpec::from_json(&j).unwrap_err().to_string().contains("spec q: is required"));
        assert_eq!(SystemSpec::from_json(&s.to_json()).unwrap(), s);
        let bad_box = SystemSpec::new("tank", 2, 1, vec![1.0], vec![0.0], vec![0.5, 0.5], vec![1.0, 0.0], vec![0.1]);
        assert!(bad_box.unwrap_err().to_string().contains("u_low[0]"));
        let bad_q = SystemSpec::new("tank", 2, 1, vec![0.0], vec![1.0], vec![0.5, 0.5], vec![1.0], vec![0.1]);
        assert!(matches!(bad_q, Err(MakoError::Shape { .. })));
        assert!(SystemSpec::new("a b", 2, 1, vec![0.0], vec![1.0], vec![0.5, 0.5], vec![1.0, 0.0], vec![0.1]).is_err());
        let mut j = s.to_json();
        j["alpah"] = json!(1.0);
        assert!(SystemSpec::from_json(&j).unwrap_err().to_string().contains("alpah"));
        let mut j = s.to_json();
        j["u_ref"] = json!([2.0]);
        assert!(SystemSpec::from_json(&j).unwrap_err().to_string().contains("u_ref"));
    }
}
