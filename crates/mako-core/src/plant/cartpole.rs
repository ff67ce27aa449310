//! Cartpole (SPEC §1.1): M = m_c + m_p, temp = (F + m_p·l·θ̇²·sin θ)/M,
//! θ̈ = (g·sin θ − cos θ·temp) / (l·(4/3 − m_p·cos²θ/M)), ẍ = temp − m_p·l·θ̈·cos θ/M,
//! one explicit Euler step of τ with positions advanced from the old velocities.

pub const FORCE_MAG: f64 = 20.0;
const GRAVITY: f64 = 10.0;
const TAU: f64 = 0.02;
const X_THRESHOLD: f64 = 10.0;

pub fn step(x: &[f64], force: f64, params: [f64; 2], masscart: f64, out: &mut [f64]) {
    let [masspole, length] = params;
    let total_mass = masspole + masscart;
    let polemass_length = masspole * length;
    let (pos, vel, theta, theta_dot) = (x[0], x[1], x[2], x[3]);
    let (sintheta, costheta) = theta.sin_cos();
    let temp = (force + polemass_length * theta_dot * theta_dot * sintheta) / total_mass;
    let thetaacc = (GRAVITY * sintheta - costheta * temp) / (length * (4.0 / 3.0 - masspole * costheta * costheta / total_mass));
    let xacc = temp - polemass_length * thetaacc * costheta / total_mass;
    out[0] = pos + TAU * vel;
    out[1] = vel + TAU * xacc;
    out[2] = theta + TAU * theta_dot;
    out[3] = theta_dot + TAU * thetaacc;
}

pub fn theta_threshold(deg: f64) -> f64 {
    deg * std::f64::consts::PI / 180.0
}

pub fn out_of_bounds(x: &[f64], factor: f64, theta_deg: f64) -> bool {
    x[0].abs() > factor * X_THRESHOLD || x[2].abs() > factor * theta_threshold(theta_deg)
}

pub fn cost(x: &[f64], theta_deg: f64) -> f64 {
    0.1 * (x[0] / X_THRESHOLD).powi(2) + (x[2] / theta_threshold(theta_deg)).powi(2)
}
