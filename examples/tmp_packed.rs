use checkup::model::kernels::{Mat, Par, gemm};
use checkup::model::packed::{PackedB, gemm_packed};
use std::time::Instant;
fn main() {
    for (m, k, n) in [(64, 512, 1536), (128, 512, 1536), (192, 512, 1536), (64, 1536, 512), (64, 256, 768)] {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut c = vec![0f32; m * n];
        let reps = 200;
        let t = Instant::now();
        for _ in 0..reps {
            gemm(&mut c, n, Mat::dense(&a, m, k), Mat::dense(&b, k, n), false, Par::Seq);
        }
        let g = t.elapsed().as_secs_f64() / reps as f64;
        let p = PackedB::new(Mat::dense(&b, k, n));
        let mut s = Vec::new();
        let t = Instant::now();
        for _ in 0..reps {
            gemm_packed(&mut c, n, Mat::dense(&a, m, k), &p, false, &mut s);
        }
        let q = t.elapsed().as_secs_f64() / reps as f64;
        let fl = 2.0 * (m * n * k) as f64;
        println!(
            "{m}x{k}x{n}: gemm {:.3} ms ({:.0} GF/s)  packed {:.3} ms ({:.0} GF/s)",
            g * 1e3,
            fl / g / 1e9,
            q * 1e3,
            fl / q / 1e9
        );
    }
}
