//! What one simulated run is: the robot instance, the conditions, the trajectory, the defect and
//! the seed. Everything a run's data depends on is in a [`RunSpec`], so a spec list is a full,
//! reproducible description of a dataset.

use super::SimError;

pub use crate::dataset::{Label, Split};

crate::string_enum!(
    /// Road surface state: sets the friction coefficient (and wind, brake pad friction).
    Weather { Dry => "dry", Wet => "wet", Rain => "rain" }
);
crate::string_enum!(
    /// Time of year: sets the ambient temperature, which moves battery resistance, tire stiffness,
    /// rolling resistance and air density.
    Season { Winter => "winter", Spring => "spring", Summer => "summer", Autumn => "autumn" }
);
crate::string_enum!(
    /// A wheel position.
    Corner { Fl => "fl", Fr => "fr", Rl => "rl", Rr => "rr" }
);
crate::string_enum!(
    /// The six defect classes of the paper, and a stuck sensor (checkup's own).
    DefectKind {
        /// Play in the steering linkage; severity = play in mm (paper: 0.8, severe 1.6).
        Steering => "steering",
        /// Unevenly worn tire; severity = radius eccentricity in mm.
        Tire => "tire",
        /// Insufficient damper pressure; severity = fraction of pressure lost (0..1).
        Damper => "damper",
        /// Rear wheel-speed sensor drift; severity = gain drift at the end of the run in %.
        RearWss => "rear_wss",
        /// Loose front wheel-speed sensor; severity = looseness (0..1).
        FrontWss => "front_wss",
        /// Short circuit in one battery cell; severity = fraction of the cell's voltage lost (0..1).
        Battery => "battery",
        /// A stuck sensor (not in the paper): from an onset to the end of the run one channel's
        /// logged value is frozen at its last reading or dead at zero; severity = fraction of the
        /// run stuck (0..1).
        Frozen => "frozen",
    }
);

impl Corner {
    /// Index into per-wheel arrays (`[fl, fr, rl, rr]`).
    pub fn index(self) -> usize {
        self as usize
    }
    /// True for the two front wheels.
    pub fn is_front(self) -> bool {
        matches!(self, Corner::Fl | Corner::Fr)
    }
}

impl DefectKind {
    /// The paper's six defect classes (what the pre-training runs draw from).
    pub const PAPER: &'static [DefectKind] = &[
        DefectKind::Steering,
        DefectKind::Tire,
        DefectKind::Damper,
        DefectKind::RearWss,
        DefectKind::FrontWss,
        DefectKind::Battery,
    ];

    /// The severity range the presets draw from (inclusive); the simulator accepts any
    /// severity in `[0, max]` of [`DefectKind::severity_limit`].
    pub fn severity_range(self) -> (f64, f64) {
        match self {
            DefectKind::Steering => (0.6, 2.0),
            DefectKind::Tire => (0.4, 1.6),
            DefectKind::Damper => (0.5, 0.95),
            DefectKind::RearWss => (1.5, 8.0),
            DefectKind::FrontWss => (0.3, 1.0),
            DefectKind::Battery => (0.4, 1.0),
            DefectKind::Frozen => (0.2, 0.8),
        }
    }
    /// Largest severity that still describes a physical state (beyond it the model would no
    /// longer mean anything, e.g. more than 100 % pressure loss).
    pub fn severity_limit(self) -> f64 {
        match self {
            DefectKind::Steering => 5.0,
            DefectKind::Tire => 4.0,
            DefectKind::Damper => 1.0,
            DefectKind::RearWss => 20.0,
            DefectKind::FrontWss => 1.0,
            DefectKind::Battery | DefectKind::Frozen => 1.0,
        }
    }
    /// Unit of the severity, for documentation and reports.
    pub fn severity_unit(self) -> &'static str {
        match self {
            DefectKind::Steering | DefectKind::Tire => "mm",
            DefectKind::RearWss => "%",
            _ => "-",
        }
    }
    /// Wheels the defect may sit at.
    pub fn corners(self) -> &'static [Corner] {
        match self {
            DefectKind::Tire | DefectKind::Damper => Corner::ALL,
            DefectKind::RearWss => &[Corner::Rl, Corner::Rr],
            DefectKind::FrontWss => &[Corner::Fl, Corner::Fr],
            DefectKind::Steering | DefectKind::Battery | DefectKind::Frozen => &[Corner::Fl],
        }
    }
}

/// One injected defect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Defect {
    pub kind: DefectKind,
    /// In the unit of [`DefectKind::severity_unit`]; larger is worse.
    pub severity: f64,
    /// The affected wheel for per-wheel defects (ignored for steering and battery).
    pub corner: Corner,
}

/// The trajectory the robot follows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trajectory {
    /// The fixed ~25 s checkup run: launch, accelerate to 50 km/h, lane change, hold, firm brake.
    Checkup,
    /// Accelerate on a straight line to `v_max_kmh`, hold, brake to standstill.
    Straight { v_max_kmh: f64 },
    /// Drive on a circle of `radius_m` at `v_kmh`.
    Circle { radius_m: f64, v_kmh: f64 },
    /// Sinusoidal slalom with half-period `spacing_m` (cone distance) and `amplitude_m`.
    Slalom { v_kmh: f64, spacing_m: f64, amplitude_m: f64 },
    /// Repeated accelerate / brake-to-standstill cycles up to `v_max_kmh`.
    StopAndGo { v_max_kmh: f64 },
}

impl Trajectory {
    /// The name used in manifests.
    pub fn name(&self) -> &'static str {
        match self {
            Trajectory::Checkup => "checkup",
            Trajectory::Straight { .. } => "straight",
            Trajectory::Circle { .. } => "circle",
            Trajectory::Slalom { .. } => "slalom",
            Trajectory::StopAndGo { .. } => "stop_and_go",
        }
    }
}

/// Number of robot instances (1..=6).
pub const N_INSTANCES: u8 = 6;
/// Number of distinct track positions on the test site (0..8).
pub const N_TRACKS: u8 = 8;
/// Duration of the checkup run in seconds.
pub const CHECKUP_DURATION_S: f64 = 25.0;
/// Output sample period in seconds (100 Hz).
pub const SAMPLE_DT: f64 = 0.01;

/// Everything one run depends on.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    pub split: Split,
    pub label: Label,
    /// Robot instance 1..=6; each has its own fixed parameters.
    pub instance: u8,
    pub trajectory: Trajectory,
    /// Length of the run in seconds (the file has `round(duration / 0.01) + 1` rows).
    pub duration_s: f64,
    pub weather: Weather,
    pub season: Season,
    /// Soft target (110 kg) mounted.
    pub target: bool,
    /// Normal wear since the last maintenance, 0 (just maintained) ..= 1 (due): a little steering
    /// play, tire runout, damper and brake wear, battery ageing. Not a defect.
    pub wear: f64,
    /// Track position on the test site, 0..8: road roughness profile, slope, GPS multipath.
    pub track: u8,
    pub defect: Option<Defect>,
    /// Short label of the test condition (e.g. `i3-rain-winter`), used to group runs in reports.
    pub group: String,
    /// Seed of everything random in this run (noise, weather details, state of charge).
    pub seed: u64,
}

impl RunSpec {
    /// A normal checkup run of `instance` in dry spring weather with target; a starting point
    /// for tests and custom spec lists.
    pub fn checkup(instance: u8, seed: u64) -> Self {
        RunSpec {
            split: Split::Test,
            label: Label::Normal,
            instance,
            trajectory: Trajectory::Checkup,
            duration_s: CHECKUP_DURATION_S,
            weather: Weather::Dry,
            season: Season::Spring,
            target: true,
            wear: 0.2,
            track: 0,
            defect: None,
            group: format!("i{instance}-dry-spring"),
            seed,
        }
    }

    /// Number of output rows of this run.
    pub fn n_steps(&self) -> usize {
        (self.duration_s / SAMPLE_DT).round() as usize + 1
    }

    /// Checks that every field is inside the range the simulator models.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &'static str, reason: String| Err(SimError::InvalidSpec { field, reason });
        if !(1..=N_INSTANCES).contains(&self.instance) {
            return bad("instance", format!("{} is not in 1..={N_INSTANCES}", self.instance));
        }
        if !(self.duration_s.is_finite() && (1.0..=600.0).contains(&self.duration_s)) {
            return bad("duration_s", format!("{} is not in 1..=600 s", self.duration_s));
        }
        if !(self.wear.is_finite() && (0.0..=1.0).contains(&self.wear)) {
            return bad("wear", format!("{} is not in 0..=1", self.wear));
        }
        if self.track >= N_TRACKS {
            return bad("track", format!("{} is not in 0..{N_TRACKS}", self.track));
        }
        if let Some(d) = &self.defect {
            let lim = d.kind.severity_limit();
            if !(d.severity.is_finite() && d.severity >= 0.0 && d.severity <= lim) {
                return bad("severity", format!("{} for {} is not in 0..={lim}", d.severity, d.kind));
            }
            if !d.kind.corners().contains(&d.corner) && d.kind.corners().len() > 1 {
                return bad("corner", format!("{} cannot carry a {} defect", d.corner, d.kind));
            }
        }
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        match self.trajectory {
            Trajectory::Checkup => {}
            Trajectory::Straight { v_max_kmh } | Trajectory::StopAndGo { v_max_kmh } => {
                if !(finite_pos(v_max_kmh) && v_max_kmh <= 110.0) {
                    return bad("trajectory", format!("v_max_kmh {v_max_kmh} is not in (0, 110]"));
                }
            }
            Trajectory::Circle { radius_m, v_kmh } => {
                if !(finite_pos(v_kmh) && v_kmh <= 80.0 && radius_m.is_finite() && radius_m >= 8.0) {
                    return bad(
                        "trajectory",
                        format!("circle radius {radius_m} m / {v_kmh} km/h outside radius >= 8, 0 < v <= 80"),
                    );
                }
            }
            Trajectory::Slalom { v_kmh, spacing_m, amplitude_m } => {
                if !(finite_pos(v_kmh)
                    && v_kmh <= 70.0
                    && spacing_m.is_finite()
                    && spacing_m >= 8.0
                    && amplitude_m.is_finite()
                    && (0.0..=3.0).contains(&amplitude_m))
                {
                    return bad(
                        "trajectory",
                        format!(
                            "slalom {v_kmh} km/h, spacing {spacing_m} m, amplitude {amplitude_m} m outside v <= 70, spacing >= 8, amplitude <= 3"
                        ),
                    );
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_is_an_error() {
        for k in DefectKind::ALL {
            assert_eq!(k.as_str().parse::<DefectKind>().unwrap(), *k);
        }
        for s in Split::ALL {
            assert_eq!(s.to_string().parse::<Split>().unwrap(), *s);
        }
        let e = "snow".parse::<Weather>().unwrap_err();
        assert!(e.contains("\"rain\""), "{e}");
    }

    #[test]
    fn validate_rejects_out_of_range_fields() {
        let ok = RunSpec::checkup(3, 1);
        assert!(ok.validate().is_ok());
        assert_eq!(ok.n_steps(), 2501);
        let mut s = ok.clone();
        s.instance = 7;
        assert!(s.validate().unwrap_err().to_string().contains("instance"));
        let mut s = ok.clone();
        s.duration_s = f64::NAN;
        assert!(s.validate().is_err());
        let mut s = ok.clone();
        s.defect = Some(Defect { kind: DefectKind::Damper, severity: 1.5, corner: Corner::Fl });
        assert!(s.validate().unwrap_err().to_string().contains("severity"));
        let mut s = ok.clone();
        s.defect = Some(Defect { kind: DefectKind::RearWss, severity: 3.0, corner: Corner::Fl });
        assert!(s.validate().unwrap_err().to_string().contains("corner"));
        let mut s = ok;
        s.trajectory = Trajectory::Circle { radius_m: 2.0, v_kmh: 30.0 };
        assert!(s.validate().is_err());
    }
}
