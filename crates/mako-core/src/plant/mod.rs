//! Plants of SPEC §1: x_{k+1} = f(x_k, clip(u_k), Θ) + noise, one control step per call.
//! Inputs outside the box are clipped before use; process noise comes from the plant's own
//! seeded RNG and can be switched off. Each system also defines its stage cost, termination
//! rule, reset distribution, set point and parameter ranges.

mod cartpole;
mod grn;
mod reactor;

use crate::error::{check_finite, check_len, MakoError, Result};
use crate::rng::Rng;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum System {
    Cartpole,
    Grn,
    ReactorSeparator,
}

pub const SYSTEM_NAMES: [&str; 3] = ["cartpole", "grn", "reactor_separator"];

/// Static facts about a system (SPEC §1): dimensions, input box, parameter ranges.
#[derive(Clone, Debug)]
pub struct PlantInfo {
    pub name: &'static str,
    pub n: usize,
    pub m: usize,
    pub state_names: Vec<&'static str>,
    pub u_low: Vec<f64>,
    pub u_high: Vec<f64>,
    pub param_names: Vec<&'static str>,
    pub nominal: Vec<f64>,
    pub train_low: Vec<f64>,
    pub train_high: Vec<f64>,
    /// The 9 evaluation settings, row-major (param_0 outer, param_1 inner).
    pub eval_grid: Vec<Vec<f64>>,
    pub x_s: Vec<f64>,
    pub episode_len: usize,
    /// Default number of meta-training tasks (SPEC §2).
    pub num_tasks: usize,
}

fn grid(a: [f64; 3], b: [f64; 3]) -> Vec<Vec<f64>> {
    a.iter().flat_map(|&p| b.iter().map(move |&q| vec![p, q])).collect()
}

impl System {
    pub const ALL: [System; 3] = [System::Cartpole, System::Grn, System::ReactorSeparator];

    pub fn from_name(name: &str) -> Result<System> {
        match name {
            "cartpole" => Ok(System::Cartpole),
            "grn" => Ok(System::Grn),
            "reactor_separator" => Ok(System::ReactorSeparator),
            _ => Err(MakoError::UnknownSystem { name: name.to_string(), valid: SYSTEM_NAMES.join(", ") }),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            System::Cartpole => "cartpole",
            System::Grn => "grn",
            System::ReactorSeparator => "reactor_separator",
        }
    }

    pub fn info(self) -> PlantInfo {
        match self {
            System::Cartpole => PlantInfo {
                name: "cartpole",
                n: 4,
                m: 1,
                state_names: vec!["x", "x_dot", "theta", "theta_dot"],
                u_low: vec![-cartpole::FORCE_MAG],
                u_high: vec![cartpole::FORCE_MAG],
                param_names: vec!["m_p", "l"],
                nominal: vec![0.1, 0.5],
                train_low: vec![0.01, 0.1],
                train_high: vec![0.2, 1.0],
                eval_grid: grid([0.05, 0.10, 0.15], [0.25, 0.5, 0.75]),
                x_s: vec![0.0; 4],
                episode_len: 250,
                num_tasks: 10,
            },
            System::Grn => PlantInfo {
                name: "grn",
                n: 6,
                m: 3,
                state_names: vec!["m1", "m2", "m3", "p1", "p2", "p3"],
                u_low: vec![0.0; 3],
                u_high: vec![1.0; 3],
                param_names: vec!["K", "b1"],
                nominal: vec![5.0, 5.0],
                train_low: vec![2.0, 3.0],
                train_high: vec![8.0, 7.0],
                eval_grid: grid([3.0, 5.0, 7.0], [3.0, 5.0, 7.0]),
                x_s: vec![0.0, 0.0, 0.0, 6.0, 0.0, 0.0],
                episode_len: 400,
                num_tasks: 10,
            },
            System::ReactorSeparator => PlantInfo {
                name: "reactor_separator",
                n: 9,
                m: 3,
                state_names: vec!["xA1", "xB1", "T1", "xA2", "xB2", "T2", "xA3", "xB3", "T3"],
                u_low: vec![0.0; 3],
                u_high: reactor::u_high().to_vec(),
                param_names: vec!["T10", "T20"],
                nominal: vec![300.0, 300.0],
                train_low: vec![150.0, 150.0],
                train_high: vec![450.0, 450.0],
                eval_grid: grid([200.0, 300.0, 400.0], [200.0, 300.0, 400.0]),
                x_s: reactor::X_S.to_vec(),
                episode_len: 500,
                num_tasks: 20,
            },
        }
    }

    /// Physical validity of a parameter vector (not the training range: values outside it
    /// are allowed, they only leave the model's experience).
    pub fn validate_params(self, params: &[f64]) -> Result<()> {
        check_len("params", params, 2)?;
        check_finite("params", params)?;
        let names = self.info().param_names;
        for (i, &v) in params.iter().enumerate() {
            let bad = match self {
                System::Cartpole => (v <= 0.0).then_some("must be positive"),
                System::Grn if i == 0 => (v <= 0.0).then_some("must be positive"),
                System::Grn => (v < 0.0).then_some("must be non-negative"),
                System::ReactorSeparator => (v <= 0.0).then_some("must be a positive temperature in K"),
            };
            if let Some(reason) = bad {
                return Err(MakoError::InvalidParameter { name: names[i].to_string(), value: v, reason: reason.to_string() });
            }
        }
        Ok(())
    }

    /// Draw an initial state from the reset distribution of SPEC §1.
    pub fn sample_initial_state(self, rng: &mut Rng, out: &mut [f64]) {
        match self {
            System::Cartpole => out.copy_from_slice(&[rng.uniform_range(-1.0, 1.0), 0.0, rng.uniform_range(-0.1, 0.1), 0.0]),
            System::Grn => out.iter_mut().for_each(|v| *v = rng.uniform_range(0.0, 5.0)),
            System::ReactorSeparator => {
                for (o, &s) in out.iter_mut().zip(reactor::X_S.iter()) {
                    *o = rng.uniform_range(0.8 * s, 1.2 * s);
                }
            }
        }
    }

    /// Draw one training task's parameters from the training ranges.
    pub fn sample_params(self, rng: &mut Rng) -> Vec<f64> {
        let s = self.info();
        s.train_low.iter().zip(&s.train_high).map(|(&lo, &hi)| rng.uniform_range(lo, hi)).collect()
    }

    pub fn in_training_range(self, params: &[f64]) -> bool {
        let s = self.info();
        params.iter().zip(s.train_low.iter().zip(&s.train_high)).all(|(&p, (&lo, &hi))| p >= lo && p <= hi)
    }
}

/// Options that the published implementation and the paper disagree on (SPEC §9), plus noise.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantConfig {
    pub noise: bool,
    pub seed: u64,
    /// Cartpole cart mass (1.4 default; 1.0 is the classic gym value).
    pub masscart: f64,
    /// Cartpole evaluation termination angle in degrees (paper 20, published code 40).
    pub theta_threshold_deg: f64,
    /// GRN uniform noise half-width.
    pub grn_sigma: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig { noise: false, seed: 0, masscart: 1.4, theta_threshold_deg: 20.0, grn_sigma: 0.001 }
    }
}

/// A plant at one parameter setting, with its own noise generator.
#[derive(Clone, Debug)]
pub struct Plant {
    system: System,
    params: [f64; 2],
    config: PlantConfig,
    rng: Rng,
    n: usize,
    m: usize,
    u_low: [f64; 3],
    u_high: [f64; 3],
}

impl Plant {
    /// `params = None` selects the nominal setting.
    pub fn new(system: System, params: Option<&[f64]>, config: PlantConfig) -> Result<Plant> {
        let spec = system.info();
        let p = params.map(|p| p.to_vec()).unwrap_or_else(|| spec.nominal.clone());
        system.validate_params(&p)?;
        if !(config.masscart.is_finite() && config.masscart > 0.0) {
            return Err(MakoError::InvalidParameter { name: "masscart".into(), value: config.masscart, reason: "must be positive".into() });
        }
        if !(config.theta_threshold_deg.is_finite() && config.theta_threshold_deg > 0.0) {
            return Err(MakoError::InvalidParameter {
                name: "theta_threshold_deg".into(),
                value: config.theta_threshold_deg,
                reason: "must be positive".into(),
            });
        }
        let mut u_low = [0.0; 3];
        let mut u_high = [0.0; 3];
        u_low[..spec.m].copy_from_slice(&spec.u_low);
        u_high[..spec.m].copy_from_slice(&spec.u_high);
        Ok(Plant { system, params: [p[0], p[1]], rng: Rng::new(config.seed), config, n: spec.n, m: spec.m, u_low, u_high })
    }

    pub fn system(&self) -> System {
        self.system
    }
    pub fn n(&self) -> usize {
        self.n
    }
    pub fn m(&self) -> usize {
        self.m
    }
    pub fn params(&self) -> &[f64] {
        &self.params
    }
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }
    pub fn u_low(&self) -> &[f64] {
        &self.u_low[..self.m]
    }
    pub fn u_high(&self) -> &[f64] {
        &self.u_high[..self.m]
    }

    /// Change the parameter setting (e.g. per episode); validates.
    pub fn set_params(&mut self, params: &[f64]) -> Result<()> {
        self.system.validate_params(params)?;
        self.params = [params[0], params[1]];
        Ok(())
    }

    /// Restart the noise stream.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = Rng::new(seed);
        self.config.seed = seed;
    }

    /// One control step without validation (hot path): `x`, `out` of length n, `u` of m.
    pub fn step_into(&mut self, x: &[f64], u: &[f64], out: &mut [f64]) {
        debug_assert!(x.len() == self.n && u.len() == self.m && out.len() == self.n);
        let mut uc = [0.0; 3];
        for i in 0..self.m {
            uc[i] = u[i].clamp(self.u_low[i], self.u_high[i]);
        }
        let noise = self.config.noise;
        match self.system {
            System::Cartpole => cartpole::step(x, uc[0], self.params, self.config.masscart, out),
            System::Grn => {
                let sigma = if noise { self.config.grn_sigma } else { 0.0 };
                grn::step(x, &uc, self.params, sigma, &mut self.rng, out)
            }
            System::ReactorSeparator => reactor::step(x, &uc, self.params, noise.then_some(&mut self.rng), out),
        }
    }

    /// One validated step: shapes and finiteness checked, a new state returned.
    pub fn step(&mut self, x: &[f64], u: &[f64]) -> Result<Vec<f64>> {
        check_len("x", x, self.n)?;
        check_len("u", u, self.m)?;
        check_finite("x", x)?;
        check_finite("u", u)?;
        let mut out = vec![0.0; self.n];
        self.step_into(x, u, &mut out);
        check_output(&out, 0, x)?;
        Ok(out)
    }

    /// Simulate from `x0` under the row-major (T, m) inputs `us`; returns (T+1, n) row-major.
    pub fn simulate(&mut self, x0: &[f64], us: &[f64]) -> Result<Vec<f64>> {
        check_len("x0", x0, self.n)?;
        check_finite("x0", x0)?;
        if us.len() % self.m != 0 {
            return Err(MakoError::Shape { what: "U".into(), expected: format!("(T, {})", self.m), got: format!("{} values", us.len()) });
        }
        check_finite("U", us)?;
        let t = us.len() / self.m;
        let mut xs = vec![0.0; (t + 1) * self.n];
        xs[..self.n].copy_from_slice(x0);
        for k in 0..t {
            let (done, rest) = xs.split_at_mut((k + 1) * self.n);
            let xk = &done[k * self.n..];
            self.step_into(xk, &us[k * self.m..(k + 1) * self.m], &mut rest[..self.n]);
            check_output(&rest[..self.n], k, xk)?;
        }
        Ok(xs)
    }

    /// Evaluation termination (cartpole only): |x| > x_thr or |θ| > θ_thr.
    pub fn terminated(&self, x: &[f64]) -> bool {
        match self.system {
            System::Cartpole => cartpole::out_of_bounds(x, 1.0, self.config.theta_threshold_deg),
            _ => false,
        }
    }

    /// Data-collection stop (cartpole: twice the thresholds).
    pub fn data_stop(&self, x: &[f64]) -> bool {
        match self.system {
            System::Cartpole => cartpole::out_of_bounds(x, 2.0, self.config.theta_threshold_deg),
            _ => false,
        }
    }

    /// Stage cost of reaching `x` (SPEC §1); `terminating` marks the cartpole's last step.
    pub fn stage_cost(&self, x: &[f64], terminating: bool) -> f64 {
        match self.system {
            System::Cartpole => {
                if terminating {
                    100.0
                } else {
                    cartpole::cost(x, self.config.theta_threshold_deg)
                }
            }
            System::Grn => (x[3] - 6.0).powi(2),
            System::ReactorSeparator => reactor::cost(x),
        }
    }
}

/// The reference integrators are explicit Euler steps (SPEC §1); far outside the operating
/// region (e.g. the reactor at high feed temperatures under maximal heating) they blow up.
/// A non-finite plant output is an error naming the step and the state it came from.
fn check_output(out: &[f64], step: usize, from: &[f64]) -> Result<()> {
    match out.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => {
            Err(MakoError::NonFinite { what: format!("plant state after step {step} (from x = {from:?}), component {i}"), index: i })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_roundtrip() {
        for s in System::ALL {
            assert_eq!(System::from_name(s.name()).unwrap(), s);
        }
        assert!(matches!(System::from_name("pendulum"), Err(MakoError::UnknownSystem { .. })));
    }

    #[test]
    fn input_is_clipped() {
        let mut p = Plant::new(System::Cartpole, None, PlantConfig::default()).unwrap();
        let x = [0.0, 0.0, 0.05, 0.0];
        assert_eq!(p.step(&x, &[1e3]).unwrap(), p.step(&x, &[20.0]).unwrap());
    }

    #[test]
    fn bad_params_rejected() {
        assert!(Plant::new(System::Cartpole, Some(&[-0.1, 0.5]), PlantConfig::default()).is_err());
        assert!(Plant::new(System::Grn, Some(&[0.0, 5.0]), PlantConfig::default()).is_err());
        assert!(Plant::new(System::ReactorSeparator, Some(&[f64::NAN, 300.0]), PlantConfig::default()).is_err());
        assert!(Plant::new(System::Grn, Some(&[5.0]), PlantConfig::default()).is_err());
    }

    #[test]
    fn reset_in_range() {
        let mut rng = Rng::new(3);
        let mut x = [0.0; 9];
        System::ReactorSeparator.sample_initial_state(&mut rng, &mut x);
        for (v, s) in x.iter().zip(reactor::X_S) {
            assert!(*v >= 0.8 * s && *v <= 1.2 * s);
        }
    }

    #[test]
    fn noise_is_seeded() {
        let cfg = PlantConfig { noise: true, seed: 5, ..Default::default() };
        let x = reactor::X_S;
        let u = [2.9e9, 1.0e9, 2.9e9];
        let a = Plant::new(System::ReactorSeparator, None, cfg.clone()).unwrap().step(&x, &u).unwrap();
        let b = Plant::new(System::ReactorSeparator, None, cfg).unwrap().step(&x, &u).unwrap();
        let c = Plant::new(System::ReactorSeparator, None, PlantConfig::default()).unwrap().step(&x, &u).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
