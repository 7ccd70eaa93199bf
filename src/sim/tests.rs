//! Acceptance tests of the simulator: defects show where they physically should and grow with
//! severity, normal variability is real, runs are deterministic and finite.

use super::*;
use crate::baseline::StatsKnn;
use crate::metrics::auroc;
use crate::sim::noise::{stream, uniform};
use rand::Rng;

fn sim(spec: &RunSpec) -> SimRun {
    simulate(spec).expect("simulate")
}

fn with_defect(base: &RunSpec, kind: DefectKind, severity: f64, corner: Corner) -> RunSpec {
    let mut s = base.clone();
    s.label = Label::Anomalous;
    s.defect = Some(Defect { kind, severity, corner });
    s
}

/// `[T]` channel `c` as f64 over `t0..t1` seconds.
fn win(run: &SimRun, c: usize, t0: f64, t1: f64) -> Vec<f64> {
    run.time.iter().zip(run.channel(c)).filter(|(t, _)| **t >= t0 && **t < t1).map(|(_, v)| v as f64).collect()
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len().max(1) as f64
}

fn std(x: &[f64]) -> f64 {
    let m = mean(x);
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len().max(1) as f64).sqrt()
}

/// RMS of the first difference: the high-frequency content of a signal.
fn hf(x: &[f64]) -> f64 {
    let d: Vec<f64> = x.windows(2).map(|w| w[1] - w[0]).collect();
    (d.iter().map(|v| v * v).sum::<f64>() / d.len().max(1) as f64).sqrt()
}

/// High-frequency content of channel `c` at cruise (12-18 s), where a wheel's ripple shows.
fn cruise_ripple(run: &SimRun, c: usize) -> f64 {
    hf(&win(run, c, 12.0, 18.0))
}

/// Per-channel change of `b` against `a`, RMS difference over the run divided by the channel's
/// spread in `a` (plus a floor of its resolution): how much a defect moved each channel.
fn changes(a: &SimRun, b: &SimRun) -> Vec<f64> {
    (0..N_CHANNELS)
        .map(|c| {
            let (x, y) = (a.channel(c), b.channel(c));
            let rms = (x.iter().zip(&y).map(|(p, q)| ((p - q) as f64).powi(2)).sum::<f64>() / x.len() as f64).sqrt();
            let xs: Vec<f64> = x.iter().map(|v| *v as f64).collect();
            rms / (std(&xs) + 10f64.powi(-(CHANNELS[c].decimals as i32)))
        })
        .collect()
}

/// Asserts that the channels in `named` moved clearly more than the rest: the top channel is
/// named, and the mean change of the named ones is `factor` times the median change of the
/// others.
fn assert_signature(normal: &SimRun, defect: &SimRun, named: &[usize], factor: f64, what: &str) {
    let ch = changes(normal, defect);
    let top = (0..N_CHANNELS).max_by(|&i, &j| ch[i].total_cmp(&ch[j])).unwrap();
    let named_mean = named.iter().map(|&i| ch[i]).sum::<f64>() / named.len() as f64;
    let mut others: Vec<f64> = (0..N_CHANNELS).filter(|i| !named.contains(i)).map(|i| ch[i]).collect();
    others.sort_by(f64::total_cmp);
    let median = others[others.len() / 2];
    let report: Vec<String> = (0..N_CHANNELS).map(|i| format!("{}={:.3}", CHANNELS[i].name, ch[i])).collect();
    assert!(named.contains(&top), "{what}: top channel {} not named; {report:?}", CHANNELS[top].name);
    assert!(
        named_mean > factor * median.max(1e-3),
        "{what}: named {named_mean:.3} vs others' median {median:.3}; {report:?}"
    );
}

fn assert_increasing(xs: &[f64], what: &str) {
    for w in xs.windows(2) {
        assert!(w[1] > w[0], "{what} not increasing with severity: {xs:?}");
    }
}

fn base(instance: u8, seed: u64) -> RunSpec {
    let mut s = RunSpec::checkup(instance, seed);
    s.wear = 0.2;
    s
}

#[test]
fn steering_play_shows_in_servo_vs_wheel_and_lateral_motion() {
    let b = base(1, 11);
    let n = sim(&b);
    let metric = |r: &SimRun| {
        let servo = win(r, idx::STEER_SERVO_POS, 2.0, 22.0);
        let wheel = win(r, idx::STEER_ANGLE, 2.0, 22.0);
        let d: Vec<f64> = servo.iter().zip(&wheel).map(|(s, w)| s - w).collect();
        (std(&d), std(&win(r, idx::PATH_DEV, 2.0, 22.0)), hf(&win(r, idx::YAW_RATE, 2.0, 22.0)))
    };
    let (d0, p0, _) = metric(&n);
    let mut disc = vec![d0];
    let mut dev = vec![p0];
    for sev in [0.8, 1.6, 2.4] {
        let r = sim(&with_defect(&b, DefectKind::Steering, sev, Corner::Fl));
        let (d, p, _) = metric(&r);
        disc.push(d);
        dev.push(p);
        if sev == 1.6 {
            assert_signature(
                &n,
                &r,
                &[
                    idx::STEER_ANGLE,
                    idx::STEER_SERVO_POS,
                    idx::STEER_SERVO_CMD,
                    idx::STEER_SERVO_I,
                    idx::YAW_RATE,
                    idx::PATH_DEV,
                    idx::HEADING_ERR,
                    idx::DESIRED_CURV,
                    idx::ACCEL_Y,
                    idx::GPS_VEL_LAT,
                    idx::GPS_ACC_LAT,
                ],
                3.0,
                "steering",
            );
        }
    }
    assert_increasing(&disc, "servo-wheel discrepancy");
    assert_increasing(&dev, "path deviation");
    assert!(disc[2] > 3.0 * disc[0], "{disc:?}");
}

#[test]
fn worn_tire_ripples_that_wheel_and_vertical_acceleration() {
    let b = base(2, 12);
    let n = sim(&b);
    let metric = |r: &SimRun| {
        (
            hf(&win(r, idx::WHEEL_SPEED_FR, 9.0, 18.0)),
            hf(&win(r, idx::SLIP_FR, 9.0, 18.0)),
            hf(&win(r, idx::ACCEL_Z, 9.0, 18.0)),
            hf(&win(r, idx::WHEEL_SPEED_FL, 9.0, 18.0)),
        )
    };
    let m0 = metric(&n);
    let mut wheel = vec![m0.0];
    let mut slip = vec![m0.1];
    let mut az = vec![m0.2];
    for sev in [0.5, 1.0, 1.6] {
        let r = sim(&with_defect(&b, DefectKind::Tire, sev, Corner::Fr));
        let m = metric(&r);
        wheel.push(m.0);
        slip.push(m.1);
        az.push(m.2);
        // The other front wheel is not touched.
        assert!((m.3 - m0.3).abs() < 0.2 * m0.3, "other wheel {m:?} vs {m0:?}");
        if sev == 1.6 {
            assert_signature(&n, &r, &[idx::WHEEL_SPEED_FR, idx::SLIP_FR, idx::ACCEL_Z], 5.0, "tire");
        }
    }
    assert_increasing(&wheel, "wheel speed ripple");
    assert_increasing(&slip, "slip ripple");
    assert_increasing(&az, "accel_z ripple");
    assert!(wheel[3] > 3.0 * wheel[0], "{wheel:?}");
}

/// Wear only removes rubber (`vehicle::UNEVEN_WEAR_MEAN_LOSS`): a worn tire's mean radius lies
/// 1.25 e below its new one, so at cruise its wheel reads faster than the other front wheel by
/// about `1.25 e / R` (3.6 % at 1.3 mm on the 45 mm tire; 1.4 % with the loss at 0.5 e, within
/// four of the robots' own 0.4 % spread of tire radii).
#[test]
fn worn_tire_reads_fast_by_its_mean_radius_loss() {
    let b = base(3, 14);
    let ratio =
        |r: &SimRun| mean(&win(r, idx::WHEEL_SPEED_FR, 9.0, 18.0)) / mean(&win(r, idx::WHEEL_SPEED_FL, 9.0, 18.0));
    let n = ratio(&sim(&b));
    let gain: Vec<f64> = [0.6, 1.3]
        .iter()
        .map(|&sev| ratio(&sim(&with_defect(&b, DefectKind::Tire, sev, Corner::Fr))) / n - 1.0)
        .collect();
    let expect = |sev: f64| 1.25 * sev / 45.0;
    for (g, sev) in gain.iter().zip([0.6, 1.3]) {
        assert!((0.8 * expect(sev)..1.4 * expect(sev)).contains(g), "{sev} mm: {gain:?}");
    }
}

/// The damper's calibration (`Effects::new`): the test split's mildest damper, half its pressure
/// lost, ripples its wheel's speed at cruise about as much as the mildest worn tire (0.4 mm)
/// does, so neither defect is hidden below the other. With damping falling only linearly with
/// the pressure, the half-pressure damper moved that ripple by 9-14 % on these runs, the tire by
/// 55-66 %.
#[test]
fn the_mildest_damper_ripples_its_wheel_as_the_mildest_tire_does() {
    let ripple = |r: &SimRun| cruise_ripple(r, idx::WHEEL_SPEED_RL);
    let (mut damper, mut tire) = (Vec::new(), Vec::new());
    for (instance, seed) in [(1, 21), (3, 22), (5, 23)] {
        let b = base(instance, seed);
        let n = ripple(&sim(&b));
        damper.push(ripple(&sim(&with_defect(&b, DefectKind::Damper, 0.5, Corner::Rl))) / n);
        tire.push(ripple(&sim(&with_defect(&b, DefectKind::Tire, 0.4, Corner::Rl))) / n);
    }
    let (d, t) = (mean(&damper), mean(&tire));
    assert!(d > 1.3 && d > 0.7 * t, "ripple ratio: damper 0.5 {damper:?}, tire 0.4 {tire:?}");
}

/// A weak damper's wheel slips more under the firm brake and the platform rings more at the stop,
/// the more pressure it has lost: on the mean over eight runs (seeds 13-20), since one run's
/// braking slip can level off between 0.75 and 0.95 (the wheel hop saturates: 5 of 16 runs with
/// the run-to-run dead travel of `brakes::DEAD_TRAVEL_RUN_SD`, 2 of 16 with it fixed).
#[test]
fn weak_damper_raises_that_wheels_slip_under_braking_and_vertical_motion() {
    // Braking phase and the stop.
    let metric = |r: &SimRun| {
        (
            hf(&win(r, idx::SLIP_RL, 19.2, 22.0)),
            std(&win(r, idx::ACCEL_Z, 18.8, 24.0)),
            hf(&win(r, idx::SLIP_RR, 19.2, 22.0)),
        )
    };
    let sevs = [0.5, 0.75, 0.95];
    let seeds = 13..21u64;
    let share = 1.0 / seeds.clone().count() as f64;
    // Index 0: the normal run; then one per severity.
    let (mut slip, mut az) = (vec![0.0; sevs.len() + 1], vec![0.0; sevs.len() + 1]);
    for seed in seeds {
        let b = base(3, seed);
        let n = sim(&b);
        let m0 = metric(&n);
        slip[0] += share * m0.0;
        az[0] += share * m0.1;
        for (k, &sev) in sevs.iter().enumerate() {
            let r = sim(&with_defect(&b, DefectKind::Damper, sev, Corner::Rl));
            let m = metric(&r);
            slip[k + 1] += share * m.0;
            az[k + 1] += share * m.1;
            if sev == 0.95 && seed == 13 {
                // That wheel's slip moves more than its neighbour's.
                assert!(m.0 - m0.0 > 2.0 * (m.2 - m0.2).abs(), "{m:?} vs {m0:?}");
                // Its wheel hops: the load, so the loaded rolling radius, so the measured speed
                // ripple at cruise (the paper: "the slip of the corresponding wheel").
                let (own, other) = (cruise_ripple(&r, idx::WHEEL_SPEED_RL), cruise_ripple(&r, idx::WHEEL_SPEED_RR));
                let (own0, other0) = (cruise_ripple(&n, idx::WHEEL_SPEED_RL), cruise_ripple(&n, idx::WHEEL_SPEED_RR));
                assert!(
                    own > 1.5 * own0 && other < 1.2 * other0,
                    "ripple {own} vs {own0}, other wheel {other} vs {other0}"
                );
                assert_signature(&n, &r, &[idx::SLIP_RL, idx::ACCEL_Z, idx::WHEEL_SPEED_RL], 1.5, "damper");
            }
        }
    }
    assert_increasing(&slip, "slip under braking");
    assert_increasing(&az, "vertical motion");
}

#[test]
fn rear_sensor_drift_moves_only_that_sensor() {
    let b = base(4, 14);
    let n = sim(&b);
    let mut dev = vec![0.0];
    for sev in [2.0, 4.0, 8.0] {
        let r = sim(&with_defect(&b, DefectKind::RearWss, sev, Corner::Rr));
        let x = win(&n, idx::WHEEL_SPEED_RR, 12.0, 19.0);
        let y = win(&r, idx::WHEEL_SPEED_RR, 12.0, 19.0);
        dev.push(mean(&x.iter().zip(&y).map(|(a, b)| (a - b).abs()).collect::<Vec<_>>()));
        let ch = changes(&n, &r);
        // A sensor fault changes no physics, except that a large drift can trip the traction
        // control, which then acts on the real vehicle.
        if sev <= 4.0 {
            for c in 0..N_CHANNELS {
                if c != idx::WHEEL_SPEED_RR && c != idx::SLIP_RR {
                    assert!(ch[c] < 0.05, "rear_wss {sev} moved {}: {}", CHANNELS[c].name, ch[c]);
                }
            }
        }
        assert_signature(&n, &r, &[idx::WHEEL_SPEED_RR, idx::SLIP_RR], 5.0, "rear_wss");
        assert!(ch[idx::SLIP_RR] > 0.3, "{}", ch[idx::SLIP_RR]);
    }
    assert_increasing(&dev, "rear sensor drift");
    assert!(dev[3] > 0.3, "{dev:?}");
}

#[test]
fn loose_front_sensor_gives_dropouts_and_spikes_on_that_sensor() {
    let b = base(5, 15);
    let n = sim(&b);
    let mut bad = vec![0usize];
    for sev in [0.3, 0.6, 1.0] {
        let r = sim(&with_defect(&b, DefectKind::FrontWss, sev, Corner::Fl));
        let x = n.channel(idx::WHEEL_SPEED_FL);
        let y = r.channel(idx::WHEEL_SPEED_FL);
        bad.push(x.iter().zip(&y).filter(|(a, b)| (*a - *b).abs() > 0.15).count());
        assert_signature(&n, &r, &[idx::WHEEL_SPEED_FL, idx::SLIP_FL], 5.0, "front_wss");
        if sev == 1.0 {
            assert!(y.iter().zip(&x).any(|(a, b)| *a == 0.0 && *b > 5.0), "no dropout at full looseness");
        }
    }
    let bf: Vec<f64> = bad.iter().map(|&b| b as f64).collect();
    assert_increasing(&bf, "faulty samples");
}

#[test]
fn shorted_cell_lowers_voltage_and_sags_more_under_load() {
    let b = base(1, 16);
    let n = sim(&b);
    let metric = |r: &SimRun| {
        // Offset at rest (first second) and extra sag at the end of the acceleration.
        let rest = mean(&win(r, idx::BATTERY_V, 0.0, 0.9));
        let load = mean(&win(r, idx::BATTERY_V, 7.0, 7.6));
        (rest, rest - load)
    };
    let (v0, s0) = metric(&n);
    let mut offset = vec![0.0];
    let mut sag = vec![s0];
    for sev in [0.4, 0.7, 1.0] {
        let r = sim(&with_defect(&b, DefectKind::Battery, sev, Corner::Fl));
        let (v, s) = metric(&r);
        offset.push(v0 - v);
        sag.push(s);
        assert_signature(&n, &r, &[idx::BATTERY_V, idx::BATTERY_I, idx::BATTERY_T], 5.0, "battery");
    }
    assert_increasing(&offset, "voltage offset");
    assert_increasing(&sag, "sag under load");
    // Full short: about one cell (3.6-4.2 V) lower.
    assert!((3.3..4.5).contains(&offset[3]), "{offset:?}");
}

/// A shorted cell must be tellable from an emptier pack: checkup runs start charged
/// ([`conditions::START_SOC`]), so at severity 0.8 the rest voltage lies at least 1.5 V below
/// that of every normal run over instances, seasons and weather (with the earlier 0.35-1.0 start
/// range defect runs reach 50.75 V and normal runs start from 47.28 V; with 0.8-1.0 the margin
/// is 1.13 V: 50.96 against 52.09 V).
#[test]
fn shorted_cell_rest_voltage_lies_below_every_normal_run() {
    let rest = |r: &SimRun| mean(&win(r, idx::BATTERY_V, 0.0, 0.9));
    let seasons = [Season::Winter, Season::Spring, Season::Summer, Season::Autumn];
    let mut lowest_normal = f64::INFINITY;
    let mut highest_defect = f64::NEG_INFINITY;
    for k in 0..24u64 {
        let mut s = base(1 + (k % 6) as u8, 500 + k);
        s.season = seasons[(k % 4) as usize];
        s.weather = if k % 3 == 0 { Weather::Wet } else { Weather::Dry };
        lowest_normal = lowest_normal.min(rest(&sim(&s)));
        let mut d = with_defect(&s, DefectKind::Battery, 0.8, Corner::Fl);
        d.seed += 1000;
        highest_defect = highest_defect.max(rest(&sim(&d)));
    }
    assert!(
        highest_defect + 1.5 < lowest_normal,
        "defect runs up to {highest_defect:.2} V, normal runs from {lowest_normal:.2} V"
    );
}

#[test]
fn ride_vibration_differs_by_less_than_half_between_track_positions() {
    // The same robot and run on each track position: the vertical acceleration's spread (ride
    // vibration) of the smoothest and the roughest position stay within a factor 1.5 (1.37
    // measured; 2.0 with the earlier roughness range), so where a run was driven does not
    // outweigh what the robot's own condition does to it.
    let by_track: Vec<f64> = (0..N_TRACKS)
        .map(|t| {
            let mut s = base(2, 41);
            s.track = t;
            std(&win(&sim(&s), idx::ACCEL_Z, 2.0, 24.0))
        })
        .collect();
    let (lo, hi) = by_track.iter().fold((f64::INFINITY, 0.0f64), |(a, b), &v| (a.min(v), b.max(v)));
    assert!(hi < 1.5 * lo, "accel_z sd by track position {by_track:?}");
    assert!(hi > 1.1 * lo, "the positions still differ: {by_track:?}");
}

#[test]
fn a_robots_standstill_brake_pressure_varies_from_run_to_run() {
    // The servo's rest position and the pads' clearance move the dead travel from run to run
    // (`brakes::DEAD_TRAVEL_RUN_SD`), so one robot's pressure at the 40 % hold before the start
    // is not one exact value: σ 0.5-1 bar over a robot's runs, against the sensor's 0.05 bar
    // noise (0.02 bar with the dead travel fixed per robot). The robots' own dead travels still
    // set them apart: robot 5's hold lies above robot 4's by ~2 bar.
    let hold = |inst: u8, seed: u64| mean(&win(&sim(&base(inst, seed)), idx::BRAKE_P_FRONT, 0.05, 0.6));
    let runs: Vec<f64> = (0..8).map(|s| hold(2, 60 + s)).collect();
    assert!((0.4..1.5).contains(&std(&runs)), "robot 2's hold pressures {runs:?}");
    assert_eq!(hold(2, 60), runs[0], "the same run holds the same pressure");
    let (r4, r5) = (
        mean(&(0..8).map(|s| hold(4, 70 + s)).collect::<Vec<_>>()),
        mean(&(0..8).map(|s| hold(5, 70 + s)).collect::<Vec<_>>()),
    );
    assert!(r5 - r4 > 1.0, "robot 4 {r4} robot 5 {r5}");
}

#[test]
fn normal_variability_across_instances_weather_seasons_and_target() {
    // Instances: the ratio of front to rear wheel speed at cruise reflects each robot's tire
    // radii; it differs between robots more than between runs of one robot.
    let ratio = |inst: u8, seed: u64| {
        let r = sim(&base(inst, seed));
        mean(&win(&r, idx::WHEEL_SPEED_FL, 14.0, 18.0)) / mean(&win(&r, idx::WHEEL_SPEED_RL, 14.0, 18.0))
    };
    let between: Vec<f64> = (1..=6).map(|i| ratio(i, 21)).collect();
    let within: Vec<f64> = (0..4).map(|s| ratio(3, 30 + s)).collect();
    assert!(std(&between) > 3.0 * std(&within), "{between:?} {within:?}");

    // Weather: rain means more slip under the firm brake (and the anti-lock working).
    let brake_slip = |w: Weather| {
        let mut s = base(2, 22);
        s.weather = w;
        let r = sim(&s);
        (idx::SLIP_FL..=idx::SLIP_RR)
            .map(|c| -win(&r, c, 19.0, 22.0).iter().cloned().fold(f64::MAX, f64::min))
            .fold(0.0, f64::max)
    };
    let (dry, rain) = (brake_slip(Weather::Dry), brake_slip(Weather::Rain));
    assert!(rain > 1.4 * dry, "dry {dry} rain {rain}");

    // Season: a cold pack sags more under the same load.
    let sag = |season: Season| {
        let mut s = base(2, 23);
        s.season = season;
        let r = sim(&s);
        let v = r.channel(idx::BATTERY_V);
        let i = r.channel(idx::BATTERY_I);
        // Resistance estimate between rest and peak current.
        let k = (0..v.len()).max_by(|&a, &b| i[a].total_cmp(&i[b])).unwrap();
        ((v[50] - v[k]) / (i[k] - i[50])) as f64
    };
    let (winter, summer) = (sag(Season::Winter), sag(Season::Summer));
    assert!(winter > 1.3 * summer, "winter {winter} summer {summer}");

    // Target: without the 110 kg target the drives need less current at cruise.
    let cruise = |target: bool| {
        let mut s = base(2, 24);
        s.target = target;
        mean(&win(&sim(&s), idx::MOTOR_I_RL, 14.0, 18.0))
    };
    assert!(cruise(false) < 0.6 * cruise(true), "{} {}", cruise(false), cruise(true));
}

#[test]
fn physics_stays_finite_for_random_specs() {
    let mut rng = stream(99, 7);
    for i in 0..40 {
        let kind = DefectKind::ALL[rng.random_range(0..DefectKind::ALL.len())];
        let trajectory = match rng.random_range(0..5) {
            0 => Trajectory::Checkup,
            1 => Trajectory::Straight { v_max_kmh: uniform(&mut rng, 5.0, 110.0) },
            2 => Trajectory::Circle { radius_m: uniform(&mut rng, 8.0, 80.0), v_kmh: uniform(&mut rng, 5.0, 80.0) },
            3 => Trajectory::Slalom {
                v_kmh: uniform(&mut rng, 5.0, 70.0),
                spacing_m: uniform(&mut rng, 8.0, 40.0),
                amplitude_m: uniform(&mut rng, 0.0, 3.0),
            },
            _ => Trajectory::StopAndGo { v_max_kmh: uniform(&mut rng, 5.0, 110.0) },
        };
        let spec = RunSpec {
            split: Split::Pretrain,
            label: Label::Unknown,
            instance: rng.random_range(1..=6),
            trajectory,
            duration_s: uniform(&mut rng, 1.0, 12.0),
            weather: Weather::ALL[rng.random_range(0..3)],
            season: Season::ALL[rng.random_range(0..4)],
            target: rng.random(),
            wear: uniform(&mut rng, 0.0, 1.0),
            track: rng.random_range(0..N_TRACKS),
            defect: (i % 3 != 0).then(|| Defect {
                kind,
                severity: uniform(&mut rng, 0.0, kind.severity_limit()),
                corner: kind.corners()[rng.random_range(0..kind.corners().len())],
            }),
            group: String::new(),
            seed: rng.random(),
        };
        let r = simulate(&spec).unwrap_or_else(|e| panic!("{spec:?}: {e}"));
        assert_eq!(r.values.len(), spec.n_steps() * N_CHANNELS);
        assert!(r.values.iter().all(|v| v.is_finite()), "{spec:?}");
        let vmax = r.channel(idx::GPS_VEL_LON).iter().cloned().fold(0.0f32, f32::max);
        assert!(vmax < 40.0, "{spec:?}: {vmax}");
    }
    let mut bad = RunSpec::checkup(1, 1);
    bad.instance = 0;
    assert!(matches!(simulate(&bad), Err(SimError::InvalidSpec { .. })));
}

/// Every heavy-rain straight of the paper preset's pre-training split, on two seeds, stays on
/// its path: with straights up to 100 km/h in heavy rain, 5 of seed 1's went into a growing
/// weave and spun (heading error 180 degrees, 15-45 m off the path; `RAIN_STRAIGHT_V_MAX_KMH`).
#[test]
fn pretraining_straights_in_heavy_rain_stay_on_their_path() {
    let mut n = 0;
    for seed in [0, 1] {
        for spec in preset_specs(Preset::Paper, seed) {
            let Trajectory::Straight { v_max_kmh } = spec.trajectory else { continue };
            if spec.weather != Weather::Rain || spec.split != Split::Pretrain {
                continue;
            }
            assert!(v_max_kmh <= 60.0, "{spec:?}");
            let r = sim(&spec);
            let worst = |c: usize| r.channel(c).iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let (heading, off) = (worst(idx::HEADING_ERR), worst(idx::PATH_DEV));
            assert!(heading < 10.0 && off < 1.0, "seed {seed}, {spec:?}: {heading} deg, {off} m off the path");
            n += 1;
        }
    }
    assert!(n >= 6, "only {n} heavy-rain straights");
}

#[test]
fn datasets_are_byte_identical_per_seed_and_files_match_memory() {
    let specs: Vec<RunSpec> =
        preset_specs(Preset::Small, 5).into_iter().filter(|s| s.split == Split::Val).take(3).collect();
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let calls = std::cell::Cell::new(0);
    let sa = write_runs(&specs, a.path(), &|d, t| {
        assert!(d <= t && t == 3);
        calls.set(calls.get() + 1);
    })
    .unwrap();
    assert_eq!(calls.get(), 3);
    write_runs(&specs, b.path(), &|_, _| {}).unwrap();
    assert_eq!(sa.runs, 3);
    let read = |d: &std::path::Path, f: &str| std::fs::read(d.join(f)).unwrap();
    assert_eq!(read(a.path(), "manifest.csv"), read(b.path(), "manifest.csv"));
    for k in 0..3 {
        let f = format!("runs/val_{k:03}.csv");
        assert_eq!(read(a.path(), &f), read(b.path(), &f), "{f}");
    }
    let manifest = String::from_utf8(read(a.path(), "manifest.csv")).unwrap();
    assert!(manifest.starts_with("path,split,label,instance,defect,severity,trajectory,weather,season,target,group"));
    assert!(manifest.lines().nth(1).unwrap().starts_with("runs/val_000.csv,val,normal,"));
    // The file holds exactly the in-memory values.
    let mem = sim(&specs[0]);
    let text = String::from_utf8(read(a.path(), "runs/val_000.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header.len(), N_CHANNELS + 1);
    assert_eq!(header[0], "time");
    for (k, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f[0].parse::<f64>().unwrap(), mem.time[k]);
        for c in 0..N_CHANNELS {
            assert_eq!(f[c + 1].parse::<f32>().unwrap(), mem.values[k * N_CHANNELS + c], "row {k} col {c}");
        }
    }
    assert_eq!(mem.time[1], 0.01);
    // Another seed gives other data; rewriting a smaller set removes stale run files.
    let mut other = specs[0].clone();
    other.seed ^= 1;
    assert_ne!(sim(&other).values, mem.values);
    write_runs(&specs[..1], a.path(), &|_, _| {}).unwrap();
    assert!(!a.path().join("runs/val_002.csv").exists());
    assert!(a.path().join("runs/val_000.csv").exists());
}

#[test]
fn stats_knn_baseline_is_informative_but_far_from_perfect_on_a_small_set() {
    let specs = preset_specs(Preset::Small, 3);
    let runs: Vec<SimRun> = specs.iter().map(sim).collect();
    let refs: Vec<&[f32]> = specs
        .iter()
        .zip(&runs)
        .filter(|(s, _)| matches!(s.split, Split::Train | Split::Knn))
        .map(|(_, r)| r.values.as_slice())
        .collect();
    let b = StatsKnn::fit(&refs, N_CHANNELS, 5).unwrap();
    let (mut scores, mut labels) = (Vec::new(), Vec::new());
    // On the paper's six defects (a stuck sensor is checkup's own addition, and whole-run
    // statistics barely see it: measured 0.49 with it on this seed).
    let paper = |s: &RunSpec| s.defect.is_none_or(|d| d.kind != DefectKind::Frozen);
    for (s, r) in specs.iter().zip(&runs).filter(|(s, _)| s.split == Split::Test && paper(s)) {
        scores.push(b.score(&r.values).unwrap());
        labels.push(s.label == Label::Anomalous);
    }
    let a = auroc(&scores, &labels).unwrap();
    assert!(a < 0.95 && a > 0.5, "small-preset stats-kNN test AUROC {a}");
}

/// The paper-preset check (slow: ~470 runs). Run with
/// `cargo test --release --lib sim::tests::paper_preset_baseline -- --ignored --nocapture`.
#[test]
#[ignore]
fn paper_preset_baseline_auroc_is_below_0_9() {
    let specs = preset_specs(Preset::Paper, 0);
    let runs: Vec<SimRun> = specs.iter().map(sim).collect();
    let refs: Vec<&[f32]> = specs
        .iter()
        .zip(&runs)
        .filter(|(s, _)| matches!(s.split, Split::Train | Split::Knn))
        .map(|(_, r)| r.values.as_slice())
        .collect();
    let b = StatsKnn::fit(&refs, N_CHANNELS, 5).unwrap();
    let (mut scores, mut labels) = (Vec::new(), Vec::new());
    for (s, r) in specs.iter().zip(&runs).filter(|(s, _)| s.split == Split::Test) {
        scores.push(b.score(&r.values).unwrap());
        labels.push(s.label == Label::Anomalous);
    }
    let a = auroc(&scores, &labels).unwrap();
    println!("paper preset, seed 0: stats-kNN test AUROC = {a:.3}");
    assert!(a < 0.9 && a > 0.5, "{a}");
}

#[test]
fn a_frozen_sensor_holds_or_drops_one_channel_from_its_onset_and_nothing_else() {
    use crate::sim::defects::{FROZEN_CHANNELS, Freeze};
    let b = base(1, 16);
    let normal = sim(&b);
    let (mut held, mut dead) = (0, 0);
    for seed in 0..12u64 {
        let mut s = with_defect(&b, DefectKind::Frozen, 0.6, Corner::Fl);
        s.seed = b.seed; // the same noise: only the stuck channel may differ
        let mut rng = crate::sim::noise::stream(seed, 1);
        let f = Freeze::new(&s, normal.time.len(), &mut rng).unwrap();
        assert!(FROZEN_CHANNELS.contains(&f.channel));
        assert_eq!(f.onset, normal.time.len() - (0.6 * normal.time.len() as f64).round() as usize);
        if f.dead { dead += 1 } else { held += 1 }
    }
    assert!(held > 0 && dead > 0, "both kinds are drawn: held {held}, dead {dead}");
    let r = sim(&with_defect(&b, DefectKind::Frozen, 0.6, Corner::Fl));
    let onset = normal.time.len() - (0.6 * normal.time.len() as f64).round() as usize;
    let differing: Vec<usize> = (0..N_CHANNELS).filter(|&c| normal.channel(c) != r.channel(c)).collect();
    assert_eq!(differing.len(), 1, "one stuck channel: {differing:?}");
    let c = differing[0];
    let (x, y) = (normal.channel(c), r.channel(c));
    assert_eq!(x[..onset], y[..onset], "unchanged before the onset");
    assert!(y[onset..].iter().all(|v| *v == y[onset]), "constant from the onset");
    assert!(y[onset] == 0.0 || y[onset] == x[onset], "dead at zero or held at the reading at onset");
    let spread = x[onset..].iter().fold((f32::MAX, f32::MIN), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
    assert!(spread.1 > spread.0, "the healthy sensor moved over that time");
    assert!(Freeze::new(&b, 10, &mut crate::sim::noise::stream(0, 1)).is_none(), "no freeze without the defect");
}
