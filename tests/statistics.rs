//! The whole-run statistics in the run score (`score.statistics_weight`, `src/statistics.rs`):
//! stored in the bundle, combined as `s_seq * s_stat^p` with the power balanced by the two
//! scores' spreads over their reference runs, the same in `watch` as in batch scoring, and absent
//! from bundles written before them.

mod common;

use checkup::bundle::Bundle;
use checkup::calibration::Calibration;
use checkup::dataset::{Dataset, LoadOptions, Split};
use checkup::detector::Detector;
use checkup::statistics::{RunMoments, StatisticsReference, combine};
use checkup::watch::IncrementalScore;
use common::*;

fn trained() -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &["--set", "model.ensemble=2"]);
    (d, data, model)
}

#[test]
fn the_run_score_is_the_sequence_score_times_the_statistics_score_to_the_balanced_power() {
    let (_d, data, model) = trained();
    let det = Detector::load(&model).unwrap();
    assert_eq!(det.config().score.statistics_weight, 1.0, "the default");
    // The bundle's statistics are those of the train and knn runs.
    let ds = Dataset::load(&data, &LoadOptions::default()).unwrap();
    let mut idx = ds.indices(Split::Train);
    idx.extend(ds.indices(Split::Knn));
    let f = ds.channels.len();
    let own = StatisticsReference::fit(
        &idx.iter().map(|&i| RunMoments::of(&ds.runs[i].values, f)).collect::<Vec<_>>(),
        det.config().score.statistics_spread,
    );
    assert_eq!(det.bundle.header.statistics, own);
    assert_eq!(own.as_ref().map(|s| s.runs), Some(9));
    // `score.statistics_spread = "tail"` (as `evaluate --set` re-fits it): the same runs' fit
    // with the tail spread, every spread at least the MAD one.
    let mut tail = Detector::load(&model).unwrap();
    tail.set_score_overrides(&["score.statistics_spread=tail"]).unwrap();
    tail.calibrate(&ds).unwrap();
    let moments: Vec<RunMoments> = idx.iter().map(|&i| RunMoments::of(&ds.runs[i].values, f)).collect();
    let tail_fit = StatisticsReference::fit(&moments, checkup::statistics::StatisticsSpread::Tail).unwrap();
    assert_eq!(tail.bundle.header.statistics.as_ref(), Some(&tail_fit));
    let mad = own.as_ref().unwrap();
    assert!(tail_fit.spread.iter().zip(&mad.spread).all(|(t, m)| t >= m));

    // Member i's power p_i = b_i / d: b_i the spread of ln s_seq over member i's reference runs
    // (each scored from its stored s_f), d the spread of ln s_stat over the train and knn runs,
    // both computed here from the definitions (a robust spread of logs), not by the library.
    let spread = |mut l: Vec<f64>| {
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            let n = v.len();
            if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
        };
        let c = med(&mut l);
        let mut dev: Vec<f64> = l.iter().map(|v| (v - c).abs()).collect();
        1.4826 * med(&mut dev)
    };
    let st = own.as_ref().unwrap();
    let d = spread(
        idx.iter().map(|&i| st.score(&RunMoments::of(&ds.runs[i].values, f), 3).unwrap().max(1e-6).ln()).collect(),
    );
    let members = det.bundle.members();
    assert_eq!(members.len(), 2);
    for (m, &p) in members.iter().zip(det.statistics_powers()) {
        let r = m.calibration.unwrap();
        let b = spread(
            r.s_f
                .chunks_exact(f)
                .map(|s_f| {
                    let mut z = r.evidence(s_f);
                    z.sort_by(|a, b| b.total_cmp(a));
                    (z[..3].iter().sum::<f64>() / 3.0).max(1e-6).ln()
                })
                .collect(),
        );
        assert!(b > 0.0 && d > 0.0 && (p - b / d).abs() <= 1e-12 * p, "p {p} vs b / d = {b} / {d}");
        assert!(r.score_spread(3, Calibration::None).is_some());
    }
    let mut fixed = Detector::load(&model).unwrap();
    fixed.set_score_overrides(&["score.statistics_balance=fixed", "score.statistics_weight=0.15"]).unwrap();
    assert_eq!(fixed.statistics_powers(), &[0.15, 0.15], "fixed: the weight itself");

    // `evaluate` reports the powers: in the JSON (exactly), in the table, and not where the run
    // score has no statistics.
    let (m, d) = (model.to_str().unwrap(), data.to_str().unwrap());
    let o = checkup(&["evaluate", "--model", m, "--data", d, "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let reported: Vec<f64> = v["statistics_powers"].as_array().unwrap().iter().map(|p| p.as_f64().unwrap()).collect();
    assert_eq!(reported, det.statistics_powers());
    let o = checkup(&["evaluate", "--model", m, "--data", d]);
    assert!(stdout(&o).contains("statistics power p (s_seq * s_stat^p), per member: "), "{}", stdout(&o));
    let o = checkup(&["evaluate", "--model", m, "--data", d, "--json", "--set", "score.statistics_weight=0"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v.get("statistics_powers").is_none(), "no statistics, no powers");

    // A single model's run score is its sequence score times s_stat^p (an ensemble's is the mean
    // of its members' such scores: tests/ensemble.rs).
    let single = model.with_file_name("single.checkup");
    train(&data, &single, &["--set", "model.ensemble=1"]);
    let det1 = Detector::load(&single).unwrap();
    let p = det1.statistics_powers()[0];
    let mut seq_only = Detector::load(&single).unwrap();
    seq_only.set_score_overrides(&["score.statistics_weight=0"]).unwrap();
    for i in ds.indices(Split::Test) {
        let v = &ds.runs[i].values;
        let a = det1.analyze_values(v).unwrap().score;
        let s_stat = a.statistics.expect("a statistics score");
        let seq = seq_only.analyze_values(v).unwrap().score;
        assert_eq!(seq.statistics, None);
        assert_eq!((seq.attribution.as_ref(), seq.channel_statistics.as_ref()), (None, None));
        // The top channels are ranked by each channel's share in both scores: ln max(z_f, 1) +
        // p ln max(u_f, 1), u_f the channel's largest statistics evidence, computed here from
        // the bundle's statistics reference.
        let z = seq.evidence.as_ref().expect("calibrated");
        let cells = own.as_ref().unwrap().evidence(&RunMoments::of(v, f));
        let u: Vec<f64> = cells.chunks_exact(cells.len() / f).map(|c| c.iter().copied().fold(0.0, f64::max)).collect();
        assert_eq!(a.channel_statistics.as_ref(), Some(&u));
        let key: Vec<f64> = z.iter().zip(&u).map(|(z, u)| z.max(1.0).ln() + p * u.max(1.0).ln()).collect();
        assert_eq!(a.attribution.as_ref(), Some(&key));
        let mut order: Vec<usize> = (0..f).collect();
        order.sort_by(|&i, &j| key[j].total_cmp(&key[i]).then(i.cmp(&j)));
        assert_eq!(a.top_channels, order[..3]);
        let want = combine(seq.s_sample, s_stat, p);
        assert!((a.s_sample - want).abs() <= 1e-12 * want, "{} vs {want}", a.s_sample);
    }

    // A run shifted by 20 of channel b's spreads for its whole length: its statistics score
    // rises far above the normal runs'.
    let normal = &ds.runs[ds.indices(Split::Test)[0]].values;
    let sd = {
        let b: Vec<f64> = normal.chunks_exact(f).map(|r| r[1] as f64).collect();
        let m = b.iter().sum::<f64>() / b.len() as f64;
        (b.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / b.len() as f64).sqrt()
    };
    let mut shifted = normal.clone();
    shifted.chunks_exact_mut(f).for_each(|r| r[1] += (20.0 * sd) as f32);
    let s_normal = det.analyze_values(normal).unwrap().score.statistics.unwrap();
    let s_shift = det.analyze_values(&shifted).unwrap().score.statistics.unwrap();
    assert!(s_shift > 5.0 * s_normal, "{s_shift} vs {s_normal}");
}

#[test]
fn watch_keeps_the_statistics_and_ends_on_the_batch_score() {
    let (_d, data, model) = trained();
    let det = Detector::load(&model).unwrap();
    let ds = Dataset::load(&data, &LoadOptions::default()).unwrap();
    let v = &ds.runs[ds.indices(Split::Test)[4]].values;
    let f = ds.channels.len();
    let mut w = IncrementalScore::new(&det);
    for rows in v.chunks(7 * f) {
        w.push(rows).unwrap();
    }
    let live = w.score().unwrap().unwrap();
    let batch = det.analyze_values(v).unwrap().score;
    assert_eq!(live.statistics, batch.statistics, "the same moments, row by row");
    assert!(live.statistics.is_some());
    let rel = (live.s_sample - batch.s_sample).abs() / batch.s_sample;
    assert!(rel < 1e-5, "watch {} vs batch {}", live.s_sample, batch.s_sample);
}

#[test]
fn a_bundle_without_statistics_scores_the_sequence_model_alone_and_evaluate_adds_them() {
    let (d, data, model) = trained();
    let mut b = Bundle::load(&model).unwrap();
    b.header.statistics = None; // as written before the statistics existed
    let old = d.path().join("old.checkup");
    b.save(&old).unwrap();
    let det_old = Detector::load(&old).unwrap();
    assert_eq!(det_old.statistics_powers(), &[1.0, 1.0], "nothing to balance: the weight itself");
    let mut seq_only = Detector::load(&model).unwrap();
    seq_only.set_score_overrides(&["score.statistics_weight=0"]).unwrap();
    let ds = Dataset::load(&data, &LoadOptions::default()).unwrap();
    let v = &ds.runs[ds.indices(Split::Val)[3]].values;
    let a = det_old.analyze_values(v).unwrap().score;
    assert_eq!(a.statistics, None);
    assert_eq!(a.s_sample, seq_only.analyze_values(v).unwrap().score.s_sample);

    // A bundle written before the roughness and the balanced power: four statistics per channel,
    // no reference runs' statistics, its configuration's w = 0.15. It scores as it did then:
    // s_seq * s_stat^0.15 on the four statistics.
    let mut b = Bundle::load(&model).unwrap();
    let st = b.header.statistics.as_mut().unwrap();
    let keep4 = |v: &[f64]| v.chunks_exact(5).flat_map(|c| c[..4].to_vec()).collect::<Vec<f64>>();
    st.per_channel = 4;
    st.centre = keep4(&st.centre);
    st.spread = keep4(&st.spread);
    st.reference.clear();
    b.header.config.score.statistics_weight = 0.15;
    let four = d.path().join("four.checkup");
    b.save(&four).unwrap();
    let det4 = Detector::load(&four).unwrap();
    assert_eq!(det4.statistics_powers(), &[0.15, 0.15]);
    let a4 = det4.analyze_values(v).unwrap().score;
    let s4 = b.header.statistics.as_ref().unwrap().score(&RunMoments::of(v, ds.channels.len()), 3).unwrap();
    assert_eq!(a4.statistics, Some(s4));
    let want = combine(seq_only.analyze_values(v).unwrap().score.s_sample, s4, 0.15);
    assert!((a4.s_sample - want).abs() <= 1e-12 * want);

    // `score --json` reports the statistics score beside the run score.
    let run = data.join("runs/val_3.csv");
    let o = checkup(&["score", "--model", model.to_str().unwrap(), run.to_str().unwrap(), "--json"]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", stderr(&o)));
    let full = Detector::load(&model).unwrap().analyze_values(v).unwrap().score;
    assert_eq!(j[0]["statistics"].as_f64(), full.statistics);
    assert_eq!(j[0]["s_sample"].as_f64(), Some(full.s_sample));

    // `evaluate --set score.statistics_weight=...` rebuilds them from the data set.
    let o = checkup(&[
        "evaluate",
        "--model",
        old.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--set",
        "score.statistics_weight=0.5",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("threshold re-chosen on val"), "{}", stderr(&o));
    let o = checkup(&[
        "evaluate",
        "--model",
        old.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--set",
        "score.statistics_weight=11",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("score.statistics_weight") && stderr(&o).contains("in [0, 10]"), "{}", stderr(&o));
}

#[test]
fn a_channel_that_holds_one_value_is_named_and_raises_the_score() {
    let (_d, data, model) = trained();
    let det = Detector::load(&model).unwrap();
    assert!(det.config().score.stuck_sensor, "the default");
    let ds = Dataset::load(&data, &LoadOptions::default()).unwrap();
    let f = ds.channels.len();
    let normal = ds.runs[ds.indices(Split::Test)[1]].values.clone();
    // Channel c (index 2) frozen at its reading at step 40 for the rest of the run.
    let mut frozen = normal.clone();
    let held = frozen[40 * f + 2];
    frozen.chunks_exact_mut(f).skip(40).for_each(|r| r[2] = held);
    let a = det.analyze_values(&frozen).unwrap().score;
    let n = det.analyze_values(&normal).unwrap().score;
    assert_eq!(a.top_channels[0], 2, "the stuck channel leads: {:?}", a.evidence);
    // h = 120 / 160 = 0.75 against reference runs that hold a value for a few steps at most.
    let st = det.bundle.header.statistics.as_ref().unwrap();
    let u = st.stuck_evidence(&RunMoments::of(&frozen, f)).unwrap()[2];
    assert!(u > 10.0, "{u}");
    assert!(a.evidence.as_ref().unwrap()[2] >= u.ln_1p() - 1e-12, "max(z, ln(1 + u))");
    assert!(a.s_sample > n.s_sample, "{} vs {}", a.s_sample, n.s_sample);

    let mut off = Detector::load(&model).unwrap();
    off.set_score_overrides(&["score.stuck_sensor=false"]).unwrap();
    let b = off.analyze_values(&frozen).unwrap().score;
    assert!(b.s_sample < a.s_sample && b.evidence.as_ref().unwrap()[2] < u.ln_1p());
    // watch sees it too.
    let mut w = IncrementalScore::new(&det);
    for rows in frozen.chunks(11 * f) {
        w.push(rows).unwrap();
    }
    let live = w.score().unwrap().unwrap();
    assert_eq!(live.top_channels[0], 2);
    assert!((live.s_sample - a.s_sample).abs() / a.s_sample < 1e-5);
}
