//! A shipped model's controller in closed loop with its plant for a number of steps, for
//! counting instructions per step under `valgrind --tool=callgrind` (repeatable, unlike wall
//! time on a shared machine: docs/performance.md). Asserts nothing.
//!
//!     cargo run -p mako-core --release --example closed_loop_steps -- SYSTEM LAW STEPS [OPTIONS_JSON] [SIGMA]
//!
//! SYSTEM: cartpole | grn | reactor_separator; LAW: none | robust | nominal | rls; OPTIONS_JSON:
//! controller options (physical units, as everywhere); SIGMA: measurement noise as a fraction
//! of the model's x_std (default 0). Episodes of the system's length from SPEC §7 starts at the
//! nominal setting, plant noise on. The instructions of STEPS minus those of 0 steps are the
//! steps' own.

use std::path::Path;
use std::sync::Arc;

use mako_core::control::{Adaptation, Controller, ControllerConfig};
use mako_core::model::KoopmanModel;
use mako_core::rng::Rng;
use mako_core::{Plant, PlantConfig, System};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: closed_loop_steps SYSTEM LAW STEPS [OPTIONS_JSON] [SIGMA]";
    let system = System::from_name(args.get(1).expect(usage)).expect("a shipped system");
    let law = Adaptation::from_name(args.get(2).expect(usage)).expect("a law");
    let steps: usize = args.get(3).expect(usage).parse().expect("STEPS is a count");
    let options: serde_json::Value = serde_json::from_str(args.get(4).map(String::as_str).unwrap_or("{}")).expect("JSON options");
    let sigma: f64 = args.get(5).map(|s| s.parse().expect("SIGMA is a number")).unwrap_or(0.0);
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../python/mako_rs/models/{}_mako.safetensors", system.name()));
    let model = Arc::new(KoopmanModel::load(&file).expect("the shipped model"));
    let mut cfg = ControllerConfig::for_system(system, law);
    cfg.apply_json(options.as_object().expect("options are a JSON object")).expect("valid options");
    let (n, m) = (model.n, model.m);
    let std = model.x_std.clone();
    let mut ctrl = Controller::new(model, system.control_spec(), cfg).expect("a controller");
    let info = system.info();
    let mut plant = Plant::new(system, Some(&info.nominal), PlantConfig { noise: true, seed: 5, ..Default::default() }).unwrap();
    let (mut x, mut y, mut u, mut xn) = (vec![0.0; n], vec![0.0; n], vec![0.0; m], vec![0.0; n]);
    let (mut starts, mut noise) = (Rng::new(3), Rng::new(11));
    let (mut total, mut riccati) = (0.0, 0u64);
    let mut solves = 0u64;
    for k in 0..steps {
        if k % info.episode_len == 0 {
            system.sample_initial_state(&mut starts, &mut x);
            ctrl.reset(false);
        }
        for i in 0..n {
            y[i] = x[i] + sigma * std[i] * noise.normal();
        }
        let rep = ctrl.step(&y, &mut u).expect("a step");
        if rep.adapted || k == 0 {
            // a new model: the Riccati terminal cost solved again
            riccati += ctrl.riccati_iterations() as u64;
            solves += 1;
        }
        plant.step_into(&x, &u, &mut xn);
        std::mem::swap(&mut x, &mut xn);
        total += plant.stage_cost(&x, false);
    }
    println!("{} {} {steps} steps, total cost {total:.6}", system.name(), law.as_str());
    if riccati > 0 {
        println!("Riccati terminal cost: {solves} solves, {riccati} doubling steps, {} fallbacks", ctrl.riccati_fallbacks());
    }
}
