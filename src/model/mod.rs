//! The GRU variational autoencoder of the paper (section 2.1), hand-written on the `gemm` crate.
//!
//! ```text
//! x [T, F] -> encoder GRU (F -> H, `layers` deep) -> per step heads mu, logvar (H -> L)
//!          -> z = mu + exp(logvar / 2) * eps      (z = mu at inference)
//!          -> decoder GRU (L -> H, `layers` deep) -> linear (H -> F) = x' [T, F]
//! ```
//!
//! PyTorch's GRU equations and gate order (r, z, n) and PyTorch's parameter names, so weights can
//! be exchanged with PyTorch through safetensors (`enc.weight_ih_l0`, `mu.weight`, `out.bias`, ...).
//!
//! **Loss** (per batch of `B` windows of `W` steps): `MSE + beta * KL`, where MSE is the mean of
//! the squared error over all `B * W * F` elements and KL is `-1/2 Σ_l (1 + logvar - mu² -
//! e^logvar)`, summed over the `L` latent dimensions and averaged over the `B * W` time steps —
//! exactly the PyTorch reference in `tools/torch_ref.py`.
//!
//! Parameters live in one flat `Vec<f32>` (so the optimiser and gradient sums are single loops);
//! [`Layout`] maps names to ranges. `mu.weight` and `logvar.weight` are adjacent, forming one
//! `[2L, H]` head matrix that a single GEMM applies.

pub mod amx;
pub mod gru;
pub mod infer;
pub mod kernels;
pub mod packed;
pub mod precision;
pub mod stream;
pub mod vae;

use std::collections::HashMap;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Shape of a GRU-VAE.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GruVaeConfig {
    /// Input channels `F`.
    pub features: usize,
    /// GRU hidden size `H` (paper: 128..512).
    pub hidden: usize,
    /// Latent dimension `L` per step (paper: 3).
    pub latent: usize,
    /// GRU depth of encoder and decoder (the paper does not say; 1 as in the PyTorch reference).
    pub layers: usize,
}

/// Errors of building, loading or saving a model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("invalid model shape: {0}")]
    Shape(String),
    #[error("{origin}: {message}")]
    Weights { origin: String, message: String },
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

/// The largest channel count a model accepts.
pub const MAX_FEATURES: usize = 4096;
/// The largest GRU hidden size a model accepts (the paper searches 128..512).
pub const MAX_HIDDEN: usize = 4096;
/// The largest latent dimension (paper: 3); the KNN serves up to this many with a k-d tree.
pub const MAX_LATENT: usize = 16;
/// The deepest GRU stack a model accepts.
pub const MAX_LAYERS: usize = 8;
/// The most models one bundle may hold (`model.ensemble`).
pub const MAX_MEMBERS: usize = 16;
/// The largest safetensors weights file read ([`crate::bundle::MAX_BUNDLE_BYTES`] is the same).
pub const MAX_WEIGHTS_BYTES: u64 = 2 << 30;

impl GruVaeConfig {
    /// The shape rule of a model, the one place it is written: `1..=MAX_*` for every size. Checked
    /// when a model is built or read from a bundle (a configuration reaches here already checked,
    /// by the same limits, in [`crate::config`]).
    pub fn validate(&self) -> Result<(), ModelError> {
        for (name, v, max) in [
            ("features", self.features, MAX_FEATURES),
            ("hidden", self.hidden, MAX_HIDDEN),
            ("latent", self.latent, MAX_LATENT),
            ("layers", self.layers, MAX_LAYERS),
        ] {
            if !(1..=max).contains(&v) {
                return Err(ModelError::Shape(format!("{name} must be in 1..={max}, got {v}")));
            }
        }
        Ok(())
    }

    /// The number of parameters of this shape (what [`Layout::new`] lays out), with checked
    /// arithmetic: `None` when it overflows `usize`, so an unchecked shape (read from a file)
    /// can be sized before anything is allocated.
    pub fn param_count(&self) -> Option<usize> {
        let (f, h, l) = (self.features, self.hidden, self.latent);
        let h3 = h.checked_mul(3)?;
        // One GRU layer with input `i`: [3H, i] + [3H, H] + 2 * [3H].
        let layer = |i: usize| h3.checked_mul(i.checked_add(h)?.checked_add(2)?);
        let deep = |first: usize| -> Option<usize> {
            let rest = layer(h)?.checked_mul(self.layers.checked_sub(1)?)?;
            layer(first)?.checked_add(rest)
        };
        let heads = l.checked_mul(2)?.checked_mul(h.checked_add(1)?)?;
        let out = f.checked_mul(h.checked_add(1)?)?;
        deep(f)?.checked_add(heads)?.checked_add(deep(l)?)?.checked_add(out)
    }
}

/// Offsets of one GRU layer's parameters in the flat buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GruLayout {
    /// `[3H, I]`
    pub w_ih: usize,
    /// `[3H, H]`
    pub w_hh: usize,
    /// `[3H]`
    pub b_ih: usize,
    /// `[3H]`
    pub b_hh: usize,
    pub input: usize,
    pub hidden: usize,
}

impl GruLayout {
    /// The whole layer's range (its four tensors are contiguous).
    pub fn range(&self) -> std::ops::Range<usize> {
        self.w_ih..self.b_hh + 3 * self.hidden
    }
}

/// One named tensor in the flat buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    pub name: String,
    pub shape: Vec<usize>,
    pub offset: usize,
}

impl TensorInfo {
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.len()
    }
}

/// Where every parameter lives.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    pub enc: Vec<GruLayout>,
    pub dec: Vec<GruLayout>,
    /// `[2L, H]`: rows `0..L` are `mu.weight`, rows `L..2L` are `logvar.weight`.
    pub head_w: usize,
    /// `[2L]`
    pub head_b: usize,
    /// `[F, H]`
    pub out_w: usize,
    /// `[F]`
    pub out_b: usize,
    pub total: usize,
    pub tensors: Vec<TensorInfo>,
}

impl Layout {
    pub fn new(c: &GruVaeConfig) -> Layout {
        let (f, h, l) = (c.features, c.hidden, c.latent);
        let mut tensors = Vec::new();
        let mut off = 0usize;
        let mut push = |name: String, shape: Vec<usize>| {
            let o = off;
            off += shape.iter().product::<usize>();
            tensors.push(TensorInfo { name, shape, offset: o });
            o
        };
        let gru = |prefix: &str, first_in: usize, push: &mut dyn FnMut(String, Vec<usize>) -> usize| {
            (0..c.layers)
                .map(|k| {
                    let input = if k == 0 { first_in } else { h };
                    GruLayout {
                        w_ih: push(format!("{prefix}.weight_ih_l{k}"), vec![3 * h, input]),
                        w_hh: push(format!("{prefix}.weight_hh_l{k}"), vec![3 * h, h]),
                        b_ih: push(format!("{prefix}.bias_ih_l{k}"), vec![3 * h]),
                        b_hh: push(format!("{prefix}.bias_hh_l{k}"), vec![3 * h]),
                        input,
                        hidden: h,
                    }
                })
                .collect::<Vec<_>>()
        };
        let enc = gru("enc", f, &mut push);
        let head_w = push("mu.weight".into(), vec![l, h]);
        push("logvar.weight".into(), vec![l, h]);
        let head_b = push("mu.bias".into(), vec![l]);
        push("logvar.bias".into(), vec![l]);
        let dec = gru("dec", l, &mut push);
        let out_w = push("out.weight".into(), vec![f, h]);
        let out_b = push("out.bias".into(), vec![f]);
        Layout { enc, dec, head_w, head_b, out_w, out_b, total: off, tensors }
    }
}

/// A GRU-VAE: its shape, layout and parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct GruVae {
    pub config: GruVaeConfig,
    pub layout: Layout,
    /// All parameters, laid out by [`Layout`].
    pub params: Vec<f32>,
}

impl GruVae {
    /// A freshly initialised model, with PyTorch's default initialisation: every GRU tensor
    /// `U(-1/√H, 1/√H)`, linear weights and biases `U(-1/√in, 1/√in)`. Deterministic in `seed`.
    pub fn new(config: GruVaeConfig, seed: u64) -> Result<GruVae, ModelError> {
        config.validate()?;
        let layout = Layout::new(&config);
        let mut params = vec![0f32; layout.total];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Every tensor's fan-in is H: the GRUs' (PyTorch uses 1/sqrt(hidden) for all GRU
        // tensors) and the three linear layers' (their input is a hidden state).
        let bound = 1.0 / (config.hidden as f32).sqrt();
        for p in params.iter_mut() {
            *p = rng.random_range(-bound..bound);
        }
        Ok(GruVae { config, layout, params })
    }

    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.layout.total
    }

    /// The named tensor's values.
    pub fn tensor(&self, name: &str) -> Option<&[f32]> {
        self.layout.tensors.iter().find(|t| t.name == name).map(|t| &self.params[t.range()])
    }

    /// Serialises the parameters as safetensors with PyTorch's names (f32, little-endian).
    pub fn to_safetensors(&self) -> Vec<u8> {
        let views: Vec<(String, safetensors::tensor::TensorView)> = self
            .layout
            .tensors
            .iter()
            .map(|t| {
                let bytes: &[u8] = bytemuck_f32(&self.params[t.range()]);
                (
                    t.name.clone(),
                    safetensors::tensor::TensorView::new(safetensors::Dtype::F32, t.shape.clone(), bytes)
                        .expect("shape matches data by construction"),
                )
            })
            .collect();
        safetensors::serialize(views, None).expect("serialising in-memory tensors cannot fail")
    }

    /// Loads parameters from safetensors bytes; `origin` names the source in errors. Every tensor
    /// of the layout must be present with its exact shape and dtype F32; extra tensors are errors
    /// too (they mean a different architecture).
    pub fn from_safetensors(config: GruVaeConfig, bytes: &[u8], origin: &str) -> Result<GruVae, ModelError> {
        config.validate()?;
        let err = |message: String| ModelError::Weights { origin: origin.to_string(), message };
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| err(format!("not a valid safetensors file: {e}")))?;
        let layout = Layout::new(&config);
        let mut params = vec![0f32; layout.total];
        let mut expected: HashMap<&str, &TensorInfo> = layout.tensors.iter().map(|t| (t.name.as_str(), t)).collect();
        for (name, view) in st.tensors() {
            let info = expected
                .remove(name.as_str())
                .ok_or_else(|| err(format!("unexpected tensor `{name}` for this model shape")))?;
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(err(format!("tensor `{name}` has dtype {:?}, expected F32", view.dtype())));
            }
            if view.shape() != info.shape.as_slice() {
                return Err(err(format!("tensor `{name}` has shape {:?}, expected {:?}", view.shape(), info.shape)));
            }
            for (p, c) in params[info.range()].iter_mut().zip(view.data().chunks_exact(4)) {
                *p = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            }
        }
        if let Some(name) = expected.keys().next() {
            return Err(err(format!("tensor `{name}` is missing")));
        }
        if let Some(bad) = params.iter().position(|p| !p.is_finite()) {
            return Err(err(format!("parameter {bad} is not finite")));
        }
        Ok(GruVae { config, layout, params })
    }

    /// Writes the weights as a `.safetensors` file (atomically).
    pub fn save_safetensors(&self, path: &Path) -> Result<(), ModelError> {
        crate::fsutil::write_bytes_atomic(path, &self.to_safetensors())
            .map_err(|source| ModelError::Io { path: path.display().to_string(), source })
    }

    /// Reads weights from a `.safetensors` file.
    pub fn load_safetensors(config: GruVaeConfig, path: &Path) -> Result<GruVae, ModelError> {
        let bytes = crate::fsutil::read_regular(path, MAX_WEIGHTS_BYTES)
            .map_err(|source| ModelError::Io { path: path.display().to_string(), source })?;
        GruVae::from_safetensors(config, &bytes, &path.display().to_string())
    }
}

/// The little-endian bytes of an f32 slice.
fn bytemuck_f32(v: &[f32]) -> &[u8] {
    #[cfg(target_endian = "little")]
    {
        // SAFETY: f32 has no padding and any byte pattern is a valid u8; alignment of u8 is 1.
        unsafe { std::slice::from_raw_parts(v.as_ptr() as *const u8, std::mem::size_of_val(v)) }
    }
    #[cfg(not(target_endian = "little"))]
    compile_error!("checkup's safetensors I/O assumes a little-endian target");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> GruVaeConfig {
        GruVaeConfig { features: 5, hidden: 8, latent: 3, layers: 2 }
    }

    #[test]
    fn layout_names_shapes_and_contiguity() {
        let l = Layout::new(&cfg());
        let names: Vec<&str> = l.tensors.iter().map(|t| t.name.as_str()).collect();
        assert_eq!(names[..4], ["enc.weight_ih_l0", "enc.weight_hh_l0", "enc.bias_ih_l0", "enc.bias_hh_l0"]);
        assert!(names.contains(&"dec.weight_ih_l1") && names.contains(&"out.bias"));
        assert_eq!(l.enc[0].input, 5);
        assert_eq!(l.enc[1].input, 8);
        assert_eq!(l.dec[0].input, 3);
        // Tensors tile the buffer without gaps.
        let mut off = 0;
        for t in &l.tensors {
            assert_eq!(t.offset, off, "{}", t.name);
            off += t.len();
        }
        assert_eq!(off, l.total);
        // Head: mu.weight then logvar.weight, adjacent.
        let lv = l.tensors.iter().find(|t| t.name == "logvar.weight").unwrap();
        assert_eq!(lv.offset, l.head_w + 3 * 8);
    }

    #[test]
    fn param_count_is_the_layout_total_and_checked() {
        for c in [
            cfg(),
            GruVaeConfig { features: 1, hidden: 1, latent: 1, layers: 1 },
            GruVaeConfig { features: 17, hidden: 32, latent: 16, layers: 8 },
        ] {
            assert_eq!(c.param_count(), Some(Layout::new(&c).total), "{c:?}");
        }
        let huge = GruVaeConfig { features: 1 << 62, hidden: 8, latent: 3, layers: 1 };
        assert_eq!(huge.param_count(), None);
        assert_eq!(GruVaeConfig { layers: 0, ..cfg() }.param_count(), None);
    }

    #[test]
    fn init_is_seeded_and_bounded() {
        let a = GruVae::new(cfg(), 1).unwrap();
        let b = GruVae::new(cfg(), 1).unwrap();
        let c = GruVae::new(cfg(), 2).unwrap();
        assert_eq!(a.params, b.params);
        assert_ne!(a.params, c.params);
        let bound = 1.0 / 8f32.sqrt();
        assert!(a.params.iter().all(|p| p.abs() <= bound));
    }

    #[test]
    fn safetensors_round_trip_and_errors() {
        let a = GruVae::new(cfg(), 3).unwrap();
        let bytes = a.to_safetensors();
        let b = GruVae::from_safetensors(cfg(), &bytes, "mem").unwrap();
        assert_eq!(a, b);
        let other = GruVaeConfig { hidden: 16, ..cfg() };
        let e = GruVae::from_safetensors(other, &bytes, "mem").unwrap_err().to_string();
        assert!(e.contains("shape") && e.starts_with("mem:"), "{e}");
        let e = GruVae::from_safetensors(GruVaeConfig { layers: 1, ..cfg() }, &bytes, "mem").unwrap_err().to_string();
        assert!(e.contains("unexpected tensor"), "{e}");
        let e = GruVae::from_safetensors(cfg(), &bytes[..bytes.len() / 2], "mem").unwrap_err().to_string();
        assert!(e.contains("not a valid safetensors"), "{e}");
        assert!(GruVaeConfig { latent: 0, ..cfg() }.validate().is_err());
    }
}
