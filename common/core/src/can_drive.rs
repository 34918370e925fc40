//! A simulated CAN drive's rotor: the joint (1) it turns, in controller units (deg, deg/s,
//! force units), pushed by the operator (43) and/or the wall of `plant`, under the drive's own
//! torque law, read through its encoder. The protocols' frame handling (what a drive answers,
//! its registers and faults) sets the law; the rotor is integrated from one frame to the next
//! over the wall-clock time between them (`advance`), as the drive's firmware would run.
//!
//! The equations are `plant`'s (`accel`, `env_force`, `operator_target`, `quantize`); here is
//! only how a drive strings them together: its torque law each step, both environments at once,
//! the operator's clock from the drive's first enable, and the encoder's filtered difference.

use crate::plant::{self, Env, Joint, Method, Operator, Profile, Wall};

/// A stalled host thread must not blow up the plant: at most this much time is integrated at once.
pub const MAX_ADVANCE_S: f64 = 0.05;

/// The driver's scale factors (`common.motors.driver.to_drive` / `to_controller`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scale {
    pub direction: f64,
    pub deg_per_rad: f64,
    pub zero_offset_deg: f64,
    pub nm_per_unit: f64,
}

impl Scale {
    /// Controller (deg, deg/s) → drive (rad, rad/s).
    pub fn to_drive(&self, x_deg: f64, v_deg_s: f64) -> (f64, f64) {
        let d = self.direction;
        (d * (x_deg + self.zero_offset_deg) / self.deg_per_rad, d * v_deg_s / self.deg_per_rad)
    }

    /// Drive torque (N·m) → controller force units.
    pub fn units(&self, t_nm: f64) -> f64 {
        self.direction * t_nm / self.nm_per_unit
    }
}

/// The drive's torque law τ = kp (p − (p_meas − p_zero)) + kd (v − v_meas) + t, clamped to
/// ±t_max (MIT's; an ODrive in torque control is kp = kd = 0). None: no torque (disabled).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Law {
    pub p: f64,
    pub v: f64,
    pub kp: f64,
    pub kd: f64,
    pub t: f64,
    pub t_max: f64,
    pub p_zero: f64,
}

/// The encoder: counts of `resolution_deg`, velocity a first-order filter at `w` rad/s of the
/// counts' difference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Encoder {
    pub resolution_deg: f64,
    pub w: f64,
}

#[derive(Clone, Debug)]
pub struct Rotor {
    pub joint: Joint,
    inv_m: f64,
    pub wall: Option<Wall>,
    pub operator: Option<(Profile, Operator)>,
    pub method: Method,
    pub substeps: usize,
    pub step_s: f64,     // the longest integration step (sim.dt_s)
    pub scale: Scale,
    pub encoder: Option<Encoder>,
    pub x: f64,
    pub v: f64,
    pub sim_t: f64,
    pub op_t0: Option<f64>, // sim_t of the first enable: the operator profile's t = 0
    pub enc_x: f64,
    pub enc_v: f64,
    pub t_last: f64,        // the host's clock (s) at the last `advance`
}

impl Rotor {
    #[allow(clippy::too_many_arguments)]
    pub fn new(joint: Joint, wall: Option<Wall>, operator: Option<(Profile, Operator)>, method: Method,
               substeps: usize, step_s: f64, scale: Scale, encoder: Option<Encoder>, t_last: f64) -> Rotor {
        Rotor { inv_m: 1.0 / joint.mass, joint, wall, operator, method, substeps: substeps.max(1), step_s,
                scale, encoder, x: 0.0, v: 0.0, sim_t: 0.0, op_t0: None, enc_x: 0.0, enc_v: 0.0, t_last }
    }

    /// The operator profile's time at plant time `t` (0 until the first enable).
    pub fn op_time(&self, t: f64) -> f64 {
        self.op_t0.map_or(0.0, |t0| t - t0)
    }

    /// The first enable starts the operator's clock.
    pub fn start(&mut self) {
        if self.op_t0.is_none() {
            self.op_t0 = Some(self.sim_t);
        }
    }

    /// The external force (force units) at (x, v) and plant time t: the wall's and/or the
    /// operator's; and the operator's x_h (NaN without one).
    pub fn force(&self, x: f64, v: f64, t: f64) -> (f64, f64) {
        let mut f = 0.0;
        if let Some(w) = &self.wall {
            f += plant::env_force(&Env::Wall(*w), (false, 0.0), x, v);
        }
        let mut x_h = f64::NAN;
        if let Some((profile, o)) = &self.operator {
            let target = plant::operator_target(profile, o, self.op_time(t));
            f += plant::env_force(&Env::Operator(*o), target, x, v);
            x_h = target.1;
        }
        (f, x_h)
    }

    /// (p rad, v rad/s) the drive's encoder reads.
    pub fn drive_state(&self) -> (f64, f64) {
        match self.encoder {
            Some(_) => self.scale.to_drive(self.enc_x, self.enc_v),
            None => self.scale.to_drive(self.x, self.v),
        }
    }

    /// The torque (N·m) `law` gives at the encoder's reading now.
    pub fn tau_nm(&self, law: Option<&Law>) -> f64 {
        let Some(l) = law else { return 0.0 };
        let (p, v) = self.drive_state();
        let tau = l.kp * (l.p - (p - l.p_zero)) + l.kd * (l.v - v) + l.t;
        tau.min(l.t_max).max(-l.t_max)
    }

    /// What a reply says: the encoder's position from the drive's zero `p_zero`, wrapped into
    /// ±`half` (the reply field's span, as the firmware's position wraps), its velocity, and
    /// `law`'s torque.
    pub fn reply_state(&self, p_zero: f64, half: f64, law: Option<&Law>) -> (f64, f64, f64) {
        let (p, v) = self.drive_state();
        ((p - p_zero + half).rem_euclid(2.0 * half) - half, v, self.tau_nm(law))
    }

    fn accel(&self, x: f64, v: f64, ku: f64, t: f64) -> f64 {
        plant::accel(&self.joint, self.inv_m, x, v, ku, self.force(x, v, t).0)
    }

    /// One step of h under force units u held (RK4 or semi-implicit Euler over sub-steps).
    fn integrate(&mut self, u: f64, h_step: f64) {
        let ku = self.joint.force_coeff * u;
        let h = h_step / self.substeps as f64;
        let (mut x, mut v, mut t) = (self.x, self.v, self.sim_t);
        for _ in 0..self.substeps {
            match self.method {
                Method::Rk4 => {
                    let a1 = self.accel(x, v, ku, t);
                    let (xb, vb) = (x + 0.5 * h * v, v + 0.5 * h * a1);
                    let a2 = self.accel(xb, vb, ku, t + 0.5 * h);
                    let (xc, vc) = (x + 0.5 * h * vb, v + 0.5 * h * a2);
                    let a3 = self.accel(xc, vc, ku, t + 0.5 * h);
                    let (xd, vd) = (x + h * vc, v + h * a3);
                    let a4 = self.accel(xd, vd, ku, t + h);
                    x += (h / 6.0) * (v + 2.0 * vb + 2.0 * vc + vd);
                    v += (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
                }
                Method::Euler => {
                    v += h * self.accel(x, v, ku, t);
                    x += h * v;
                }
            }
            t += h;
        }
        self.x = x;
        self.v = v;
    }

    /// Integrate from the last call to `now` (the host's clock, s), the law applied each step
    /// at the encoder's reading; at most `MAX_ADVANCE_S` at once.
    pub fn advance(&mut self, now: f64, law: Option<&Law>) {
        let total = (now - self.t_last).min(MAX_ADVANCE_S);
        self.t_last = now;
        if total <= 0.0 {
            return;
        }
        let n = ((total / self.step_s).ceil() as usize).max(1);
        let h = total / n as f64;
        for _ in 0..n {
            let u = self.scale.units(self.tau_nm(law));
            self.integrate(u, h);
            self.sim_t += h;
            if let Some(e) = self.encoder {
                let q = plant::quantize(self.x, e.resolution_deg);
                let a = 1.0 - (-e.w * h).exp();
                self.enc_v += a * ((q - self.enc_x) / h - self.enc_v);
                self.enc_x = q;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joint() -> Joint {
        Joint { mass: 0.04, damping: 0.4, force_coeff: 1.0, coulomb: 0.0, cogging: 0.0,
                cogging_period_deg: 4.0, load: 0.0 }
    }

    const ONE: Scale = Scale { direction: 1.0, deg_per_rad: 180.0 / std::f64::consts::PI,
                               zero_offset_deg: 0.0, nm_per_unit: 1.0 };

    fn rotor(wall: Option<Wall>) -> Rotor {
        Rotor::new(joint(), wall, None, Method::Rk4, 2, 0.001, ONE, None, 0.0)
    }

    #[test]
    fn a_constant_torque_reaches_its_terminal_velocity() {
        // M v' = k u − B v: v → k u / B = 2.5 deg/s, with the time constant M / B = 0.1 s
        let mut r = rotor(None);
        let law = Law { p: 0.0, v: 0.0, kp: 0.0, kd: 0.0, t: 1.0, t_max: 10.0, p_zero: 0.0 };
        for n in 1..=2000 {
            r.advance(n as f64 * 0.001, Some(&law));
        }
        assert!((r.v - 2.5).abs() < 1e-6, "{}", r.v);
        assert!((r.sim_t - 2.0).abs() < 1e-9);
    }

    #[test]
    fn no_law_no_torque_and_a_stall_is_cut_short() {
        let mut r = rotor(None);
        r.v = 10.0;
        r.advance(5.0, None);                   // 5 s asked, 0.05 s integrated
        assert!((r.sim_t - MAX_ADVANCE_S).abs() < 1e-12);
        let want = 10.0 * (-0.4 / 0.04 * MAX_ADVANCE_S).exp();
        assert!((r.v - want).abs() < 1e-6, "{} {}", r.v, want);
    }

    #[test]
    fn the_wall_only_pushes_and_the_clamp_holds() {
        let w = Wall { position: 1.0, stiffness: 100.0, damping: 0.0 };
        let r = rotor(Some(w));
        assert_eq!(r.force(0.5, 0.0, 0.0).0, 0.0);
        assert_eq!(r.force(1.5, 0.0, 0.0).0, -50.0);
        let law = Law { p: 0.0, v: 0.0, kp: 0.0, kd: 0.0, t: 50.0, t_max: 2.0, p_zero: 0.0 };
        assert_eq!(r.tau_nm(Some(&law)), 2.0);
        assert_eq!(r.tau_nm(None), 0.0);
    }

    #[test]
    fn the_operator_clock_starts_at_the_first_enable() {
        let o = Operator { stiffness: 2.0, damping: 0.0, target_deg: 3.0, start_s: 0.5, stop_s: 9.0,
                           scale: 1.0, phase_s: 0.0 };
        let mut r = Rotor::new(joint(), None, Some((Profile::Constant, o)), Method::Euler, 1, 0.001, ONE,
                               None, 0.0);
        r.sim_t = 4.0;
        assert_eq!(r.force(0.0, 0.0, 4.0).0, 0.0);     // profile at t = 0: not yet acting
        r.start();
        assert_eq!(r.force(0.0, 0.0, 5.0).0, 6.0);     // 1 s into it: K (x_h − x)
        r.sim_t = 9.0;
        r.start();                                     // a later enable does not restart it
        assert_eq!(r.op_time(9.0), 5.0);
    }

    #[test]
    fn the_encoder_reads_counts_and_a_filtered_velocity() {
        let e = Encoder { resolution_deg: 0.01, w: 2.0 * std::f64::consts::PI * 100.0 };
        let mut r = Rotor::new(joint(), None, None, Method::Rk4, 2, 0.001, ONE, Some(e), 0.0);
        r.v = 50.0;
        for n in 1..=400 {
            r.advance(n as f64 * 0.00025, None);
        }
        assert!((r.enc_x - plant::quantize(r.x, 0.01)).abs() < 1e-12);
        assert!((r.enc_v - r.v).abs() < 2.0, "{} {}", r.enc_v, r.v);
        let (p, _) = r.drive_state();
        assert!((p * ONE.deg_per_rad - r.enc_x).abs() < 1e-9);
    }

    #[test]
    fn a_reply_wraps_the_position_into_its_span() {
        let mut r = rotor(None);
        r.x = 14.0 * ONE.deg_per_rad;                  // 14 rad: past +12.5
        let (p, _, tau) = r.reply_state(0.0, 12.5, None);
        assert!((p - (14.0 - 25.0)).abs() < 1e-9 && tau == 0.0);
        let (p, _, _) = r.reply_state(1.0, 12.5, None);
        assert!((p - 13.0 + 25.0).abs() < 1e-9);
        r.x = -3.0 * ONE.deg_per_rad;
        assert!((r.reply_state(0.0, 12.5, None).0 + 3.0).abs() < 1e-9);
    }
}
