//! A bit-for-bit fingerprint of the closed loop: the shipped models on the shipped plants
//! (noise on, fixed seed), every adaptation law, both QP solvers and both terminal modes a
//! default configuration reaches (hard-then-soft: the shipped plants; soft: the `rls` law
//! and a user's plant). Prints one FNV-1a hash per configuration over the f64 bit patterns
//! of every state, input and stage cost and the non-timing fields of every step report,
//! then one over all of them. Then the one-shot kernels behind Python's `mk.adapt` and
//! `mk.solve_mpc` (every law and noise set, every terminal mode and solver) along the states
//! of one closed-loop episode per plant. A refactor must leave every line unchanged:
//!
//!     cargo run -p mako-core --release --example fingerprint > before.txt
//!     ... change the code ...
//!     cargo run -p mako-core --release --example fingerprint | diff before.txt -

use std::path::Path;
use std::sync::Arc;

use mako_core::adapt::{adapt_step, AdaptConfig, Law, NoiseSet};
use mako_core::closed_loop::{run_shipped, Job};
use mako_core::control::{Adaptation, ControllerConfig, StepReport};
use mako_core::model::KoopmanModel;
use mako_core::mpc::{solve_mpc, MpcInfo, QpSolver, TerminalMode};
use mako_core::scenario::Scenarios;
use mako_core::{Cancel, PlantConfig, System};

/// FNV-1a over 64-bit words.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn f64s(&mut self, v: &[f64]) {
        self.word(v.len() as u64);
        v.iter().for_each(|x| self.word(x.to_bits()));
    }
    fn mpc(&mut self, m: &MpcInfo) {
        let st = |s: Option<mako_core::mpc::QpStatus>| s.map_or(u64::MAX, |s| s as u64);
        for w in [
            m.problem as u64,
            m.status as u64,
            st(m.hard_status),
            st(m.soft_status),
            m.iterations as u64,
            m.solver as u64,
            m.clarabel_fallbacks as u64,
            m.kkt_rejections as u64,
            m.hard_certified as u64,
        ] {
            self.word(w);
        }
    }
    fn report(&mut self, r: &StepReport) {
        self.mpc(&r.mpc);
        for w in [
            r.adapted as u64,
            r.guard_reset as u64,
            r.guard_ratio.to_bits(),
            r.adapt.g_err_norm.to_bits(),
            r.adapt.x_err_norm.to_bits(),
            r.adapt.lambda.to_bits(),
            r.adapt.updated_psi as u64,
            r.adapt.updated_c as u64,
        ] {
            self.word(w);
        }
    }
}

fn main() {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../python/mako_rs/models");
    let cancel = Cancel::new();
    let mut all = Fnv::new();
    let laws = [Adaptation::None, Adaptation::Nominal, Adaptation::Robust, Adaptation::Rls];
    for system in System::ALL {
        let info = system.info();
        // Three settings of the evaluation grid (corner, centre, corner), two episodes each.
        let jobs: Vec<Job> = [0usize, 4, 8]
            .iter()
            .enumerate()
            .map(|(s, &i)| Job {
                params: info.eval_grid[i].clone(),
                x0s: None,
                episodes: 2,
                steps: info.episode_len,
                setting: s as u64,
                scenario: Scenarios::default(),
            })
            .collect();
        let plant = PlantConfig { noise: true, ..Default::default() };
        for kind in ["mako", "desko"] {
            let model = Arc::new(KoopmanModel::load(&models.join(format!("{}_{kind}.safetensors", info.name))).unwrap());
            let lifted = model.lifted.is_some();
            for law in laws {
                if law == Adaptation::Rls && !lifted {
                    continue; // the rls law needs a model's lifted operators
                }
                if kind == "desko" && law != Adaptation::None {
                    continue; // the DeSKO-style baseline runs frozen
                }
                for solver in [QpSolver::ActiveSet, QpSolver::Clarabel] {
                    for terminal in [TerminalMode::HardThenSoft, TerminalMode::SoftOnly] {
                        let mut cfg = ControllerConfig::for_system(system, law);
                        cfg.options.solver = solver;
                        cfg.options.terminal = terminal;
                        let out = run_shipped(&model, system, &cfg, &plant, &jobs, 7, &cancel).unwrap();
                        let mut h = Fnv::new();
                        let mut steps = 0;
                        for ep in out.episodes.iter().flatten() {
                            h.f64s(&ep.states);
                            h.f64s(&ep.inputs);
                            h.f64s(&ep.costs);
                            h.word(ep.total_cost.to_bits());
                            h.word(ep.terminated as u64 | (ep.diverged as u64) << 1);
                            ep.reports.iter().for_each(|r| h.report(r));
                            steps += ep.steps();
                        }
                        all.word(h.0);
                        println!(
                            "{:<17} {kind:<5} {:<7} {:<10} {:<14} steps {steps:>5}  {:016x}",
                            info.name,
                            law.as_str(),
                            solver.as_str(),
                            terminal.as_str(),
                            h.0
                        );
                    }
                }
            }
        }
    }
    kernels(&models, &cancel, &mut all);
    println!("all {:016x}", all.0);
}

/// `adapt_step` and `solve_mpc` on the mean operators of each shipped model, along the
/// states of one noisy closed-loop episode (every 5th step for the MPC).
fn kernels(models: &Path, cancel: &Cancel, all: &mut Fnv) {
    for system in System::ALL {
        let info = system.info();
        let model = Arc::new(KoopmanModel::load(&models.join(format!("{}_mako.safetensors", info.name))).unwrap());
        let cfg = ControllerConfig::for_system(system, Adaptation::Robust);
        let job = Job {
            params: info.eval_grid[4].clone(),
            x0s: None,
            episodes: 1,
            steps: info.episode_len,
            setting: 0,
            scenario: Scenarios::default(),
        };
        let plant = PlantConfig { noise: true, ..Default::default() };
        let out = run_shipped(&model, system, &cfg, &plant, &[job], 11, cancel).unwrap();
        let ep = &out.episodes[0][0];
        let (n, m) = (model.n, model.m);
        let norm = |v: &[f64], mean: &[f64], std: &[f64]| -> Vec<f64> {
            v.iter().zip(mean.iter().zip(std)).map(|(x, (mu, s))| (x - mu) / s).collect()
        };
        let xbars: Vec<Vec<f64>> = ep.states.chunks(n).map(|x| norm(x, &model.x_mean, &model.x_std)).collect();
        let ubars: Vec<Vec<f64>> = ep.inputs.chunks(m).map(|u| norm(u, &model.u_mean, &model.u_std)).collect();
        let gs: Vec<Vec<f64>> = xbars.iter().map(|x| model.encode_normalized(x).unwrap()).collect();
        let steps = ubars.len();
        let spec = system.control_spec();
        let r_bar = norm(&spec.x_ref, &model.x_mean, &model.x_std);
        let (lo, hi) = (norm(&spec.u_low, &model.u_mean, &model.u_std), norm(&spec.u_high, &model.u_mean, &model.u_std));
        let laws = [
            ("none", Law::None),
            ("nominal", Law::Nominal),
            ("robust_ball", Law::Robust { set: NoiseSet::Ball, eps_w: 1e-3, eps_v: 1e-2 }),
            ("robust_box", Law::Robust { set: NoiseSet::Box, eps_w: 1e-3, eps_v: 1e-2 }),
        ];
        for (name, law) in laws {
            let (mut a, mut b, mut c) = model.mean_operators();
            let acfg = AdaptConfig::new(law, cfg.options.alpha).unwrap();
            let mut h = Fnv::new();
            for k in 0..steps {
                let r = adapt_step(&mut a, &mut b, &mut c, &gs[k], &ubars[k], &gs[k + 1], &xbars[k + 1], &acfg).unwrap();
                for w in [r.g_err_norm.to_bits(), r.x_err_norm.to_bits(), r.lambda.to_bits(), r.updated_psi as u64, r.updated_c as u64] {
                    h.word(w);
                }
            }
            h.f64s(&a);
            h.f64s(&b);
            h.f64s(&c);
            all.word(h.0);
            println!("{:<17} adapt_step {name:<11} steps {steps:>5}  {:016x}", info.name, h.0);
        }
        let (a, b, c) = model.mean_operators();
        for solver in [QpSolver::ActiveSet, QpSolver::Clarabel] {
            for terminal in [TerminalMode::HardThenSoft, TerminalMode::SoftOnly, TerminalMode::HardOnly] {
                let mut o = cfg.options.clone();
                (o.solver, o.terminal) = (solver, terminal);
                let mcfg = o.mpc_config(lo.clone(), hi.clone());
                let mut h = Fnv::new();
                let mut solves = 0;
                for k in (0..steps).step_by(5) {
                    let (plan, info) = solve_mpc(&a, &b, &c, &gs[k], &r_bar, Some(&ubars[k]), &mcfg).unwrap();
                    h.f64s(&plan);
                    h.mpc(&info);
                    solves += 1;
                }
                all.word(h.0);
                println!("{:<17} solve_mpc  {:<10} {:<14} solves {solves:>4}  {:016x}", info.name, solver.as_str(), terminal.as_str(), h.0);
            }
        }
    }
}
