//! Stateful inference of a run that arrives in pieces: the hidden state of every layer is carried
//! from one piece to the next, so feeding a run in any number of blocks gives the outputs of one
//! [`super::infer::stateful`] pass over the whole run.
//!
//! A block goes through the model layer by layer as the whole-run pass does (one input
//! projection per layer over the block's steps, then the recurrence step by step from the carried
//! state), with the same kernels, so each element is computed by the same operations in the
//! same order; only the GEMM's blocking over a different number of rows may round differently
//! (a few ulp, well inside the 1e-6 the watch test allows on the final score).

use super::GruVae;
use super::gru::GruParams;
use super::infer::Inference;
use super::kernels::{self, Mat, Par};

/// The carried hidden state of a stateful pass: one `[H]` vector per GRU layer, encoder layers
/// first, then decoder layers.
#[derive(Debug, Clone, PartialEq)]
pub struct StatefulStream {
    h: Vec<Vec<f32>>,
    steps: usize,
}

impl StatefulStream {
    /// The state before the first step of a run (all zero, as training and scoring start).
    pub fn new(m: &GruVae) -> Self {
        let n = m.layout.enc.len() + m.layout.dec.len();
        StatefulStream { h: vec![vec![0f32; m.config.hidden]; n], steps: 0 }
    }

    /// Steps consumed so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Feeds the next `n` steps `x [n, F]` (scaled) and returns their reconstruction and latent
    /// means (`first` is the index of the block's first step within the run).
    pub fn advance(&mut self, m: &GruVae, x: &[f32]) -> Inference {
        let c = m.config;
        let (f, h, l) = (c.features, c.hidden, c.latent);
        assert_eq!(x.len() % f, 0);
        let n = x.len() / f;
        let first = self.steps;
        self.steps += n;
        if n == 0 {
            return Inference { first, recon: Vec::new(), mu: Vec::new() };
        }
        let lay = &m.layout;
        let mut gi = vec![0f32; n * 3 * h];
        let mut seq: Vec<f32> = x.to_vec();
        let mut input = f;
        let mut k = 0;
        for g in &lay.enc {
            let p = GruParams::from_flat(&m.params, g);
            kernels::linear(&mut gi, 3 * h, Mat::dense(&seq, n, input), p.w_ih, 3 * h, Some(p.b_ih), false, Par::Seq);
            seq = recurrence_from(&p, &gi, n, &mut self.h[k]);
            input = h;
            k += 1;
        }
        let mut ml = vec![0f32; n * 2 * l];
        kernels::linear(
            &mut ml,
            2 * l,
            Mat::dense(&seq, n, h),
            &m.params[lay.head_w..lay.head_w + 2 * l * h],
            2 * l,
            Some(&m.params[lay.head_b..lay.head_b + 2 * l]),
            false,
            Par::Seq,
        );
        let mut mu = vec![0f32; n * l];
        for t in 0..n {
            mu[t * l..(t + 1) * l].copy_from_slice(&ml[t * 2 * l..t * 2 * l + l]);
        }
        seq = mu.clone();
        input = l;
        for g in &lay.dec {
            let p = GruParams::from_flat(&m.params, g);
            kernels::linear(&mut gi, 3 * h, Mat::dense(&seq, n, input), p.w_ih, 3 * h, Some(p.b_ih), false, Par::Seq);
            seq = recurrence_from(&p, &gi, n, &mut self.h[k]);
            input = h;
            k += 1;
        }
        let mut recon = vec![0f32; n * f];
        kernels::linear(
            &mut recon,
            f,
            Mat::dense(&seq, n, h),
            &m.params[lay.out_w..lay.out_w + f * h],
            f,
            Some(&m.params[lay.out_b..lay.out_b + f]),
            false,
            Par::Seq,
        );
        Inference { first, recon, mu }
    }
}

/// The recurrence of one layer over `n` steps from the carried state `h0` (updated to the last
/// step's state); `gi [n, 3H]` holds the input projection with `b_ih`. Returns the outputs
/// `[n, H]`. The same kernel calls as the whole-run recurrence with one thread.
fn recurrence_from(p: &GruParams, gi: &[f32], n: usize, h0: &mut [f32]) -> Vec<f32> {
    let h = p.hidden;
    let mut out = vec![0f32; n * h];
    let mut gh = vec![0f32; 3 * h];
    let mut hn = vec![0f32; h];
    let bh = [&p.b_hh[..h], &p.b_hh[h..2 * h], &p.b_hh[2 * h..]];
    for t in 0..n {
        let hp: &[f32] = if t == 0 { h0 } else { &out[(t - 1) * h..t * h] };
        kernels::gemv(p.w_hh, h, hp, &mut gh);
        let g = &gi[t * 3 * h..(t + 1) * 3 * h];
        kernels::gates_fwd_part(
            [&g[..h], &g[h..2 * h], &g[2 * h..]],
            [&gh[..h], &gh[h..2 * h], &gh[2 * h..]],
            bh,
            hp,
            &mut hn,
        );
        out[t * h..(t + 1) * h].copy_from_slice(&hn);
    }
    if n > 0 {
        h0.copy_from_slice(&out[(n - 1) * h..]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::GruVaeConfig;
    use crate::model::infer;

    fn max_rel(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs() / y.abs().max(1e-3)).fold(0.0, f32::max)
    }

    /// Any split of a run into blocks gives the whole-run stateful pass.
    #[test]
    fn blocks_equal_the_whole_run_pass() {
        for layers in [1, 2] {
            let m = GruVae::new(GruVaeConfig { features: 5, hidden: 48, latent: 3, layers }, 4).unwrap();
            let (t, f) = (83, 5);
            let x: Vec<f32> = (0..t * f).map(|i| ((i as f32) * 0.29).sin() * 1.1).collect();
            let want = infer::stateful(&m, &x, 2);
            for blocks in [vec![83], vec![1; 83], vec![5, 1, 17, 2, 30, 28]] {
                let mut s = StatefulStream::new(&m);
                let (mut recon, mut mu) = (Vec::new(), Vec::new());
                let mut at = 0;
                for b in blocks {
                    let o = s.advance(&m, &x[at * f..(at + b) * f]);
                    assert_eq!(o.first, at);
                    at += b;
                    recon.extend(o.recon);
                    mu.extend(o.mu);
                }
                assert_eq!(s.steps(), t);
                assert!(max_rel(&recon, &want.recon) < 1e-5, "layers {layers}: {}", max_rel(&recon, &want.recon));
                let mu_abs = mu.iter().zip(&want.mu).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
                assert!(mu_abs < 1e-6, "layers {layers}: mu differs by {mu_abs}");
            }
        }
    }
}
