//! The controller options in one place: the adaptation law's α, noise set and ε (SPEC §4),
//! the MPC's Q, R, H, terminal mode and components, e_w and first-move penalty (§5), and
//! the solver and guard settings. [`ControllerOptions`] has ONE `Default` (a user's own
//! plant; the shipped plants override some values in `System::control_spec`), is embedded
//! in [`SystemSpec`](crate::SystemSpec) and in
//! [`ControllerConfig`](crate::control::ControllerConfig), and is what the controller builds
//! its [`MpcConfig`] and [`AdaptConfig`] from. The MPC's defaults live in the MPC layer
//! ([`MpcConfig::DEFAULT`]); the table below takes them from there, so there is still one
//! set of them.
//!
//! The field names ARE the JSON keys (the spec JSON inside model files and datasets, the
//! `controllers` of a recorded `config.json`, sweep TOML files, the Python keyword
//! arguments): one `options!` table below generates the struct, its `Default`, the name
//! list, the JSON writer and the validating JSON reader, so a new option cannot exist in one
//! of them and not the others.

use serde_json::{json, Map, Value};

use crate::adapt::{AdaptConfig, Adaptation, NoiseSet};
use crate::error::{MakoError, Result};
use crate::estimator::{AdaptOn, EstimatorKind};
use crate::mpc::{MpcConfig, QpSolver, StateConstraints, TerminalComponents, TerminalCost, TerminalMode};
use crate::rls::RlsConfig;

/// A value an option can hold: written to and read from JSON, the reader naming the option
/// in its error.
trait OptionValue: Sized {
    fn to_json(&self) -> Value;
    fn from_json(key: &str, v: &Value) -> Result<Self>;
}

fn bad_value(key: &str, v: &Value, expected: &str) -> MakoError {
    MakoError::InvalidConfig { what: format!("option {key}"), reason: format!("{v} is not {expected}") }
}

/// A number as JSON: finite as itself, ±∞ as the strings "inf" / "-inf" (JSON has no
/// infinity; a bound or a rate limit may be one), NaN as null.
fn f64_to_json(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else if x.is_nan() {
        Value::Null
    } else if x > 0.0 {
        json!("inf")
    } else {
        json!("-inf")
    }
}

fn f64_from_json(key: &str, v: &Value) -> Result<f64> {
    match v {
        Value::String(s) => match s.as_str() {
            "inf" | "+inf" | "Infinity" => Ok(f64::INFINITY),
            "-inf" | "-Infinity" => Ok(f64::NEG_INFINITY),
            _ => Err(bad_value(key, v, "a number (or \"inf\", \"-inf\")")),
        },
        _ => v.as_f64().ok_or_else(|| bad_value(key, v, "a number")),
    }
}

impl OptionValue for f64 {
    fn to_json(&self) -> Value {
        f64_to_json(*self)
    }
    fn from_json(key: &str, v: &Value) -> Result<Self> {
        f64_from_json(key, v)
    }
}

impl OptionValue for bool {
    fn to_json(&self) -> Value {
        json!(self)
    }
    fn from_json(key: &str, v: &Value) -> Result<Self> {
        v.as_bool().ok_or_else(|| bad_value(key, v, "a boolean"))
    }
}

impl OptionValue for u32 {
    fn to_json(&self) -> Value {
        json!(self)
    }
    fn from_json(key: &str, v: &Value) -> Result<Self> {
        v.as_u64().and_then(|x| u32::try_from(x).ok()).ok_or_else(|| bad_value(key, v, "a non-negative integer (32 bit)"))
    }
}

impl OptionValue for usize {
    fn to_json(&self) -> Value {
        json!(self)
    }
    fn from_json(key: &str, v: &Value) -> Result<Self> {
        v.as_u64().and_then(|x| usize::try_from(x).ok()).ok_or_else(|| bad_value(key, v, "a non-negative integer"))
    }
}

impl OptionValue for Vec<f64> {
    fn to_json(&self) -> Value {
        Value::Array(self.iter().map(|&x| f64_to_json(x)).collect())
    }
    fn from_json(key: &str, v: &Value) -> Result<Self> {
        let arr = v.as_array().ok_or_else(|| bad_value(key, v, "a list of numbers"))?;
        arr.iter().map(|x| f64_from_json(key, x)).collect()
    }
}

/// The named choices: written as their canonical name, read with their `from_name`.
macro_rules! named_option {
    ($($ty:ty),*) => {$(
        impl OptionValue for $ty {
            fn to_json(&self) -> Value {
                json!(self.as_str())
            }
            fn from_json(key: &str, v: &Value) -> Result<Self> {
                <$ty>::from_name(v.as_str().ok_or_else(|| bad_value(key, v, "a string"))?)
            }
        }
    )*};
}
named_option!(NoiseSet, TerminalMode, TerminalComponents, TerminalCost, QpSolver, StateConstraints, EstimatorKind, AdaptOn);

/// The one table of options: `name: type = default`, with the doc comment of each.
macro_rules! options {
    ($($(#[doc = $doc:literal])* $name:ident : $ty:ty = $default:expr,)*) => {
        /// Every controller option (module docs). Build with `Default` or from a spec
        /// (`SystemSpec::options`); JSON keys are the field names.
        #[derive(Clone, Debug, PartialEq)]
        pub struct ControllerOptions {
            $($(#[doc = $doc])* pub $name: $ty,)*
        }

        impl Default for ControllerOptions {
            fn default() -> Self {
                ControllerOptions { $($name: $default,)* }
            }
        }

        impl ControllerOptions {
            /// The option names, in the table's order (the JSON keys).
            pub const NAMES: &'static [&'static str] = &[$(stringify!($name)),*];

            /// Every option as a JSON object (keys: [`Self::NAMES`]).
            pub fn to_json(&self) -> Map<String, Value> {
                let mut out = Map::new();
                $(out.insert(stringify!($name).to_string(), OptionValue::to_json(&self.$name));)*
                out
            }

            /// Set option `key` from a JSON value (checked for its type); `Ok(false)` when
            /// `key` is not an option.
            pub fn set(&mut self, key: &str, v: &Value) -> Result<bool> {
                match key {
                    $(stringify!($name) => self.$name = OptionValue::from_json(key, v)?,)*
                    _ => return Ok(false),
                }
                Ok(true)
            }
        }
    };
}

options! {
    /// 0 < α < 2, the adaptation step (SPEC §4: 1.995 / 1.1 / 1.98 for the shipped plants).
    alpha: f64 = 1.5,
    /// W and V of the robust law: `ball` (paper) or `box`.
    noise_set: NoiseSet = NoiseSet::Ball,
    /// ε_w, ε_v of the robust law, ≥ 0.
    eps_w: f64 = 1e-6,
    eps_v: f64 = 1e-4,
    /// diag Q (length n) and diag R (length m) on normalized coordinates, ≥ 0. No default:
    /// a spec sets them (empty here).
    q: Vec<f64> = Vec::new(),
    r: Vec<f64> = Vec::new(),
    /// H, the MPC horizon (16 in SPEC).
    horizon: usize = MpcConfig::DEFAULT.horizon,
    /// Which problems a step tries. A user's plant: soft (docs/spec.md §5); the shipped
    /// plants keep the paper's hard-then-soft (`System::control_spec`).
    terminal: TerminalMode = MpcConfig::DEFAULT.terminal,
    /// Which components of Ĉĝ_H = r̄ the hard problem imposes: `all` (paper) or `weighted`.
    terminal_components: TerminalComponents = MpcConfig::DEFAULT.terminal_components,
    /// e_w of the soft problem's terminal cost (SPEC: 1 / 10 / 1).
    end_weight: f64 = MpcConfig::DEFAULT.end_weight,
    /// Also penalize ‖ū_0 − ū_prev‖²_R (on: SPEC §5's deviation from the paper).
    penalize_first_move: bool = MpcConfig::DEFAULT.penalize_first_move,
    /// Clarabel iteration limit per solve.
    max_iter: u32 = MpcConfig::DEFAULT.max_iter,
    /// Keep the adapted operators across `reset` (as the published evaluation did).
    carry_over: bool = true,
    /// The QP solver: `active_set` (Clarabel as its fallback) or `clarabel`.
    solver: QpSolver = MpcConfig::DEFAULT.solver,
    /// Iteration cap of the active-set solver (each iteration is one Cholesky); past it
    /// the problem goes to Clarabel.
    as_max_iter: u32 = MpcConfig::DEFAULT.as_max_iter,
    /// Skip the hard problem when the infeasibility certificate of an earlier step still
    /// proves it infeasible on the new data (exact: it never changes which problem is used).
    infeasibility_shortcut: bool = MpcConfig::DEFAULT.infeasibility_shortcut,
    /// κ of the adaptation law (`AdaptConfig::input_weight`; 1 = the paper's law).
    input_weight: f64 = 1.0,
    /// The guard against harmful updates (`guard::Guard`); acts only for adaptive laws.
    guard: bool = true,
    /// The guard falls back to the mean operators when the adapted model's averaged a
    /// priori one-step error exceeds (1 + margin) × the frozen model's.
    guard_margin: f64 = 9.0,
    /// Time constant (steps) of the guard's exponential averages; it acts only after
    /// `guard_window / 2` steps of evidence since the last fallback or episode start.
    /// 100, not 20: at 20 the guard fell back at step 10 of most carried-over GRN episodes
    /// (the carried-over operators predict a new transient worse than the means), which cost
    /// one training seed 2.2x its mean (docs/spec.md §4).
    guard_window: f64 = 100.0,
    /// Clarabel's duality-gap tolerance (absolute and relative). The QP objective omits the
    /// constant Σ‖f_t − r̄‖²_Q, so a relative gap is relative to a number that can be much
    /// larger than the cost itself; Clarabel's 1e-8 then leaves plans accurate to only ~1e-4
    /// on ill-conditioned problems. 1e-10 costs about one more iteration.
    tol_gap: f64 = MpcConfig::DEFAULT.tol_gap,
    /// Clarabel's primal/dual feasibility tolerance.
    tol_feas: f64 = MpcConfig::DEFAULT.tol_feas,
    /// λ ∈ (0, 1] of the `rls` law (`crate::rls`): a memory of about 1/(1 − λ) samples.
    forgetting: f64 = 0.995,
    /// n_0 > 0 of the `rls` law: the offline fit's prior counts as this many samples. 100,
    /// not EDMDc-RLS's 10: on the SPEC §7 episodes of the shipped models under measurement
    /// noise (σ = 0.05) 10 cost 1.03 / 0.51 / 0.19 × MAKO-frozen (cartpole / GRN / reactor),
    /// 100 cost 0.98 / 0.33 / 0.17; clean within 1 % either way (docs/studies/adaptation_law.md).
    prior_samples: f64 = 100.0,
    /// ρ_P ≥ 0 of the `rls` law: the prior P_0 = (M + ρ_P I)⁻¹/n_0. Separate from the
    /// fit's ridge: small (1e-8) makes P_0 huge along poorly excited features and the law
    /// follows measurement noise there (docs/studies/adaptation_law.md).
    prior_ridge: f64 = 1e-2,
    /// r ≥ 0 of the `rls` law (0 = off): reset its covariance to the prior when the short
    /// average of the one-step state error exceeds r × its long average (a change).
    covariance_reset: f64 = 0.0,
    /// σ ∈ [0, 1) of the `rls` law (0 = off): a leak of the operators toward the offline fit
    /// at every step (`rls::RlsConfig::leakage`).
    leakage: f64 = 0.0,
    /// Diag Q of the `rls` law's MPC (length n; empty: `q`). The law's lifted model is fitted
    /// on the training data and extrapolates badly outside it; weighting states the cost
    /// leaves free (the reactor's temperatures) keeps the plan where the model was fitted.
    /// The shipped reactor sets it (`System::control_spec`); the evaluation's cost is the
    /// plant's either way (docs/studies/adaptation_law.md).
    rls_q: Vec<f64> = Vec::new(),
    /// The carry-over checkpoint (`guard::EpisodeGuard`): at `reset`, an episode that left
    /// the fitted region (`region_low`/`region_high`), set off the guard or ended farther
    /// from the set point than it started hands the next episode the operators of the last
    /// good episode, not its own. Off by default (the paper's evaluation carries everything
    /// over); the recommended controller turns it on (docs/adaptation.md).
    checkpoint: bool = false,
    /// The state region the model was fitted on, physical units, n values each (empty: no
    /// region). The law learns only while the measured state lies inside it, widened by
    /// `region_margin` × its span on each side. `mako_rs` fills it from the model file's
    /// `data_range` when `checkpoint` is on and no region is given.
    region_low: Vec<f64> = Vec::new(),
    region_high: Vec<f64> = Vec::new(),
    /// ≥ 0: how far past the fitted region (a fraction of its span) the law still learns.
    /// 1, not 0.1: the shipped GRN's regulated closed loop goes 0.55 of a span past its
    /// training data's largest values at three grid settings, and stopping the law there cost
    /// 1.03 → 1.41 × the oracle (docs/studies/adaptation_law.md, "The recommended controller").
    region_margin: f64 = 1.0,
    /// ∈ [0, 0.5] (0 = off): a bounded dither on an input the plan has held at a bound, as
    /// a fraction of the input's range (`excite::Dither`), so that the data keep information
    /// along an input direction the loop no longer excites (identification after a jump).
    excitation: f64 = 0.0,
    /// diag weights (length m, ≥ 0; empty = off) on the input itself in the MPC's cost,
    /// Σ_{t=0}^{H−1} ‖ū_t − ū_ref‖² on normalized coordinates, beside R's penalty on its
    /// changes: with it the MPC's objective can be a plant's own quadratic cost (a stage cost
    /// with an input term, as an LQR's). ū_ref: the spec's `u_ref`, normalized; without one
    /// the data's mean input (ū = 0).
    input_cost: Vec<f64> = Vec::new(),
    /// Bounds on the states, physical units, n values each (±inf per component; empty: none
    /// on that side): rows of the MPC's QP on its predicted states Ĉĝ_t, t = 1..H
    /// (`mpc::constraints`; exact for the `rls` law's lifted model, the encoder's
    /// reconstruction for the paper's laws). The set point must lie within them.
    x_low: Vec<f64> = Vec::new(),
    x_high: Vec<f64> = Vec::new(),
    /// The input-rate limit |u_t − u_{t−1}| ≤ du_max per input and step, physical units
    /// (m values ≥ 0, inf: none; empty: none). Always hard; u_{−1} is the last applied input.
    du_max: Vec<f64> = Vec::new(),
    /// How the MPC treats `x_low`/`x_high`: `soft` (a slack with an exact L1 penalty plus a
    /// quadratic term), `hard` (a step whose problem they make infeasible solves the soft
    /// one and reports `state_softened`) or `off`.
    state_constraints: StateConstraints = MpcConfig::DEFAULT.state_constraints,
    /// ρ > 0 of the soft state rows' penalty ρ Σ_i (ε_i + ε_i²), ε_i the largest violation
    /// of state i over the horizon (normalized units). 10, not 1000: with the cartpole's
    /// track (|x| ≤ 0.3 m, SPEC §7 starts clipped inside, 10 episodes) 1000 pinned the cart
    /// at the bound until the pole fell in 28 of 100 episodes, 10 in none (39 episodes past
    /// the track by at most 0.105 m, against 59 by 0.35 m free); on the reactor's 482 K
    /// ceiling 10 and 1000 gave the same (25 of 100 episodes past it by ≤ 2 K, free 64 by
    /// 12 K), 1 too little (docs/constraints.md).
    constraint_weight: f64 = MpcConfig::DEFAULT.constraint_weight,
    /// Bound the states by the model file's `data_range` (the region the model was fitted
    /// on), intersected with `x_low`/`x_high`: the plan stays where the model is valid.
    /// `mako_rs` fills the bounds from the file.
    stay_in_data: bool = false,
    /// The state estimator in front of the plan (`estimator`): `auto` (the Kalman filter
    /// when `measurement_std` is given, else none), `none` (the plan starts from the
    /// measurement) or `kalman` (a steady-state gain per state on the controller's own
    /// one-step prediction; needs `measurement_std`).
    estimator: EstimatorKind = EstimatorKind::Auto,
    /// The measurement noise's standard deviation per state, physical units (n values ≥ 0;
    /// empty: the measurements are trusted). Turns the estimator on.
    measurement_std: Vec<f64> = Vec::new(),
    /// c > 0: the filter's process variance is c × the training data's one-step residual
    /// variance under the law's model (the model file's `process_noise`). 10, not 1: with
    /// the filter on and no noise (SPEC §7 episodes, the recommended controller) c = 1 cost
    /// the reactor 7.7 % over no filter (the estimate lags), c = 10 nothing (≤ 0.1 % on all
    /// three plants); under σ = 0.05 noise c = 10 cost 0.48 / 0.83 / 0.99 × no filter (GRN /
    /// reactor / cartpole), c = 1 0.48 / 0.88 / 1.01, c = 100 0.90 on the reactor
    /// (docs/constraints.md, "Measurements").
    process_noise_scale: f64 = 10.0,
    /// What the law learns from while a filter runs: `estimate` (the law, its guard and the
    /// plan all see x̂) or `measurement` (the raw measurements; only the plan starts from the
    /// estimate). `estimate`: under measurement noise σ = 0.05 (SPEC §7 episodes, the
    /// recommended controller, c = 1) it cost 22.4 / 6.60 (GRN / reactor, median) against 43.4 /
    /// 7.33 learning from the measurement, and 46.5 / 7.50 without a filter
    /// (docs/constraints.md, "Measurements").
    adapt_on: AdaptOn = AdaptOn::Estimate,
    /// The soft problem's terminal cost: `output` (e_w‖Ĉĝ_H − r̄‖²_Q, SPEC §5) or `riccati`
    /// (e_w (Ĉĝ_H − r̄)ᵀ W (Ĉĝ_H − r̄), W the Riccati cost-to-go of the MPC's own stage cost
    /// under the current model linearized at the set point; `mpc::riccati`; the output
    /// cost wherever that has no converged solution).
    terminal_cost: TerminalCost = MpcConfig::DEFAULT.terminal_cost,
}

/// The options that configure the MPC alone (what `solve_mpc` accepts besides the data).
pub const MPC_OPTIONS: &[&str] = &[
    "q",
    "r",
    "horizon",
    "terminal",
    "terminal_components",
    "end_weight",
    "penalize_first_move",
    "max_iter",
    "solver",
    "as_max_iter",
    "infeasibility_shortcut",
    "tol_gap",
    "tol_feas",
    "input_cost",
    "x_low",
    "x_high",
    "du_max",
    "state_constraints",
    "constraint_weight",
    "terminal_cost",
];

impl ControllerOptions {
    /// Set the options present (and not null) in `obj`, checked for type; a key that is not
    /// an option is refused with the list of valid ones.
    pub fn apply_json(&mut self, obj: &Map<String, Value>) -> Result<()> {
        for (k, v) in obj.iter().filter(|(_, v)| !v.is_null()) {
            if !self.set(k, v)? {
                return Err(unknown_option(k, Self::NAMES));
            }
        }
        Ok(())
    }

    /// The MPC's configuration for the normalized input box `[u_low, u_high]`.
    pub fn mpc_config(&self, u_low: Vec<f64>, u_high: Vec<f64>) -> MpcConfig {
        MpcConfig {
            horizon: self.horizon,
            q: self.q.clone(),
            r: self.r.clone(),
            u_low,
            u_high,
            terminal: self.terminal,
            terminal_components: self.terminal_components,
            end_weight: self.end_weight,
            terminal_cost: self.terminal_cost,
            penalize_first_move: self.penalize_first_move,
            max_iter: self.max_iter,
            solver: self.solver,
            as_max_iter: self.as_max_iter,
            infeasibility_shortcut: self.infeasibility_shortcut,
            tol_gap: self.tol_gap,
            tol_feas: self.tol_feas,
            input_cost: self.input_cost.clone(),
            u_target: Vec::new(),
            x_low: fill_side(&self.x_low, &self.x_high, f64::NEG_INFINITY),
            x_high: fill_side(&self.x_high, &self.x_low, f64::INFINITY),
            du_max: self.du_max.clone(),
            state_constraints: self.state_constraints,
            constraint_weight: self.constraint_weight,
        }
    }

    /// The `rls` law's configuration (validated).
    pub fn rls_config(&self) -> Result<RlsConfig> {
        let c = RlsConfig {
            forgetting: self.forgetting,
            prior_samples: self.prior_samples,
            prior_ridge: self.prior_ridge,
            reset_ratio: self.covariance_reset,
            leakage: self.leakage,
        };
        c.validate()?;
        Ok(c)
    }

    /// The adaptation law's configuration (validated) for `adaptation`.
    pub fn adapt_config(&self, adaptation: Adaptation) -> Result<AdaptConfig> {
        let mut c = AdaptConfig::new(adaptation.law(self.noise_set, self.eps_w, self.eps_v)?, self.alpha)?;
        c.input_weight = self.input_weight;
        c.validate()?;
        Ok(c)
    }
}

/// One side of the state bounds: itself, or (empty while the other side is given) `none`
/// in every component.
fn fill_side(side: &[f64], other: &[f64], none: f64) -> Vec<f64> {
    if side.is_empty() && !other.is_empty() {
        vec![none; other.len()]
    } else {
        side.to_vec()
    }
}

/// The error for a key that is not in `valid`.
pub fn unknown_option(key: &str, valid: &[&str]) -> MakoError {
    MakoError::InvalidConfig { what: format!("option {key:?}"), reason: format!("unknown key; valid keys: {}", valid.join(", ")) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_round_trip_and_names() {
        let d = ControllerOptions::default();
        let j = d.to_json();
        assert_eq!(j.keys().count(), ControllerOptions::NAMES.len());
        assert!(ControllerOptions::NAMES.iter().all(|k| j.contains_key(*k)));
        let mut o = ControllerOptions::default();
        let mut changed = j.clone();
        changed.insert("terminal".into(), json!("hard_then_soft"));
        changed.insert("tol_gap".into(), json!(1e-9));
        changed.insert("q".into(), json!([1.0, 0.5]));
        o.apply_json(&changed).unwrap();
        assert_eq!((o.terminal, o.tol_gap, o.q.clone()), (TerminalMode::HardThenSoft, 1e-9, vec![1.0, 0.5]));
        assert_eq!(o.to_json(), changed);
        assert!(MPC_OPTIONS.iter().all(|k| ControllerOptions::NAMES.contains(k)));
    }

    #[test]
    fn bad_keys_and_values_are_refused() {
        let mut o = ControllerOptions::default();
        let err = o.apply_json(json!({"alpah": 1.0}).as_object().unwrap()).unwrap_err().to_string();
        assert!(err.contains("alpah") && err.contains("guard_window"), "{err}");
        for (k, v) in [("alpha", json!("x")), ("horizon", json!(1.5)), ("guard", json!(1)), ("terminal", json!("firm"))] {
            let err = o.apply_json(json!({ k: v }).as_object().unwrap()).unwrap_err().to_string();
            assert!(err.contains(k), "{k}: {err}");
        }
        // null keeps the value
        o.apply_json(json!({"alpha": null}).as_object().unwrap()).unwrap();
        assert_eq!(o, ControllerOptions::default());
    }

    #[test]
    fn mpc_config_new_is_the_one_default() {
        let d = ControllerOptions { q: vec![1.0], r: vec![0.1], ..Default::default() };
        assert_eq!(MpcConfig::new(vec![1.0], vec![0.1], vec![-1.0], vec![1.0]), d.mpc_config(vec![-1.0], vec![1.0]));
    }
}
