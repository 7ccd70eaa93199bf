//! `checkup train --pretrained PT_MODEL`: the ft strategy fine-tuned from a pt model equals the
//! ft model trained from scratch, and a pre-trained model that does not fit is refused (exit 2,
//! the file and the keys named).

mod common;

use checkup::bundle::Bundle;
use common::*;

#[test]
fn finetuning_a_pt_model_gives_the_ft_model_bit_for_bit() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), true);
    let (pt, ft, ftp) = (d.path().join("pt.checkup"), d.path().join("ft.checkup"), d.path().join("ftp.checkup"));
    // Two members, so the second member's pre-training is taken from the bundle's member list.
    let two = ["--set", "model.ensemble=2", "--set", "train.scaler=pretrain"];
    train(&data, &pt, &[&two[..], &["--set", "train.strategy=pt"]].concat());
    train(&data, &ft, &[&two[..], &["--set", "train.strategy=ft"]].concat());
    let ptp = pt.display().to_string();
    train(&data, &ftp, &[&two[..], &["--set", "train.strategy=ft", "--pretrained", &ptp]].concat());
    let (a, b, p) = (Bundle::load(&ft).unwrap(), Bundle::load(&ftp).unwrap(), Bundle::load(&pt).unwrap());
    assert_eq!(a.model.params, b.model.params);
    assert_eq!(a.more.len(), 1);
    assert_eq!(a.more[0].model.params, b.more[0].model.params);
    assert_ne!(a.more[0].model.params, p.more[0].model.params, "the second member was fine-tuned");
    assert_eq!(a.reference.errors(), b.reference.errors());
    assert_eq!(a.header.threshold, b.header.threshold);
    // Both phases are recorded, the pre-training's from the pt model.
    let names: Vec<&str> = b.header.phases.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, a.header.phases.iter().map(|p| p.name.as_str()).collect::<Vec<_>>());
    assert_eq!(b.header.phases[0].history.len(), p.header.phases[0].history.len());
    assert_eq!(b.header.members[0].phases.len(), 2);
    for (x, y) in b.header.phases.iter().zip(&a.header.phases) {
        let losses = |ph: &checkup::bundle::TrainingPhase| ph.history.iter().map(|e| e.train_loss).collect::<Vec<_>>();
        assert_eq!(losses(x), losses(y));
    }
    assert!(b.header.provenance.training_seconds >= p.header.provenance.training_seconds);
    let run = data.join("runs/test_4.csv");
    let (sa, sb) = (
        stdout(&checkup(&["score", "--model", ft.to_str().unwrap(), "--json", run.to_str().unwrap()])),
        stdout(&checkup(&["score", "--model", ftp.to_str().unwrap(), "--json", run.to_str().unwrap()])),
    );
    assert!(sa.contains("s_sample"), "{sa}");
    assert_eq!(sa.replace(ft.to_str().unwrap(), ""), sb.replace(ftp.to_str().unwrap(), ""));
}

#[test]
fn a_pretrained_model_that_does_not_fit_is_refused_with_exit_2() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), true);
    let (pt, std_model) = (d.path().join("pt.checkup"), d.path().join("std.checkup"));
    train(&data, &pt, &["--set", "train.strategy=pt"]);
    train(&data, &std_model, &[]);
    let out = d.path().join("out.checkup");
    let attempt = |model: &std::path::Path, extra: &[&str]| {
        let mut args = strings(&["train", "--data", data.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q"]);
        args.extend(tiny_sets());
        args.extend(strings(extra));
        args.extend(strings(&["--pretrained", model.to_str().unwrap()]));
        let o = checkup_s(&args);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains(model.to_str().unwrap()), "{}", stderr(&o));
        stderr(&o)
    };
    let e = attempt(&pt, &["--set", "train.strategy=std"]);
    assert!(e.contains("train.strategy = \"ft\""), "{e}");
    let e = attempt(&std_model, &["--set", "train.strategy=ft"]);
    assert!(e.contains("not \"pt\""), "{e}");
    let e = attempt(&pt, &["--set", "train.strategy=ft", "--set", "model.hidden=12", "--set", "train.lr=0.01"]);
    assert!(e.contains("model.hidden = 12 / 8") && e.contains("train.lr = 0.01 / 0.001"), "{e}");
    let e = attempt(&d.path().join("missing.checkup"), &["--set", "train.strategy=ft"]);
    assert!(e.contains("missing.checkup"), "{e}");
    assert!(!out.exists(), "no model is written when fine-tuning is refused");
}

#[test]
fn a_pt_model_fine_tunes_on_a_data_set_without_a_pretrain_split() {
    // The fleet case: pre-trained on one data set's unlabelled runs, fine-tuned on another's
    // normal runs, which has no pretrain split of its own.
    let d = tempfile::tempdir().unwrap();
    let fleet = write_dataset(&d.path().join("fleet"), true);
    let robot = write_dataset(&d.path().join("robot"), false);
    let (pt, ft) = (d.path().join("pt.checkup"), d.path().join("ft.checkup"));
    train(&fleet, &pt, &["--set", "train.strategy=pt"]);
    let mut args = strings(&["train", "--data", robot.to_str().unwrap(), "--out", ft.to_str().unwrap()]);
    args.extend(tiny_sets());
    args.extend(strings(&["--set", "train.strategy=ft", "--pretrained", pt.to_str().unwrap()]));
    let o = checkup_s(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("pre-trained on another data set"), "{}", stderr(&o));
    assert!(stderr(&o).contains("fine-tuning rehearses nothing"), "{}", stderr(&o));
    let (p, f) = (Bundle::load(&pt).unwrap(), Bundle::load(&ft).unwrap());
    assert_eq!(f.header.scaler, p.header.scaler, "the pre-training's units are kept");
    assert_eq!(f.header.phases[0], p.header.phases[0]);
    assert_ne!(f.model.params, p.model.params);
}

#[test]
fn the_finetuning_keys_change_the_finetuning_phase_alone() {
    // `train.finetune_max_epochs` caps the fine-tuning phase and `train.finetune_lr` is its
    // learning rate; the pre-training is the same, and a pt model fine-tunes with either
    // (they are not among the keys that must agree).
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), true);
    let (pt, ft, slow) = (d.path().join("pt.checkup"), d.path().join("ft.checkup"), d.path().join("slow.checkup"));
    let base = ["--set", "train.max_epochs=4", "--set", "train.patience=10"];
    train(&data, &pt, &[&base[..], &["--set", "train.strategy=pt"]].concat());
    let ptp = pt.display().to_string();
    // Fine-tunes `pt` into `out` with the extra settings `sets`.
    let finetune = |out: &std::path::Path, sets: &[&str]| {
        train(&data, out, &[&base[..], &["--set", "train.strategy=ft"], sets, &["--pretrained", &ptp]].concat())
    };
    finetune(&ft, &["--set", "train.finetune_max_epochs=2"]);
    finetune(&slow, &["--set", "train.finetune_lr=1e-5"]);
    let (p, f, s) = (Bundle::load(&pt).unwrap(), Bundle::load(&ft).unwrap(), Bundle::load(&slow).unwrap());
    assert_eq!(f.header.phases[0], p.header.phases[0]);
    assert_eq!(p.header.phases[0].history.len(), 4, "pre-training keeps train.max_epochs");
    assert_eq!(f.header.phases[1].name, "finetune");
    assert_eq!(f.header.phases[1].history.len(), 2, "fine-tuning stops at train.finetune_max_epochs");
    assert_eq!(s.header.phases[1].history.len(), 4, "0 = train.max_epochs");
    // A learning rate of 1e-5 moves the weights far less than the default 1e-3 in as many steps.
    let dist = |a: &Bundle| {
        a.model.params.iter().zip(&p.model.params).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>().sqrt()
    };
    let fast = d.path().join("fast.checkup");
    finetune(&fast, &[]);
    let fast = Bundle::load(&fast).unwrap();
    assert!(dist(&s) > 0.0 && dist(&s) < 0.1 * dist(&fast), "{} against {}", dist(&s), dist(&fast));
}

#[test]
fn finetuning_rehearses_the_pretrain_runs_where_asked() {
    // `train.finetune_rehearsal` mixes pretrain windows into each stateless fine-tuning epoch
    // (0.25 by default, 0 under `--preset paper`): a pt model fine-tunes with it (it is not among
    // the keys that must agree), the pre-training is the same, and the fine-tuned weights differ
    // from plain fine-tuning's. Stateful fine-tuning trains on whole labelled runs alone.
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), true);
    let path = |name: &str| d.path().join(name);
    let (pt, plain, rehearsed, default) =
        (path("pt.checkup"), path("plain.checkup"), path("rehearsed.checkup"), path("default.checkup"));
    train(&data, &pt, &["--set", "train.strategy=pt"]);
    let ptp = pt.display().to_string();
    let ft = ["--set", "train.strategy=ft", "--pretrained", &ptp];
    train(&data, &plain, &[&ft[..], &["--set", "train.finetune_rehearsal=0"]].concat());
    train(&data, &rehearsed, &[&ft[..], &["--set", "train.finetune_rehearsal=0.5"]].concat());
    train(&data, &default, &ft);
    let load = |p: &std::path::Path| Bundle::load(p).unwrap();
    let (p, a, b, c) = (load(&pt), load(&plain), load(&rehearsed), load(&default));
    assert_eq!(b.header.phases[0], p.header.phases[0]);
    assert_ne!(a.model.params, b.model.params, "rehearsal changes the fine-tuning");
    assert_ne!(a.model.params, c.model.params, "the default rehearses");
    assert_ne!(b.model.params, c.model.params, "0.25 is not 0.5");
    assert_eq!(b.header.config.train.finetune_rehearsal, 0.5);
    assert_eq!(c.header.config.train.finetune_rehearsal, 0.25);
    let paper = checkup::config::Config::from_layers(Some("paper"), None, &[] as &[&str]).unwrap();
    assert_eq!(paper.train.finetune_rehearsal, 0.0, "the paper fine-tunes on the labelled runs alone");
    // Stateful: the share leaves the model as it is, bit for bit.
    let stateful = |out: &std::path::Path, share: &str| {
        let share = format!("train.finetune_rehearsal={share}");
        train(&data, out, &["--set", "model.mode=stateful", "--set", "train.strategy=ft", "--set", &share]);
        load(out)
    };
    let (s0, s5) = (stateful(&path("s0.checkup"), "0"), stateful(&path("s5.checkup"), "0.5"));
    assert_eq!(s0.model.params, s5.model.params);
}
