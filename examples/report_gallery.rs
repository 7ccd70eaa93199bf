//! Writes sample reports from synthetic inputs so that a person can look at them:
//!
//! ```text
//! cargo run --example report_gallery -- [OUT_DIR]     # default target/report-gallery
//! ```
//!
//! `OUT_DIR/run_anomalous/report.html` (a steering defect), `run_normal/report.html` (with a
//! hostile channel name, a NaN score, a constant and a single-step trace),
//! `eval/eval_report.html` (20 groups of 5 runs, log score axis), `training/training_report.html`
//! and `training/losses.csv`. Deterministic: the same bytes on every run.

use std::f64::consts::PI;
use std::path::PathBuf;

use checkup::metrics::RocPoint;
use checkup::report::{
    ChannelScore, ChannelTrace, EpochRecord, EvalReport, ExpectedErrorSource, RunReport, ScoreSettings, ScoredRun,
    TrainingCurve, write_eval_report, write_losses_csv, write_run_report, write_training_report,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const CHANNELS: [(&str, &str, &str); 34] = [
    ("wheel_speed_fl", "wheels", "m/s"),
    ("wheel_speed_fr", "wheels", "m/s"),
    ("wheel_speed_rl", "wheels", "m/s"),
    ("wheel_speed_rr", "wheels", "m/s"),
    ("slip_fl", "wheels", ""),
    ("slip_fr", "wheels", ""),
    ("slip_rl", "wheels", ""),
    ("slip_rr", "wheels", ""),
    ("gps_velocity", "gps", "m/s"),
    ("gps_accel_x", "gps", "m/s²"),
    ("gps_accel_y", "gps", "m/s²"),
    ("gps_accel_z", "gps", "m/s²"),
    ("gps_heading", "gps", "deg"),
    ("gps_yaw_rate", "gps", "deg/s"),
    ("brake_pressure_front", "brake", "bar"),
    ("brake_pressure_rear", "brake", "bar"),
    ("brake_servo_position", "brake", "mm"),
    ("brake_servo_current", "brake", "A"),
    ("battery_voltage", "battery", "V"),
    ("battery_current", "battery", "A"),
    ("battery_soc", "battery", "%"),
    ("battery_temperature", "battery", "°C"),
    ("cell_voltage_min", "battery", "V"),
    ("cell_voltage_max", "battery", "V"),
    ("steering_angle", "steering", "deg"),
    ("steering_servo_position", "steering", "deg"),
    ("steering_servo_current", "steering", "A"),
    ("steering_angle_desired", "control", "deg"),
    ("velocity_desired", "control", "m/s"),
    ("motor_torque_left", "drive", "N·m"),
    ("motor_torque_right", "drive", "N·m"),
    ("motor_speed_left", "drive", "rpm"),
    ("motor_speed_right", "drive", "rpm"),
    ("damper_pressure", "chassis", "bar"),
];

fn channel_scores(rng: &mut ChaCha8Rng, boosts: &[(usize, f64)]) -> Vec<ChannelScore> {
    let noise = Normal::new(1.0, 0.12).expect("valid normal");
    CHANNELS
        .iter()
        .enumerate()
        .map(|(i, (name, sub, _))| {
            let base: f64 = noise.sample(rng);
            let boost = boosts.iter().find(|b| b.0 == i).map_or(0.0, |b| b.1);
            ChannelScore {
                name: name.to_string(),
                subsystem: sub.to_string(),
                score: base.abs() + boost,
                evidence: None,
                statistics: None,
            }
        })
        .collect()
}

fn top3(ch: &[ChannelScore]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..ch.len()).filter(|&i| ch[i].score.is_finite()).collect();
    idx.sort_by(|&a, &b| ch[b].score.total_cmp(&ch[a].score));
    idx.truncate(3);
    idx
}

/// A 25 s checkup-run at 100 Hz of one channel: slalom-like signal, a reconstruction that
/// misses the defect (an offset that sets in at `defect_from` seconds), and the ratio of
/// actual to expected error, NaN over the first window (stateless mode, W = 100).
fn trace(rng: &mut ChaCha8Rng, name: &str, unit: &str, s_f: f64, defect_from: f64) -> ChannelTrace {
    let n = 2500;
    let noise = Normal::new(0.0, 0.15).expect("valid normal");
    let mut time_s = Vec::with_capacity(n);
    let (mut signal, mut recon, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let t = i as f64 / 100.0;
        let clean = 12.0 * (2.0 * PI * t / 6.0).sin() * (1.0 - (-t / 3.0).exp());
        let defect = if t > defect_from {
            3.0 * (2.0 * PI * t * 1.5).sin().signum() * ((t - defect_from) / 4.0).min(1.0)
        } else {
            0.0
        };
        let sig = clean + defect + noise.sample(rng);
        let rec = clean + 0.3 * noise.sample(rng);
        let e_rec = (sig - rec).powi(2);
        let e_exp = 0.05 + 0.02 * rng.random::<f64>();
        time_s.push(t);
        signal.push(sig as f32);
        recon.push(rec as f32);
        ratio.push(if i < 99 { f32::NAN } else { (e_rec / e_exp) as f32 });
    }
    ChannelTrace {
        name: name.to_string(),
        unit: (!unit.is_empty()).then(|| unit.to_string()),
        s_f,
        time_s,
        signal,
        recon,
        ratio,
    }
}

fn run_reports(out: &std::path::Path, rng: &mut ChaCha8Rng) -> Result<(), Box<dyn std::error::Error>> {
    // A steering defect (play in steering): the steering channels and a slip lead.
    let channels = channel_scores(rng, &[(24, 1.6), (25, 1.2), (6, 0.7)]);
    let top = top3(&channels);
    let s_sample = top.iter().map(|&i| channels[i].score).sum::<f64>() / 3.0;
    let traces = top
        .iter()
        .map(|&i| {
            let (name, _, unit) = CHANNELS[i];
            trace(rng, name, unit, channels[i].score, 9.0)
        })
        .collect();
    let r = RunReport {
        run: "ufo3_2025-03-14_checkup_07".into(),
        model: "models/stl_ps_ft.ckpt".into(),
        anomalous: s_sample > 1.35,
        s_sample,
        threshold: 1.35,
        channels,
        top,
        traces,
        scoring: ScoreSettings { expected_error: ExpectedErrorSource::Knn, ..ScoreSettings::default() },
        trajectory: None,
    };
    println!("{}", write_run_report(&out.join("run_anomalous"), &r)?.display());

    // A normal run with awkward inputs: markup in names, a NaN score, a constant trace, a
    // single-step trace and one without ratios.
    let mut channels = channel_scores(rng, &[]);
    channels[3].name = "wheel<speed> & \"rr\"".into();
    channels[5].score = f64::NAN;
    let top = top3(&channels);
    let s_sample = top.iter().map(|&i| channels[i].score).sum::<f64>() / 3.0;
    let mut constant = trace(rng, "battery_voltage", "V", 0.91, f64::INFINITY);
    constant.signal.iter_mut().for_each(|v| *v = 48.2);
    constant.recon.iter_mut().for_each(|v| *v = 48.2);
    let single = ChannelTrace {
        name: "one step <only>".into(),
        unit: None,
        s_f: 1.0,
        time_s: vec![0.0],
        signal: vec![1.0],
        recon: vec![1.1],
        ratio: vec![f32::NAN],
    };
    let mut no_ratio = trace(rng, "gps_velocity", "m/s", 1.02, f64::INFINITY);
    no_ratio.ratio.clear();
    let r = RunReport {
        run: "ufo1_<normal> & 'quoted'".into(),
        model: "models/stl_ps_ft.ckpt".into(),
        anomalous: false,
        s_sample,
        threshold: 1.35,
        channels,
        top,
        traces: vec![constant, single, no_ratio],
        scoring: ScoreSettings::default(),
        trajectory: None,
    };
    println!("{}", write_run_report(&out.join("run_normal"), &r)?.display());
    Ok(())
}

fn eval_report(out: &std::path::Path, rng: &mut ChaCha8Rng) -> Result<(), Box<dyn std::error::Error>> {
    // The paper's test set layout: batches of five runs recorded under similar conditions.
    let defects = [
        ("steering", 1.5),
        ("tire", 2.2),
        ("damper", 1.8),
        ("rear wheel speed drift", 6.0),
        ("front wheel speed loose", 3.5),
        ("battery cell short", 150.0),
    ];
    let noise = Normal::new(0.0, 0.12).expect("valid normal");
    let mut runs = Vec::new();
    for g in 0..20 {
        let instance = g % 5 + 1;
        let (group, label, level) = if g < 10 {
            (format!("UFO {instance}, normal, batch {g}"), false, 1.0)
        } else {
            let (d, level) = defects[g % defects.len()];
            (format!("UFO {instance}, {d}"), true, level)
        };
        for k in 0..5 {
            let score = level * (1.0f64 + noise.sample(rng)).max(0.3) + if label { 0.0 } else { 0.05 * k as f64 };
            runs.push(ScoredRun {
                name: format!("run_{g:02}_{k}"),
                group: Some(group.clone()),
                anomalous: Some(label),
                score,
            });
        }
    }
    runs.push(ScoredRun { name: "unlabelled_extra".into(), group: None, anomalous: None, score: 1.1 });
    let r = EvalReport::from_runs("stl_ps_ft on the test split", "test", runs, 1.35);
    println!("{}", write_eval_report(&out.join("eval"), &r)?.display());
    // The degenerate case: one class only, so no ROC.
    let one_class = EvalReport {
        roc: Vec::<RocPoint>::new(),
        ..EvalReport::from_runs(
            "normal runs only",
            "knn",
            (0..4)
                .map(|i| ScoredRun {
                    name: format!("n{i}"),
                    group: None,
                    anomalous: Some(false),
                    score: 0.9 + 0.05 * i as f64,
                })
                .collect(),
            1.35,
        )
    };
    println!("{}", write_eval_report(&out.join("eval_one_class"), &one_class)?.display());
    Ok(())
}

fn training(out: &std::path::Path, rng: &mut ChaCha8Rng) -> Result<(), Box<dyn std::error::Error>> {
    let epochs: Vec<EpochRecord> = (1..=40)
        .map(|e| {
            let x = e as f64;
            let recon = 0.05 + 0.9 * (-x / 6.0).exp() + 0.005 * rng.random::<f64>();
            let kl = 0.02 * (1.0 - (-x / 4.0).exp()) + 0.001;
            let holdout = 0.08 + 0.9 * (-x / 6.5).exp() + 0.0008 * (x - 22.0).max(0.0).powi(2);
            EpochRecord {
                epoch: e,
                train_recon: recon,
                train_kl: kl,
                train_loss: recon + 0.372 * kl,
                holdout_loss: Some(holdout),
                val_auroc: (e % 2 == 0).then(|| (0.5 + 0.4 * (1.0 - (-x / 8.0).exp())).min(1.0)),
                seconds: 2.0 + 0.2 * rng.random::<f64>(),
            }
        })
        .collect();
    let curve = TrainingCurve::from_epochs(epochs);
    let dir = out.join("training");
    println!("{}", write_training_report(&dir, &curve)?.display());
    write_losses_csv(&dir.join("losses.csv"), &curve)?;
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args().nth(1).map(PathBuf::from).unwrap_or_else(|| PathBuf::from("target/report-gallery"));
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    run_reports(&out, &mut rng)?;
    eval_report(&out, &mut rng)?;
    training(&out, &mut rng)?;
    Ok(())
}
