//! Channel metadata of a data set that is not simulated, end to end through the CLI: training
//! stores the folder's `channels.csv` in the bundle, `checkup score` names each top channel's
//! subsystem in its JSON (the root-cause hint) and its HTML report, and the report explains the
//! score with the settings the model was trained with. A bad `channels.csv` stops training
//! with an error naming the file and line.

mod common;

use std::collections::BTreeMap;

use checkup::bundle::Bundle;
use common::*;

const CHANNELS_CSV: &str = "name,unit,subsystem,description\na,deg,steering,\"wheel angle, front\"\nb,V,battery,\n";

#[test]
fn subsystems_and_score_settings_come_from_the_model() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    std::fs::write(data.join("channels.csv"), CHANNELS_CSV).unwrap();
    let model = d.path().join("m.checkup");
    train(&data, &model, &["--set", "score.top_channels=2", "--set", "score.top_time_fraction=0.25"]);
    let info = Bundle::load(&model).unwrap().header.channel_info;
    assert_eq!(info.subsystem("a"), Some("steering"));
    assert_eq!(info.unit("b"), Some("V"));
    assert!(info.get("c").is_none(), "c is not in channels.csv");

    let run = d.path().join("anom.csv");
    std::fs::write(&run, run_csv(102, true, 160)).unwrap();
    let rep = d.path().join("rep");
    let o = checkup(&[
        "score",
        "--model",
        model.to_str().unwrap(),
        "--json",
        "--report",
        rep.to_str().unwrap(),
        run.to_str().unwrap(),
    ]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", stderr(&o)));
    let subsystems: BTreeMap<&str, &str> = j[0]["top_channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["channel"].as_str().unwrap(), c["subsystem"].as_str().unwrap()))
        .collect();
    assert_eq!(subsystems, BTreeMap::from([("a", "steering"), ("b", "battery"), ("c", "-")]));

    let html = std::fs::read_to_string(rep.join("report.html")).unwrap();
    assert!(html.contains("a (steering)") && html.contains("b (battery)"), "bar labels lack subsystems");
    assert!(html.contains("<td>steering</td>") || html.contains("<td>battery</td>"), "top table lacks subsystems");
    assert!(html.contains("its 25 % worst time steps") && html.contains("the mean of the top 2 s_f"));
    assert!(!html.contains("top 3") && !html.contains("50 %"));
}

#[test]
fn a_bad_channel_table_stops_training_naming_file_and_line() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    let train_with = |extra: &[&str]| {
        let mut args = strings(&["train", "--data", data.to_str().unwrap(), "--out", model.to_str().unwrap(), "-q"]);
        args.extend(tiny_sets());
        args.extend(strings(extra));
        checkup_s(&args)
    };
    for (text, line, what) in [
        ("name,unit,subsystem,description\na,deg,steering,\nwheel_x,m/s,wheels,\n", 3, "unknown channel `wheel_x`"),
        ("name,unit\na,deg,steering\n", 2, "expected 2 fields, found 3"),
        ("name,units\na,deg\n", 1, "unknown column `units`"),
    ] {
        std::fs::write(data.join("channels.csv"), text).unwrap();
        let o = train_with(&[]);
        assert_eq!(o.status.code(), Some(2), "{text:?}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains(&format!("channels.csv, line {line}")) && e.contains(what), "{text:?}: {e}");
        assert!(!model.exists());
    }
    // A channel selection: rows of the columns it leaves out are still checked, not refused.
    std::fs::write(data.join("channels.csv"), CHANNELS_CSV).unwrap();
    let o = train_with(&["--set", "data.channels=[\"b\", \"c\"]"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let info = Bundle::load(&model).unwrap().header.channel_info;
    assert_eq!(info.entries().iter().map(|e| e.name.as_str()).collect::<Vec<_>>(), ["b"]);
}
