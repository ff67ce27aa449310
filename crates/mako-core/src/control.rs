//! The MAKO controller: one control step = encode → adapt → rebuild the MPC → solve, in
//! the order of SPEC §4. At step k ≥ 1, with g_{k−1} = ψ(x̄_{k−1}) and ū_{k−1} the applied
//! normalized input, the adaptation law updates (Â, B̂, Ĉ) from (g_{k−1}, ū_{k−1}, g_k, x̄_k)
//! before the MPC of the same step solves from ĝ_0 = g_k towards r̄ = (x_s − x_mean)/x_std.
//! Physical units in and out; all arithmetic in normalized coordinates.

use std::sync::Arc;
use std::time::Instant;

use serde_json::{Map, Value};

pub use crate::adapt::Adaptation;
use crate::adapt::{AdaptInfo, Adapter};
use crate::dims::Dims;
use crate::error::{check_vec, MakoError, Result};
use crate::estimator::{self, AdaptOn, Kalman};
use crate::excite::{self, Dither};
use crate::guard::{self, EpisodeGuard, Guard};
use crate::model::{EncoderScratch, KoopmanModel};
use crate::mpc::{Mpc, MpcInfo, TerminalCost};
use crate::options::{unknown_option, ControllerOptions};
use crate::plant::System;
use crate::rls::{prior_covariance, Rls};
use crate::system::SystemSpec;

/// The adaptation law: the paper's laws on (Â, B̂, Ĉ) (`adapt`), or RLS on the lifted
/// model (`rls`). Both take the transition (z_{k−1}, ū_{k−1}) → (z_k, x̄_k) in
/// their own lifted coordinates and report the a priori one-step state error for the guard.
#[derive(Clone, Debug)]
enum Law {
    Lms(Adapter),
    Rls(Rls),
}

impl Law {
    fn update(&mut self, z_prev: &[f64], u_prev: &[f64], z: &[f64], xbar: &[f64]) -> Result<AdaptInfo> {
        match self {
            Law::Lms(a) => a.update(z_prev, u_prev, z, xbar),
            Law::Rls(r) => Ok(r.update(z_prev, u_prev, z)),
        }
    }

    fn prior_error(&self) -> &[f64] {
        match self {
            Law::Lms(a) => a.prior_error(),
            Law::Rls(r) => r.prior_error(),
        }
    }

    fn operators(&self) -> (&[f64], &[f64], &[f64]) {
        match self {
            Law::Lms(a) => (a.a(), a.b(), a.c()),
            Law::Rls(r) => (r.a(), r.b(), r.c()),
        }
    }

    /// Back to the starting operators (and, for RLS, the prior covariance).
    fn restart(&mut self, a0: &[f64], b0: &[f64], c0: &[f64]) {
        match self {
            Law::Lms(a) => a.set_operators(a0, b0, c0).expect("mean operators have the adapter's shapes"),
            Law::Rls(r) => r.restart(), // back to its own starting (fitted) operators
        }
    }
}

/// Full controller configuration: the adaptation law and every option
/// ([`ControllerOptions`], the one table of options and defaults). `for_system` gives
/// SPEC's defaults (§4, §5, §9), `for_spec` those a spec carries.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerConfig {
    pub adaptation: Adaptation,
    pub options: ControllerOptions,
}

impl ControllerConfig {
    /// SPEC's defaults for a shipped plant (§4, §5, §9).
    pub fn for_system(system: System, adaptation: Adaptation) -> Self {
        Self::for_spec(&system.control_spec(), adaptation)
    }

    /// The options a system's spec carries.
    ///
    /// The `rls` law solves the soft problem only (an explicit `terminal` option still wins):
    /// with its exact output map the hard terminal equality becomes feasible at most reactor
    /// steps, and using it cost more (J/J_oracle 1.213 against 1.117, SPEC §7 episodes of the
    /// shipped model) and a p99 step of 4 ms against 0.9 (docs/studies/adaptation_law.md).
    pub fn for_spec(spec: &SystemSpec, adaptation: Adaptation) -> Self {
        let mut options = spec.options.clone();
        if adaptation == Adaptation::Rls {
            options.terminal = crate::mpc::TerminalMode::SoftOnly;
            if !options.rls_q.is_empty() {
                options.q = options.rls_q.clone();
            }
        }
        ControllerConfig { adaptation, options }
    }

    /// The configuration as JSON: `adaptation` and every option under its name.
    pub fn to_json(&self) -> Map<String, Value> {
        let mut out = self.options.to_json();
        out.insert("adaptation".into(), Value::from(self.adaptation.as_str()));
        out
    }

    /// Set `adaptation` and the options present (and not null) in `obj`; any other key is
    /// refused with the list of valid ones.
    pub fn apply_json(&mut self, obj: &Map<String, Value>) -> Result<()> {
        for (k, v) in obj.iter().filter(|(_, v)| !v.is_null()) {
            if k == "adaptation" {
                let name = v
                    .as_str()
                    .ok_or_else(|| MakoError::InvalidConfig { what: "adaptation".into(), reason: format!("{v} is not a string") })?;
                self.adaptation = Adaptation::from_name(name)?;
            } else if !self.options.set(k, v)? {
                let valid: Vec<&str> = std::iter::once("adaptation").chain(ControllerOptions::NAMES.iter().copied()).collect();
                return Err(unknown_option(k, &valid));
            }
        }
        Ok(())
    }

    /// Every option's range, as [`Controller::new`] checks it, without a model: the spec's
    /// rules on the options, the adaptation law's, the guard's and the MPC's (the input box
    /// in physical units: its order is what the MPC checks).
    pub fn validate(&self, spec: &SystemSpec) -> Result<()> {
        SystemSpec { options: self.options.clone(), ..spec.clone() }.validate()?;
        match self.adaptation {
            Adaptation::Rls => self.options.rls_config().map(|_| ())?,
            a => self.options.adapt_config(a).map(|_| ())?,
        }
        guard::validate_options(&self.options)?;
        guard::validate_region(&self.options, spec.n)?;
        excite::validate(self.options.excitation)?;
        estimator::validate(self.options.estimator, &self.options.measurement_std, self.options.process_noise_scale, spec.n)?;
        self.options.mpc_config(spec.u_low.clone(), spec.u_high.clone()).validate(spec.n, spec.m)
    }
}

/// What one control step did (SPEC §5: problem used, solver status and iterations, timings).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    /// Problem used, solver statuses and iterations of the MPC solve.
    pub mpc: MpcInfo,
    pub adapted: bool,
    pub adapt: AdaptInfo,
    /// The guard fell back to the mean operators at this step.
    pub guard_reset: bool,
    /// The guard's averaged error ratio adapted / frozen after this step (NaN when off or
    /// before any evidence).
    pub guard_ratio: f64,
    /// The measured state lay outside the fitted region (`region_low`/`region_high`): the
    /// law did not learn from this step.
    pub outside_region: bool,
    /// The excitation moved an input held at a bound (`excite::Dither`).
    pub dithered: bool,
    pub t_encode: f64,
    pub t_adapt: f64,
    pub t_build: f64,
    pub t_solve: f64,
    pub t_total: f64,
}

pub struct Controller {
    model: Arc<KoopmanModel>,
    spec: SystemSpec,
    cfg: ControllerConfig,
    adapter: Law,
    /// The state estimator in front of the plan (`estimator`), if one runs.
    filter: Option<Kalman>,
    /// x̂ (normalized) and its lifted state, what the plan starts from while a filter runs;
    /// `g_est_prev` the previous step's (the filter's prediction starts there).
    xhat: Vec<f64>,
    g_est: Vec<f64>,
    g_est_prev: Vec<f64>,
    /// z = [x̄; ψ(x̄); 1] (the `rls` law's lifted state) instead of ψ(x̄).
    lifted: bool,
    mpc: Mpc,
    guard: Guard,
    episode: EpisodeGuard,
    dither: Dither,
    /// The operators (and RLS covariance) of the last good episode (`checkpoint` on).
    saved: Option<Box<Law>>,
    scratch: EncoderScratch,
    a0: Vec<f64>,
    b0: Vec<f64>,
    c0: Vec<f64>,
    r_bar: Vec<f64>,
    u_lo: Vec<f64>,
    u_hi: Vec<f64>,
    u_lo_phys: Vec<f64>,
    u_hi_phys: Vec<f64>,
    xbar: Vec<f64>,
    /// x with its periodic states wrapped near the set point (the spec's `periodic`).
    x_wrapped: Vec<f64>,
    g_prev: Vec<f64>,
    g: Vec<f64>,
    ubar_prev: Vec<f64>,
    /// ū_ref normalized (the input before an episode's first step), if the spec sets one.
    ubar_ref: Option<Vec<f64>>,
    plan: Vec<f64>,
    has_prev: bool,
    /// The previous step's state lay in the fitted region.
    prev_inside: bool,
    model_dirty: bool,
    last: Option<StepReport>,
}

impl Controller {
    /// A controller for the plant `spec` describes, with the model's operators and
    /// normalization. The model's dimensions must be the spec's.
    pub fn new(model: Arc<KoopmanModel>, spec: SystemSpec, cfg: ControllerConfig) -> Result<Self> {
        spec.validate()?;
        if model.n != spec.n || model.m != spec.m {
            return Err(MakoError::Shape {
                what: format!("model {} for system {}", model.path, spec.name),
                expected: format!("n={}, m={} (the spec's state_dim, input_dim)", spec.n, spec.m),
                got: format!("n={}, m={} (model system {:?})", model.n, model.m, model.system),
            });
        }
        let (n, m, h) = (model.n, model.m, model.h);
        let norm = |v: &[f64], mean: &[f64], std: &[f64]| -> Vec<f64> {
            v.iter().zip(mean.iter().zip(std)).map(|(x, (mu, s))| (x - mu) / s).collect()
        };
        let r_bar = norm(&spec.x_ref, &model.x_mean, &model.x_std);
        let ubar_ref = spec.u_ref.as_ref().map(|u| norm(u, &model.u_mean, &model.u_std));
        let u_lo = norm(&spec.u_low, &model.u_mean, &model.u_std);
        let u_hi = norm(&spec.u_high, &model.u_mean, &model.u_std);
        let lifted = cfg.adaptation == Adaptation::Rls;
        let (hz, a0, b0, c0, adapter) = if lifted {
            let l = model.lifted.as_ref().ok_or_else(|| MakoError::InvalidConfig {
                what: "adaptation".into(),
                reason: format!(
                    "the rls law needs the model's lifted operators, and {} has none: add them with `mako lift {} --data DATASET`",
                    model.path, model.path
                ),
            })?;
            let pz = model.lifted_dim();
            let rc = cfg.options.rls_config()?;
            let rls = Rls::new(n, m, &l.a, &l.b, prior_covariance(&l.moment, pz + m, &rc)?, &rc)?;
            (pz, l.a.clone(), l.b.clone(), rls.c().to_vec(), Law::Rls(rls))
        } else {
            let (a0, b0, c0) = model.mean_operators();
            let adapter = Adapter::new(h, m, n, &a0, &b0, &c0, cfg.options.adapt_config(cfg.adaptation)?)?;
            (h, a0, b0, c0, Law::Lms(adapter))
        };
        guard::validate_options(&cfg.options)?;
        guard::validate_region(&cfg.options, n)?;
        excite::validate(cfg.options.excitation)?;
        let adaptive = cfg.adaptation != Adaptation::None;
        let dither = Dither::new(if adaptive { cfg.options.excitation } else { 0.0 }, m);
        let episode = EpisodeGuard::new(&cfg.options, adaptive, n);
        let saved = episode.checkpoint().then(|| Box::new(adapter.clone()));
        let guard = Guard::new(&cfg.options, adaptive, Dims { n, m, h: hz, horizon: cfg.options.horizon }, &a0, &b0, &c0);
        let mut mpc_cfg = cfg.options.mpc_config(u_lo.clone(), u_hi.clone());
        // State bounds and rate limits in normalized units (±∞ stays ±∞).
        for (lo, hi) in [(&mut mpc_cfg.x_low, &model.x_mean), (&mut mpc_cfg.x_high, &model.x_mean)] {
            for (i, v) in lo.iter_mut().enumerate() {
                *v = (*v - hi[i]) / model.x_std[i];
            }
        }
        for (j, v) in mpc_cfg.du_max.iter_mut().enumerate() {
            *v /= model.u_std[j];
        }
        if let (false, Some(u)) = (mpc_cfg.input_cost.is_empty(), &ubar_ref) {
            mpc_cfg.u_target = u.clone(); // the input cost's target: the spec's u_ref
        }
        let riccati = mpc_cfg.terminal_cost == TerminalCost::Riccati;
        let mut mpc = Mpc::new(n, m, hz, mpc_cfg)?;
        if riccati {
            let mut psi_ref = vec![0.0; hz];
            lift_into(&model, lifted, &r_bar, &mut model.scratch(), &mut psi_ref);
            mpc.set_terminal_linearization(&lifting_jacobian(&model, lifted, &r_bar, hz), &psi_ref, &r_bar)?;
        }
        mpc.set_model(&a0, &b0, &c0)?;
        let filter = Self::filter(&model, &cfg, &spec.periodic, lifted, hz)?;
        let scratch = model.scratch();
        Ok(Controller {
            scratch,
            adapter,
            filter,
            xhat: vec![0.0; n],
            g_est: vec![0.0; hz],
            g_est_prev: vec![0.0; hz],
            lifted,
            mpc,
            guard,
            episode,
            dither,
            saved,
            a0,
            b0,
            c0,
            r_bar,
            u_lo,
            u_hi,
            u_lo_phys: spec.u_low.clone(),
            u_hi_phys: spec.u_high.clone(),
            xbar: vec![0.0; n],
            x_wrapped: vec![0.0; n],
            g_prev: vec![0.0; hz],
            g: vec![0.0; hz],
            ubar_prev: ubar_ref.clone().unwrap_or_else(|| vec![0.0; m]),
            ubar_ref,
            plan: vec![0.0; m * cfg.options.horizon],
            has_prev: false,
            prev_inside: true,
            model_dirty: false,
            last: None,
            cfg,
            model,
            spec,
        })
    }

    /// The filter the options ask for (`estimator`, `measurement_std`), if any: its process
    /// noise is the model file's `process_noise` for the law's model (`lifted` for the `rls`
    /// law, `mean` for the paper's laws: one-step residual standard deviations of the
    /// training data, normalized, written by `mako lift`).
    fn filter(model: &KoopmanModel, cfg: &ControllerConfig, periodic: &[usize], lifted: bool, hz: usize) -> Result<Option<Kalman>> {
        let o = &cfg.options;
        estimator::validate(o.estimator, &o.measurement_std, o.process_noise_scale, model.n)?;
        if !o.estimator.active(&o.measurement_std) {
            return Ok(None);
        }
        let key = if lifted { "lifted" } else { "mean" };
        let missing = || {
            MakoError::InvalidConfig {
            what: "estimator".into(),
            reason: format!(
                "the filter's process noise comes from the model file's `process_noise` ({key}), and {} has none: add it with `mako lift {} --data DATASET`",
                model.path, model.path
            ),
        }
        };
        let text = model.metadata.get("process_noise").ok_or_else(missing)?;
        let rec: Value = serde_json::from_str(text)
            .map_err(|e| MakoError::InvalidConfig { what: "process_noise".into(), reason: format!("{}: not JSON: {e}", model.path) })?;
        let std: Vec<f64> =
            rec.get(key).and_then(Value::as_array).ok_or_else(missing)?.iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect();
        let meas: Vec<f64> = o.measurement_std.iter().zip(&model.x_std).map(|(s, sd)| s / sd).collect();
        let mut periods = vec![0.0; model.n];
        for &i in periodic {
            periods[i] = std::f64::consts::TAU / model.x_std[i];
        }
        Kalman::new(&std, o.process_noise_scale, &meas, &periods, hz).map(Some)
    }

    /// The filter's last estimate x̂ (normalized) when one runs.
    pub fn estimate(&self) -> Option<&[f64]> {
        self.filter.as_ref().map(|_| &self.xhat[..])
    }

    /// The root mean square over the states of x̂ − x̄ (normalized units) for the true state
    /// `x` of the last step, when a filter runs (the harness's estimation error); a periodic
    /// state's difference is taken modulo its period. No allocation.
    pub fn estimation_error(&self, x: &[f64]) -> Option<f64> {
        let periods = self.filter.as_ref()?.periods();
        let k = &self.model;
        let sum: f64 =
            (0..k.n).map(|i| estimator::wrap_difference(self.xhat[i] - (x[i] - k.x_mean[i]) / k.x_std[i], periods[i]).powi(2)).sum();
        Some((sum / k.n as f64).sqrt())
    }

    /// The filter's gain per state, when one runs.
    pub fn estimator_gain(&self) -> Option<&[f64]> {
        self.filter.as_ref().map(Kalman::gain)
    }

    /// The Riccati terminal weight W in use (n×n row-major, normalized coordinates), if the
    /// option `terminal_cost = riccati` has a converged solution on the current model.
    pub fn riccati_weight(&self) -> Option<&[f64]> {
        self.mpc.riccati_weight()
    }

    /// Models on which the Riccati terminal cost had no converged solution, so that the
    /// steps kept the output terminal cost (0 without the option).
    pub fn riccati_fallbacks(&self) -> u64 {
        self.mpc.riccati_fallbacks()
    }

    /// Doubling steps the Riccati terminal cost spent on the last model (0 without it).
    pub fn riccati_iterations(&self) -> u32 {
        self.mpc.riccati_iterations()
    }

    pub fn model(&self) -> &Arc<KoopmanModel> {
        &self.model
    }
    pub fn spec(&self) -> &SystemSpec {
        &self.spec
    }
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }
    pub fn last_step(&self) -> Option<&StepReport> {
        self.last.as_ref()
    }
    /// Current (Â, B̂, Ĉ), row-major (for the `rls` law: the lifted model's, p = n + h + 1).
    pub fn operators(&self) -> (&[f64], &[f64], &[f64]) {
        self.adapter.operators()
    }
    /// The last plan, physical units, row-major (H, m).
    pub fn plan_physical(&self, out: &mut [f64]) {
        self.model.denormalize_u(&self.plan, out)
    }

    /// Start a new episode: forget the previous state and plan; reset the operators to the
    /// task means unless `carry_over` is on (or `force_operators`). With `checkpoint` on, an
    /// episode that was not a good one (`guard::EpisodeGuard`) hands over the operators of
    /// the last good episode instead of its own; a good one becomes the new checkpoint.
    /// Allocates (the checkpoint's copy), once per episode, never per step.
    pub fn reset(&mut self, force_operators: bool) {
        self.has_prev = false;
        self.last = None;
        self.mpc.reset();
        self.guard.restart();
        self.dither.restart();
        if let Some(u) = &self.ubar_ref {
            self.ubar_prev.copy_from_slice(u);
        }
        let mut restored = false;
        if let Some(saved) = self.saved.as_mut() {
            if self.episode.episode_good() {
                (**saved).clone_from(&self.adapter);
            } else {
                self.adapter.clone_from(&**saved);
                self.model_dirty = true;
                restored = true;
            }
        }
        self.episode.restart(restored);
        if !self.cfg.options.carry_over || force_operators {
            self.adapter.restart(&self.a0, &self.b0, &self.c0);
            if let Some(saved) = self.saved.as_mut() {
                (**saved).clone_from(&self.adapter);
            }
            self.model_dirty = true;
        }
    }

    /// How many episodes the checkpoint rolled back to the last good operators.
    pub fn checkpoint_restores(&self) -> u64 {
        self.episode.restores()
    }

    /// One control step from the measured physical state `x`; writes the physical input.
    pub fn step(&mut self, x: &[f64], u_out: &mut [f64]) -> Result<StepReport> {
        let (n, m) = (self.model.n, self.model.m);
        // A failed step leaves no report behind: `last_step` never shows an older step.
        self.last = None;
        check_vec("x", x, n)?;
        if u_out.len() != m {
            return Err(MakoError::Shape { what: "u_out".into(), expected: format!("({m},)"), got: format!("({},)", u_out.len()) });
        }
        let t0 = Instant::now();
        let x = if self.spec.periodic.is_empty() {
            x
        } else {
            self.x_wrapped.copy_from_slice(x);
            crate::system::wrap_periodic(&self.spec.periodic, &self.spec.x_ref, &mut self.x_wrapped);
            &self.x_wrapped[..]
        };
        self.model.normalize_x(x, &mut self.xbar);
        // With a filter the plan starts from the estimate x̂; the law learns from the
        // measurement unless `adapt_on` is `estimate` (then g is x̂'s lifted state).
        let estimating = self.filter.is_some();
        let law_on_estimate = estimating && self.cfg.options.adapt_on == AdaptOn::Estimate;
        if let Some(f) = self.filter.as_mut() {
            if self.has_prev {
                let (a, b, c) = self.adapter.operators();
                f.update(&self.xbar, &self.g_est_prev, &self.ubar_prev, a, b, c, &mut self.xhat);
            } else {
                self.xhat.copy_from_slice(&self.xbar);
            }
            lift_into(&self.model, self.lifted, &self.xhat, &mut self.scratch, &mut self.g_est);
        }
        if law_on_estimate {
            self.g.copy_from_slice(&self.g_est);
        } else {
            lift_into(&self.model, self.lifted, &self.xbar, &mut self.scratch, &mut self.g);
        }
        let t1 = Instant::now();
        let mut adapt = AdaptInfo::default();
        let mut adapted = false;
        let mut guard_reset = false;
        // A transition is learnt from only when both of its states lie in the fitted region.
        let inside = self.episode.observe(x, &self.xbar, &self.r_bar);
        let learn = inside && self.prev_inside;
        self.prev_inside = inside;
        if self.has_prev && learn && self.cfg.adaptation != Adaptation::None {
            let x_law = if law_on_estimate { &self.xhat[..] } else { &self.xbar[..] };
            adapt = self.adapter.update(&self.g_prev, &self.ubar_prev, &self.g, x_law)?;
            adapted = adapt.updated_psi || adapt.updated_c;
            self.model_dirty |= adapted;
            if self.guard.enabled() && self.guard.observe(self.adapter.prior_error(), &self.g_prev, &self.ubar_prev, x_law) {
                self.adapter.restart(&self.a0, &self.b0, &self.c0);
                self.guard.restart();
                self.model_dirty = true;
                guard_reset = true;
                self.episode.note_fallback();
            }
        }
        let t2 = Instant::now();
        if self.model_dirty {
            let (a, b, c) = self.adapter.operators();
            self.mpc.set_model(a, b, c)?;
            self.model_dirty = false;
        }
        let t3 = Instant::now();
        let g0 = if estimating { &self.g_est } else { &self.g };
        let info: MpcInfo = self.mpc.solve(g0, &self.r_bar, &self.ubar_prev, &mut self.plan)?;
        let t4 = Instant::now();
        for i in 0..m {
            self.ubar_prev[i] = self.plan[i].clamp(self.u_lo[i], self.u_hi[i]);
        }
        // The applied input is what the law learns from next step: the dithered one.
        let dithered = self.dither.enabled() && self.dither.apply(&mut self.ubar_prev, &self.u_lo, &self.u_hi);
        self.model.denormalize_u(&self.ubar_prev, u_out);
        // Denormalizing can leave the box by a rounding error (−5.6e-17 for a lower bound
        // of 0): the applied input is clipped to the physical box as well.
        for (u, (lo, hi)) in u_out.iter_mut().zip(self.u_lo_phys.iter().zip(&self.u_hi_phys)) {
            *u = u.clamp(*lo, *hi);
        }
        self.g_prev.copy_from_slice(&self.g);
        if estimating {
            self.g_est_prev.copy_from_slice(&self.g_est);
        }
        self.has_prev = true;
        let secs = |a: Instant, b: Instant| (b - a).as_secs_f64();
        let report = StepReport {
            mpc: info,
            adapted,
            adapt,
            guard_reset,
            guard_ratio: if self.guard.enabled() { self.guard.ratio() } else { f64::NAN },
            outside_region: !inside,
            dithered,
            t_encode: secs(t0, t1),
            t_adapt: secs(t1, t2),
            t_build: secs(t2, t3) + info.build_time,
            t_solve: info.solve_time,
            t_total: secs(t0, t4),
        };
        self.last = Some(report);
        Ok(report)
    }
}

/// J = ∂ψ/∂x̄ of the law's lifting at `xbar` (hz×n row-major), by central differences of
/// step 1e-5 (normalized units): what the Riccati terminal cost linearizes the model with.
fn lifting_jacobian(model: &KoopmanModel, lifted: bool, xbar: &[f64], hz: usize) -> Vec<f64> {
    const STEP: f64 = 1e-5;
    let n = xbar.len();
    let mut scratch = model.scratch();
    let (mut x, mut up, mut down) = (xbar.to_vec(), vec![0.0; hz], vec![0.0; hz]);
    let mut jac = vec![0.0; hz * n];
    for k in 0..n {
        x[k] = xbar[k] + STEP;
        lift_into(model, lifted, &x, &mut scratch, &mut up);
        x[k] = xbar[k] - STEP;
        lift_into(model, lifted, &x, &mut scratch, &mut down);
        x[k] = xbar[k];
        for i in 0..hz {
            jac[i * n + k] = (up[i] - down[i]) / (2.0 * STEP);
        }
    }
    jac
}

/// The law's lifted state of a normalized state into `out`: ψ(x̄), or z = [x̄; ψ(x̄); 1] for
/// the `rls` law (`lifted`).
fn lift_into(model: &KoopmanModel, lifted: bool, xbar: &[f64], scratch: &mut EncoderScratch, out: &mut [f64]) {
    if lifted {
        let (n, h) = (model.n, model.h);
        let (xpart, rest) = out.split_at_mut(n);
        xpart.copy_from_slice(xbar);
        model.encode_normalized_into(xbar, scratch, &mut rest[..h]);
        rest[h] = 1.0;
    } else {
        model.encode_normalized_into(xbar, scratch, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::EncoderLayer;
    use std::collections::BTreeMap;

    /// x⁺ = A x + B u exactly, with an encoder that is the identity (ReLU of [x, −x], then the
    /// difference): the mean operators are the true ones, so the frozen model is exact.
    const A: [f64; 4] = [0.9, 0.1, 0.0, 0.8];
    const B: [f64; 2] = [0.0, 0.5];

    fn exact_model() -> Arc<KoopmanModel> {
        let m = KoopmanModel {
            system: "toy".into(),
            kind: "mako".into(),
            n: 2,
            m: 1,
            h: 2,
            num_tasks: 1,
            encoder_widths: vec![2, 4, 2],
            encoder: vec![
                EncoderLayer { in_dim: 2, out_dim: 4, weight: vec![1.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0, -1.0], bias: vec![0.0; 4] },
                EncoderLayer { in_dim: 4, out_dim: 2, weight: vec![1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0], bias: vec![0.0; 2] },
            ],
            a: A.to_vec(),
            b: B.to_vec(),
            c: vec![1.0, 0.0, 0.0, 1.0],
            x_mean: vec![0.0; 2],
            x_std: vec![1.0; 2],
            u_mean: vec![0.0],
            u_std: vec![1.0],
            metadata: BTreeMap::new(),
            path: "exact".into(),
            lifted: None,
        };
        m.check().unwrap();
        Arc::new(m)
    }

    fn controller(guard: bool) -> Controller {
        let spec = SystemSpec::new("toy", 2, 1, vec![-1.0], vec![1.0], vec![1.0, 0.0], vec![1.0, 0.0], vec![0.01]).unwrap();
        let mut cfg = ControllerConfig::for_spec(&spec, Adaptation::Robust);
        let o = &mut cfg.options;
        o.alpha = 0.5; // a long step: the law follows every sample closely
                       // The robust law's dead zone: residuals below ε no longer update, so what a fault
                       // taught the operators is never unlearned on clean data.
        (o.eps_w, o.eps_v) = (0.02, 0.02);
        o.terminal = crate::mpc::TerminalMode::SoftOnly;
        o.guard = guard;
        Controller::new(exact_model(), spec, cfg).unwrap()
    }

    #[test]
    fn a_periodic_state_is_taken_modulo_two_pi() {
        use std::f64::consts::PI;
        let mut spec = SystemSpec::new("toy", 2, 1, vec![-1.0], vec![1.0], vec![0.5, 0.0], vec![1.0, 0.1], vec![0.01]).unwrap();
        spec.periodic = vec![0];
        let cfg = ControllerConfig::for_spec(&spec, Adaptation::Robust);
        let (mut a, mut b) =
            (Controller::new(exact_model(), spec.clone(), cfg.clone()).unwrap(), Controller::new(exact_model(), spec, cfg).unwrap());
        let (mut ua, mut ub) = ([0.0], [0.0]);
        for k in 0..20 {
            let x = [0.5 + 0.3 * (k as f64 * 0.7).sin(), 0.1 * k as f64 - 1.0];
            // the same angle, some turns away
            let turns = [0.0, 1.0, -3.0, 7.0][k % 4];
            a.step(&x, &mut ua).unwrap();
            b.step(&[x[0] + 2.0 * PI * turns, x[1]], &mut ub).unwrap();
            // equal to rounding (x + 2πk − 2πk is not x in floating point)
            assert!((ua[0] - ub[0]).abs() <= 1e-9, "step {k}: {ua:?} vs {ub:?}");
        }
        let (oa, ob) = (a.operators(), b.operators());
        assert!(oa.0.iter().zip(ob.0).all(|(p, q)| (p - q).abs() <= 1e-9));
    }

    /// Runs `steps` steps; the controller measures x + bias while `corrupt(k)`. Returns the
    /// number of guard resets and the distance of the final operators to the means.
    fn run(ctrl: &mut Controller, steps: usize, corrupt: impl Fn(usize) -> bool) -> (usize, f64) {
        let (mut x, mut u, mut resets) = (vec![0.0, 0.0], vec![0.0], 0);
        for k in 0..steps {
            let meas: Vec<f64> = if corrupt(k) { vec![x[0] + 0.8 + 0.3 * (k as f64).sin(), x[1] - 0.5] } else { x.clone() };
            let rep = ctrl.step(&meas, &mut u).unwrap();
            resets += rep.guard_reset as usize;
            x = vec![A[0] * x[0] + A[1] * x[1] + B[0] * u[0], A[2] * x[0] + A[3] * x[1] + B[1] * u[0]];
        }
        let (a, b, _) = ctrl.operators();
        let dist = a.iter().zip(&A).chain(b.iter().zip(&B)).map(|(p, q)| (p - q).powi(2)).sum::<f64>().sqrt();
        (resets, dist)
    }

    #[test]
    fn rls_solves_the_soft_problem_unless_told_otherwise() {
        let cfg = ControllerConfig::for_system(System::ReactorSeparator, Adaptation::Rls);
        assert_eq!(cfg.options.terminal, crate::mpc::TerminalMode::SoftOnly);
        let robust = ControllerConfig::for_system(System::ReactorSeparator, Adaptation::Robust);
        assert_eq!(robust.options.terminal, crate::mpc::TerminalMode::HardThenSoft);
        let mut explicit = cfg.clone();
        explicit.apply_json(serde_json::json!({"terminal": "hard_then_soft"}).as_object().unwrap()).unwrap();
        assert_eq!(explicit.options.terminal, crate::mpc::TerminalMode::HardThenSoft);
    }

    #[test]
    fn rls_uses_its_own_state_weights_where_the_spec_gives_them() {
        let rls = ControllerConfig::for_system(System::ReactorSeparator, Adaptation::Rls);
        assert_eq!(rls.options.q, vec![1.0; 9]);
        let robust = ControllerConfig::for_system(System::ReactorSeparator, Adaptation::Robust);
        assert_eq!(robust.options.q, System::ReactorSeparator.control_spec().options.q);
        assert_ne!(robust.options.q, rls.options.q);
        // an explicit q wins; a plant without rls_q keeps its q
        let mut explicit = rls.clone();
        explicit.apply_json(serde_json::json!({"q": vec![2.0; 9]}).as_object().unwrap()).unwrap();
        assert_eq!(explicit.options.q, vec![2.0; 9]);
        let grn = ControllerConfig::for_system(System::Grn, Adaptation::Rls);
        assert_eq!(grn.options.q, System::Grn.control_spec().options.q);
        // a wrong length or a negative weight is refused by the spec's rules
        let mut spec = System::Grn.control_spec();
        spec.options.rls_q = vec![1.0; 2];
        assert!(spec.validate().is_err());
        spec.options.rls_q = vec![-1.0; 6];
        assert!(spec.validate().is_err());
    }

    #[test]
    fn guard_stays_quiet_on_exact_data() {
        let mut ctrl = controller(true);
        let (resets, dist) = run(&mut ctrl, 200, |_| false);
        assert_eq!(resets, 0);
        assert!(dist < 1e-9, "exact data must not move the exact operators: {dist}");
    }

    #[test]
    fn guard_falls_back_after_a_harmful_sequence() {
        // A faulty sensor for 40 steps (an offset the law fits), then clean data again: the
        // adapted model now predicts the clean data worse than the (exact) frozen one.
        let corrupt = |k: usize| (20..60).contains(&k);
        let (resets_off, dist_off) = run(&mut controller(false), 2000, corrupt);
        assert_eq!(resets_off, 0);
        assert!(dist_off > 1e-2, "the sequence must be harmful without the guard: {dist_off}");
        // The default window (100 steps) asks for sustained evidence: the fallback comes
        // 1000-1500 steps after the fault here (at window 20 it came within 400).
        let mut ctrl = controller(true);
        let (resets, dist) = run(&mut ctrl, 2000, corrupt);
        assert!(resets >= 1, "the guard never fell back");
        assert!(dist < dist_off / 10.0, "guard on: operators {dist} from the means, off: {dist_off}");
    }

    /// The checkpoint: an episode that leaves the fitted region hands the next episode the
    /// operators of the last good episode, and the law learns nothing outside the region.
    #[test]
    fn a_bad_episode_does_not_poison_the_next() {
        let with = |checkpoint: bool| {
            let mut ctrl = controller(false);
            let mut cfg = ctrl.config().clone();
            (cfg.options.checkpoint, cfg.options.region_low, cfg.options.region_high) = (checkpoint, vec![-2.0; 2], vec![2.0; 2]);
            cfg.options.region_margin = 0.0;
            ctrl = Controller::new(exact_model(), ctrl.spec().clone(), cfg).unwrap();
            // episode 1: a good one, with a small sensor bias the law learns
            run(&mut ctrl, 50, |k| k < 10);
            ctrl.reset(false);
            let after_good = ctrl.operators().0.to_vec();
            // episode 2: a faulty sensor inside the region, then a state far outside it
            run(&mut ctrl, 40, |_| true);
            let learnt = ctrl.operators().0.to_vec();
            let mut u = [0.0];
            let rep = ctrl.step(&[5.0, -5.0], &mut u).unwrap();
            assert!(rep.outside_region && !rep.adapted, "{rep:?}");
            let rep = ctrl.step(&[5.1, -5.0], &mut u).unwrap();
            assert!(rep.outside_region && !rep.adapted, "no learning outside the region: {rep:?}");
            assert_eq!(ctrl.operators().0, &learnt[..]);
            ctrl.reset(false);
            (after_good, learnt, ctrl.operators().0.to_vec(), ctrl.checkpoint_restores())
        };
        let (good, learnt, next, restores) = with(true);
        assert_ne!(good, learnt, "the faulty episode must move the operators");
        assert_eq!(next, good, "the next episode starts from the last good operators");
        assert_eq!(restores, 1);
        let (_, learnt, next, restores) = with(false);
        assert_eq!(next, learnt, "without the checkpoint everything carries over");
        assert_eq!(restores, 0);
        // a region of the wrong length, or upside down, is refused
        let spec = controller(false).spec().clone();
        for (lo, hi) in [(vec![-1.0], vec![1.0]), (vec![1.0, 1.0], vec![-1.0, -1.0]), (vec![], vec![1.0, 1.0])] {
            let mut cfg = ControllerConfig::for_spec(&spec, Adaptation::Robust);
            (cfg.options.region_low, cfg.options.region_high) = (lo.clone(), hi.clone());
            assert!(cfg.validate(&spec).is_err() && Controller::new(exact_model(), spec.clone(), cfg).is_err(), "{lo:?} {hi:?}");
        }
    }

    /// The excitation dithers only an input held at a bound, inward, by its amplitude × the
    /// range, and never for a frozen model or with `excitation = 0`.
    #[test]
    fn excitation_moves_only_inputs_held_at_a_bound() {
        let spec = SystemSpec::new("toy", 2, 1, vec![-1.0], vec![1.0], vec![50.0, 0.0], vec![1.0, 0.0], vec![0.01]).unwrap();
        let run = |law: Adaptation, excitation: f64| {
            let mut cfg = ControllerConfig::for_spec(&spec, law);
            cfg.options.excitation = excitation;
            let mut ctrl = Controller::new(exact_model(), spec.clone(), cfg).unwrap();
            let (mut x, mut u, mut inputs) = (vec![0.0, 0.0], vec![0.0], Vec::new());
            for _ in 0..60 {
                let rep = ctrl.step(&x, &mut u).unwrap();
                inputs.push((u[0], rep.dithered));
                x = vec![A[0] * x[0] + A[1] * x[1] + B[0] * u[0], A[2] * x[0] + A[3] * x[1] + B[1] * u[0]];
            }
            inputs
        };
        // the set point is out of reach: the plan holds u at its upper bound
        let plain = run(Adaptation::Robust, 0.0);
        assert!(plain[5..].iter().all(|&(u, d)| u == 1.0 && !d), "{plain:?}");
        let dithered = run(Adaptation::Robust, 0.1);
        let moved: Vec<f64> = dithered.iter().filter(|(_, d)| *d).map(|(u, _)| *u).collect();
        assert!(dithered[..=crate::excite::HOLD_STEPS as usize].iter().all(|(_, d)| !d), "dithered before the hold");
        assert!(moved.len() > 10 && moved.len() < 45, "about half the held steps: {}", moved.len());
        assert!(moved.iter().all(|&u| (u - 0.8).abs() < 1e-12), "inward by 0.1 x the range (2): {moved:?}");
        assert!(run(Adaptation::None, 0.1).iter().all(|(_, d)| !d), "a frozen model is not probed");
        let mut cfg = ControllerConfig::for_spec(&spec, Adaptation::Robust);
        cfg.options.excitation = 0.6;
        assert!(cfg.validate(&spec).is_err());
    }

    #[test]
    fn guard_options_are_validated_and_off_for_frozen() {
        let spec = SystemSpec::new("toy", 2, 1, vec![-1.0], vec![1.0], vec![0.0; 2], vec![1.0; 2], vec![0.01]).unwrap();
        for (margin, window) in [(-1.0, 20.0), (f64::NAN, 20.0), (1.0, 0.5), (1.0, f64::INFINITY)] {
            let mut cfg = ControllerConfig::for_spec(&spec, Adaptation::Robust);
            (cfg.options.guard_margin, cfg.options.guard_window) = (margin, window);
            assert!(Controller::new(exact_model(), spec.clone(), cfg).is_err(), "{margin} {window}");
        }
        let mut ctrl = Controller::new(exact_model(), spec.clone(), ControllerConfig::for_spec(&spec, Adaptation::None)).unwrap();
        let mut u = [0.0];
        ctrl.step(&[0.5, 0.0], &mut u).unwrap();
        let rep = ctrl.step(&[0.4, 0.1], &mut u).unwrap();
        assert!(!rep.guard_reset && rep.guard_ratio.is_nan());
    }
}
