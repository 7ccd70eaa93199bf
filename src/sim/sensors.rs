//! Sensor models: what the robot logs instead of the true state.
//!
//! - Wheel encoders count edges; speed = counts in the last 10 ms times the *configured* tire
//!   radius, so quantisation, the real radius and tire wear all show.
//! - GPS gives velocity at its own rate (10 Hz) with latency and noise; acceleration is the
//!   difference of consecutive fixes, rotated into the vehicle frame.
//! - IMU: specific force and yaw rate through its internal low-pass, plus bias and noise.

use super::noise::gauss;
use rand_chacha::ChaCha8Rng;

/// Incremental wheel encoder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelEncoder {
    /// Counts per wheel revolution.
    pub cpr: f64,
    /// Radius the robot is configured with, m.
    pub r_cfg: f64,
    last: i64,
}

impl WheelEncoder {
    pub fn new(cpr: f64, r_cfg: f64, theta0: f64) -> Self {
        WheelEncoder { cpr, r_cfg, last: (theta0 * cpr / std::f64::consts::TAU).floor() as i64 }
    }
    /// Speed over the last `dt` from the wheel's rotation angle `theta` (rad), m/s.
    pub fn measure(&mut self, theta: f64, dt: f64) -> f64 {
        let c = (theta * self.cpr / std::f64::consts::TAU).floor() as i64;
        let d = c - self.last;
        self.last = c;
        d as f64 * std::f64::consts::TAU / self.cpr / dt * self.r_cfg
    }
}

/// A GPS fix's outputs in the vehicle frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GpsOut {
    pub v_lon: f64,
    pub v_lat: f64,
    pub a_lon: f64,
    pub a_lat: f64,
    /// True on the sample where a new fix arrived.
    pub fresh: bool,
}

/// GPS receiver: samples the antenna velocity every `period` steps, delivers it `latency`
/// steps later.
#[derive(Debug, Clone)]
pub struct Gps {
    period: usize,
    phase: usize,
    latency: usize,
    noise: f64,
    /// Ring buffer of true (v_east, v_north, heading) per output sample.
    hist: Vec<[f64; 3]>,
    prev_nav: Option<[f64; 2]>,
    acc_nav: [f64; 2],
    out: GpsOut,
}

impl Gps {
    pub fn new(period: usize, phase: usize, latency: usize, noise: f64) -> Self {
        Gps {
            period: period.max(1),
            phase,
            latency,
            noise,
            hist: vec![[0.0; 3]; latency + 1],
            prev_nav: None,
            acc_nav: [0.0; 2],
            out: GpsOut::default(),
        }
    }

    /// Records the true antenna velocity in the site frame (`ve`, `vn`) and heading at step
    /// `k`, and returns the receiver's output at this step.
    pub fn step(&mut self, k: usize, ve: f64, vn: f64, psi: f64, rng: &mut ChaCha8Rng) -> GpsOut {
        let len = self.hist.len();
        self.hist[k % len] = [ve, vn, psi];
        self.out.fresh = false;
        if k >= self.latency && (k + self.phase).is_multiple_of(self.period) {
            let [e, n, h] = self.hist[(k - self.latency) % len];
            let me = e + self.noise * gauss(rng);
            let mn = n + self.noise * gauss(rng);
            let dt = self.period as f64 * 0.01;
            if let Some([pe, pn]) = self.prev_nav {
                // Doppler-differenced acceleration with a light smoothing.
                self.acc_nav[0] = 0.5 * self.acc_nav[0] + 0.5 * (me - pe) / dt;
                self.acc_nav[1] = 0.5 * self.acc_nav[1] + 0.5 * (mn - pn) / dt;
            }
            self.prev_nav = Some([me, mn]);
            let (s, c) = h.sin_cos();
            self.out = GpsOut {
                v_lon: me * c + mn * s,
                v_lat: -me * s + mn * c,
                a_lon: self.acc_nav[0] * c + self.acc_nav[1] * s,
                a_lat: -self.acc_nav[0] * s + self.acc_nav[1] * c,
                fresh: true,
            };
        }
        self.out
    }
}

/// IMU with a first-order anti-alias low-pass, bias and white noise.
/// Channels: `[f_x, f_y, f_z, yaw_rate]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Imu {
    lp: [f64; 4],
    bias: [f64; 4],
    noise: [f64; 4],
    /// Low-pass corner frequency, Hz.
    corner_hz: f64,
    init: bool,
}

impl Imu {
    pub fn new(bias: [f64; 4], noise: [f64; 4], corner_hz: f64) -> Self {
        Imu { lp: [0.0; 4], bias, noise, corner_hz, init: false }
    }
    /// Feeds the true values at the internal (sub-step) rate.
    pub fn integrate(&mut self, dt: f64, truth: [f64; 4]) {
        if !self.init {
            self.lp = truth;
            self.init = true;
        }
        let a = 1.0 - (-std::f64::consts::TAU * self.corner_hz * dt).exp();
        for (l, t) in self.lp.iter_mut().zip(truth) {
            *l += a * (t - *l);
        }
    }
    /// The logged sample.
    pub fn sample(&self, rng: &mut ChaCha8Rng) -> [f64; 4] {
        let mut out = [0.0; 4];
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.lp[i] + self.bias[i] + self.noise[i] * gauss(rng);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::noise::stream;

    #[test]
    fn encoder_quantises_and_scales_by_configured_radius() {
        let mut e = WheelEncoder::new(2000.0, 0.045, 0.0);
        // True 10 m/s on a 0.0445 m tire: the configured 0.045 m reads ~1.1 % high.
        let omega = 10.0 / 0.0445;
        let mut sum = 0.0;
        let mut levels = std::collections::BTreeSet::new();
        for k in 1..=100 {
            let v = e.measure(omega * k as f64 * 0.01, 0.01);
            levels.insert((v * 1e6) as i64);
            sum += v;
        }
        let mean = sum / 100.0;
        assert!((mean / 10.0 - 0.045 / 0.0445).abs() < 2e-3, "{mean}");
        assert!(levels.len() <= 3, "quantised to the count resolution: {levels:?}");
    }

    #[test]
    fn gps_is_delayed_and_held_between_fixes() {
        let mut g = Gps::new(10, 0, 7, 0.0);
        let mut rng = stream(1, 1);
        let mut outs = Vec::new();
        for k in 0..60 {
            // Velocity steps from 0 to 5 m/s east at k = 20, heading east.
            let v = if k >= 20 { 5.0 } else { 0.0 };
            outs.push(g.step(k, v, 0.0, 0.0, &mut rng));
        }
        assert_eq!(outs[20].v_lon, 0.0);
        assert_eq!(outs[30].v_lon, 5.0, "fix at 30 samples the state at 23");
        assert_eq!(outs[35].v_lon, 5.0);
        assert!(!outs[35].fresh && outs[30].fresh);
        assert!(outs[30].a_lon > 10.0);
    }
}
