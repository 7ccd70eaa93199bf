use checkup::detector::Detector;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let det = Detector::load(std::path::Path::new(&a[1])).unwrap();
    let r = &det.bundle.reference;
    let f = r.channels();
    let n = r.len();
    for c in 0..f {
        let mut v: Vec<f32> = (0..n).map(|i| r.errors()[i * f + c]).collect();
        v.sort_by(f32::total_cmp);
        let mean: f64 = v.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
        println!(
            "{:<28} mean {:.3e} p1 {:.3e} p10 {:.3e} p50 {:.3e} p90 {:.3e} max {:.3e}",
            det.channels()[c],
            mean,
            v[n / 100],
            v[n / 10],
            v[n / 2],
            v[n * 9 / 10],
            v[n - 1]
        );
    }
    for p in &a[2..] {
        let run = det.read_run(std::path::Path::new(p)).unwrap();
        let an = det.analyze(&run).unwrap();
        println!(
            "{p}: s={:.3} s_f={:?}",
            an.score.s_sample,
            an.score.s_f.iter().map(|x| format!("{x:.1}")).collect::<Vec<_>>()
        );
    }
}
