//! Renders every report from synthetic inputs into a temp dir and reads it back as XML: the
//! page structure, one inline SVG per plot, that every SVG parses and has drawn elements,
//! escaping of hostile names, and that degenerate inputs (NaN, empty, single step) still give
//! a valid report.

use std::path::Path;

use checkup::report::{
    ChannelScore, ChannelTrace, EVAL_REPORT_FILE, EpochRecord, EvalReport, ExpectedErrorSource, RUN_REPORT_FILE,
    ReportError, RunReport, ScoreSettings, ScoredRun, TRAINING_REPORT_FILE, TrainingCurve, render_eval_report,
    render_run_report, render_training_report, write_eval_report, write_run_report, write_training_report,
};

const HOSTILE: &str = "wheel<b>&\"rr\"'";
/// Fill colour plotters writes for the highlighted (top) bars.
const TOP_FILL: &str = "#D62728";
const NORMAL_FILL: &str = "#1F77B4";

fn trace(name: &str, n: usize, s_f: f64) -> ChannelTrace {
    let time_s: Vec<f64> = (0..n).map(|i| i as f64 * 0.01).collect();
    let signal: Vec<f32> = time_s.iter().map(|t| (t * 3.0).sin() as f32).collect();
    let recon: Vec<f32> = signal.iter().map(|v| v * 0.9).collect();
    let ratio = (0..n).map(|i| if i < 10 { f32::NAN } else { 1.0 + (i % 7) as f32 }).collect();
    ChannelTrace { name: name.into(), unit: Some("deg".into()), s_f, time_s, signal, recon, ratio }
}

fn run_report(anomalous: bool) -> RunReport {
    let names = [
        ("steering_angle", "steering"),
        (HOSTILE, "wheels"),
        ("battery_voltage", "battery"),
        ("brake_pressure", "brake"),
        ("gps_velocity", "gps"),
    ];
    let scores = [2.5, 1.9, 0.9, 1.2, 0.8];
    RunReport {
        run: "run<7>&co".into(),
        model: "model \"a\"".into(),
        anomalous,
        s_sample: 1.866,
        threshold: 1.35,
        channels: names
            .iter()
            .zip(scores)
            .map(|(&(n, s), score)| ChannelScore {
                name: n.into(),
                subsystem: s.into(),
                score,
                evidence: None,
                statistics: None,
            })
            .collect(),
        top: vec![0, 1, 3],
        traces: vec![trace("steering_angle", 500, 2.5), trace(HOSTILE, 500, 1.9), trace("brake_pressure", 500, 1.2)],
        scoring: scoring(ExpectedErrorSource::Knn),
        trajectory: None,
    }
}

/// The default settings with `e_exp` from `source`.
fn scoring(source: ExpectedErrorSource) -> ScoreSettings {
    ScoreSettings { expected_error: source, ..ScoreSettings::default() }
}

/// Every `<svg>…</svg>` of a page, in order.
fn svgs(html: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = html;
    while let Some(start) = rest.find("<svg") {
        let end = rest[start..].find("</svg>").expect("unclosed svg") + start + "</svg>".len();
        out.push(&rest[start..end]);
        rest = &rest[end..];
    }
    out
}

/// Parses one SVG, checks it has drawn elements and no non-finite coordinates, and returns
/// all its text content and the number of drawn elements per fill colour.
fn check_svg(svg: &str) -> (String, Vec<(String, usize)>) {
    let doc = roxmltree::Document::parse(svg).unwrap_or_else(|e| panic!("SVG does not parse: {e}"));
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    let mut drawn = 0;
    let mut fills: Vec<(String, usize)> = Vec::new();
    let mut text = String::new();
    for n in root.descendants().filter(|n| n.is_element()) {
        for a in n.attributes() {
            assert!(
                !a.value().contains("NaN") && !a.value().contains("inf"),
                "non-finite attribute {}={:?}",
                a.name(),
                a.value()
            );
        }
        match n.tag_name().name() {
            "rect" | "line" | "polyline" | "polygon" | "circle" | "path" => {
                drawn += 1;
                if let Some(f) = n.attribute("fill").filter(|&f| f != "none") {
                    match fills.iter_mut().find(|(c, _)| c == f) {
                        Some((_, k)) => *k += 1,
                        None => fills.push((f.to_string(), 1)),
                    }
                }
            }
            "text" => {
                text.push_str(n.text().unwrap_or("").trim());
                text.push('\n');
            }
            _ => {}
        }
    }
    assert!(drawn >= 10, "only {drawn} drawn elements");
    (text, fills)
}

fn fill_count(fills: &[(String, usize)], color: &str) -> usize {
    fills.iter().find(|(c, _)| c == color).map_or(0, |(_, k)| *k)
}

/// Parses the whole page as XML and returns (title, texts of elements with `class`).
fn page(html: &str) -> (String, Vec<(String, String)>) {
    let opt = roxmltree::ParsingOptions { allow_dtd: true, ..Default::default() };
    let doc =
        roxmltree::Document::parse_with_options(html, opt).unwrap_or_else(|e| panic!("page is not well-formed: {e}"));
    let title =
        doc.descendants().find(|n| n.has_tag_name("title")).and_then(|n| n.text()).expect("no <title>").to_string();
    let classed = doc
        .descendants()
        .filter_map(|n| {
            n.attribute("class").map(|c| {
                let t: String = n.descendants().filter(|d| d.is_text()).filter_map(|d| d.text()).collect();
                (c.to_string(), t)
            })
        })
        .collect();
    (title, classed)
}

fn only_file(dir: &Path, name: &str) {
    let names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(names, vec![name.to_string()], "atomic write left other files");
}

#[test]
fn run_report_structure_plots_and_escaping() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("nested/out");
    let r = run_report(true);
    let path = write_run_report(&out, &r).unwrap();
    assert_eq!(path, out.join(RUN_REPORT_FILE));
    only_file(&out, RUN_REPORT_FILE);
    let html = std::fs::read_to_string(&path).unwrap();

    let (title, classed) = page(&html);
    assert!(title.contains("run<7>&co") && title.contains("ANOMALOUS"), "{title}");
    assert!(classed.contains(&("verdict anomalous".into(), "ANOMALOUS".into())));
    // Hostile names never reach the markup raw, neither in HTML nor in SVG text.
    assert!(!html.contains(HOSTILE) && !html.contains("run<7>"));
    assert!(
        html.contains("wheel&lt;b&gt;&amp;&quot;rr&quot;&#39;")
            || html.contains("wheel&lt;b&gt;&amp;&quot;rr&quot;&apos;")
    );
    assert!(!html.contains("<script"));

    let s = svgs(&html);
    assert_eq!(s.len(), 1 + r.traces.len(), "one svg per plot");
    let (bar_text, bar_fills) = check_svg(s[0]);
    for c in &r.channels {
        assert!(bar_text.contains(&format!("{} ({})", c.name, c.subsystem)), "{} missing", c.name);
    }
    // Exactly the top channels are red (plus the legend swatch).
    assert_eq!(fill_count(&bar_fills, TOP_FILL), r.top.len() + 1);
    // Sorted highest first: steering_angle's label comes before brake_pressure's.
    assert!(bar_text.find("steering_angle").unwrap() < bar_text.find("brake_pressure").unwrap());
    for (svg, t) in s[1..].iter().zip(&r.traces) {
        let (text, _) = check_svg(svg);
        assert!(text.contains(&t.name), "trace of {} lacks its name", t.name);
        assert!(text.contains(&format!("s_f = {:.4}", t.s_f)), "s_f not in legend: {text}");
        assert!(text.contains("time [s]"));
    }
}

#[test]
fn the_score_explanation_follows_the_expected_error_mode() {
    let with = render_run_report(&run_report(true)).unwrap();
    assert!(with.contains("r = e_rec / e_exp") && !with.contains("without the KNN"));
    let without = render_run_report(&RunReport { scoring: ScoreSettings::default(), ..run_report(true) }).unwrap();
    assert!(without.contains("without the KNN") && !without.contains("similar normal runs"));
    let channel =
        render_run_report(&RunReport { scoring: scoring(ExpectedErrorSource::Channel), ..run_report(true) }).unwrap();
    assert!(channel.contains("the channel's mean error on the normal reference runs"), "{channel}");
    assert!(!channel.contains("without the KNN") && !channel.contains("e_exp = 1"));
    // The paper's settings (the defaults) read as they always did.
    assert!(with.contains("over its 50 % worst time steps; s_sample is the mean of the top 3 s_f. r ≈ 1 is normal."));
    assert!(without.contains("over its 50 % worst time steps; s_sample is the mean of the top 3 s_f.</p>"));
}

#[test]
fn the_score_explanation_uses_the_configured_fractions() {
    for source in [ExpectedErrorSource::Knn, ExpectedErrorSource::Channel, ExpectedErrorSource::None] {
        let r = RunReport {
            top: vec![0, 1],
            scoring: ScoreSettings {
                top_time_fraction: 0.25,
                top_channels: 2,
                expected_error: source,
                ..ScoreSettings::default()
            },
            ..run_report(true)
        };
        let html = render_run_report(&r).unwrap();
        let (_, classed) = page(&html);
        let note = &classed.iter().find(|(c, _)| c == "note").expect("the score note").1;
        assert!(note.contains("its 25 % worst time steps") && note.contains("the mean of the top 2 s_f"), "{note}");
        assert!(!html.contains("top 3") && !html.contains("50 %"), "{source:?}: the defaults leak into the page");
        let (bars, _) = check_svg(svgs(&html)[0]);
        assert!(bars.contains("mean error ratio of the top 25 % steps") && bars.contains("top 2 channels"), "{bars}");
    }
    // All steps, one channel, more channels asked for than there are.
    let all = ScoreSettings {
        top_time_fraction: 1.0,
        top_channels: 1,
        expected_error: ExpectedErrorSource::None,
        ..ScoreSettings::default()
    };
    let html = render_run_report(&RunReport { top: vec![0], scoring: all, ..run_report(true) }).unwrap();
    assert!(html.contains("over all its time steps; s_sample is the highest s_f."), "{html}");
    assert!(check_svg(svgs(&html)[0]).0.contains("mean error ratio of all steps"));
    let many = ScoreSettings { top_channels: 9, top_time_fraction: 0.125, ..ScoreSettings::default() };
    let html = render_run_report(&RunReport { scoring: many, ..run_report(true) }).unwrap();
    assert!(html.contains("its 12.5 % worst time steps; s_sample is the mean of all 5 s_f."), "{html}");
    // A calibrated score says how the run score and the ranking were computed instead.
    let cal = ScoreSettings { calibrated: true, top_channels: 2, ..ScoreSettings::default() };
    let html = render_run_report(&RunReport { scoring: cal, ..run_report(true) }).unwrap();
    assert!(html.contains("z_f = |ln s_f − m_f|") && html.contains("the mean of the 2 largest z_f"), "{html}");
    assert!(html.contains("the top channels are ranked by z_f.") && !html.contains("s_stat"), "{html}");
    // With the whole-run statistics in the score, the page says so and how the channels rank.
    let stat = ScoreSettings { statistics: true, ..cal };
    let html = render_run_report(&RunReport { scoring: stat, ..run_report(true) }).unwrap();
    assert!(html.contains("the mean of the 2 largest z_f times the whole-run statistics score s_stat"), "{html}");
    assert!(html.contains("ln max(z_f, 1) + p · ln max(u_f, 1)"), "{html}");
    let plain = render_run_report(&RunReport { scoring: ScoreSettings::default(), ..run_report(true) }).unwrap();
    assert!(!plain.contains("z_f"), "an uncalibrated page does not mention z_f");
}

/// The top-channels table shows the values the ranking used: z_f and u_f columns when the
/// channels carry them, `-` for a top channel without one, neither column otherwise.
#[test]
fn the_top_table_shows_the_evidence_the_ranking_used() {
    let mut r = run_report(true);
    let top = r.top.clone();
    for (k, &i) in top.iter().enumerate() {
        r.channels[i].evidence = Some(1.5 + k as f64);
        r.channels[i].statistics = (k == 0).then_some(42.25);
    }
    let html = render_run_report(&r).unwrap();
    let table = &html[html.find("<h2>Top channels</h2>").unwrap()..html.find("<h2>All channels</h2>").unwrap()];
    assert!(table.contains("<th>z_f</th><th>u_f</th>"), "{table}");
    assert!(table.contains(">1.5000<") && table.contains(">42.2500<"), "{table}");
    assert_eq!(table.matches("<td class=\"num\">-</td>").count(), top.len() - 1, "{table}");
    let plain = render_run_report(&run_report(true)).unwrap();
    assert!(!plain.contains("<th>z_f</th>") && !plain.contains("<th>u_f</th>"));
}

#[test]
fn control_characters_in_names_give_well_formed_svg() {
    let bell = "steer\u{7}ing\u{1b}[0m";
    let mut r = run_report(true);
    r.run = "run\u{0}7".into();
    r.channels[0].name = bell.into();
    r.channels[0].subsystem = "axle\u{1}".into();
    r.traces[0].name = bell.into();
    r.traces[0].unit = Some("deg\u{2}".into());
    let html = render_run_report(&r).unwrap();
    assert!(!html.chars().any(|c| c.is_control() && !matches!(c, '\n' | '\t' | '\r')), "control character in page");
    page(&html);
    let s = svgs(&html);
    assert_eq!(s.len(), 1 + r.traces.len());
    let (bars, _) = check_svg(s[0]);
    assert!(bars.contains("steer\u{FFFD}ing\u{FFFD}[0m (axle\u{FFFD})"), "{bars}");
    assert!(bars.contains("run\u{FFFD}7"), "{bars}");
    let (trace, _) = check_svg(s[1]);
    assert!(trace.contains("steer\u{FFFD}ing\u{FFFD}[0m [deg\u{FFFD}]"), "{trace}");

    let mut runs = eval_runs();
    runs[0].group = Some("cold\u{8}wet".into());
    let e = EvalReport::from_runs("t\u{3}", "te\u{4}st", runs, 1.5);
    let html = render_eval_report(&e).unwrap();
    page(&html);
    for svg in svgs(&html) {
        check_svg(svg);
    }
    let (dist, _) = check_svg(svgs(&html)[1]);
    assert!(dist.contains("cold\u{FFFD}wet") && dist.contains("te\u{FFFD}st"), "{dist}");
}

#[test]
fn normal_verdict_and_deterministic_bytes() {
    let r = run_report(false);
    let a = render_run_report(&r).unwrap();
    let (_, classed) = page(&a);
    assert!(classed.contains(&("verdict normal".into(), "normal".into())));
    assert!(!a.contains("verdict anomalous"));
    assert_eq!(a, render_run_report(&r).unwrap());
}

#[test]
fn degenerate_run_inputs_still_give_valid_reports() {
    let dir = tempfile::tempdir().unwrap();
    let mut empty = trace("empty", 0, f64::NAN);
    empty.unit = None;
    let single = trace("single", 1, 1.0);
    let mut all_nan = trace("all_nan", 50, 1.0);
    all_nan.ratio.iter_mut().for_each(|v| *v = f32::NAN);
    all_nan.signal[3] = f32::INFINITY;
    let mut no_ratio = trace("no_ratio", 30, 1.0);
    no_ratio.ratio.clear();
    let mut constant = trace("constant", 30, 0.0);
    constant.signal.iter_mut().for_each(|v| *v = 5.0);
    constant.recon.iter_mut().for_each(|v| *v = 5.0);
    constant.ratio.iter_mut().for_each(|v| *v = 0.0);
    let cases = [
        RunReport {
            run: "no channels".into(),
            model: String::new(),
            anomalous: false,
            s_sample: f64::NAN,
            threshold: f64::NAN,
            channels: vec![],
            top: vec![],
            traces: vec![],
            scoring: ScoreSettings::default(),
            trajectory: None,
        },
        RunReport {
            s_sample: f64::INFINITY,
            threshold: 0.0,
            channels: vec![
                ChannelScore {
                    name: "nan".into(),
                    subsystem: String::new(),
                    score: f64::NAN,
                    evidence: None,
                    statistics: None,
                },
                ChannelScore {
                    name: "inf".into(),
                    subsystem: "x".into(),
                    score: f64::INFINITY,
                    evidence: None,
                    statistics: None,
                },
                ChannelScore {
                    name: "neg".into(),
                    subsystem: "x".into(),
                    score: -1.0,
                    evidence: None,
                    statistics: None,
                },
            ],
            top: vec![0, 1],
            traces: vec![empty, single, all_nan, no_ratio, constant],
            ..run_report(true)
        },
        // Scores spanning decades: log axis.
        RunReport {
            channels: (0..4)
                .map(|i| ChannelScore {
                    name: format!("c{i}"),
                    subsystem: "s".into(),
                    score: 10f64.powi(i),
                    evidence: None,
                    statistics: None,
                })
                .collect(),
            top: vec![3, 2, 1],
            traces: vec![],
            ..run_report(true)
        },
    ];
    for (k, r) in cases.iter().enumerate() {
        let out = dir.path().join(format!("case{k}"));
        let html = std::fs::read_to_string(write_run_report(&out, r).unwrap()).unwrap();
        page(&html);
        let s = svgs(&html);
        assert_eq!(s.len(), 1 + r.traces.len(), "case {k}");
        let texts: Vec<String> = s.iter().map(|svg| check_svg(svg).0).collect();
        if k == 0 {
            assert!(texts[0].contains("no channel scores"));
        }
        if k == 1 {
            assert!(texts[1].contains("no samples"));
            assert!(texts[3].contains("no scored steps"));
            assert!(texts[4].contains("no per-step error ratio"));
        }
        if k == 2 {
            assert!(texts[0].contains("log scale"), "{}", texts[0]);
        } else {
            assert!(!texts[0].contains("log scale"), "case {k}");
        }
    }
}

#[test]
fn inconsistent_run_inputs_are_errors_naming_the_culprit() {
    let mut r = run_report(true);
    r.traces[1].recon.pop();
    match render_run_report(&r) {
        Err(e @ ReportError::Trace { .. }) => {
            let m = e.to_string();
            assert!(m.contains(&format!("{HOSTILE:?}")) && m.contains("recon has 499 steps"), "{m}");
        }
        other => panic!("expected a trace error, got {other:?}"),
    }
    let mut r = run_report(true);
    r.top = vec![0, 9];
    let m = render_run_report(&r).unwrap_err().to_string();
    assert!(m.contains("index 9") && m.contains("5 channels"), "{m}");
}

#[test]
fn long_traces_are_reduced_but_keep_their_spike() {
    let mut t = trace("long", 200_000, 3.0);
    t.signal[123_457] = 40.0;
    let r = RunReport { traces: vec![t], ..run_report(true) };
    let html = render_run_report(&r).unwrap();
    let s = svgs(&html);
    assert!(s[1].len() < 400_000, "trace SVG is {} bytes", s[1].len());
    // The spike sets the y range: a label at or above 40 exists.
    let (text, _) = check_svg(s[1]);
    assert!(text.lines().any(|l| l.parse::<f64>().is_ok_and(|v| v >= 40.0)), "{text}");
}

fn eval_runs() -> Vec<ScoredRun> {
    let mut runs = Vec::new();
    for g in 0..4 {
        for k in 0..5 {
            let anomalous = g >= 2;
            runs.push(ScoredRun {
                name: format!("g{g}r{k}"),
                group: Some(if g == 3 { "<cold> & wet".to_string() } else { format!("group {g}") }),
                anomalous: Some(anomalous),
                score: if anomalous { 2.0 + k as f64 } else { 0.8 + 0.1 * k as f64 },
            });
        }
    }
    // A misclassified normal run and a misclassified anomalous one, an unlabelled run, one
    // without group, a NaN score.
    runs[0].score = 1.6;
    runs[10].score = 1.4;
    runs.push(ScoredRun { name: "extra".into(), group: None, anomalous: None, score: 1.0 });
    runs.push(ScoredRun {
        name: "broken".into(),
        group: Some("group 0".into()),
        anomalous: Some(false),
        score: f64::NAN,
    });
    runs
}

#[test]
fn eval_report_distribution_roc_and_table() {
    let dir = tempfile::tempdir().unwrap();
    let r = EvalReport::from_runs("model <x> on test", "test", eval_runs(), 1.5);
    // 10 normal and 10 anomalous finite scores; only the pair (1.4 anomalous, 1.6 normal) is
    // ordered wrongly: 99 of 100 pairs.
    assert_eq!(r.auroc, Some(0.99));
    let path = write_eval_report(dir.path(), &r).unwrap();
    assert_eq!(path, dir.path().join(EVAL_REPORT_FILE));
    only_file(dir.path(), EVAL_REPORT_FILE);
    let html = std::fs::read_to_string(path).unwrap();
    let (title, classed) = page(&html);
    assert_eq!(title, "model <x> on test");
    assert!(!html.contains("<cold>") && !html.contains("<x>"));
    // Highlighted: the groups with a false alarm or a miss (group table, plot order), then the
    // misclassified runs' rows, and only they (highest score first).
    let hl: Vec<&String> = classed.iter().filter(|(c, _)| c == "hl").map(|(_, t)| t).collect();
    assert_eq!(hl.len(), 4, "{hl:?}");
    // group 0: 5 finite labelled runs (the NaN one is not counted), no defect, 1 false alarm;
    // group 2: 4 of 5 defects detected.
    assert_eq!(hl[0].as_str(), "group 05-1 / 5");
    assert_eq!(hl[1].as_str(), "group 254 / 5-", "no normal run: no false-alarm fraction");
    assert!(hl[2].starts_with("g0r0") && hl[3].starts_with("g2r0"), "{hl:?}");
    let groups = r.group_rows();
    assert_eq!(
        groups.iter().map(|g| g.name.as_str()).collect::<Vec<_>>(),
        ["group 0", "group 1", "group 2", "<cold> & wet"]
    );
    assert_eq!((groups[3].runs, groups[3].anomalous, groups[3].detected, groups[3].false_alarms), (5, 5, 5, 0));
    assert!(html.contains("<h2>Detections and false alarms</h2>") && !html.contains("Per robot instance"));
    assert!(html.contains("1 run(s) with a non-finite score are not drawn"));

    let s = svgs(&html);
    assert_eq!(s.len(), 2, "ROC and distribution");
    let (roc_text, _) = check_svg(s[0]);
    assert!(roc_text.contains("AUROC = 0.990"), "{roc_text}");
    let (dist_text, fills) = check_svg(s[1]);
    for g in ["group 0 (6)", "group 1 (5)", "group 2 (5)", "<cold> & wet (5)", "(no group) (1)"] {
        assert!(dist_text.contains(g), "{g} missing in {dist_text}");
    }
    assert!(dist_text.contains("threshold τ = 1.5000"));
    assert!(!dist_text.contains("log scale"));
    // Normal runs are blue dots: the 10 drawn ones plus the legend's.
    assert_eq!(fill_count(&fills, NORMAL_FILL), 10 + 1);
    // Group rows follow manifest order, "(no group)" last.
    let pos = |g: &str| dist_text.find(g).unwrap();
    assert!(pos("group 0") < pos("group 1") && pos("<cold>") < pos("(no group)"));
}

#[test]
fn eval_scores_spanning_decades_use_a_log_axis_and_one_class_has_no_roc() {
    let mut runs = eval_runs();
    runs.retain(|r| r.score.is_finite());
    runs[19].score = 900.0;
    let r = EvalReport::from_runs("t", "test", runs, 1.5);
    let html = render_eval_report(&r).unwrap();
    let (text, _) = check_svg(svgs(&html)[1]);
    assert!(text.contains("log scale"));

    let normal: Vec<ScoredRun> = eval_runs().into_iter().filter(|r| r.anomalous == Some(false)).collect();
    let r = EvalReport::from_runs("only normal", "knn", normal, 1.5);
    assert!(r.roc.is_empty() && r.auroc.is_none());
    let html = render_eval_report(&r).unwrap();
    let s = svgs(&html);
    let (roc_text, _) = check_svg(s[0]);
    assert!(roc_text.contains("AUROC = n/a") && roc_text.contains("ROC undefined"));
    check_svg(s[1]);

    let empty = EvalReport::from_runs("empty", "test", vec![], 1.0);
    let html = render_eval_report(&empty).unwrap();
    page(&html);
    assert!(check_svg(svgs(&html)[1]).0.contains("no runs"));
}

fn epochs(n: usize, with_auroc: bool) -> Vec<EpochRecord> {
    (1..=n)
        .map(|e| EpochRecord {
            epoch: e,
            train_recon: 1.0 / e as f64,
            train_kl: 0.001 * e as f64,
            train_loss: 1.0 / e as f64 + 0.0004 * e as f64,
            holdout_loss: Some(1.2 / e as f64 + 0.01 * e as f64),
            val_auroc: (with_auroc && e % 2 == 0).then_some(0.5 + 0.01 * e as f64),
            seconds: 1.5,
        })
        .collect()
}

#[test]
fn eval_and_training_reports_are_deterministic() {
    let r = EvalReport::from_runs("model on test", "test", eval_runs(), 1.5);
    assert_eq!(render_eval_report(&r).unwrap(), render_eval_report(&r.clone()).unwrap());
    let c = TrainingCurve::from_epochs(epochs(12, true));
    assert_eq!(render_training_report(&c).unwrap(), render_training_report(&c.clone()).unwrap());
}

#[test]
fn training_report_marks_the_best_epoch() {
    let dir = tempfile::tempdir().unwrap();
    let curve = TrainingCurve::from_epochs(epochs(30, true));
    // 1.2/e + 0.01 e is least at e = 11.
    assert_eq!(curve.best_epoch, Some(11));
    let path = write_training_report(dir.path(), &curve).unwrap();
    assert_eq!(path, dir.path().join(TRAINING_REPORT_FILE));
    let html = std::fs::read_to_string(path).unwrap();
    let (_, classed) = page(&html);
    assert!(classed.iter().any(|(c, t)| c == "hl" && t.starts_with("11")));
    let s = svgs(&html);
    assert_eq!(s.len(), 2, "losses and validation AUROC");
    let (loss_text, _) = check_svg(s[0]);
    assert!(loss_text.contains("best epoch 11") && loss_text.contains("hold-out loss"));
    assert!(loss_text.contains("(log)"), "losses span decades: {loss_text}");
    check_svg(s[1]);

    // No AUROC recorded: one plot only; no epochs at all: still a page.
    let html = std::fs::read_to_string(
        write_training_report(dir.path(), &TrainingCurve::from_epochs(epochs(3, false))).unwrap(),
    )
    .unwrap();
    assert_eq!(svgs(&html).len(), 1);
    let empty = TrainingCurve { epochs: vec![], best_epoch: Some(4) };
    let html = std::fs::read_to_string(write_training_report(dir.path(), &empty).unwrap()).unwrap();
    page(&html);
    let s = svgs(&html);
    assert_eq!(s.len(), 1);
    assert!(check_svg(s[0]).0.contains("no epochs recorded"));
    assert!(html.contains("best epoch 4 (not in the record)"));
}
