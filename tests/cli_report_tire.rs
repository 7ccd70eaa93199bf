//! The paper's observation for real tire defects, on the simulator: the report of a run with a
//! worn tire names that wheel's slip/speed or the vertical acceleration among the top channels.

mod common;

use common::{checkup, stderr};

#[test]
fn tire_defect_report_points_at_that_wheel() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("sim");
    let o = checkup(&["simulate", "--preset", "small", "--seed", "0", "--out", data.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    // The most severe tire defect of the test split, and its wheel.
    let manifest = std::fs::read_to_string(data.join("manifest.csv")).unwrap();
    let header: Vec<&str> = manifest.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (path, corner) = manifest
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|r| r[col("split")] == "test" && r[col("defect")] == "tire")
        .max_by(|a, b| a[col("severity")].parse::<f64>().unwrap().total_cmp(&b[col("severity")].parse().unwrap()))
        .map(|r| (r[col("path")].to_string(), r[col("corner")].to_string()))
        .expect("the small preset has tire defects in test");
    // A small model: a few seconds of training is enough to see the wheel's ripple.
    let model = tmp.path().join("m.checkup");
    let o = checkup(&[
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
        "-q",
        "--set",
        "model.hidden=32",
        "--set",
        "train.max_epochs=10",
        "--set",
        "train.max_windows_per_epoch=4000",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report = tmp.path().join("report");
    let run = data.join(&path);
    let o = checkup(&[
        "score",
        "--model",
        model.to_str().unwrap(),
        "--json",
        "--top",
        "3",
        "--report",
        report.to_str().unwrap(),
        run.to_str().unwrap(),
    ]);
    assert!(o.status.code() == Some(0) || o.status.code() == Some(1), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let top: Vec<String> =
        v[0]["top_channels"].as_array().unwrap().iter().map(|c| c["channel"].as_str().unwrap().to_string()).collect();
    let wheel = [format!("slip_{corner}"), format!("wheel_speed_{corner}_mps"), "accel_z_mps2".to_string()];
    let hit =
        top.iter().find(|c| wheel.contains(c)).unwrap_or_else(|| panic!("tire on {corner}: top channels {top:?}"));
    // The HTML report shows that channel with its subsystem, from the simulator's channels.csv.
    let subsystem = if hit == "accel_z_mps2" { "IMU".to_string() } else { format!("wheel {}", corner.to_uppercase()) };
    let listed = v[0]["top_channels"].as_array().unwrap().iter().find(|c| c["channel"] == hit.as_str()).unwrap();
    assert_eq!(listed["subsystem"], subsystem.as_str(), "{listed}");
    let html = std::fs::read_to_string(report.join("report.html")).unwrap();
    assert!(html.contains(&format!("{hit} ({subsystem})")), "report does not show {hit} ({subsystem})");
    // Its top-channels table has the evidence the ranking used, as `score` printed it.
    assert!(html.contains("<th>z_f</th><th>u_f</th>"), "the report's top table lacks z_f / u_f");
    let u = listed["u_f"].as_f64().expect("the default score has u_f");
    assert!(html.contains(&format!(">{u:.4}<")) || html.contains(&format!(">{u:.3e}<")), "u_f {u} not in the report");
}
