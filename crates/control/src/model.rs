//! The MPC's prediction model: the airframe's response linearised and
//! discretised at one loop tick.
//!
//! Contract: per horizontal world axis the state is (position m, velocity m/s,
//! tilt rad) and the input the commanded tilt (rad):
//! `ṗ = v`, `v̇ = g·θ − k_drag·v` (small angle: g·tan θ ≈ g·θ),
//! `θ̇ = (u − θ)/τ_tilt`. Vertically the state is (z m, v_z m/s) and the input
//! the commanded vertical speed: `ż = v_z`, `v̇_z = (w − v_z)/τ_z`.
//! Both may carry a constant unmodelled acceleration `d` (m/s², world frame:
//! gusts, model error) added to `v̇`; the controller estimates it.
//! Discretisation is exact zero-order hold (`exp` of the augmented matrix), so
//! the model agrees with the continuous equations at the tick instants.

use nalgebra::{Matrix2, Matrix3, Matrix4, Matrix5, Vector2, Vector3};

use crate::config::AirframeModel;
use crate::mpc::MpcState;

/// One tick of the linear model, `x⁺ = A x + B u + E d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscreteModel {
    pub dt_s: f64,
    pub a_xy: Matrix3<f64>,
    pub b_xy: Vector3<f64>,
    pub e_xy: Vector3<f64>,
    pub a_z: Matrix2<f64>,
    pub b_z: Vector2<f64>,
    pub e_z: Vector2<f64>,
}

impl DiscreteModel {
    /// Zero-order-hold discretisation of the airframe at step `dt_s`.
    pub fn new(airframe: &AirframeModel, dt_s: f64) -> Self {
        let g = airframe.gravity_m_s2;
        let k = airframe.k_drag_per_s;
        let inv_tau = 1.0 / airframe.tau_tilt_s;
        #[rustfmt::skip]
        let aug_xy = Matrix5::new(
            0.0, 1.0, 0.0, 0.0, 0.0,
            0.0, -k, g, 0.0, 1.0,
            0.0, 0.0, -inv_tau, inv_tau, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0,
        ) * dt_s;
        let e_xy = aug_xy.exp();
        let inv_tau_z = 1.0 / airframe.tau_z_s;
        #[rustfmt::skip]
        let aug_z = Matrix4::new(
            0.0, 1.0, 0.0, 0.0,
            0.0, -inv_tau_z, inv_tau_z, 1.0,
            0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0,
        ) * dt_s;
        let e_z = aug_z.exp();
        Self {
            dt_s,
            a_xy: e_xy.fixed_view::<3, 3>(0, 0).into_owned(),
            b_xy: e_xy.fixed_view::<3, 1>(0, 3).into_owned(),
            e_xy: e_xy.fixed_view::<3, 1>(0, 4).into_owned(),
            a_z: e_z.fixed_view::<2, 2>(0, 0).into_owned(),
            b_z: e_z.fixed_view::<2, 1>(0, 2).into_owned(),
            e_z: e_z.fixed_view::<2, 1>(0, 3).into_owned(),
        }
    }

    /// Predict one horizontal axis one tick ahead under disturbance `d_m_s2`.
    pub fn step_xy(&self, x: [f64; 3], u: f64, d_m_s2: f64) -> [f64; 3] {
        let next = self.a_xy * Vector3::from(x) + self.b_xy * u + self.e_xy * d_m_s2;
        [next[0], next[1], next[2]]
    }

    /// Predict the vertical axis one tick ahead under disturbance `d_m_s2`.
    pub fn step_z(&self, x: [f64; 2], w: f64, d_m_s2: f64) -> [f64; 2] {
        let next = self.a_z * Vector2::from(x) + self.b_z * w + self.e_z * d_m_s2;
        [next[0], next[1]]
    }

    /// Predict the whole MPC state one tick ahead under `command` (world
    /// tilt x, y rad; vertical speed m/s) and disturbance `d_m_s2` (world).
    pub fn step_state(&self, state: &MpcState, command: [f64; 3], d_m_s2: [f64; 3]) -> MpcState {
        let mut next = *state;
        for axis in 0..2 {
            let x = self.step_xy(
                [
                    state.position_m[axis],
                    state.velocity_m_s[axis],
                    state.tilt_world_rad[axis],
                ],
                command[axis],
                d_m_s2[axis],
            );
            next.position_m[axis] = x[0];
            next.velocity_m_s[axis] = x[1];
            next.tilt_world_rad[axis] = x[2];
        }
        let z = self.step_z(
            [state.position_m[2], state.velocity_m_s[2]],
            command[2],
            d_m_s2[2],
        );
        next.position_m[2] = z[0];
        next.velocity_m_s[2] = z[1];
        next
    }
}

/// Discrete-time LQR cost-to-go for one horizontal axis (`P` of the DARE
/// `P = Q + Aᵀ P A − Aᵀ P B (R + Bᵀ P B)⁻¹ Bᵀ P A`), found by iterating the
/// Riccati recursion to a fixed point. It is the MPC's terminal cost, so the
/// short horizon still behaves like the infinite-horizon controller.
pub fn lqr_terminal_xy(m: &DiscreteModel, q: Matrix3<f64>, r: f64) -> Matrix3<f64> {
    let mut p = q;
    for _ in 0..10_000 {
        let pb = p * m.b_xy;
        let s = r + (m.b_xy.transpose() * pb)[0];
        let next = q + m.a_xy.transpose() * p * m.a_xy
            - (m.a_xy.transpose() * pb) * (pb.transpose() * m.a_xy) / s;
        let done = (next - p).abs().max() <= 1e-10 * next.abs().max();
        p = next;
        if done {
            break;
        }
    }
    (p + p.transpose()) * 0.5
}

/// The same for the vertical axis.
pub fn lqr_terminal_z(m: &DiscreteModel, q: Matrix2<f64>, r: f64) -> Matrix2<f64> {
    let mut p = q;
    for _ in 0..10_000 {
        let pb = p * m.b_z;
        let s = r + (m.b_z.transpose() * pb)[0];
        let next = q + m.a_z.transpose() * p * m.a_z
            - (m.a_z.transpose() * pb) * (pb.transpose() * m.a_z) / s;
        let done = (next - p).abs().max() <= 1e-10 * next.abs().max();
        p = next;
        if done {
            break;
        }
    }
    (p + p.transpose()) * 0.5
}

#[cfg(test)]
mod tests {
    use super::*;

    /// RK4 of the continuous equations with a held input, many sub-steps.
    fn rk4_xy(air: &AirframeModel, x: [f64; 3], u: f64, d: f64, dt: f64) -> [f64; 3] {
        let f = |s: [f64; 3]| {
            [
                s[1],
                air.gravity_m_s2 * s[2] - air.k_drag_per_s * s[1] + d,
                (u - s[2]) / air.tau_tilt_s,
            ]
        };
        let n = 1000;
        let h = dt / n as f64;
        let mut s = x;
        for _ in 0..n {
            let add = |a: [f64; 3], b: [f64; 3], c: f64| [0, 1, 2].map(|i| a[i] + c * b[i]);
            let k1 = f(s);
            let k2 = f(add(s, k1, h / 2.0));
            let k3 = f(add(s, k2, h / 2.0));
            let k4 = f(add(s, k3, h));
            s = [0, 1, 2].map(|i| s[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        }
        s
    }

    #[test]
    fn step_state_steps_each_axis_by_its_own_model() {
        let m = DiscreteModel::new(&AirframeModel::default(), 1.0 / 30.0);
        let state = MpcState {
            position_m: [0.5, -1.0, 1.2],
            velocity_m_s: [0.3, -0.2, 0.1],
            tilt_world_rad: [0.05, -0.02],
        };
        let (u, d) = ([0.1, -0.08, 0.4], [0.2, -0.1, 0.3]);
        let next = m.step_state(&state, u, d);
        for a in 0..2 {
            let x = m.step_xy(
                [
                    state.position_m[a],
                    state.velocity_m_s[a],
                    state.tilt_world_rad[a],
                ],
                u[a],
                d[a],
            );
            assert_eq!(
                [
                    next.position_m[a],
                    next.velocity_m_s[a],
                    next.tilt_world_rad[a]
                ],
                x
            );
        }
        let z = m.step_z([state.position_m[2], state.velocity_m_s[2]], u[2], d[2]);
        assert_eq!([next.position_m[2], next.velocity_m_s[2]], z);
        assert!(next.position_m[0] > state.position_m[0]);
    }

    #[test]
    fn zoh_matches_continuous_integration() {
        let air = AirframeModel::default();
        let m = DiscreteModel::new(&air, 1.0 / 30.0);
        let x0 = [0.3, -0.4, 0.1];
        let got = m.step_xy(x0, 0.2, 0.7);
        let want = rk4_xy(&air, x0, 0.2, 0.7, 1.0 / 30.0);
        for i in 0..3 {
            assert!((got[i] - want[i]).abs() < 1e-9, "{i}: {got:?} vs {want:?}");
        }
        // Vertical: closed form of the first-order lag.
        let dt: f64 = 1.0 / 30.0;
        // With a disturbance d the lag settles at w + τ·d instead of w.
        let (z0, v0, w, d) = (1.0, 0.2, -0.5, 0.3);
        let w = w + air.tau_z_s * d;
        let e = (-dt / air.tau_z_s).exp();
        let v_want = w + (v0 - w) * e;
        let z_want = z0 + w * dt + (v0 - w) * air.tau_z_s * (1.0 - e);
        let got = m.step_z([z0, v0], -0.5, d);
        assert!((got[0] - z_want).abs() < 1e-12 && (got[1] - v_want).abs() < 1e-12);
    }

    #[test]
    fn terminal_cost_solves_the_riccati_equation() {
        let m = DiscreteModel::new(&AirframeModel::default(), 1.0 / 30.0);
        let q = Matrix3::from_diagonal(&Vector3::new(10.0, 1.0, 0.0));
        let p = lqr_terminal_xy(&m, q, 1.0);
        let pb = p * m.b_xy;
        let s = 1.0 + (m.b_xy.transpose() * pb)[0];
        let rhs = q + m.a_xy.transpose() * p * m.a_xy
            - (m.a_xy.transpose() * pb) * (pb.transpose() * m.a_xy) / s;
        assert!((rhs - p).abs().max() < 1e-6 * p.abs().max());
        assert!(p.symmetric_eigenvalues().min() > 0.0);
        let pz = lqr_terminal_z(&m, Matrix2::from_diagonal(&Vector2::new(10.0, 1.0)), 1.0);
        assert!(pz.symmetric_eigenvalues().min() > 0.0);
    }
}
