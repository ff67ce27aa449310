//! The no-allocation promise of the whole control step (encode, adapt, condense, QP with
//! the active-set solver and the infeasibility re-check), on the shipped models of all
//! three systems in closed loop with noise on. Steps where the active-set solver handed a
//! problem to Clarabel are reported and excluded (Clarabel's solve is not ours); so are the
//! active-set points the KKT check refused (reported, not asserted). The Riccati terminal
//! cost's solve runs on every adapted model and must allocate nothing either.

use std::path::Path;
use std::sync::Arc;

use mako_core::control::{Adaptation, Controller, ControllerConfig};
use mako_core::model::KoopmanModel;
use mako_core::rng::Rng;
use mako_core::{Plant, PlantConfig, System};

mod common;
use common::allocs;

#[test]
fn control_step_allocates_nothing() {
    for law in [Adaptation::Robust, Adaptation::Rls] {
        steps_allocate_nothing(law, false, false, false);
    }
    // the recommended controller's parts: the checkpoint with its fitted region, the dither;
    // with a periodic state
    steps_allocate_nothing(Adaptation::Rls, true, false, false);
    // state bounds (soft and hard) and rate limits that bind: the dual active-set path
    steps_allocate_nothing(Adaptation::Rls, false, true, false);
    steps_allocate_nothing(Adaptation::Robust, false, true, false);
    // the state estimator on noisy measurements (learning from the estimate, and from the
    // measurement with a periodic state)
    steps_allocate_nothing(Adaptation::Rls, false, false, true);
    steps_allocate_nothing(Adaptation::Robust, false, false, true);
    steps_allocate_nothing(Adaptation::Rls, true, false, true);
    // both: limits that bind and the estimator
    steps_allocate_nothing(Adaptation::Rls, false, true, true);
    // the Riccati terminal cost (a doubling solve on every adapted model)
    riccati_steps_allocate_nothing();
}

fn riccati_steps_allocate_nothing() {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../python/mako_rs/models");
    for law in [Adaptation::Rls, Adaptation::Robust] {
        for (system, name) in [(System::Cartpole, "cartpole"), (System::Grn, "grn"), (System::ReactorSeparator, "reactor_separator")] {
            let model = Arc::new(KoopmanModel::load(&models.join(format!("{name}_mako.safetensors"))).unwrap());
            let (n, m) = (model.n, model.m);
            let mut cfg = ControllerConfig::for_system(system, law);
            cfg.options.terminal_cost = mako_core::mpc::TerminalCost::Riccati;
            let mut ctrl = Controller::new(model, system.control_spec(), cfg).unwrap();
            let mut plant =
                Plant::new(system, Some(&system.info().nominal), PlantConfig { noise: true, seed: 5, ..Default::default() }).unwrap();
            let mut x = vec![0.0; n];
            system.sample_initial_state(&mut Rng::new(3), &mut x);
            let (mut u, mut xn) = (vec![0.0; m], vec![0.0; n]);
            let (mut checked, mut used) = (0, 0);
            for k in 0..100 {
                let before = allocs();
                let rep = ctrl.step(&x, &mut u).unwrap();
                let made = allocs() - before;
                if k >= 2 && rep.mpc.clarabel_fallbacks == 0 {
                    assert_eq!(made, 0, "{name}: step {k} allocated {made} times ({rep:?})");
                    checked += 1;
                }
                used += ctrl.riccati_weight().is_some() as usize;
                plant.step_into(&x, &u, &mut xn);
                std::mem::swap(&mut x, &mut xn);
            }
            eprintln!(
                "{name} ({}, Riccati terminal cost): {checked} steps without allocation, its weight in use at {used} of 100, {} fallbacks",
                law.as_str(),
                ctrl.riccati_fallbacks()
            );
            assert!(checked > 50, "{name}: only {checked} steps checked");
            assert!(used > 50, "{name}: the Riccati weight was in use at {used} steps only");
        }
    }
}

fn steps_allocate_nothing(law: Adaptation, safeguards: bool, limits: bool, estimator: bool) {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../python/mako_rs/models");
    for (system, name) in [(System::Cartpole, "cartpole"), (System::Grn, "grn"), (System::ReactorSeparator, "reactor_separator")] {
        let model = Arc::new(KoopmanModel::load(&models.join(format!("{name}_mako.safetensors"))).unwrap());
        let (n, m) = (model.n, model.m);
        let mut cfg = ControllerConfig::for_system(system, law);
        if safeguards {
            let (lo, hi): (Vec<f64>, Vec<f64>) = model.x_mean.iter().zip(&model.x_std).map(|(m, s)| (m - 2.0 * s, m + 2.0 * s)).unzip();
            (cfg.options.checkpoint, cfg.options.region_low, cfg.options.region_high, cfg.options.excitation) = (true, lo, hi, 0.05);
        }
        if limits {
            // bounds one std around the data's mean (holding the set point), a rate limit of a
            // quarter std per step; hard rows on the robust law (softened where infeasible)
            let x_ref = system.control_spec().x_ref;
            let (lo, hi): (Vec<f64>, Vec<f64>) =
                model.x_mean.iter().zip(&model.x_std).zip(&x_ref).map(|((m, s), r)| ((m - s).min(*r), (m + s).max(*r))).unzip();
            (cfg.options.x_low, cfg.options.x_high) = (lo, hi);
            cfg.options.du_max = model.u_std.iter().map(|s| 0.25 * s).collect();
            if law == Adaptation::Robust {
                cfg.options.state_constraints = mako_core::mpc::StateConstraints::Hard;
            }
        }
        if estimator {
            cfg.options.measurement_std = model.x_std.iter().map(|s| 0.05 * s).collect();
            if safeguards {
                cfg.options.adapt_on = mako_core::estimator::AdaptOn::Measurement;
            }
        }
        let mut spec_ = system.control_spec();
        if safeguards {
            spec_.periodic = vec![0]; // and a periodic state (the wrap is in place)
        }
        let model_std = model.x_std.clone();
        let mut ctrl = Controller::new(model, spec_, cfg).unwrap();
        assert_eq!(ctrl.estimate().is_some(), estimator);
        let spec = system.info();
        let mut plant = Plant::new(system, Some(&spec.nominal), PlantConfig { noise: true, seed: 5, ..Default::default() }).unwrap();
        let mut x = vec![0.0; n];
        system.sample_initial_state(&mut Rng::new(3), &mut x);
        let (mut u, mut xn) = (vec![0.0; m], vec![0.0; n]);
        let (mut checked, mut skipped, mut rejected, mut constrained) = (0, 0, 0, 0);
        let (mut noise, mut y) = (Rng::new(11), vec![0.0; n]);
        for k in 0..150 {
            for ((yi, xi), s) in y.iter_mut().zip(&x).zip(&model_std) {
                *yi = xi + if estimator { 0.05 * s * noise.normal() } else { 0.0 };
            }
            let before = allocs();
            let rep = ctrl.step(&y, &mut u).unwrap();
            let made = allocs() - before;
            rejected += rep.mpc.kkt_rejections;
            constrained += rep.mpc.constrained as usize;
            if k >= 2 {
                if rep.mpc.clarabel_fallbacks == 0 {
                    assert_eq!(made, 0, "{name}: step {k} allocated {made} times ({rep:?})");
                    checked += 1;
                } else {
                    skipped += 1;
                }
            }
            plant.step_into(&x, &u, &mut xn);
            std::mem::swap(&mut x, &mut xn);
        }
        let what = if estimator && limits {
            ", state bounds, rate limits and the state estimator"
        } else if estimator {
            ", the state estimator"
        } else if safeguards {
            ", checkpoint, dither, a periodic state"
        } else if limits {
            ", state bounds and rate limits"
        } else {
            ""
        };
        eprintln!("{name} ({}{what}): {checked} steps without allocation, {skipped} with a Clarabel fallback skipped, {rejected} active-set points refused by the KKT check, {constrained} solved with their rows", law.as_str());
        assert!(checked > 100, "{name}: only {checked} steps checked");
        if limits {
            assert!(constrained > 10, "{name}: the limits bound at {constrained} steps only");
        }
    }
}
