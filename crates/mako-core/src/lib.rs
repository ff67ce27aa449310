//! mako-core: the MAKO engine in pure Rust (no Python). Plants (SPEC §1), meta-training
//! data (§2), the Koopman model (§3), online adaptation (§4), the condensed MPC (§5), the
//! closed loop, and the replay of the adaptation law along logged data (`replay`). See
//! `docs/spec.md` (the repository copy of the specification) for the equations each module
//! implements.
// Unsafe code is denied everywhere but in the one SIMD kernel (`linalg::simd`),
// which allows it locally with the bounds it relies on asserted by its safe caller.
#![deny(unsafe_code)]

pub mod adapt;
pub mod closed_loop;
pub mod control;
pub mod dataset;
pub mod error;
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

pub use error::{Cancel, MakoError, Result};
pub use model::KoopmanModel;
pub use options::ControllerOptions;
pub use plant::{Plant, PlantConfig, PlantInfo, System};
pub use system::SystemSpec;
