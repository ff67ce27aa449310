//! The dimensions of one controller problem, by name: n states, m inputs, h lifted
//! observables and H, the MPC horizon. They used to travel as positional tuples in
//! different orders ((h, m, n) in one place, (m, n, H) in the next); a struct with named
//! fields cannot be read in the wrong order.

/// n, m, h and H of one problem (`Â` is h×h, `B̂` h×m, `Ĉ` n×h, the plan H×m).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    /// n, the state dimension.
    pub n: usize,
    /// m, the input dimension.
    pub m: usize,
    /// h, the lifted dimension (the observables the operators act on).
    pub h: usize,
    /// H, the MPC horizon (steps of the plan).
    pub horizon: usize,
}
