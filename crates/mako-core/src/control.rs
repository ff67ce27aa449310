//! The MAKO controller: one control step = encode → adapt → rebuild the MPC → solve, in
//! the order of SPEC §4. At step k ≥ 1, with g_{k−1} = ψ(x̄_{k−1}) and ū_{k−1} the applied
//! normalized input, the adaptation law updates (Â, B̂, Ĉ) from (g_{k−1}, ū_{k−1}, g_k, x̄_k)
//! before the MPC of the same step solves from ĝ_0 = g_k towards r̄ = (x_s − x_mean)/x_std.
//! Physical units in and out; all arithmetic in normalized coordinates.

use std::sync::Arc;
use std::time::Instant;

use crate::adapt::{AdaptConfig, AdaptInfo, Adapter, Law, NoiseSet};
use crate::error::{check_vec, MakoError, Result};
use crate::model::{EncoderScratch, KoopmanModel};
use crate::mpc::{Mpc, MpcConfig, MpcInfo, QpSolver, TerminalComponents, TerminalMode};
use crate::plant::System;
use crate::system::SystemSpec;

/// Which adaptation law the controller runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Adaptation {
    None,
    Nominal,
    Robust,
}

impl Adaptation {
    pub fn from_name(s: &str) -> Result<Self> {
        match s {
            "none" | "frozen" => Ok(Adaptation::None),
            "nominal" => Ok(Adaptation::Nominal),
            "robust" => Ok(Adaptation::Robust),
            _ => Err(MakoError::InvalidConfig {
                what: "adaptation".into(),
                reason: format!("unknown law {s:?}; valid: none, nominal, robust"),
            }),
        }
    }

    /// The canonical name (`from_name` reads it back).
    pub fn as_str(self) -> &'static str {
        match self {
            Adaptation::None => "none",
            Adaptation::Nominal => "nominal",
            Adaptation::Robust => "robust",
        }
    }

    /// The adaptation law this choice runs (the noise sets matter only for `Robust`).
    pub fn law(self, set: NoiseSet, eps_w: f64, eps_v: f64) -> Law {
        match self {
            Adaptation::None => Law::None,
            Adaptation::Nominal => Law::Nominal,
            Adaptation::Robust => Law::Robust { set, eps_w, eps_v },
        }
    }
}

/// Full controller configuration. `for_system` gives SPEC's defaults (§4, §5, §9).
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerConfig {
    pub adaptation: Adaptation,
    pub alpha: f64,
    pub noise_set: NoiseSet,
    pub eps_w: f64,
    pub eps_v: f64,
    /// Physical-unit-free weights on normalized coordinates.
    pub q: Vec<f64>,
    pub r: Vec<f64>,
    pub horizon: usize,
    pub mode: TerminalMode,
    pub terminal: TerminalComponents,
    pub end_weight: f64,
    pub penalize_first_move: bool,
    pub max_iter: u32,
    /// Keep the adapted operators across `reset` (default, as the published evaluation did).
    pub carry_over: bool,
    /// QP solver (active-set with Clarabel as fallback by default).
    pub solver: QpSolver,
    /// Iteration cap of the active-set solver before Clarabel takes over.
    pub as_max_iter: u32,
    /// Re-check the last infeasibility certificate before solving the hard problem.
    pub infeasibility_shortcut: bool,
    /// κ of the adaptation law (`AdaptConfig::input_weight`; 1 = the paper's law).
    pub input_weight: f64,
}

impl ControllerConfig {
    /// SPEC's defaults for a shipped plant (§4, §5, §9).
    pub fn for_system(system: System, adaptation: Adaptation) -> Self {
        Self::for_spec(&system.control_spec(), adaptation)
    }

    /// The defaults a system's spec carries (weights, α, ε, H, terminal, e_w, first-move
    /// penalty), plus the solver's.
    pub fn for_spec(spec: &SystemSpec, adaptation: Adaptation) -> Self {
        ControllerConfig {
            adaptation,
            alpha: spec.alpha,
            noise_set: spec.noise_set,
            eps_w: spec.eps_w,
            eps_v: spec.eps_v,
            q: spec.q.clone(),
            r: spec.r.clone(),
            horizon: spec.horizon,
            mode: spec.mode,
            terminal: spec.terminal,
            end_weight: spec.end_weight,
            penalize_first_move: spec.penalize_first_move,
            max_iter: 200,
            carry_over: true,
            solver: QpSolver::ActiveSet,
            as_max_iter: 50,
            infeasibility_shortcut: true,
            input_weight: 1.0,
        }
    }

    fn adapt_config(&self) -> Result<AdaptConfig> {
        let mut c = AdaptConfig::new(self.adaptation.law(self.noise_set, self.eps_w, self.eps_v), self.alpha)?;
        c.input_weight = self.input_weight;
        c.validate()?;
        Ok(c)
    }
}

/// What one control step did (SPEC §5: problem used, solver status and iterations, timings).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    /// Problem used, solver statuses and iterations of the MPC solve.
    pub mpc: MpcInfo,
    pub adapted: bool,
    pub adapt: AdaptInfo,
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
    adapter: Adapter,
    mpc: Mpc,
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
    g_prev: Vec<f64>,
    g: Vec<f64>,
    ubar_prev: Vec<f64>,
    /// ū_ref normalized (the input before an episode's first step), if the spec sets one.
    ubar_ref: Option<Vec<f64>>,
    plan: Vec<f64>,
    has_prev: bool,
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
        let (a0, b0, c0) = model.mean_operators();
        let adapter = Adapter::new(h, m, n, &a0, &b0, &c0, cfg.adapt_config()?)?;
        let mut mcfg = MpcConfig::new(cfg.q.clone(), cfg.r.clone(), u_lo.clone(), u_hi.clone());
        mcfg.horizon = cfg.horizon;
        mcfg.mode = cfg.mode;
        mcfg.terminal = cfg.terminal;
        mcfg.end_weight = cfg.end_weight;
        mcfg.penalize_first_move = cfg.penalize_first_move;
        mcfg.max_iter = cfg.max_iter;
        mcfg.solver = cfg.solver;
        mcfg.as_max_iter = cfg.as_max_iter;
        mcfg.infeasibility_shortcut = cfg.infeasibility_shortcut;
        let mut mpc = Mpc::new(n, m, h, mcfg)?;
        mpc.set_model(&a0, &b0, &c0)?;
        let scratch = model.scratch();
        Ok(Controller {
            scratch,
            adapter,
            mpc,
            a0,
            b0,
            c0,
            r_bar,
            u_lo,
            u_hi,
            u_lo_phys: spec.u_low.clone(),
            u_hi_phys: spec.u_high.clone(),
            xbar: vec![0.0; n],
            g_prev: vec![0.0; h],
            g: vec![0.0; h],
            ubar_prev: ubar_ref.clone().unwrap_or_else(|| vec![0.0; m]),
            ubar_ref,
            plan: vec![0.0; m * cfg.horizon],
            has_prev: false,
            model_dirty: false,
            last: None,
            cfg,
            model,
            spec,
        })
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
    /// Current (Â, B̂, Ĉ), row-major.
    pub fn operators(&self) -> (&[f64], &[f64], &[f64]) {
        (self.adapter.a(), self.adapter.b(), self.adapter.c())
    }
    /// The last plan, physical units, row-major (H, m).
    pub fn plan_physical(&self, out: &mut [f64]) {
        self.model.denormalize_u(&self.plan, out)
    }

    /// Start a new episode: forget the previous state and plan; reset the operators to the
    /// task means unless `carry_over` is on (or `force_operators`).
    pub fn reset(&mut self, force_operators: bool) {
        self.has_prev = false;
        self.last = None;
        self.mpc.reset();
        if let Some(u) = &self.ubar_ref {
            self.ubar_prev.copy_from_slice(u);
        }
        if !self.cfg.carry_over || force_operators {
            self.adapter.set_operators(&self.a0, &self.b0, &self.c0).expect("mean operators have the adapter's shapes");
            self.model_dirty = true;
        }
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
        self.model.normalize_x(x, &mut self.xbar);
        self.model.encode_normalized_into(&self.xbar, &mut self.scratch, &mut self.g);
        let t1 = Instant::now();
        let mut adapt = AdaptInfo::default();
        let mut adapted = false;
        if self.has_prev && self.cfg.adaptation != Adaptation::None {
            adapt = self.adapter.update(&self.g_prev, &self.ubar_prev, &self.g, &self.xbar)?;
            adapted = adapt.updated_psi || adapt.updated_c;
            self.model_dirty |= adapted;
        }
        let t2 = Instant::now();
        if self.model_dirty {
            let (a, b, c) = (self.adapter.a(), self.adapter.b(), self.adapter.c());
            self.mpc.set_model(a, b, c)?;
            self.model_dirty = false;
        }
        let t3 = Instant::now();
        let info: MpcInfo = self.mpc.solve(&self.g, &self.r_bar, &self.ubar_prev, &mut self.plan)?;
        let t4 = Instant::now();
        for i in 0..m {
            self.ubar_prev[i] = self.plan[i].clamp(self.u_lo[i], self.u_hi[i]);
        }
        self.model.denormalize_u(&self.ubar_prev, u_out);
        // Denormalizing can leave the box by a rounding error (−5.6e-17 for a lower bound
        // of 0): the applied input is clipped to the physical box as well.
        for (u, (lo, hi)) in u_out.iter_mut().zip(self.u_lo_phys.iter().zip(&self.u_hi_phys)) {
            *u = u.clamp(*lo, *hi);
        }
        self.g_prev.copy_from_slice(&self.g);
        self.has_prev = true;
        let secs = |a: Instant, b: Instant| (b - a).as_secs_f64();
        let report = StepReport {
            mpc: info,
            adapted,
            adapt,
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
