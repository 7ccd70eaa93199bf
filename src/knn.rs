//! The KNN reference set that predicts the *expected* per-channel reconstruction error
//! (paper section 2.2).
//!
//! The GRU-VAE does not reconstruct every manoeuvre equally well: a hard but normal manoeuvre has
//! a large reconstruction error that must not count as an anomaly. The reference set stores, for
//! every time step of the known-normal runs, the latent mean `z` and the squared reconstruction
//! error per channel; a new time step's expected error is the mean error of its `k` nearest
//! reference latents (Euclidean). The anomaly score then divides the actual error by it.
//!
//! Search structure: a k-d tree ([`kiddo`]) whose dimension is a const generic, so it is
//! instantiated for each supported latent dimension `1..=`[`MAX_TREE_DIM`]; any other dimension
//! falls back to an exact brute-force scan (same results, only slower), so the latent size stays
//! a free hyperparameter.
//!
//! Determinism: the neighbours are the first `k` points in the order (squared distance, index),
//! so ties in distance always resolve to the lower reference index, whatever the tree layout; the
//! neighbours' errors are summed in ascending index order in `f64`. Batch queries split over
//! threads give the same bytes as one thread, since every query is computed independently.

use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::num::NonZeroUsize;
use std::thread;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use thiserror::Error;

/// The largest latent dimension served by a k-d tree ([`crate::model::MAX_LATENT`]); larger ones
/// use the brute-force scan.
pub const MAX_TREE_DIM: usize = crate::model::MAX_LATENT;

/// Below this many queries per thread a batch is not worth splitting.
const MIN_QUERIES_PER_THREAD: usize = 1024;

/// What can be wrong with a reference set or a query.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum KnnError {
    #[error("KNN reference set is empty: it needs at least one normal time step")]
    Empty,
    #[error("KNN latent dimension must be >= 1, got 0")]
    ZeroLatentDim,
    #[error("KNN error vectors must have >= 1 channel, got 0")]
    ZeroChannels,
    #[error("KNN reference latents have {len} values, not a multiple of the latent dimension {l}")]
    LatentShape { len: usize, l: usize },
    #[error("KNN reference errors have {len} values, expected {n} points x {f} channels = {expected}")]
    ErrorShape { len: usize, n: usize, f: usize, expected: usize },
    #[error("KNN reference set has {0} points, more than the supported {max}", max = u32::MAX)]
    TooManyPoints(usize),
    #[error("KNN reference latent [point {point}, dim {dim}] is {value}, not finite")]
    LatentNotFinite { point: usize, dim: usize, value: f32 },
    #[error(
        "KNN reference error [point {point}, channel {channel}] is {value}: squared errors must be finite and >= 0"
    )]
    BadError { point: usize, channel: usize, value: f32 },
    #[error("KNN query latents have {len} values, not a multiple of the latent dimension {l}")]
    QueryShape { len: usize, l: usize },
    #[error("KNN query latent [query {query}, dim {dim}] is {value}, not finite")]
    QueryNotFinite { query: usize, dim: usize, value: f32 },
    #[error("KNN k must be >= 1")]
    ZeroK,
}

/// The reference database `K = {(z_i, e_rec,i)}` with a search index over the latents.
///
/// The raw arrays stay available ([`latents`](Self::latents), [`errors`](Self::errors)) so a model
/// bundle can store them and rebuild the index on load with [`KnnReference::new`] (a tree over
/// 100k 3-D points builds in about 0.1 s) instead of serialising the tree.
pub struct KnnReference {
    l: usize,
    f: usize,
    /// `[N, L]`, row-major.
    latents: Vec<f32>,
    /// `[N, F]`, row-major.
    errors: Vec<f32>,
    index: Box<dyn Search>,
}

impl std::fmt::Debug for KnnReference {
    fn fmt(&self, fmt: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        fmt.debug_struct("KnnReference")
            .field("n", &self.len())
            .field("l", &self.l)
            .field("f", &self.f)
            .field("tree", &self.uses_tree())
            .finish()
    }
}

impl KnnReference {
    /// Builds the reference set from `latents` `[N, L]` (encoder means) and `errors` `[N, F]`
    /// (squared reconstruction errors), both flat row-major.
    ///
    /// Rejects an empty set, shapes that do not match, non-finite latents and errors that are
    /// NaN, infinite or negative (a squared error cannot be), naming the offending entry.
    pub fn new(latents: Vec<f32>, errors: Vec<f32>, l: usize, f: usize) -> Result<Self, KnnError> {
        if l == 0 {
            return Err(KnnError::ZeroLatentDim);
        }
        if f == 0 {
            return Err(KnnError::ZeroChannels);
        }
        if !latents.len().is_multiple_of(l) {
            return Err(KnnError::LatentShape { len: latents.len(), l });
        }
        let n = latents.len() / l;
        if n.checked_mul(f) != Some(errors.len()) {
            return Err(KnnError::ErrorShape { len: errors.len(), n, f, expected: n.saturating_mul(f) });
        }
        if n == 0 {
            return Err(KnnError::Empty);
        }
        if n > u32::MAX as usize {
            return Err(KnnError::TooManyPoints(n));
        }
        if let Some(i) = latents.iter().position(|v| !v.is_finite()) {
            return Err(KnnError::LatentNotFinite { point: i / l, dim: i % l, value: latents[i] });
        }
        if let Some(i) = errors.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(KnnError::BadError { point: i / f, channel: i % f, value: errors[i] });
        }
        let index = build_index(&latents, l);
        Ok(KnnReference { l, f, latents, errors, index })
    }

    /// The reference set without the points `range` (one run's own steps), its index rebuilt:
    /// what a run of the set is scored against, so that it is not its own nearest neighbour
    /// ([`crate::detector::Detector::calibrate`]). `None` when `range` is out of bounds or
    /// nothing would be left.
    pub fn without(&self, range: std::ops::Range<usize>) -> Option<KnnReference> {
        let n = self.len();
        if range.start > range.end || range.end > n || range.len() == n {
            return None;
        }
        let cut = |x: &[f32], w: usize| [&x[..range.start * w], &x[range.end * w..]].concat();
        KnnReference::new(cut(&self.latents, self.l), cut(&self.errors, self.f), self.l, self.f).ok()
    }

    /// Number of reference points `N`.
    pub fn len(&self) -> usize {
        self.latents.len() / self.l
    }

    /// Always false: an empty reference set is rejected by [`KnnReference::new`].
    pub fn is_empty(&self) -> bool {
        self.latents.is_empty()
    }

    /// Latent dimension `L`.
    pub fn latent_dim(&self) -> usize {
        self.l
    }

    /// Number of channels `F` of the error vectors.
    pub fn channels(&self) -> usize {
        self.f
    }

    /// The reference latents, `[N, L]` row-major.
    pub fn latents(&self) -> &[f32] {
        &self.latents
    }

    /// The reference squared errors, `[N, F]` row-major.
    pub fn errors(&self) -> &[f32] {
        &self.errors
    }

    /// Gives back the raw arrays `(latents [N, L], errors [N, F])`.
    pub fn into_parts(self) -> (Vec<f32>, Vec<f32>) {
        (self.latents, self.errors)
    }

    /// Whether queries go through a k-d tree (`L <= MAX_TREE_DIM`) rather than the brute-force scan.
    pub fn uses_tree(&self) -> bool {
        self.l <= MAX_TREE_DIM
    }

    /// Indices of the `min(k, N)` nearest reference points to one `query` `[L]`, in the order
    /// (squared Euclidean distance, index): ties go to the lower index.
    pub fn neighbours(&self, query: &[f32], k: usize) -> Result<Vec<usize>, KnnError> {
        self.check_queries(query, k)?;
        let mut scratch = Vec::new();
        let mut out = Vec::new();
        self.index.nearest(&to_f64(query), k.min(self.len()), &mut scratch, &mut out);
        Ok(out.into_iter().map(|i| i as usize).collect())
    }

    /// The mean error vector of the whole reference set `[F]`, repeated for `m` steps: `[m, F]`.
    /// Equal to [`expected_error`](Self::expected_error) with `k >= N`, without the search.
    pub fn channel_mean_error(&self, m: usize) -> Vec<f32> {
        let f = self.f;
        let mut sum = vec![0f64; f];
        for row in self.errors.chunks_exact(f) {
            for (s, e) in sum.iter_mut().zip(row) {
                *s += *e as f64;
            }
        }
        let n = self.len().max(1) as f64;
        let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
        mean.iter().copied().cycle().take(m * f).collect()
    }

    /// Expected error `[M, F]` for `queries` `[M, L]`: for each query the mean of the error
    /// vectors of its `k` nearest reference points (paper eq. 2).
    ///
    /// If `k > N` all `N` points are used (the mean over the whole set), so a small reference set
    /// degrades gracefully instead of failing. Uses all available cores for large batches; the
    /// result does not depend on the number of threads.
    pub fn expected_error(&self, queries: &[f32], k: usize) -> Result<Vec<f32>, KnnError> {
        self.expected_error_threads(queries, k, 0)
    }

    /// [`expected_error`](Self::expected_error) with an explicit thread count (`0` = all cores).
    pub fn expected_error_threads(&self, queries: &[f32], k: usize, threads: usize) -> Result<Vec<f32>, KnnError> {
        self.check_queries(queries, k)?;
        let (l, f) = (self.l, self.f);
        let m = queries.len() / l;
        let mut out = vec![0f32; m * f];
        let threads = if threads == 0 { thread::available_parallelism().map_or(1, |n| n.get()) } else { threads };
        let threads = threads.min(m.div_ceil(MIN_QUERIES_PER_THREAD)).max(1);
        if threads == 1 {
            self.fill_expected(queries, k, &mut out);
        } else {
            let per = m.div_ceil(threads);
            thread::scope(|s| {
                for (q, o) in queries.chunks(per * l).zip(out.chunks_mut(per * f)) {
                    s.spawn(move || self.fill_expected(q, k, o));
                }
            });
        }
        Ok(out)
    }

    /// [`expected_error_threads`](Self::expected_error_threads), each channel `f` clamped from
    /// below at `fraction` times its [`channel_mean_error`](Self::channel_mean_error): `[M, F]`.
    ///
    /// Eq. 3 divides by the expected error, and a step whose `k` neighbours are reconstructed
    /// almost perfectly gets an expected error far below the channel's usual one, so a small
    /// absolute error there becomes a large ratio. Measured against the channel's own mean error
    /// the clamp does not depend on the scaler's units. `fraction = 0` is the paper's eq. 2.
    pub fn expected_error_floored(
        &self,
        queries: &[f32],
        k: usize,
        threads: usize,
        fraction: f64,
    ) -> Result<Vec<f32>, KnnError> {
        let mut out = self.expected_error_threads(queries, k, threads)?;
        if fraction > 0.0 && self.f > 0 {
            let floor: Vec<f32> = self.channel_mean_error(1).iter().map(|&m| (fraction * m as f64) as f32).collect();
            for row in out.chunks_exact_mut(self.f) {
                for (e, &lo) in row.iter_mut().zip(&floor) {
                    *e = e.max(lo);
                }
            }
        }
        Ok(out)
    }

    fn check_queries(&self, queries: &[f32], k: usize) -> Result<(), KnnError> {
        if k == 0 {
            return Err(KnnError::ZeroK);
        }
        if !queries.len().is_multiple_of(self.l) {
            return Err(KnnError::QueryShape { len: queries.len(), l: self.l });
        }
        if let Some(i) = queries.iter().position(|v| !v.is_finite()) {
            return Err(KnnError::QueryNotFinite { query: i / self.l, dim: i % self.l, value: queries[i] });
        }
        Ok(())
    }

    /// Fills `out` `[M, F]` for the validated `queries` `[M, L]`.
    fn fill_expected(&self, queries: &[f32], k: usize, out: &mut [f32]) {
        let k = k.min(self.len());
        let mut scratch = Vec::new();
        let mut idx = Vec::with_capacity(k + 1);
        let mut acc = vec![0f64; self.f];
        for (q, o) in queries.chunks_exact(self.l).zip(out.chunks_exact_mut(self.f)) {
            self.index.nearest(&to_f64(q), k, &mut scratch, &mut idx);
            // Summation order fixed by index, not by distance, so equal neighbour sets give
            // equal bytes.
            idx.sort_unstable();
            acc.iter_mut().for_each(|a| *a = 0.0);
            for &i in &idx {
                let row = &self.errors[i as usize * self.f..][..self.f];
                for (a, &e) in acc.iter_mut().zip(row) {
                    *a += e as f64;
                }
            }
            for (o, a) in o.iter_mut().zip(&acc) {
                *o = (a / k as f64) as f32;
            }
        }
    }
}

fn to_f64(q: &[f32]) -> Vec<f64> {
    q.iter().map(|&v| v as f64).collect()
}

/// A nearest-neighbour index over the reference latents.
trait Search: Send + Sync {
    /// Writes into `out` the indices of the `k` (`1 <= k <= N`) nearest points to `q` `[L]`, in
    /// (squared distance, index) order. `scratch` is reusable working memory.
    fn nearest(&self, q: &[f64], k: usize, scratch: &mut Vec<(f64, u32)>, out: &mut Vec<u32>);
}

/// Sorts candidates by (distance, index) and keeps the first `k` indices in `out`.
fn take_first_k(cands: &mut [(f64, u32)], k: usize, out: &mut Vec<u32>) {
    let by = |a: &(f64, u32), b: &(f64, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    let k = k.min(cands.len());
    out.clear();
    if k == 0 {
        return;
    }
    if cands.len() > k {
        cands.select_nth_unstable_by(k - 1, by);
    }
    let head = &mut cands[..k];
    head.sort_unstable_by(by);
    out.extend(head.iter().map(|c| c.1));
}

/// Exact scan over all points: for latent dimensions without a tree, and as the reference the
/// tree is tested against. Distances are computed in `f64` like the tree's.
struct BruteForce {
    l: usize,
    /// `[N, L]` as `f64`.
    points: Vec<f64>,
}

impl Search for BruteForce {
    fn nearest(&self, q: &[f64], k: usize, scratch: &mut Vec<(f64, u32)>, out: &mut Vec<u32>) {
        // A max-heap of the best k so far, keyed by (distance, index). Points are scanned in
        // ascending index order, so a later point only enters on a strictly smaller distance.
        let mut heap: BinaryHeap<Cand> = BinaryHeap::with_capacity(k + 1);
        for (i, p) in self.points.chunks_exact(self.l).enumerate() {
            let bound = if heap.len() == k { heap.peek().map_or(f64::INFINITY, |c| c.0) } else { f64::INFINITY };
            let d: f64 = p.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum();
            if d < bound {
                if heap.len() == k {
                    heap.pop();
                }
                heap.push(Cand(d, i as u32));
            }
        }
        scratch.clear();
        scratch.extend(heap.into_iter().map(|c| (c.0, c.1)));
        take_first_k(scratch, k, out);
    }
}

/// A neighbour candidate ordered by (distance, index), for the brute-force heap.
#[derive(PartialEq)]
struct Cand(f64, u32);

impl Eq for Cand {}

impl PartialOrd for Cand {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Cand {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0).then(self.1.cmp(&other.1))
    }
}

/// k-d tree for a latent dimension `L` known at compile time. Coordinates are stored as `f64`
/// (exact for `f32` latents) so distances are as precise as the brute-force scan's and
/// `f32::MAX` never collides with the tree's `f64::MAX` sentinel.
struct Tree<const L: usize> {
    tree: ImmutableKdTree<f64, L>,
    n: usize,
}

impl<const L: usize> Tree<L> {
    fn build(latents: &[f32]) -> Option<Self> {
        let pts: Vec<[f64; L]> = latents.chunks_exact(L).map(|c| std::array::from_fn(|d| c[d] as f64)).collect();
        let tree = ImmutableKdTree::<f64, L>::new_from_slice(&pts).ok()?;
        Some(Tree { tree, n: pts.len() })
    }
}

impl<const L: usize> Search for Tree<L> {
    fn nearest(&self, q: &[f64], k: usize, scratch: &mut Vec<(f64, u32)>, out: &mut Vec<u32>) {
        let q: [f64; L] = std::array::from_fn(|d| q[d]);
        // One more than needed tells whether the k-th distance is tied with a point outside
        // the first k; only then is the (rarer) radius query needed to see every tied point.
        let Some(kp1) = NonZeroUsize::new(k.min(self.n) + 1) else {
            return;
        };
        let res = self.tree.query(&q).nearest_n::<SquaredEuclidean<f64>>(kp1).execute();
        scratch.clear();
        scratch.extend(res.iter().map(|r| (r.distance, r.item)));
        let dk = match scratch.get(k - 1) {
            Some(c) => c.0,
            None => return take_first_k(scratch, k, out),
        };
        if scratch.get(k).is_none_or(|c| c.0 > dk) {
            return take_first_k(&mut scratch[..k], k, out);
        }
        let all = self.tree.query(&q).within::<SquaredEuclidean<f64>>(dk).execute();
        scratch.clear();
        scratch.extend(all.iter().map(|r| (r.distance, r.item)));
        take_first_k(scratch, k, out);
    }
}

fn brute(latents: &[f32], l: usize) -> Box<dyn Search> {
    Box::new(BruteForce { l, points: latents.iter().map(|&v| v as f64).collect() })
}

macro_rules! tree_for_dims {
    ($latents:expr, $l:expr, $($d:literal)*) => {
        match $l {
            $($d => Tree::<$d>::build($latents).map(|t| Box::new(t) as Box<dyn Search>),)*
            _ => None,
        }
    };
}

/// The k-d tree for `l` in `1..=MAX_TREE_DIM`, else (or if the tree refuses the points) the scan.
fn build_index(latents: &[f32], l: usize) -> Box<dyn Search> {
    tree_for_dims!(latents, l, 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16).unwrap_or_else(|| brute(latents, l))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Independent reference: full sort of (distance, index), mean of the first k rows summed
    /// in ascending index order.
    fn reference(latents: &[f32], errors: &[f32], l: usize, f: usize, q: &[f32], k: usize) -> (Vec<usize>, Vec<f32>) {
        let n = latents.len() / l;
        let mut d: Vec<(f64, usize)> = (0..n)
            .map(|i| {
                let s = (0..l)
                    .map(|j| {
                        let x = latents[i * l + j] as f64 - q[j] as f64;
                        x * x
                    })
                    .sum::<f64>();
                (s, i)
            })
            .collect();
        d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let k = k.min(n);
        let idx: Vec<usize> = d[..k].iter().map(|x| x.1).collect();
        let mut sorted = idx.clone();
        sorted.sort();
        let mut acc = vec![0f64; f];
        for &i in &sorted {
            for c in 0..f {
                acc[c] += errors[i * f + c] as f64;
            }
        }
        (idx, acc.iter().map(|a| (a / k as f64) as f32).collect())
    }

    fn random_set(rng: &mut ChaCha8Rng, n: usize, l: usize, f: usize, grid: bool) -> (Vec<f32>, Vec<f32>) {
        let lat = (0..n * l)
            .map(|_| if grid { rng.random_range(0..3) as f32 } else { rng.random_range(-2.0..2.0) })
            .collect();
        let err = (0..n * f).map(|_| rng.random_range(0.0..1.0)).collect();
        (lat, err)
    }

    fn check_against_reference(n: usize, l: usize, f: usize, grid: bool, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (lat, err) = random_set(&mut rng, n, l, f, grid);
        let knn = KnnReference::new(lat.clone(), err.clone(), l, f).unwrap();
        let m = 40;
        // Grid queries on half-integers and integers: many exact distance ties.
        let queries: Vec<f32> = (0..m * l)
            .map(|_| if grid { rng.random_range(0..5) as f32 * 0.5 } else { rng.random_range(-2.5..2.5) })
            .collect();
        for k in [1, 2, 5, 10, n, n + 3] {
            let got = knn.expected_error(&queries, k).unwrap();
            for (qi, q) in queries.chunks(l).enumerate() {
                let (idx, want) = reference(&lat, &err, l, f, q, k);
                assert_eq!(knn.neighbours(q, k).unwrap(), idx, "n={n} l={l} k={k} query {qi}");
                assert_eq!(&got[qi * f..(qi + 1) * f], &want[..], "n={n} l={l} k={k} query {qi}");
            }
        }
    }

    #[test]
    fn tree_matches_brute_force_on_random_data() {
        for (l, seed) in [(1, 1), (2, 2), (3, 3), (5, 4), (16, 5)] {
            check_against_reference(300, l, 4, false, seed);
        }
    }

    #[test]
    fn ties_and_duplicates_resolve_to_lower_index() {
        // Coordinates in {0, 1, 2}: with 300 points in 2-D there are ~33 copies of each point.
        for (l, seed) in [(1, 11), (2, 12), (3, 13), (4, 14)] {
            check_against_reference(300, l, 3, true, seed);
        }
        // All points identical: the neighbours are simply the first k indices.
        let knn = KnnReference::new(vec![1.0; 20], (0..10).map(|i| i as f32).collect(), 2, 1).unwrap();
        assert_eq!(knn.neighbours(&[0.0, 0.0], 3).unwrap(), vec![0, 1, 2]);
        assert_eq!(knn.expected_error(&[5.0, 5.0], 4).unwrap(), vec![1.5]);
    }

    #[test]
    fn without_a_range_is_the_set_built_from_the_other_points() {
        let (l, f, n) = (3, 2, 200);
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let (lat, err) = random_set(&mut rng, n, l, f, false);
        let knn = KnnReference::new(lat.clone(), err.clone(), l, f).unwrap();
        let cut = |x: &[f32], w: usize| [&x[..50 * w], &x[120 * w..]].concat();
        let (lat2, err2) = (cut(&lat, l), cut(&err, f));
        let loo = knn.without(50..120).unwrap();
        assert_eq!(loo.len(), n - 70);
        // A query at one of the removed points finds itself in the full set only; without the
        // range its neighbours and expected error are the smaller set's, by an independent search.
        let queries = lat[60 * l..64 * l].to_vec();
        let got = loo.expected_error(&queries, 5).unwrap();
        for (qi, q) in queries.chunks(l).enumerate() {
            let (idx, want) = reference(&lat2, &err2, l, f, q, 5);
            assert_eq!(&got[qi * f..(qi + 1) * f], &want[..]);
            assert_eq!(loo.neighbours(q, 5).unwrap(), idx);
            assert_eq!(knn.neighbours(q, 1).unwrap(), vec![60 + qi], "the full set finds the point itself");
        }
        assert!(knn.without(0..n).is_none(), "nothing left");
        assert!(knn.without(150..n + 1).is_none(), "out of bounds");
        assert_eq!(knn.without(10..10).unwrap().len(), n);
    }

    #[test]
    fn dims_above_tree_use_brute_force() {
        let l = MAX_TREE_DIM + 1;
        check_against_reference(120, l, 2, false, 21);
        let knn = KnnReference::new(vec![0.0; l], vec![1.0], l, 1).unwrap();
        assert!(!knn.uses_tree());
    }

    #[test]
    fn hand_example_and_k_larger_than_n() {
        // 1-D points 0, 1, 3, 10 with 2-channel errors.
        let lat = vec![0.0, 1.0, 3.0, 10.0];
        let err = vec![1.0, 10.0, 2.0, 20.0, 4.0, 40.0, 8.0, 80.0];
        let knn = KnnReference::new(lat, err, 1, 2).unwrap();
        // Query 1.9: nearest are 1 (0.9), 3 (1.1) -> mean of rows 1 and 2.
        assert_eq!(knn.expected_error(&[1.9], 2).unwrap(), vec![3.0, 30.0]);
        // k > N: the mean over all 4 points.
        assert_eq!(knn.expected_error(&[100.0], 9).unwrap(), vec![3.75, 37.5]);
        // The channel mode is that mean at every step.
        assert_eq!(knn.channel_mean_error(2), vec![3.75, 37.5, 3.75, 37.5]);
        assert!(knn.channel_mean_error(0).is_empty());
        // Query 2.0: 1 and 3 tie at distance 1; k=1 takes the lower index (point 1).
        assert_eq!(knn.neighbours(&[2.0], 1).unwrap(), vec![1]);
        assert_eq!(knn.expected_error(&[2.0], 1).unwrap(), vec![2.0, 20.0]);
    }

    #[test]
    fn relative_floor_clamps_each_channel_at_a_fraction_of_its_mean() {
        // The hand example's set: channel means 3.75 and 37.5.
        let knn = KnnReference::new(vec![0.0, 1.0, 3.0, 10.0], vec![1.0, 10.0, 2.0, 20.0, 4.0, 40.0, 8.0, 80.0], 1, 2)
            .unwrap();
        // Query 0 with k = 1: (1, 10); half the means is (1.875, 18.75), above both.
        assert_eq!(knn.expected_error_floored(&[0.0], 1, 1, 0.5).unwrap(), vec![1.875, 18.75]);
        // Query 10: (8, 80) is above the floor and stays.
        assert_eq!(knn.expected_error_floored(&[10.0], 1, 1, 0.5).unwrap(), vec![8.0, 80.0]);
        // Fraction 0 is eq. 2 unchanged.
        assert_eq!(
            knn.expected_error_floored(&[0.0, 10.0], 1, 1, 0.0).unwrap(),
            knn.expected_error(&[0.0, 10.0], 1).unwrap()
        );
    }

    #[test]
    fn threads_do_not_change_the_result() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (lat, err) = random_set(&mut rng, 2000, 3, 5, false);
        let knn = KnnReference::new(lat, err, 3, 5).unwrap();
        let q: Vec<f32> = (0..5000 * 3).map(|_| rng.random_range(-2.0..2.0)).collect();
        let one = knn.expected_error_threads(&q, 10, 1).unwrap();
        let four = knn.expected_error_threads(&q, 10, 4).unwrap();
        assert_eq!(one, four);
        assert_eq!(one.len(), 5000 * 5);
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert_eq!(KnnReference::new(vec![], vec![], 3, 2).unwrap_err(), KnnError::Empty);
        assert_eq!(KnnReference::new(vec![0.0; 3], vec![0.0; 2], 0, 2).unwrap_err(), KnnError::ZeroLatentDim);
        assert!(matches!(
            KnnReference::new(vec![0.0; 5], vec![0.0; 2], 3, 2),
            Err(KnnError::LatentShape { len: 5, l: 3 })
        ));
        assert!(matches!(
            KnnReference::new(vec![0.0; 6], vec![0.0; 3], 3, 2),
            Err(KnnError::ErrorShape { len: 3, n: 2, f: 2, expected: 4 })
        ));
        assert!(matches!(
            KnnReference::new(vec![0.0, 0.0, f32::NAN, 0.0], vec![0.0; 2], 2, 1),
            Err(KnnError::LatentNotFinite { point: 1, dim: 0, .. })
        ));
        assert!(matches!(
            KnnReference::new(vec![0.0], vec![0.0, -1.0], 1, 2),
            Err(KnnError::BadError { point: 0, channel: 1, .. })
        ));
        let e = KnnReference::new(vec![0.0; 2], vec![f32::NAN, 0.0], 1, 1).unwrap_err();
        assert!(e.to_string().contains("point 0, channel 0"), "{e}");

        let knn = KnnReference::new(vec![0.0, 1.0], vec![1.0, 2.0], 1, 1).unwrap();
        assert_eq!(knn.expected_error(&[0.0], 0).unwrap_err(), KnnError::ZeroK);
        let knn2 = KnnReference::new(vec![0.0; 4], vec![1.0, 2.0], 2, 1).unwrap();
        assert!(matches!(knn2.expected_error(&[0.0; 3], 1), Err(KnnError::QueryShape { len: 3, l: 2 })));
        assert!(matches!(
            knn.expected_error(&[0.0, f32::INFINITY], 1),
            Err(KnnError::QueryNotFinite { query: 1, dim: 0, .. })
        ));
        // An empty batch is fine and gives an empty result.
        assert_eq!(knn.expected_error(&[], 3).unwrap(), Vec::<f32>::new());
    }

    #[test]
    fn raw_arrays_rebuild_the_same_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (lat, err) = random_set(&mut rng, 500, 3, 2, false);
        let a = KnnReference::new(lat, err, 3, 2).unwrap();
        let b = KnnReference::new(a.latents().to_vec(), a.errors().to_vec(), 3, 2).unwrap();
        let q: Vec<f32> = (0..60).map(|_| rng.random_range(-2.0..2.0)).collect();
        assert_eq!(a.expected_error(&q, 7).unwrap(), b.expected_error(&q, 7).unwrap());
        assert_eq!((a.len(), a.latent_dim(), a.channels()), (500, 3, 2));
    }

    /// Build and query timing for a realistic reference size; run with
    /// `cargo test --lib knn::tests::timing -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn timing_100k() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for l in [3, 8, 16] {
            let (lat, err) = random_set(&mut rng, 100_000, l, 20, false);
            let t = std::time::Instant::now();
            let knn = KnnReference::new(lat, err, l, 20).unwrap();
            let build = t.elapsed();
            let q: Vec<f32> = (0..2500 * l).map(|_| rng.random_range(-2.0..2.0)).collect();
            let t = std::time::Instant::now();
            let e = knn.expected_error_threads(&q, 10, 1).unwrap();
            let query = t.elapsed();
            assert_eq!(e.len(), 2500 * 20);
            let bf = brute(knn.latents(), l);
            let t = std::time::Instant::now();
            let (mut scratch, mut out, mut sum) = (Vec::new(), Vec::new(), 0usize);
            for qq in q.chunks(l) {
                bf.nearest(&to_f64(qq), 10, &mut scratch, &mut out);
                sum += out[0] as usize;
            }
            let brute_t = t.elapsed();
            println!(
                "L={l}: build 100k points {build:?}, 2500 queries k=10 (1 thread) {query:?}, brute force {brute_t:?} ({sum})"
            );
        }
    }
}
