//! Operating conditions of one run: weather, season, track position and the road under the
//! wheels. These are the sources of *normal* variability that a detector must not mistake for a
//! defect (the paper's false positives are heavy-rain and no-target runs).

use super::noise::{gauss, stream, uniform};
use super::spec::{RunSpec, Season, Weather};
use rand_chacha::ChaCha8Rng;

/// Fixed properties of a track position on the test site (same for every run there).
#[derive(Debug, Clone, PartialEq)]
pub struct TrackParams {
    /// Road slope in the site frame: rise per metre along x and along y.
    pub slope_xy: [f64; 2],
    /// ISO 8608 displacement PSD at n0 = 0.1 cycles/m, m^3 (class A ~ 16e-6, B ~ 64e-6).
    pub roughness_gd: f64,
    /// Distance between concrete slab joints, m (0 = asphalt, no joints), and their depth, m.
    pub joint_spacing_m: f64,
    pub joint_depth_m: f64,
    /// GPS multipath factor (near hangars and fences the noise is larger). Kept within 1-1.5:
    /// a proving ground is open sky, and a wider spread (it was 1-2.5) put GPS lateral velocity,
    /// mostly noise, among the top three channels of most normal runs' scores, unlike the
    /// paper's data, whose false positives were heavy rain and no target.
    pub gps_multipath: f64,
}

/// Road roughness of the track positions: `Gd = 16e-6 * 2^u` m^3 with `u` drawn uniformly from
/// this range of octaves (8.0e-6 to 22.6e-6 m^3, all ISO 8608 class A). The checkup run is
/// driven on a proving ground's paved pads, which are built and kept to one standard. With a
/// wider range (it was -2.5..1.0, 2.8e-6 to 32e-6 m^3, nearly polished to the class's limit) the
/// ride vibration (accel_z sd) of one run differed by a factor 2.0 between the smoothest and the
/// roughest position, more than the mildest worn tire adds, and the small preset's train tracks
/// (0-2) happened to be three of the roughest four: most test normals on the other positions
/// scored as anomalous on their smoothness alone (README, "The simulator").
pub const TRACK_ROUGHNESS_OCTAVES: (f64, f64) = (-1.0, 0.5);

/// Parameters of track position `track`.
pub fn track_params(track: u8) -> TrackParams {
    let mut r = stream(0x7EAC_0000 ^ track as u64, 0);
    let slope_xy = [0.008 * gauss(&mut r), 0.012 * gauss(&mut r)];
    let roughness_gd = 16e-6 * (2.0f64).powf(uniform(&mut r, TRACK_ROUGHNESS_OCTAVES.0, TRACK_ROUGHNESS_OCTAVES.1));
    let (joint_spacing_m, joint_depth_m) =
        if track % 3 == 2 { (uniform(&mut r, 4.5, 6.5), uniform(&mut r, 0.0015, 0.003)) } else { (0.0, 0.0) };
    let gps_multipath = uniform(&mut r, 1.0, 1.5);
    TrackParams { slope_xy, roughness_gd, joint_spacing_m, joint_depth_m, gps_multipath }
}

/// State of charge the pack starts a run with, drawn uniformly from this range. A checkup run
/// is driven after maintenance, with the robot charged: the charger stops at full, and what
/// idling and driving to the start line take is small against the 60 Ah pack (the computers
/// and radios, ~120 W, draw ~2.3 A, 4 % of the pack an hour), so a tenth of the pack covers
/// hours of waiting. With a wider range (it was 0.35-1.0, a whole test day's worth) the pack's
/// open-circuit voltage varied by 7.4 V between normal runs, more than the 4 V a fully shorted
/// cell takes off it, so no detector could tell the battery defect from an emptier pack by its
/// voltage; with 0.8-1.0 (2.4 V) a shorted cell's rest voltage still lay within 1.2 V of the
/// emptiest normal pack's, and the whole-run statistics of the small preset's most severe
/// battery runs were no higher than those of normal runs on an unseen robot (README, "The
/// simulator").
pub const START_SOC: (f64, f64) = (0.9, 1.0);

/// Everything about the environment of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Environment {
    /// Peak tire-road friction coefficient.
    pub mu: f64,
    /// Ambient temperature, deg C.
    pub ambient_c: f64,
    /// Air density, kg/m^3.
    pub air_density: f64,
    /// Mean wind in the site frame (m/s, x and y) and gust standard deviation (m/s).
    pub wind_xy: [f64; 2],
    pub gust_sigma: f64,
    /// Extra rolling resistance coefficient from standing water.
    pub water_rr: f64,
    /// GPS velocity noise (m/s, 1 sigma) and slowly wandering position error (m).
    pub gps_vel_noise: f64,
    pub gps_pos_noise: f64,
    /// Battery state of charge and temperature at the start of the run.
    pub soc0: f64,
    pub battery_temp0_c: f64,
    /// Brake pad friction factor (wet pads grip less at first).
    pub brake_wet_factor: f64,
    pub track: TrackParams,
}

/// Draws the environment of `spec` from its weather, season and track, using `rng` for the
/// run-to-run variation within those classes.
pub fn environment(spec: &RunSpec, rng: &mut ChaCha8Rng) -> Environment {
    let track = track_params(spec.track);
    let ambient_c = match spec.season {
        Season::Winter => uniform(rng, -5.0, 6.0),
        Season::Spring => uniform(rng, 8.0, 18.0),
        Season::Summer => uniform(rng, 19.0, 33.0),
        Season::Autumn => uniform(rng, 5.0, 16.0),
    };
    let (mu_base, wind_mean, water_rr, gps_rain, brake_wet) = match spec.weather {
        Weather::Dry => (0.95, uniform(rng, 0.0, 4.0), 0.0, 1.0, 1.0),
        Weather::Wet => (0.74, uniform(rng, 1.0, 6.0), 0.002, 1.1, 0.93),
        Weather::Rain => (0.5, uniform(rng, 4.0, 10.0), 0.006, 1.35, 0.85),
    };
    // Cold rubber grips less.
    let mu = mu_base * (1.0 - 0.003 * (20.0 - ambient_c).max(0.0)) * (1.0 + 0.025 * gauss(rng));
    let wind_dir = uniform(rng, 0.0, std::f64::consts::TAU);
    let air_density = 101_325.0 / (287.05 * (ambient_c + 273.15));
    let soc0 = uniform(rng, START_SOC.0, START_SOC.1);
    let battery_temp0_c = ambient_c + uniform(rng, 0.0, 12.0);
    Environment {
        mu,
        ambient_c,
        air_density,
        wind_xy: [wind_mean * wind_dir.cos(), wind_mean * wind_dir.sin()],
        gust_sigma: 0.25 * wind_mean + 0.2,
        water_rr,
        gps_vel_noise: 0.012 * track.gps_multipath * gps_rain,
        gps_pos_noise: 0.012 * track.gps_multipath * gps_rain,
        soc0,
        battery_temp0_c,
        brake_wet_factor: brake_wet,
        track,
    }
}

/// Road height profile under the left and right wheel tracks, sampled every `DX` metres from
/// `S0` metres (behind the start, where the rear axle is) on.
///
/// The profile is the track's own fixed roughness (so runs at the same position cross the same
/// bumps), plus a smaller run-specific part (the robot never drives exactly the same line),
/// plus the slab joints of concrete tracks. Roughness is integrated white noise with a leak,
/// which has the ISO 8608 `n^-2` spectrum above ~0.02 cycles/m.
#[derive(Debug, Clone)]
pub struct RoadProfile {
    /// `[N]` heights, m, left and right track.
    left: Vec<f32>,
    right: Vec<f32>,
}

const DX: f64 = 0.05;
const S0: f64 = -5.0;

impl RoadProfile {
    /// Profile of `track` for `length_m` metres of travel; `run_seed` drives the run-specific part.
    pub fn generate(track: &TrackParams, track_id: u8, length_m: f64, run_seed: u64) -> Self {
        let n = ((length_m - S0) / DX).ceil().max(2.0) as usize + 4;
        let q = 2.0 * std::f64::consts::PI.powi(2) * track.roughness_gd * 0.01;
        let sigma = (q * DX).sqrt();
        let leak = (-2.0 * std::f64::consts::PI * 0.02 * DX).exp();
        let gen_side = |tag: u64| -> Vec<f32> {
            let mut base = stream(0x40AD_0000 ^ track_id as u64, tag);
            let mut own = stream(run_seed, 0x40AD ^ tag);
            let (mut zb, mut zo) = (0.0f64, 0.0f64);
            (0..n)
                .map(|k| {
                    zb = leak * zb + sigma * gauss(&mut base);
                    zo = leak * zo + 0.4 * sigma * gauss(&mut own);
                    let s = S0 + k as f64 * DX;
                    let mut z = zb + zo;
                    if track.joint_spacing_m > 0.0 {
                        let ph = s.rem_euclid(track.joint_spacing_m);
                        if ph < 0.12 {
                            z -= track.joint_depth_m * (std::f64::consts::PI * ph / 0.12).sin();
                        }
                    }
                    z as f32
                })
                .collect()
        };
        RoadProfile { left: gen_side(1), right: gen_side(2) }
    }

    /// Height under the `left` or right track at travel distance `s` (clamped to the profile).
    pub fn height(&self, left: bool, s: f64) -> f64 {
        let v = if left { &self.left } else { &self.right };
        let u = ((s - S0) / DX).max(0.0);
        let i = (u as usize).min(v.len() - 2);
        let f = (u - i as f64).min(1.0);
        v[i] as f64 * (1.0 - f) + v[i + 1] as f64 * f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weather_orders_friction_and_season_orders_temperature() {
        let mut mus = Vec::new();
        for w in Weather::ALL {
            let mut s = RunSpec::checkup(1, 5);
            s.weather = *w;
            mus.push(environment(&s, &mut stream(5, 1)).mu);
        }
        assert!(mus[0] > mus[1] && mus[1] > mus[2], "{mus:?}");
        let mut s = RunSpec::checkup(1, 5);
        s.season = Season::Winter;
        let w = environment(&s, &mut stream(5, 1)).ambient_c;
        s.season = Season::Summer;
        let su = environment(&s, &mut stream(5, 1)).ambient_c;
        assert!(w < 6.0 && su > 19.0);
    }

    #[test]
    fn road_profile_is_fixed_per_track_and_has_iso_roughness() {
        let t = track_params(0);
        let a = RoadProfile::generate(&t, 0, 300.0, 1);
        let b = RoadProfile::generate(&t, 0, 300.0, 2);
        let c = RoadProfile::generate(&track_params(1), 1, 300.0, 1);
        // Same track, different runs: strongly correlated; different tracks: not.
        let corr = |p: &RoadProfile, q: &RoadProfile| {
            let xs: Vec<(f64, f64)> = (0..5000)
                .map(|k| {
                    let s = k as f64 * 0.05;
                    (p.height(true, s) - p.height(true, s + 0.5), q.height(true, s) - q.height(true, s + 0.5))
                })
                .collect();
            let sxy: f64 = xs.iter().map(|(x, y)| x * y).sum();
            let sxx: f64 = xs.iter().map(|(x, _)| x * x).sum();
            let syy: f64 = xs.iter().map(|(_, y)| y * y).sum();
            sxy / (sxx * syy).sqrt()
        };
        assert!(corr(&a, &b) > 0.7, "{}", corr(&a, &b));
        assert!(corr(&a, &c).abs() < 0.3, "{}", corr(&a, &c));
        // Height differences over 0.5 m of a class A/B road are a fraction of a millimetre to a
        // few millimetres.
        let rms = ((0..5000)
            .map(|k| (a.height(true, k as f64 * 0.05) - a.height(true, k as f64 * 0.05 + 0.5)).powi(2))
            .sum::<f64>()
            / 5000.0)
            .sqrt();
        assert!((2e-4..5e-3).contains(&rms), "{rms}");
        assert!(a.height(false, 1e6).is_finite() && a.height(true, -100.0).is_finite());
    }
}
