//! The global strict CLF of Prop. 1, the nominal law eq:16 and the CLF row of eq:QP1.
//!
//! State `chi = (rho, alpha, psi, z, omega~)`; `z = (v - v*)/rho`, `omega~ = omega - omega*`.

use crate::math::{clf_integral, dsinc, sinc};

/// Gains and the constants derived from them once (`P`, `c_Q`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClfParams {
    pub k_rho: f64,
    pub k_alpha: f64,
    pub lambda: f64,
    pub k_z: f64,
    pub k_omega: f64,
    pub mu: f64,
    pub epsilon: f64,
    /// `P = [[p11, p12], [p12, p22]]`, the solution of `A'P + PA = -I` (Prop. 1).
    pub p: [[f64; 2]; 2],
    /// `Q(l) = c_q l`, `c_q = (16/pi^2)(k_rho^2/k_alpha) lambda^2 lambda_M(P)^2` (Prop. 1).
    pub c_q: f64,
}

impl ClfParams {
    pub fn new(g: &scenario::Controller) -> Self {
        let (kr, ka, l) = (g.k_rho, g.k_alpha, g.lambda);
        let p11 = (1.0 + l) / (2.0 * ka * l);
        let p12 = 1.0 / (2.0 * kr * l);
        let p22 = (ka * ka + kr * kr * l * l + kr * kr * l) / (2.0 * ka * kr * kr * l);
        let lambda_max = 0.5 * (p11 + p22 + ((p11 - p22).powi(2) + 4.0 * p12 * p12).sqrt());
        let c_q = 16.0 / (std::f64::consts::PI.powi(2)) * (kr * kr / ka) * l * l * lambda_max.powi(2);
        Self {
            k_rho: kr,
            k_alpha: ka,
            lambda: l,
            k_z: g.k_z,
            k_omega: g.k_omega,
            mu: g.mu,
            epsilon: g.epsilon,
            p: [[p11, p12], [p12, p22]],
            c_q,
        }
    }

    /// The Hurwitz matrix `A` of eq:19.
    pub fn a_matrix(&self) -> [[f64; 2]; 2] {
        [[-self.k_alpha, -self.k_rho * self.lambda], [self.k_rho, 0.0]]
    }

    /// `W1`, `W` and `grad W` with respect to `(rho, alpha, psi)`.
    fn w_and_gradient(&self, rho: f64, alpha: f64, psi: f64) -> (f64, [f64; 3]) {
        let [[p11, p12], [_, p22]] = self.p;
        let l = self.lambda;
        let w1 = 0.5 * (rho * rho + alpha * alpha + l * psi * psi);
        let w2 = p11 * alpha * alpha + 2.0 * p12 * alpha * psi + p22 * psi * psi;
        let w = w1 + w2 + 0.5 * self.c_q * w1 * w1;
        // d/dW1 of (W1 + c_q W1^2/2) = 1 + c_q W1.
        let s = 1.0 + self.c_q * w1;
        let grad = [
            s * rho,
            s * alpha + 2.0 * (p11 * alpha + p12 * psi),
            s * l * psi + 2.0 * (p12 * alpha + p22 * psi),
        ];
        (w, grad)
    }

    /// `V(chi)` of eq:V with the integral in closed form.
    pub fn value(&self, chi: [f64; 5]) -> f64 {
        let [rho, alpha, psi, z, omega_t] = chi;
        let (w, _) = self.w_and_gradient(rho, alpha, psi);
        self.mu * clf_integral(w) + 0.5 * (z * z / self.k_z + omega_t * omega_t / self.k_omega)
    }

    /// `dV/dchi`.
    pub fn gradient(&self, chi: [f64; 5]) -> [f64; 5] {
        let [rho, alpha, psi, z, omega_t] = chi;
        let (w, gw) = self.w_and_gradient(rho, alpha, psi);
        let dv_dw = self.dv_dw(w);
        [dv_dw * gw[0], dv_dw * gw[1], dv_dw * gw[2], z / self.k_z, omega_t / self.k_omega]
    }

    /// `dV/dW = mu W / (W + 1)^2`.
    fn dv_dw(&self, w: f64) -> f64 {
        self.mu * w / ((w + 1.0) * (w + 1.0))
    }

    /// `v* = k_rho cos(alpha) rho` and `omega* = k_alpha alpha + k_rho sinc(2 alpha)(alpha + lambda psi)`.
    pub fn targets(&self, rho: f64, alpha: f64, psi: f64) -> (f64, f64) {
        let v_star = self.k_rho * alpha.cos() * rho;
        let omega_star = self.k_alpha * alpha + self.k_rho * sinc(2.0 * alpha) * (alpha + self.lambda * psi);
        (v_star, omega_star)
    }

    /// Everything the nominal law and the CLF row need at the measured state.
    pub fn terms(&self, rho: f64, alpha: f64, psi: f64, v: f64, omega: f64) -> ClfTerms {
        let (kr, ka, l) = (self.k_rho, self.k_alpha, self.lambda);
        let (sin_a, cos_a) = alpha.sin_cos();
        let (v_star, omega_star) = self.targets(rho, alpha, psi);
        let z = (v - v_star) / rho;
        let omega_t = omega - omega_star;

        // Exact kinematics in polar coordinates (eq:kinematics) at the measured v, omega.
        let psi_dot = v / rho * sin_a;
        let alpha_dot = psi_dot - omega;
        let f_kin = [-v * cos_a, alpha_dot, psi_dot];

        // Remark 2: dv*/dt = k_rho (rho omega sin(alpha) - v); the 1/rho cancels.
        let v_star_dot = kr * (rho * omega * sin_a - v);
        let s2 = sinc(2.0 * alpha);
        let omega_star_dot = ka * alpha_dot
            + kr * (2.0 * dsinc(2.0 * alpha) * alpha_dot * (alpha + l * psi)
                + s2 * (alpha_dot + l * psi_dot));

        // Drift of (z, omega~) with ubar = 0 (eq:115 with u_v = rho ubar_1).
        let f_zeta = [-v_star_dot / rho + kr * cos_a * cos_a * z + cos_a * z * z, -omega_star_dot];

        let (w, gw) = self.w_and_gradient(rho, alpha, psi);
        let dv_dw = self.dv_dw(w);
        let b1 = [z / self.k_z, omega_t / self.k_omega];
        let lf_v = dv_dw * dot3(gw, f_kin) + b1[0] * f_zeta[0] + b1[1] * f_zeta[1];

        // The paper's class-K term alpha = eps W Wdot_nom/(W+1)^2 - |zeta|^2/2 is <= 0 and means
        // Vdot <= alpha; in `a1 = L_f V + alpha_pos` it enters with the opposite sign.
        let f_nom = [-kr * cos_a * cos_a * rho, -ka * alpha - kr * s2 * l * psi, kr * s2 * alpha];
        let w_dot_nom = dot3(gw, f_nom);
        let alpha_pos =
            -self.epsilon * w * w_dot_nom / ((w + 1.0) * (w + 1.0)) + 0.5 * (z * z + omega_t * omega_t);

        ClfTerms {
            v_star,
            omega_star,
            z,
            omega_t,
            v_star_dot,
            omega_star_dot,
            f_zeta,
            w,
            value: self.mu * clf_integral(w) + 0.5 * (z * z / self.k_z + omega_t * omega_t / self.k_omega),
            lf_v,
            alpha_pos,
            a1: lf_v + alpha_pos,
            b1,
        }
    }
}

/// The CLF quantities at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClfTerms {
    pub v_star: f64,
    pub omega_star: f64,
    pub z: f64,
    pub omega_t: f64,
    pub v_star_dot: f64,
    pub omega_star_dot: f64,
    /// Drift of `(z, omega~)`: `zeta_dot = f_zeta + ubar`.
    pub f_zeta: [f64; 2],
    pub w: f64,
    /// `V`.
    pub value: f64,
    /// `L_f1 V`.
    pub lf_v: f64,
    /// The class-K term `-alpha >= 0` of the CLF row.
    pub alpha_pos: f64,
    /// `a1 = L_f1 V + alpha_pos`.
    pub a1: f64,
    /// `b1 = L_g1 V = [z / k_z, omega~ / k_omega]`.
    pub b1: [f64; 2],
}

impl ClfTerms {
    /// The nominal law eq:16 as `ubar = [u_v / rho, u_omega]`: it cancels the drift of `zeta` and
    /// imposes `zeta_dot = -diag(k_z, k_omega) zeta` (eq:17).
    pub fn nominal_ubar(&self, p: &ClfParams) -> [f64; 2] {
        [-self.f_zeta[0] - p.k_z * self.z, -self.f_zeta[1] - p.k_omega * self.omega_t]
    }
}

fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
