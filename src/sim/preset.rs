//! Dataset presets: the paper's protocol (`paper`, ~470 runs) and a scaled-down copy for tests
//! and the demo (`small`).
//!
//! | split | paper | small | content |
//! |---|---|---|---|
//! | pretrain | 250 | 20 | label `unknown`; all six instances, all trajectories, 15-50 s (small: 10-20 s), ~15 % carry a defect |
//! | train | 66 | 12 | normal checkup runs of instances 2 and 4 right after maintenance (wear <= 0.05), all seasons, dry/wet |
//! | knn | 20 | 6 | normal checkup runs of instances 1 and 3 in normal operation (wear 0.25-0.5), all seasons, dry/wet |
//! | val | 30 (15/15) | 10 (5/5) | instances 1-3; defects steering and tire only |
//! | test | 105 (50/55) | 34 (20/14) | instances 1-5, all six defects and a stuck sensor (`frozen`, checkup's own) in groups of five runs at one severity each (small: two runs ramping from milder to more severe), all seasons and weathers, including one normal run in heavy rain and one without target (never seen in train) |
//!
//! Labelled splits come in groups of runs recorded under the same conditions (same instance,
//! weather, season, track, target; the defect and its wheel too), as the paper's test set does;
//! the manifest's `group` names them (`i3-rain-winter`, `i2-dry-summer-tire`, ...).

use super::SimError;
use super::noise::{mix64, stream, uniform};
use super::spec::{
    CHECKUP_DURATION_S, Defect, DefectKind, Label, N_TRACKS, RunSpec, Season, Split, Trajectory, Weather,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

/// A named dataset layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// The paper's sizes.
    Paper,
    /// Same structure, scaled down for tests and `checkup demo`.
    Small,
}

impl Preset {
    pub fn as_str(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Small => "small",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Preset {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "paper" => Ok(Preset::Paper),
            "small" => Ok(Preset::Small),
            _ => Err(SimError::InvalidSpec {
                field: "preset",
                reason: format!("unknown preset {s:?}; expected paper or small"),
            }),
        }
    }
}

/// Conditions shared by a group of runs.
#[derive(Debug, Clone, Copy)]
struct Cond {
    instance: u8,
    weather: Weather,
    season: Season,
    target: bool,
    track: u8,
}

struct Builder {
    rng: ChaCha8Rng,
    seed: u64,
    specs: Vec<RunSpec>,
    groups: BTreeMap<String, usize>,
}

impl Builder {
    fn run_seed(&self) -> u64 {
        mix64(self.seed ^ mix64(0xD5_0000 + self.specs.len() as u64))
    }

    fn pick<T: Copy>(&mut self, xs: &[T]) -> T {
        xs[self.rng.random_range(0..xs.len())]
    }

    fn weighted<T: Copy>(&mut self, xs: &[(T, f64)]) -> T {
        let total: f64 = xs.iter().map(|x| x.1).sum();
        let mut u = uniform(&mut self.rng, 0.0, total);
        for &(x, w) in xs {
            if u < w {
                return x;
            }
            u -= w;
        }
        xs[xs.len() - 1].0
    }

    /// A unique group label for `c` (and the defect, for anomalous groups).
    fn group_label(&mut self, c: &Cond, defect: Option<DefectKind>) -> String {
        let mut g = format!("i{}-{}-{}", c.instance, c.weather, c.season);
        if !c.target {
            g.push_str("-notarget");
        }
        if let Some(d) = defect {
            g.push('-');
            g.push_str(d.as_str());
        }
        let n = self.groups.entry(g.clone()).or_insert(0);
        *n += 1;
        if *n > 1 {
            g = format!("{g}-{n}");
        }
        g
    }

    #[allow(clippy::too_many_arguments)]
    fn push(
        &mut self,
        split: Split,
        label: Label,
        c: &Cond,
        trajectory: Trajectory,
        duration_s: f64,
        wear: f64,
        defect: Option<Defect>,
        group: &str,
    ) {
        let seed = self.run_seed();
        self.specs.push(RunSpec {
            split,
            label,
            instance: c.instance,
            trajectory,
            duration_s,
            weather: c.weather,
            season: c.season,
            target: c.target,
            wear,
            track: c.track,
            defect,
            group: group.to_string(),
            seed,
        });
    }

    fn cond(&mut self, instances: &[u8], weathers: &[(Weather, f64)], seasons: &[Season]) -> Cond {
        Cond {
            instance: self.pick(instances),
            weather: self.weighted(weathers),
            season: self.pick(seasons),
            target: true,
            track: self.rng.random_range(0..N_TRACKS),
        }
    }

    /// A group of `n` normal checkup runs under `c`, wear drawn from `wear`.
    fn normal_group(&mut self, split: Split, c: Cond, n: usize, wear: (f64, f64)) {
        let g = self.group_label(&c, None);
        for _ in 0..n {
            let w = uniform(&mut self.rng, wear.0, wear.1);
            self.push(split, Label::Normal, &c, Trajectory::Checkup, CHECKUP_DURATION_S, w, None, &g);
        }
    }

    /// A group of `n` checkup runs with defect `kind` at severities spread over `sev`.
    fn defect_group(&mut self, split: Split, c: Cond, n: usize, kind: DefectKind, sev: (f64, f64)) {
        let corner = self.pick(kind.corners());
        let g = self.group_label(&c, Some(kind));
        for j in 0..n {
            let f = if n > 1 { j as f64 / (n - 1) as f64 } else { 1.0 };
            let severity = round3(sev.0 + f * (sev.1 - sev.0));
            let w = uniform(&mut self.rng, 0.1, 0.5);
            let d = Defect { kind, severity, corner };
            self.push(split, Label::Anomalous, &c, Trajectory::Checkup, CHECKUP_DURATION_S, w, Some(d), &g);
        }
    }
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

const DRY_WET: &[(Weather, f64)] = &[(Weather::Dry, 0.7), (Weather::Wet, 0.3)];
const ANY_WEATHER: &[(Weather, f64)] = &[(Weather::Dry, 0.55), (Weather::Wet, 0.3), (Weather::Rain, 0.15)];

/// The run specs of `preset` with dataset seed `seed`, in file order (pretrain, train, knn,
/// val, test).
pub fn preset_specs(preset: Preset, seed: u64) -> Vec<RunSpec> {
    let mut b = Builder { rng: stream(seed, 0x9E5E7), seed, specs: Vec::new(), groups: BTreeMap::new() };
    let small = preset == Preset::Small;
    let n_pre = if small { 20 } else { 250 };
    for _ in 0..n_pre {
        pretrain_run(&mut b, small);
    }
    // Train: instances 2 and 4 right after maintenance. Maintenance happens all year, so the
    // train runs span the seasons and dry/wet roads: a detector trained on one season only
    // flags every summer run (measured: test AUROC below 0.5 on the small preset when train was
    // winter/spring only and most test normals came from other seasons and heavy rain).
    let n_train = if small { 12 } else { 66 };
    let per_group = if small { 3 } else { 6 };
    let mut left = n_train;
    let mut inst_i = 0;
    while left > 0 {
        let n = per_group.min(left);
        let mut c = b.cond(&[2], DRY_WET, Season::ALL);
        c.instance = [2, 4][inst_i % 2];
        c.season = Season::ALL[inst_i % Season::ALL.len()];
        c.track = b.rng.random_range(0..3);
        inst_i += 1;
        b.normal_group(Split::Train, c, n, (0.0, 0.05));
        left -= n;
    }
    // KNN: instances 1 and 3 in normal operation.
    let n_knn = if small { 6 } else { 20 };
    let per_group = if small { 3 } else { 5 };
    for g in 0..n_knn / per_group {
        let mut c = b.cond(&[1], DRY_WET, Season::ALL);
        c.instance = [1, 3][g % 2];
        b.normal_group(Split::Knn, c, per_group, (0.25, 0.5));
    }
    // Validation: instances 1-3, steering and tire defects only.
    let (n_val_groups, per_group) = if small { (1, 5) } else { (3, 5) };
    for g in 0..n_val_groups {
        let mut c = b.cond(&[1, 2, 3], DRY_WET, Season::ALL);
        c.instance = (g % 3) as u8 + 1;
        b.normal_group(Split::Val, c, per_group, (0.1, 0.5));
    }
    if small {
        // The paper preset's ranges, from its mildest (the 0.8 mm play, a 0.5 mm tire): the
        // threshold lies between the val normals and the mildest val defect, so a val set of
        // severe defects alone set it far above the normal runs, above the test split's novel
        // defects (the demo missed its most severe battery run on seeds 0 and 4 with 1.2-2.0
        // mm and 1.0-1.6 mm; README, "The simulator").
        let c = b.cond(&[1, 2, 3], DRY_WET, Season::ALL);
        b.defect_group(Split::Val, c, 3, DefectKind::Steering, (0.8, 2.0));
        let c = b.cond(&[1, 2, 3], DRY_WET, Season::ALL);
        b.defect_group(Split::Val, c, 2, DefectKind::Tire, (0.5, 1.6));
    } else {
        let c = b.cond(&[1, 2, 3], DRY_WET, Season::ALL);
        b.defect_group(Split::Val, c, 5, DefectKind::Steering, (0.8, 2.0));
        let c = b.cond(&[1, 2, 3], DRY_WET, Season::ALL);
        b.defect_group(Split::Val, c, 5, DefectKind::Tire, (0.5, 1.6));
        let c = b.cond(&[1, 2, 3], DRY_WET, Season::ALL);
        let kind = b.pick(&[DefectKind::Steering, DefectKind::Tire]);
        let r = kind.severity_range();
        b.defect_group(Split::Val, c, 5, kind, r);
    }
    // Test: instances 1-5 over the year.
    test_split(&mut b, small);
    b.specs
}

/// Top speed of a pre-training straight run, km/h (drawn from 30 up to this).
const STRAIGHT_V_MAX_KMH: f64 = 100.0;

/// Top speed of a pre-training straight run in heavy rain, km/h (drawn from 30 up to this). Tests
/// at speed are driven on dry or wet roads (Euro NCAP's AEB protocols require a dry surface); in
/// standing water the rear-driven robot is at its grip limit already when it accelerates: with the
/// full range, 5 of the paper preset's 250 pre-training runs on seed 1 (and 1 on seed 0), all
/// heavy-rain straights at 72-96 km/h, went into a growing weave on the straight and spun (heading
/// error 180 degrees, 15-45 m off the path). A spun run is no test a robot's log would hold, and
/// those few runs alone set the pre-training scaler's spread of heading error, path deviation and
/// lateral GPS velocity, 10-30 times that of a checkup run (README, "The simulator").
const RAIN_STRAIGHT_V_MAX_KMH: f64 = 60.0;

fn pretrain_run(b: &mut Builder, small: bool) {
    let c = Cond {
        instance: b.rng.random_range(1..=6),
        weather: b.weighted(ANY_WEATHER),
        season: b.pick(Season::ALL),
        target: uniform(&mut b.rng, 0.0, 1.0) < 0.8,
        track: b.rng.random_range(0..N_TRACKS),
    };
    let kind = b.weighted(&[(0u8, 0.2), (1, 0.25), (2, 0.15), (3, 0.15), (4, 0.25)]);
    let (lo, hi) = if small { (10.0, 20.0) } else { (15.0, 50.0) };
    let dur = (uniform(&mut b.rng, lo, hi) * 10.0).round() / 10.0;
    let r = &mut b.rng;
    let (traj, dur) = match kind {
        0 => (Trajectory::Checkup, CHECKUP_DURATION_S),
        1 => {
            // One draw in every weather, so heavy rain changes this run alone and not the draws
            // of the runs after it.
            let v_max = if c.weather == Weather::Rain { RAIN_STRAIGHT_V_MAX_KMH } else { STRAIGHT_V_MAX_KMH };
            (Trajectory::Straight { v_max_kmh: round3(uniform(r, 30.0, v_max)) }, dur)
        }
        2 => {
            let radius_m = round3(uniform(r, 15.0, 60.0));
            let a_y = uniform(r, 1.0, 3.5);
            let v_kmh = round3(((a_y * radius_m).sqrt() * 3.6).min(60.0));
            (Trajectory::Circle { radius_m, v_kmh }, dur)
        }
        3 => (
            Trajectory::Slalom {
                v_kmh: round3(uniform(r, 15.0, 40.0)),
                spacing_m: round3(uniform(r, 12.0, 30.0)),
                amplitude_m: round3(uniform(r, 0.5, 1.5)),
            },
            dur,
        ),
        _ => (Trajectory::StopAndGo { v_max_kmh: round3(uniform(r, 20.0, 60.0)) }, dur),
    };
    let wear = uniform(&mut b.rng, 0.0, 0.8);
    let defect = if uniform(&mut b.rng, 0.0, 1.0) < 0.15 {
        let kind = b.pick(DefectKind::PAPER);
        let (lo, hi) = kind.severity_range();
        Some(Defect { kind, severity: round3(uniform(&mut b.rng, lo, hi)), corner: b.pick(kind.corners()) })
    } else {
        None
    };
    // Pre-training runs are not grouped into sessions: the group is just the condition.
    let mut g = format!("i{}-{}-{}", c.instance, c.weather, c.season);
    if !c.target {
        g.push_str("-notarget");
    }
    b.push(Split::Pretrain, Label::Unknown, &c, traj, dur, wear, defect, &g);
}

/// How the last run of a normal test group is driven: as the others, or in heavy rain or without
/// the target (then as a group of its own).
#[derive(Debug, Clone, Copy)]
enum LastRun {
    Same,
    HeavyRain,
    NoTarget,
}

/// An anomalous test group: defect, severity range, instance, weather, season.
type AnomalousGroup = (DefectKind, (f64, f64), u8, Weather, Season);

fn test_split(b: &mut Builder, small: bool) {
    use Season::*;
    use Weather::*;
    let cond = |instance, weather, season, target, b: &mut Builder| Cond {
        instance,
        weather,
        season,
        target,
        track: b.rng.random_range(0..N_TRACKS),
    };
    // Normal groups: (instance, weather, season, last run), the same ten in both presets (the
    // small one has fewer runs per group). Heavy rain and no target are never in train; as in
    // the paper, where such normal runs are classified as anomalies, one run of each stays in
    // test: the last run of a wet group's day, driven after the rain set in, and the last of a
    // dry one's, driven without the target, each split off as its own group. One each, not a
    // group of five: a normal run scored above every defect costs 1/50 of test AUROC, so the
    // paper's 0.961 leaves room for at most two, and two groups of five would cap any score
    // that flags them, as the paper's does, near 0.80 (README, "The simulator").
    let normal: &[(u8, Weather, Season, LastRun)] = &[
        (1, Dry, Summer, LastRun::Same),
        (2, Wet, Autumn, LastRun::Same),
        (3, Dry, Winter, LastRun::Same),
        (4, Wet, Autumn, LastRun::HeavyRain),
        (5, Dry, Spring, LastRun::Same),
        (1, Wet, Winter, LastRun::Same),
        (2, Dry, Summer, LastRun::NoTarget),
        (3, Wet, Spring, LastRun::Same),
        (4, Dry, Summer, LastRun::Same),
        (5, Wet, Winter, LastRun::Same),
    ];
    let per_group = if small { 2 } else { 5 };
    for &(i, w, s, last) in normal {
        let c = cond(i, w, s, true, b);
        let odd = match last {
            LastRun::Same => None,
            LastRun::HeavyRain => Some(Cond { weather: Rain, ..c }),
            LastRun::NoTarget => Some(Cond { target: false, ..c }),
        };
        match odd {
            Some(odd) => {
                b.normal_group(Split::Test, c, per_group - 1, (0.1, 0.6));
                b.normal_group(Split::Test, odd, 1, (0.1, 0.6));
            }
            None => b.normal_group(Split::Test, c, per_group, (0.1, 0.6)),
        }
    }
    // Anomalous groups: (defect, severity range, instance, weather, season).
    let anomalous: &[AnomalousGroup] = if small {
        &[
            (DefectKind::Steering, (1.4, 2.0), 1, Dry, Spring),
            (DefectKind::Tire, (1.0, 1.6), 2, Wet, Summer),
            (DefectKind::Damper, (0.8, 0.95), 3, Dry, Autumn),
            (DefectKind::RearWss, (5.0, 8.0), 4, Dry, Winter),
            (DefectKind::FrontWss, (0.7, 1.0), 5, Wet, Spring),
            (DefectKind::Battery, (0.8, 1.0), 1, Dry, Summer),
            (DefectKind::Frozen, (0.5, 0.8), 2, Dry, Autumn),
        ]
    } else {
        // The paper's test groups are "batches of five samples recorded under similar
        // conditions", and "tests conducted under similar conditions lead to similar anomaly
        // scores": a defect induced once and driven five times. So each group here holds one
        // severity, and severity varies between a defect's two groups, as the paper's steering
        // play does (0.8 mm missed, 1.6 mm found). The others lie in the middle of a mild-to-
        // severe range for their group, e.g. tire 0.4-0.8 and 1.0-1.6 mm (README, "The
        // simulator": one severity per test group). The small preset ramps each group from
        // milder to more severe, so that the demo shows the most severe run of each type.
        &[
            (DefectKind::Steering, (0.8, 0.8), 1, Dry, Spring),
            (DefectKind::Steering, (1.6, 1.6), 1, Dry, Spring),
            (DefectKind::Tire, (0.6, 0.6), 2, Wet, Summer),
            (DefectKind::Tire, (1.3, 1.3), 3, Dry, Autumn),
            (DefectKind::Damper, (0.625, 0.625), 4, Dry, Spring),
            (DefectKind::Damper, (0.875, 0.875), 5, Wet, Winter),
            (DefectKind::RearWss, (4.75, 4.75), 2, Dry, Winter),
            (DefectKind::FrontWss, (0.65, 0.65), 3, Wet, Summer),
            (DefectKind::Battery, (0.55, 0.55), 4, Dry, Autumn),
            (DefectKind::Battery, (0.875, 0.875), 5, Dry, Summer),
            // Checkup's own addition to the paper's test set: a stuck sensor.
            (DefectKind::Frozen, (0.5, 0.5), 3, Dry, Autumn),
        ]
    };
    let per_group = if small { 2 } else { 5 };
    for &(kind, sev, i, w, s) in anomalous {
        let c = cond(i, w, s, true, b);
        b.defect_group(Split::Test, c, per_group, kind, sev);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(specs: &[RunSpec], split: Split, label: Label) -> usize {
        specs.iter().filter(|s| s.split == split && s.label == label).count()
    }

    #[test]
    fn paper_preset_has_the_paper_sizes_and_composition() {
        let s = preset_specs(Preset::Paper, 42);
        assert_eq!(count(&s, Split::Pretrain, Label::Unknown), 250);
        assert_eq!(count(&s, Split::Train, Label::Normal), 66);
        assert_eq!(count(&s, Split::Knn, Label::Normal), 20);
        assert_eq!(count(&s, Split::Val, Label::Normal), 15);
        assert_eq!(count(&s, Split::Val, Label::Anomalous), 15);
        assert_eq!(count(&s, Split::Test, Label::Normal), 50);
        assert_eq!(count(&s, Split::Test, Label::Anomalous), 55, "the paper's 50 and 5 stuck-sensor runs");
        let pre_def = s.iter().filter(|r| r.split == Split::Pretrain && r.defect.is_some()).count();
        assert!((25..=50).contains(&pre_def), "{pre_def}");
        let by = |split: Split| -> Vec<u8> {
            let mut v: Vec<u8> = s.iter().filter(|r| r.split == split).map(|r| r.instance).collect();
            v.sort();
            v.dedup();
            v
        };
        assert_eq!(by(Split::Train), vec![2, 4]);
        assert_eq!(by(Split::Knn), vec![1, 3]);
        assert_eq!(by(Split::Val), vec![1, 2, 3]);
        assert_eq!(by(Split::Test), vec![1, 2, 3, 4, 5]);
        assert_eq!(by(Split::Pretrain), vec![1, 2, 3, 4, 5, 6]);
        for r in s.iter().filter(|r| r.split == Split::Val && r.defect.is_some()) {
            let k = r.defect.unwrap().kind;
            assert!(k == DefectKind::Steering || k == DefectKind::Tire);
        }
        let test_kinds: std::collections::BTreeSet<_> =
            s.iter().filter_map(|r| (r.split == Split::Test).then_some(r.defect.map(|d| d.kind)).flatten()).collect();
        assert_eq!(test_kinds.len(), 7);
        // One normal run in heavy rain and one without target, each its own group (the paper's
        // false positives, in the proportion its test AUROC allows).
        for odd in [|r: &RunSpec| r.weather == Weather::Rain, |r: &RunSpec| !r.target] {
            let runs: Vec<_> =
                s.iter().filter(|r| r.split == Split::Test && r.label == Label::Normal && odd(r)).collect();
            assert_eq!(runs.len(), 1);
            assert_eq!(
                s.iter().filter(|q| q.split == Split::Test && q.group == runs[0].group).count(),
                1,
                "{}",
                runs[0].group
            );
        }
        assert!(s.iter().filter(|r| r.split != Split::Pretrain).all(|r| r.trajectory == Trajectory::Checkup));
        assert!(s.iter().all(|r| r.validate().is_ok()));
        let trajs: std::collections::BTreeSet<_> = s.iter().map(|r| r.trajectory.name()).collect();
        assert_eq!(trajs.len(), 5);
        // Unique seeds, and groups never mix conditions.
        let seeds: std::collections::BTreeSet<_> = s.iter().map(|r| r.seed).collect();
        assert_eq!(seeds.len(), s.len());
        for r in &s {
            for q in s.iter().filter(|q| q.group == r.group && q.split != Split::Pretrain) {
                assert_eq!((q.instance, q.weather, q.season, q.target), (r.instance, r.weather, r.season, r.target));
            }
        }
    }

    #[test]
    fn paper_test_groups_hold_one_severity_each_and_two_groups_order_a_defect() {
        for seed in [0, 1] {
            let s = preset_specs(Preset::Paper, seed);
            let mut groups: BTreeMap<&str, Vec<Defect>> = BTreeMap::new();
            for r in s.iter().filter(|r| r.split == Split::Test) {
                if let Some(d) = r.defect {
                    groups.entry(r.group.as_str()).or_default().push(d);
                }
            }
            assert_eq!(groups.len(), 11);
            let mut by_kind: BTreeMap<String, Vec<f64>> = BTreeMap::new();
            for (g, ds) in &groups {
                assert_eq!(ds.len(), 5, "{g}");
                assert!(ds.iter().all(|d| *d == ds[0]), "{g}: one defect, wheel and severity: {ds:?}");
                by_kind.entry(ds[0].kind.to_string()).or_default().push(ds[0].severity);
            }
            // The paper's steering play: 0.8 mm (missed) and 1.6 mm (found).
            assert_eq!(by_kind["steering"], vec![0.8, 1.6]);
            for kind in ["tire", "damper", "battery"] {
                let v = &by_kind[kind];
                assert!(v.len() == 2 && v[0] != v[1], "{kind}: two groups at two severities: {v:?}");
            }
        }
        // The small preset keeps its ramps: its most severe run of a defect type is the demo's
        // check.
        let s = preset_specs(Preset::Small, 0);
        let steering: Vec<f64> = s
            .iter()
            .filter(|r| r.split == Split::Test)
            .filter_map(|r| r.defect.filter(|d| d.kind == DefectKind::Steering).map(|d| d.severity))
            .collect();
        assert_eq!(steering, vec![1.4, 2.0]);
    }

    #[test]
    fn small_preset_keeps_the_structure_and_seeds_change_it() {
        let s = preset_specs(Preset::Small, 1);
        assert_eq!(s.len(), 20 + 12 + 6 + 10 + 34);
        assert_eq!(count(&s, Split::Test, Label::Normal), 20);
        assert_eq!(count(&s, Split::Test, Label::Anomalous), 14);
        let kinds: std::collections::BTreeSet<_> =
            s.iter().filter(|r| r.split == Split::Test).filter_map(|r| r.defect.map(|d| d.kind)).collect();
        assert_eq!(kinds.len(), 7);
        assert!(s.iter().filter(|r| r.split == Split::Pretrain).all(|r| r.duration_s <= 25.0));
        assert_eq!(s, preset_specs(Preset::Small, 1));
        assert_ne!(s, preset_specs(Preset::Small, 2));
        assert!("huge".parse::<Preset>().is_err());
    }
}
