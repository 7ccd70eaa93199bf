//! Quarter-car model per corner: sprung corner mass on a spring-damper over an unsprung wheel
//! mass on the (stiff, full-rubber) tire. Road height, tire out-of-roundness and load-transfer
//! forces go in; the dynamic wheel load (for the tire forces) and the body's vertical
//! acceleration (for the IMU) come out.
//!
//! Load transfer is applied as a force on the sprung corner mass rather than added to the wheel
//! load directly, so that it reaches the road through the suspension: a weak damper then rings
//! after brake onset and at the stop, as a real corner would.

/// Parameters of one corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuarterCarParams {
    /// Sprung mass carried by this corner, kg.
    pub m_s: f64,
    /// Unsprung mass (wheel, hub, brake, motor), kg.
    pub m_u: f64,
    /// Suspension spring, N/m, and damper, N s/m.
    pub k_s: f64,
    pub c_s: f64,
    /// Tire vertical stiffness, N/m, and damping, N s/m.
    pub k_t: f64,
    pub c_t: f64,
}

/// State of one corner: displacements from static equilibrium (m) and their rates (m/s).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct QuarterCar {
    pub z_s: f64,
    pub v_s: f64,
    pub z_u: f64,
    pub v_u: f64,
    /// Sprung-mass acceleration of the last step, m/s^2.
    pub a_s: f64,
    /// Unsprung-mass acceleration of the last step, m/s^2.
    pub a_u: f64,
}

impl QuarterCar {
    /// Advances by `dt` (semi-implicit Euler, stable for dt well below 2/omega_wheel-hop) with
    /// road input `z_r`, `zr_dot`, static wheel load `fz_static` and extra body force `f_body`.
    /// Returns the wheel load, N (zero when the wheel lifts off).
    pub fn step(&mut self, p: &QuarterCarParams, dt: f64, z_r: f64, zr_dot: f64, fz_static: f64, f_body: f64) -> f64 {
        let f_susp = p.k_s * (self.z_s - self.z_u) + p.c_s * (self.v_s - self.v_u);
        let f_tire_dyn = (p.k_t * (z_r - self.z_u) + p.c_t * (zr_dot - self.v_u)).max(-fz_static);
        self.a_s = (-f_susp + f_body) / p.m_s;
        self.a_u = (f_susp + f_tire_dyn) / p.m_u;
        self.v_s += self.a_s * dt;
        self.v_u += self.a_u * dt;
        self.z_s += self.v_s * dt;
        self.z_u += self.v_u * dt;
        fz_static + f_tire_dyn
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(c_s: f64) -> QuarterCarParams {
        QuarterCarParams { m_s: 88.0, m_u: 5.0, k_s: 60_000.0, k_t: 200_000.0, c_s, c_t: 80.0 }
    }

    /// Steps a corner after a 1 kN downward body force step and returns (settled wheel load
    /// change, settling time in ms: last time the body is off its new rest by more than 2 %).
    fn ring(c_s: f64) -> (f64, usize) {
        let p = params(c_s);
        let mut q = QuarterCar::default();
        let mut fz = 0.0;
        let rest = -1000.0 * (1.0 / 60_000.0 + 1.0 / 200_000.0);
        let mut settle = 0;
        for k in 0..4000 {
            fz = q.step(&p, 0.001, 0.0, 0.0, 900.0, -1000.0);
            if (q.z_s - rest).abs() > 0.02 * rest.abs() {
                settle = k;
            }
        }
        (fz - 900.0, settle)
    }

    #[test]
    fn body_force_reaches_the_road_and_weak_damper_rings_longer() {
        let (dfz, t_good) = ring(1500.0);
        assert!((dfz - 1000.0).abs() < 5.0, "{dfz}");
        let (_, t_weak) = ring(250.0);
        assert!(t_weak > 3 * t_good, "{t_weak} vs {t_good}");
    }

    #[test]
    fn wheel_lifts_off_instead_of_pulling() {
        let p = params(1500.0);
        let mut q = QuarterCar::default();
        let mut min_fz = f64::MAX;
        for k in 0..200 {
            let zr = if k < 20 { 0.0 } else { -0.05 };
            min_fz = min_fz.min(q.step(&p, 0.001, zr, 0.0, 900.0, 0.0));
        }
        assert!((0.0..1.0).contains(&min_fz));
    }
}
