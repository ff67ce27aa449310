//! mako-core: the MAKO engine in pure Rust (no Python). Plants (SPEC §1), meta-training
//! data (§2), the Koopman model (§3), online adaptation (§4), the condensed MPC (§5), the
//! closed loop, and the replay of the adaptation law along logged data (`replay`). See
//! `docs/spec.md` (the repository copy of the specification) for the equations each module
//! implements.
//!
//! The layers, bottom up; a module uses only modules of its own layer or below, and the
//! module graph has no cycle (`tests/module_graph.rs` checks both):
//!
//! 1. `error`, `rng`, `linalg`, `dims`: errors, the seeded RNG, the dense kernels, the named
//!    problem dimensions;
//! 2. `plant`, `scenario`, `dataset`: the plants, their disturbance scenarios, the
//!    meta-training data;
//! 3. `adapt`, `rls`, `mpc`, `estimator`: the adaptation laws, the condensed MPC and the
//!    state estimator (each knows nothing of the controller's options);
//! 4. `options`, `system`, `model`: the one table of controller options, a plant as the
//!    controller sees it, the Koopman model (with the spec it carries);
//! 5. `guard`, `excite`, `control`: the safeguards against harmful updates, the excitation
//!    for identification, the controller;
//! 6. `replay`, `closed_loop`: the adaptation law along logged data, closed-loop runs.
// Unsafe code is denied everywhere but in the one SIMD kernel (`linalg::simd`),
// which allows it locally with the bounds it relies on asserted by its safe caller.
#![deny(unsafe_code)]

pub mod adapt;
pub mod closed_loop;
pub mod control;
pub mod dataset;
pub mod dims;
pub mod error;
pub mod estimator;
mod excite;
mod guard;
pub mod linalg;
pub mod model;
pub mod mpc;
pub mod options;
pub mod plant;
pub mod replay;
pub mod rls;
pub mod rng;
pub mod scenario;
pub mod system;

pub use dims::Dims;
pub use error::{Cancel, MakoError, Result};
pub use model::KoopmanModel;
pub use options::ControllerOptions;
pub use plant::{Plant, PlantConfig, PlantInfo, System};
pub use system::SystemSpec;
