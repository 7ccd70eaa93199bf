//! Rear drive motors and the Li-ion battery pack that feeds them.
//!
//! Motors: a current loop with a few ms lag tracks the torque command, within torque, power and
//! regeneration limits. Battery: 13 cells in series, open-circuit voltage from state of charge,
//! an ohmic resistance that rises steeply in the cold (Arrhenius), one RC pair for the slow
//! polarisation, and a lumped thermal mass. A shorted cell lowers the open-circuit voltage by
//! (part of) one cell, adds resistance that grows with current, self-discharges the damaged
//! cell during the run and heats the pack.

/// Number of cells in series (13 x 3.7 V = 48 V nominal).
pub const N_CELLS: f64 = 13.0;
/// Pack voltage the BMS does not let the terminal voltage fall below (2.8 V per cell).
pub const V_CUTOFF: f64 = 36.4;

/// Open-circuit voltage of one cell at state of charge `soc` (0..1).
pub fn cell_ocv(soc: f64) -> f64 {
    let s = soc.clamp(0.0, 1.0);
    3.35 + 0.78 * s - 0.25 * (-12.0 * s).exp() + 0.06 * s * s * s
}

/// Drive motor parameters (values at the wheel: torque per ampere includes the gearbox).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorParams {
    /// Wheel torque per ampere of torque current, N m/A.
    pub kt: f64,
    /// Torque limit (N m at the wheel), power limit (W), regeneration torque limit (N m).
    pub t_max: f64,
    pub p_max: f64,
    pub t_regen_max: f64,
    /// Current-loop time constant, s.
    pub tau: f64,
    /// Winding resistance (copper losses), ohm, and converter efficiency.
    pub r_winding: f64,
    pub efficiency: f64,
}

/// One drive motor.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motor {
    /// Torque current, A.
    pub current: f64,
}

impl Motor {
    /// Tracks `t_cmd` (wheel N m) at wheel speed `omega` for `dt`; returns (torque delivered,
    /// electrical power drawn from the DC bus, W).
    pub fn step(&mut self, p: &MotorParams, dt: f64, t_cmd: f64, omega: f64) -> (f64, f64) {
        let w = omega.abs().max(1.0);
        let t_lim_pos = p.t_max.min(p.p_max / w);
        // Regeneration fades out at low speed where the back-EMF is too small to charge.
        let regen = p.t_regen_max * (omega.abs() / 40.0).min(1.0);
        let t_ref = t_cmd.clamp(-regen, t_lim_pos);
        let i_ref = t_ref / p.kt;
        let a = (dt / p.tau).min(1.0);
        self.current += a * (i_ref - self.current);
        let torque = self.current * p.kt;
        let p_mech = torque * omega;
        let p_elec = if p_mech >= 0.0 { p_mech / p.efficiency } else { p_mech * p.efficiency }
            + self.current * self.current * p.r_winding;
        (torque, p_elec)
    }
}

/// Battery parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryParams {
    pub capacity_ah: f64,
    /// Ohmic resistance of the whole pack at 25 deg C, ohm.
    pub r0_25: f64,
    /// Polarisation resistance (ohm) and time constant (s).
    pub r1: f64,
    pub tau1: f64,
    /// Thermal capacity (J/K) and conductance to ambient (W/K).
    pub c_th: f64,
    pub h_th: f64,
    /// Shorted-cell severity 0..1 (0 = healthy).
    pub short: f64,
}

/// Battery state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Battery {
    pub soc: f64,
    pub v_rc: f64,
    pub temp_c: f64,
    /// Charge lost by the damaged cell through its internal short, as a fraction of its OCV.
    pub short_loss: f64,
    pub voltage: f64,
    pub current: f64,
    /// Power the BMS allows while it is limiting (under-voltage), W.
    pub power_limit: Option<f64>,
}

impl Battery {
    pub fn new(p: &BatteryParams, soc: f64, temp_c: f64) -> Self {
        let mut b = Battery { soc, v_rc: 0.0, temp_c, short_loss: 0.0, voltage: 0.0, current: 0.0, power_limit: None };
        b.voltage = b.ocv(p);
        b
    }

    /// Pack open-circuit voltage.
    pub fn ocv(&self, p: &BatteryParams) -> f64 {
        let cell = cell_ocv(self.soc);
        cell * (N_CELLS - p.short * (1.0 + self.short_loss).min(1.5))
    }

    /// Ohmic resistance at the present temperature.
    pub fn r0(&self, p: &BatteryParams) -> f64 {
        let t = self.temp_c.clamp(-30.0, 70.0) + 273.15;
        let arrhenius = (2300.0 * (1.0 / t - 1.0 / 298.15)).exp();
        p.r0_25 * arrhenius * (1.0 + 0.25 * p.short)
    }

    /// Draws electrical power `power_w` (W, negative = charging) for `dt` at ambient `amb_c`.
    pub fn step(&mut self, p: &BatteryParams, dt: f64, power_w: f64, amb_c: f64) {
        let r0 = self.r0(p);
        let e = self.ocv(p) - self.v_rc;
        // Current from the power and the previous terminal voltage (the algebraic loop is
        // contractive at these power levels), then the terminal voltage from the current.
        let mut i = power_w / self.voltage.max(20.0);
        // The damaged cell's resistance rises with current (hot spot at the short), so its
        // extra sag is superlinear: a shape that cold (linear) resistance does not have.
        let short_sag = |i: f64| p.short * 0.002 * i.max(0.0) * (1.0 + i.abs() / 250.0);
        // Under-voltage protection: the BMS caps the current so that the terminal voltage
        // stays at the cut-off; the drives are derated to the power that is left.
        let v_min = V_CUTOFF;
        if e - r0 * i - short_sag(i) < v_min {
            i = ((e - v_min) / (r0 + 0.002 * p.short)).max(0.0);
            self.power_limit = Some(v_min * i);
        } else {
            self.power_limit = None;
        }
        self.current = i;
        self.voltage = (e - r0 * i - short_sag(i)).max(v_min.min(e));
        self.v_rc += dt / p.tau1 * (p.r1 * i - self.v_rc);
        self.soc -= i * dt / (3600.0 * p.capacity_ah);
        self.soc = self.soc.clamp(0.0, 1.0);
        // Self-discharge of the shorted cell: a few percent of its voltage per minute.
        self.short_loss += p.short * 0.0008 * dt;
        let heat = i * i * (r0 + p.r1) + p.short * 120.0;
        self.temp_c += dt * (heat - p.h_th * (self.temp_c - amb_c)) / p.c_th;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bp(short: f64) -> BatteryParams {
        BatteryParams { capacity_ah: 60.0, r0_25: 0.012, r1: 0.01, tau1: 15.0, c_th: 15_000.0, h_th: 5.0, short }
    }

    #[test]
    fn ocv_is_monotone_and_pack_is_48v_nominal() {
        let mut last = 0.0;
        for k in 0..=100 {
            let v = cell_ocv(k as f64 / 100.0);
            assert!(v > last);
            last = v;
        }
        let pack = cell_ocv(0.5) * N_CELLS;
        assert!((46.0..50.0).contains(&pack), "{pack}");
    }

    #[test]
    fn cold_and_shorted_packs_sag_more() {
        let sag = |temp: f64, short: f64| {
            let p = bp(short);
            let mut b = Battery::new(&p, 0.8, temp);
            let v0 = b.voltage;
            for _ in 0..100 {
                b.step(&p, 0.001, 10_000.0, temp);
            }
            (v0, v0 - b.voltage, b.current)
        };
        let (v_ok, s_ok, i_ok) = sag(25.0, 0.0);
        let (_, s_cold, _) = sag(0.0, 0.0);
        let (v_short, s_short, _) = sag(25.0, 1.0);
        assert!(i_ok > 150.0 && i_ok < 260.0, "{i_ok}");
        assert!(s_cold > 1.5 * s_ok, "{s_cold} vs {s_ok}");
        assert!(s_short > 1.25 * s_ok, "{s_short} vs {s_ok}");
        // One cell lower at rest.
        assert!((v_ok - v_short - cell_ocv(0.8)).abs() < 0.05);
    }

    #[test]
    fn motor_respects_limits_and_regenerates() {
        let p = MotorParams {
            kt: 0.25,
            t_max: 30.0,
            p_max: 10_000.0,
            t_regen_max: 12.0,
            tau: 0.005,
            r_winding: 0.01,
            efficiency: 0.9,
        };
        let mut m = Motor::default();
        let mut out = (0.0, 0.0);
        for _ in 0..100 {
            out = m.step(&p, 0.001, 100.0, 500.0);
        }
        assert!((out.0 - 10_000.0 / 500.0).abs() < 0.5, "{out:?}");
        for _ in 0..100 {
            out = m.step(&p, 0.001, -100.0, 500.0);
        }
        assert!((out.0 + 12.0).abs() < 0.1 && out.1 < 0.0, "{out:?}");
    }
}
