//! The model bundle: one file with everything `checkup score` needs — format version, config,
//! channel names and sample rate, scaler, GRU-VAE weights (safetensors, PyTorch names), the KNN
//! reference set, the threshold, the training history and provenance.
//!
//! Layout (all integers little-endian):
//!
//! ```text
//! magic      8 bytes  "CHKUPMDL"
//! version    u32      FORMAT_VERSION
//! header     u64 len + JSON   (BundleHeader)
//! weights    u64 len + safetensors (the GRU-VAE)
//! reference  u64 len + safetensors ("latents" [N, L], "errors" [N, F])
//! ... one more (weights, reference) pair per further ensemble member (`header.members`)
//! checksum   32 bytes SHA-256 of everything before it
//! ```
//!
//! A bundle of one model (`model.ensemble = 1`) has no `members` key and keeps the bytes of a
//! bundle written before ensembles existed.
//!
//! Written atomically. Reading checks, in order: magic (not a checkup model), version (written
//! by another checkup format), length fields (truncated), checksum (corrupt), then each section's
//! own validity, so every failure names what is wrong with which file.
//!
//! **A bundle is untrusted input.** The checksum guards against accidental corruption
//! (integrity), not against a deliberately crafted file: anyone can recompute it. So every header
//! field is checked against every other before anything is sized from it ([`BundleHeader::validate`]):
//! the model shape within the `model::MAX_*` limits, with checked arithmetic for its parameter
//! count, and the weights section long enough for that count; the embedded configuration checked
//! exactly like a configuration file and agreeing with the model shape; the scaler's vectors, the
//! calibration's reference scores and the KNN reference's dimensions the length of the channel list
//! (and latent size); the sample rate and threshold finite. Only a regular file of at most
//! [`MAX_BUNDLE_BYTES`] is read.
//!
//! **Keys added to the configuration later.** The embedded configuration fills a key it lacks
//! with the current default, except the score keys of [`KEYS_OLDER_BUNDLES_LACK`]: a bundle
//! written before such a key existed gets the value that reproduces how it scored then, so its
//! scores do not change when they are recomputed (a new default that differs from the old
//! behaviour would otherwise change them silently).

use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::channel_info::ChannelTable;
use crate::config::Config;
use crate::knn::KnnReference;
use crate::model::{GruVae, GruVaeConfig};
use crate::scaler::StandardScaler;
use crate::threshold::Threshold;
use crate::train::EpochRecord;

/// `[score]` keys added after bundles were first written, each with the value that scores a
/// bundle lacking it as checkup did before the key existed (module docs).
pub const KEYS_OLDER_BUNDLES_LACK: &[(&str, LegacyValue)] = &[
    // Eq. 2 unclamped: the KNN's expected error before the relative floor (default 1) existed.
    ("relative_error_floor", LegacyValue::Number(0.0)),
    // The threshold between two val scores at their arithmetic midpoint.
    ("threshold_midpoint", LegacyValue::Text("arithmetic")),
];

/// A value of [`KEYS_OLDER_BUNDLES_LACK`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LegacyValue {
    Number(f64),
    Text(&'static str),
}

/// Inserts each of [`KEYS_OLDER_BUNDLES_LACK`] that the header's `config.score` lacks.
fn fill_keys_older_bundles_lack(header: &mut serde_json::Value) {
    let Some(score) = header.pointer_mut("/config/score").and_then(|v| v.as_object_mut()) else {
        return;
    };
    for &(key, value) in KEYS_OLDER_BUNDLES_LACK {
        score.entry(key).or_insert_with(|| match value {
            LegacyValue::Number(x) => serde_json::json!(x),
            LegacyValue::Text(t) => serde_json::json!(t),
        });
    }
}

pub const MAGIC: &[u8; 8] = b"CHKUPMDL";
/// Bumped whenever the layout or the header's meaning changes.
pub const FORMAT_VERSION: u32 = 1;
/// The largest bundle checkup reads or writes (2 GiB): far above any model within the
/// configuration limits that checkup trains in practice (the default model is well under 1 MiB),
/// and a bound on what a hostile or mistaken `--model` can make it read into memory.
pub const MAX_BUNDLE_BYTES: u64 = crate::model::MAX_WEIGHTS_BYTES;

/// Where a model came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// SHA-256 (hex) of the dataset's manifest.csv.
    pub manifest_sha256: String,
    pub dataset: String,
    pub seed: u64,
    pub crate_version: String,
    /// Unix time (s) when training finished.
    pub trained_at_unix: u64,
    pub training_seconds: f64,
    /// Training was stopped by the user; the best weights so far were kept.
    pub interrupted: bool,
    /// Which split the KNN reference set came from (`knn`, or `train` as fallback).
    pub reference_split: String,
    /// Threads used in training (bit-identical results need the same count).
    pub threads: usize,
    /// The arithmetic stateless inference ran with when the reference set, the calibration and
    /// the threshold were computed (`model.precision` resolved on the training machine); absent
    /// in bundles written before the setting existed, which were fp32.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inference_arithmetic: Option<crate::model::precision::Arithmetic>,
}

/// One phase of training (pre-training or the final training) for the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingPhase {
    pub name: String,
    pub history: Vec<EpochRecord>,
    pub best_epoch: usize,
    pub stopped_early: bool,
}

/// Everything in the bundle except the two tensor sections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BundleHeader {
    pub config: Config,
    pub model: GruVaeConfig,
    pub channels: Vec<String>,
    pub sample_rate_hz: f64,
    pub scaler: StandardScaler,
    pub threshold: Option<Threshold>,
    pub phases: Vec<TrainingPhase>,
    pub provenance: Provenance,
    /// Unit and subsystem of the channels, from the training data's `channels.csv`. Optional
    /// within format version 1: bundles written before it have none and load with an empty
    /// table, and an empty table is not written, so such bundles keep their bytes.
    #[serde(default, skip_serializing_if = "ChannelTable::is_empty")]
    pub channel_info: ChannelTable,
    /// The reference runs' channel scores for the calibrated score (`score.calibration`);
    /// absent in bundles written before it existed, which then score uncalibrated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<crate::calibration::ReferenceScores>,
    /// The train and knn runs' whole-run statistics for `score.statistics_weight`, shared by
    /// every member; absent in bundles written before it existed, which then score the
    /// sequence model alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub statistics: Option<crate::statistics::StatisticsReference>,
    /// The ensemble's members after the first (`model.ensemble` - 1 of them); the first member is
    /// the model, reference set, calibration and phases above.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub members: Vec<MemberHeader>,
}

/// What the header records of one further ensemble member (its tensors are their own sections).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MemberHeader {
    /// The member's training seed (`train.seed` + its index).
    pub seed: u64,
    pub phases: Vec<TrainingPhase>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<crate::calibration::ReferenceScores>,
}

/// A further ensemble member's trained model and KNN reference set.
#[derive(Debug)]
pub struct MemberTensors {
    pub model: GruVae,
    pub reference: KnnReference,
}

/// One ensemble member seen whole: what scoring a run with it needs.
#[derive(Debug, Clone, Copy)]
pub struct Member<'a> {
    pub seed: u64,
    pub model: &'a GruVae,
    pub reference: &'a KnnReference,
    pub calibration: Option<&'a crate::calibration::ReferenceScores>,
    /// The member's training phases, in order.
    pub phases: &'a [TrainingPhase],
}

pub use crate::model::MAX_MEMBERS;

/// A whole model bundle in memory.
#[derive(Debug)]
pub struct Bundle {
    pub header: BundleHeader,
    /// The first (or only) member's model.
    pub model: GruVae,
    /// The first member's KNN reference set.
    pub reference: KnnReference,
    /// Members after the first, in the order of `header.members`.
    pub more: Vec<MemberTensors>,
}

/// Why a bundle cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    #[error("{path}: cannot read: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: cannot write: {source}")]
    Write { path: String, source: std::io::Error },
    #[error("{path}: not a checkup model file (bad magic bytes)")]
    NotABundle { path: String },
    #[error(
        "{path}: model file format version {found}, this checkup reads version {FORMAT_VERSION}; retrain or use the checkup version that wrote it"
    )]
    Version { path: String, found: u32 },
    #[error("{path}: truncated model file ({section} section incomplete)")]
    Truncated { path: String, section: &'static str },
    #[error("{path}: corrupt model file (checksum mismatch)")]
    Checksum { path: String },
    #[error("{path}: invalid {section} section: {message}")]
    Section { path: String, section: &'static str, message: String },
}

impl Bundle {
    /// Every member, the first one first.
    pub fn members(&self) -> Vec<Member<'_>> {
        let h = &self.header;
        let first = Member {
            seed: h.provenance.seed,
            model: &self.model,
            reference: &self.reference,
            calibration: h.calibration.as_ref(),
            phases: &h.phases,
        };
        std::iter::once(first)
            .chain(h.members.iter().zip(&self.more).map(|(m, t)| Member {
                seed: m.seed,
                model: &t.model,
                reference: &t.reference,
                calibration: m.calibration.as_ref(),
                phases: &m.phases,
            }))
            .collect()
    }

    /// Serialises the bundle.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.header).expect("the header is plain data");
        let mut sections = vec![header, self.model.to_safetensors(), reference_to_safetensors(&self.reference)];
        for m in &self.more {
            sections.push(m.model.to_safetensors());
            sections.push(reference_to_safetensors(&m.reference));
        }
        let mut out = Vec::with_capacity(64 + sections.iter().map(|s| s.len() + 8).sum::<usize>());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        for s in &sections {
            out.extend_from_slice(&(s.len() as u64).to_le_bytes());
            out.extend_from_slice(s);
        }
        let sum = Sha256::digest(&out);
        out.extend_from_slice(&sum);
        out
    }

    /// Parses bundle bytes; `origin` names the source in errors.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Bundle, BundleError> {
        let path = origin.to_string();
        let head = &bytes[..bytes.len().min(8)];
        if head.is_empty() || &MAGIC[..head.len()] != head {
            return Err(BundleError::NotABundle { path });
        }
        if bytes.len() < 12 {
            return Err(BundleError::Truncated { path, section: if bytes.len() < 8 { "magic" } else { "version" } });
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
        if version != FORMAT_VERSION {
            return Err(BundleError::Version { path, found: version });
        }
        let mut pos = 12;
        let mut sections: Vec<&[u8]> = Vec::with_capacity(3);
        // Three sections, then a (weights, reference) pair per further member until only the
        // checksum is left; the header, read after the checksum, must agree on the count.
        while sections.len() < 1 + 2 * MAX_MEMBERS {
            let further = sections.len() >= 3;
            if further && bytes.len().saturating_sub(pos) <= 32 {
                break;
            }
            let name = match sections.len() {
                0 => "header",
                n if n % 2 == 1 => "weights",
                _ => "reference",
            };
            let section = (|| {
                let len = u64::from_le_bytes(bytes.get(pos..pos + 8)?.try_into().ok()?);
                let start = pos + 8;
                let end = usize::try_from(len).ok().and_then(|l| start.checked_add(l))?;
                Some((bytes.get(start..end)?, end))
            })();
            match section {
                Some((s, end)) => {
                    sections.push(s);
                    pos = end;
                }
                // Bytes after the last member that are no section: the checksum check names them.
                None if further => break,
                None => return Err(BundleError::Truncated { path, section: name }),
            }
        }
        let stored =
            bytes.get(pos..pos + 32).ok_or(BundleError::Truncated { path: path.clone(), section: "checksum" })?;
        if bytes.len() != pos + 32 || Sha256::digest(&bytes[..pos]).as_slice() != stored {
            return Err(BundleError::Checksum { path });
        }
        let bad =
            |section: &'static str, message: String| BundleError::Section { path: path.clone(), section, message };
        let mut header: serde_json::Value =
            serde_json::from_slice(sections[0]).map_err(|e| bad("header", e.to_string()))?;
        fill_keys_older_bundles_lack(&mut header);
        let header: BundleHeader = serde_json::from_value(header).map_err(|e| bad("header", e.to_string()))?;
        header.validate(sections[1].len()).map_err(|m| bad("header", m))?;
        let model =
            GruVae::from_safetensors(header.model, sections[1], origin).map_err(|e| bad("weights", e.to_string()))?;
        let reference = reference_from_safetensors(sections[2], header.model.latent, header.channels.len())
            .map_err(|m| bad("reference", m))?;
        if header.scaler.n_channels() != header.channels.len() || header.model.features != header.channels.len() {
            return Err(bad("header", "channel count differs between scaler, model and channel list".into()));
        }
        if sections.len() != 3 + 2 * header.members.len() {
            return Err(bad(
                "header",
                format!(
                    "{} ensemble members listed, the file holds tensors for {}",
                    header.members.len() + 1,
                    (sections.len() - 1) / 2
                ),
            ));
        }
        let mut more = Vec::with_capacity(header.members.len());
        for pair in sections[3..].chunks_exact(2) {
            let model =
                GruVae::from_safetensors(header.model, pair[0], origin).map_err(|e| bad("weights", e.to_string()))?;
            let reference = reference_from_safetensors(pair[1], header.model.latent, header.channels.len())
                .map_err(|m| bad("reference", m))?;
            more.push(MemberTensors { model, reference });
        }
        Ok(Bundle { header, model, reference, more })
    }

    /// Writes the bundle to `path` atomically (only over a regular file or a new name, under the
    /// output's lock: see [`crate::fsutil`]). A bundle that could not be read back (its header
    /// fails [`BundleHeader::validate`], or it is over [`MAX_BUNDLE_BYTES`]) is not written.
    pub fn save(&self, path: &Path) -> Result<(), BundleError> {
        let write_err = |source| BundleError::Write { path: path.display().to_string(), source };
        // What could not be read back is not written.
        self.header.validate(self.model.n_params().saturating_mul(4)).map_err(|message| BundleError::Section {
            path: path.display().to_string(),
            section: "header",
            message,
        })?;
        let bytes = self.to_bytes();
        if bytes.len() as u64 > MAX_BUNDLE_BYTES {
            return Err(write_err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("the bundle is {} bytes, over the limit of {MAX_BUNDLE_BYTES}", bytes.len()),
            )));
        }
        crate::fsutil::write_bytes_atomic(path, &bytes).map_err(write_err)
    }

    /// Reads and checks a bundle file: a regular file of at most [`MAX_BUNDLE_BYTES`].
    pub fn load(path: &Path) -> Result<Bundle, BundleError> {
        let bytes = crate::fsutil::read_regular(path, MAX_BUNDLE_BYTES)
            .map_err(|source| BundleError::Io { path: path.display().to_string(), source })?;
        Bundle::from_bytes(&bytes, &path.display().to_string())
    }
}

impl BundleHeader {
    /// Checks every field against every other before anything is allocated from them;
    /// `weights_len` is the byte length of the weights section. The message says which field.
    pub fn validate(&self, weights_len: usize) -> Result<(), String> {
        let m = &self.model;
        m.validate().map_err(|e| format!("model: {e}"))?;
        let params = m.param_count().ok_or("model: the parameter count overflows")?;
        let need = params.checked_mul(4).ok_or("model: the parameter count overflows")?;
        if weights_len < need {
            return Err(format!(
                "the model shape needs {params} parameters ({need} bytes), the weights section has {weights_len} bytes"
            ));
        }
        let f = self.channels.len();
        if m.features != f {
            return Err(format!("model.features is {}, the channel list has {f} channels", m.features));
        }
        let mut seen = std::collections::HashSet::new();
        if let Some(c) = self.channels.iter().find(|c| c.is_empty() || !seen.insert(c.as_str())) {
            return Err(format!("channel `{c}` is empty or listed twice"));
        }
        let checked = self.config.clone().check().map_err(|e| format!("config: {e}"))?;
        let shape = checked.model_shape(f);
        if shape != *m {
            return Err(format!("config.model gives the shape {shape:?}, the model is {m:?}"));
        }
        if !(self.sample_rate_hz.is_finite() && self.sample_rate_hz > 0.0) {
            return Err(format!("sample_rate_hz must be finite and > 0, got {}", self.sample_rate_hz));
        }
        let s = &self.scaler;
        for (name, len) in [("mean", s.mean.len()), ("scale", s.scale.len()), ("constant", s.constant.len())] {
            if len != f {
                return Err(format!("scaler.{name} has {len} values for {f} channels"));
            }
        }
        if let Some(i) = s.mean.iter().position(|v| !v.is_finite()) {
            return Err(format!("scaler.mean of channel `{}` is not finite", self.channels[i]));
        }
        if let Some(i) = s.scale.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("scaler.scale of channel `{}` must be finite and > 0", self.channels[i]));
        }
        if let Some(t) = &self.threshold
            && !t.value.is_finite()
        {
            return Err(format!("threshold.value must be finite, got {}", t.value));
        }
        if self.members.len() >= MAX_MEMBERS {
            return Err(format!("{} ensemble members, at most {MAX_MEMBERS}", self.members.len() + 1));
        }
        let calibrations =
            std::iter::once(self.calibration.as_ref()).chain(self.members.iter().map(|m| m.calibration.as_ref()));
        for (i, r) in calibrations.enumerate() {
            let Some(r) = r else { continue };
            let which = if i == 0 { "calibration".to_string() } else { format!("members[{}].calibration", i - 1) };
            if r.runs.is_empty() || !r.is_consistent(f) {
                return Err(format!(
                    "{which} has {} centres, {} scores and {} low-side scores of {} runs; the model has {f} channels",
                    r.centre.len(),
                    r.s_f.len(),
                    r.s_low.len(),
                    r.runs.len()
                ));
            }
            if r.centre.iter().chain(&r.s_f).chain(&r.s_low).chain(&r.low_centre).any(|v| !v.is_finite()) {
                return Err(format!("{which} has a value that is not finite"));
            }
        }
        if let Some(st) = &self.statistics
            && !st.is_consistent(f)
        {
            return Err(format!(
                "statistics of {} runs has {} means, {} scales, {} centres, {} spreads, {} held centres, {} \
                 held spreads and {} reference values, not all finite (scales and spreads > 0); the model has \
                 {f} channels and the statistics say {} per channel (4 or 5)",
                st.runs,
                st.mean.len(),
                st.scale.len(),
                st.centre.len(),
                st.spread.len(),
                st.held_centre.len(),
                st.held_spread.len(),
                st.reference.len(),
                st.per_channel
            ));
        }
        Ok(())
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn reference_to_safetensors(r: &KnnReference) -> Vec<u8> {
    let (l, f, n) = (r.latent_dim(), r.channels(), r.len());
    let lat = f32_bytes(r.latents());
    let err = f32_bytes(r.errors());
    let views = vec![
        ("latents", safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![n, l], &lat).expect("shape")),
        ("errors", safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![n, f], &err).expect("shape")),
    ];
    safetensors::serialize(views, None).expect("in-memory tensors serialise")
}

fn reference_from_safetensors(bytes: &[u8], l: usize, f: usize) -> Result<KnnReference, String> {
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    let get = |name: &str, cols: usize| -> Result<Vec<f32>, String> {
        let t = st.tensor(name).map_err(|_| format!("tensor `{name}` is missing"))?;
        if t.dtype() != safetensors::Dtype::F32 || t.shape().len() != 2 || t.shape()[1] != cols {
            return Err(format!(
                "tensor `{name}` has dtype {:?} shape {:?}, expected F32 [N, {cols}]",
                t.dtype(),
                t.shape()
            ));
        }
        Ok(t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    };
    let lat = get("latents", l)?;
    let err = get("errors", f)?;
    KnnReference::new(lat, err, l, f).map_err(|e| e.to_string())
}

/// SHA-256 of bytes, as lowercase hex (for provenance).
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ThresholdRule;

    fn bundle() -> Bundle {
        let model = GruVae::new(GruVaeConfig { features: 3, hidden: 8, latent: 2, layers: 1 }, 5).unwrap();
        let scaler = StandardScaler::fit([&[1.0f32, 2.0, 3.0, 2.0, 5.0, 9.0][..]], 3).unwrap();
        let reference = KnnReference::new(vec![0.1, 0.2, 0.3, -0.4, 1e-7, 5.0], vec![0.5; 9], 2, 3).unwrap();
        let mut config = Config::default();
        (config.model.hidden, config.model.latent) = (8, 2);
        let header = BundleHeader {
            config,
            model: model.config,
            channels: vec!["a".into(), "b".into(), "c".into()],
            sample_rate_hz: 100.0,
            scaler,
            threshold: Some(Threshold {
                value: 1.2345678901234567,
                rule: ThresholdRule::MaxF1,
                f1_on_fit: Some(0.9),
                fpr_on_fit: 0.1,
            }),
            phases: vec![],
            provenance: Provenance {
                manifest_sha256: sha256_hex(b"x"),
                dataset: "d".into(),
                seed: 1,
                crate_version: "0".into(),
                trained_at_unix: 2,
                training_seconds: 0.5,
                interrupted: false,
                reference_split: "knn".into(),
                threads: 2,
                inference_arithmetic: Some(crate::model::precision::Arithmetic::Bf16),
            },
            channel_info: ChannelTable::default(),
            calibration: crate::calibration::ReferenceScores::new(
                vec!["r0".into(), "r1".into()],
                &[vec![0.5, 1.0, 2.0], vec![0.25, 3.0, 1e-3]],
                &[vec![0.1, 0.2, 0.3], vec![0.05, 1.0, 1e-4]],
            ),
            statistics: crate::statistics::StatisticsReference::fit(
                &[
                    crate::statistics::RunMoments::of(&[0.5, 1.0, 2.0, 0.25, 3.0, 1e-3], 3),
                    crate::statistics::RunMoments::of(&[0.1, 0.2, 0.3, 0.05, 1.0, 1e-4, 7.0, 8.0, 9.0], 3),
                ],
                crate::statistics::StatisticsSpread::Mad,
            ),
            members: vec![],
        };
        Bundle { header, model, reference, more: vec![] }
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let b = bundle();
        let bytes = b.to_bytes();
        let back = Bundle::from_bytes(&bytes, "m").unwrap();
        assert_eq!(back.header, b.header);
        assert_eq!(back.model, b.model);
        assert_eq!(back.reference.latents(), b.reference.latents());
        assert_eq!(back.reference.errors(), b.reference.errors());
        assert_eq!(back.to_bytes(), bytes);
    }

    /// `bundle()` with two further members (seeds 7 and 8).
    fn ensemble() -> Bundle {
        let mut b = bundle();
        for seed in [7u64, 8] {
            let model = GruVae::new(b.header.model, seed).unwrap();
            let reference = KnnReference::new(vec![seed as f32; 4], vec![0.25; 6], 2, 3).unwrap();
            b.header.members.push(MemberHeader { seed, phases: vec![], calibration: b.header.calibration.clone() });
            b.more.push(MemberTensors { model, reference });
        }
        b
    }

    #[test]
    fn an_ensemble_round_trips_and_its_member_count_is_checked() {
        let b = ensemble();
        let bytes = b.to_bytes();
        let back = Bundle::from_bytes(&bytes, "e").unwrap();
        assert_eq!(back.to_bytes(), bytes);
        let m = back.members();
        assert_eq!(m.iter().map(|m| m.seed).collect::<Vec<_>>(), vec![1, 7, 8]);
        assert_eq!(m[2].model.params, b.more[1].model.params);
        assert_eq!(m[1].reference.latents(), b.more[0].reference.latents());
        assert_ne!(m[0].model.params, m[1].model.params);
        // One member fewer in the header than in the file, and the other way round.
        let mut h = header_json(&bytes);
        h["members"].as_array_mut().unwrap().pop();
        let e = Bundle::from_bytes(&with_header(&bytes, &h), "e.ckp").unwrap_err().to_string();
        assert!(e.contains("e.ckp") && e.contains("2 ensemble members listed") && e.contains("for 3"), "{e}");
        let mut h = header_json(&bytes);
        let extra = h["members"][0].clone();
        h["members"].as_array_mut().unwrap().push(extra);
        let e = Bundle::from_bytes(&with_header(&bytes, &h), "e.ckp").unwrap_err().to_string();
        assert!(e.contains("4 ensemble members listed"), "{e}");
        // A cut through the last member's tensors is found.
        for cut in [bytes.len() - 33, bytes.len() - 200] {
            let e = Bundle::from_bytes(&bytes[..cut], "e.ckp").unwrap_err().to_string();
            assert!(e.contains("truncated") || e.contains("checksum"), "cut {cut}: {e}");
        }
    }

    #[test]
    fn every_corruption_has_its_error() {
        let bytes = bundle().to_bytes();
        let msg = |b: &[u8]| Bundle::from_bytes(b, "m.ckp").unwrap_err().to_string();
        assert!(msg(b"").contains("not a checkup model"));
        assert!(msg(b"hello world, not a model").contains("not a checkup model"));
        let mut v = bytes.clone();
        v[8] = 9;
        assert!(msg(&v).contains("format version 9"), "{}", msg(&v));
        for cut in [10, 12, 30, bytes.len() / 2, bytes.len() - 40, bytes.len() - 1] {
            let m = msg(&bytes[..cut]);
            assert!(m.contains("m.ckp") && (m.contains("truncated") || m.contains("checksum")), "cut {cut}: {m}");
        }
        assert!(msg(&bytes[..bytes.len() / 2]).contains("truncated"));
        let mut v = bytes.clone();
        let mid = v.len() / 2;
        v[mid] ^= 0x40;
        assert!(msg(&v).contains("checksum"), "{}", msg(&v));
        let mut v = bytes.clone();
        v.push(0);
        assert!(msg(&v).contains("checksum"));
    }

    /// The header section's JSON of bundle bytes.
    fn header_json(bytes: &[u8]) -> serde_json::Value {
        let len = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
        serde_json::from_slice(&bytes[20..20 + len]).unwrap()
    }

    /// `bytes` with the header section replaced by `header` (length and checksum fixed up).
    fn with_header(bytes: &[u8], header: &serde_json::Value) -> Vec<u8> {
        let len = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
        let new = serde_json::to_vec(header).unwrap();
        let mut out = bytes[..12].to_vec();
        out.extend_from_slice(&(new.len() as u64).to_le_bytes());
        out.extend_from_slice(&new);
        out.extend_from_slice(&bytes[20 + len..bytes.len() - 32]);
        let sum = Sha256::digest(&out);
        out.extend_from_slice(&sum);
        out
    }

    #[test]
    fn channel_info_is_optional_in_the_header() {
        use crate::channel_info::ChannelInfo;
        // A bundle of a data set without channels.csv has no `channel_info` key: the bytes an
        // older checkup wrote, and that it reads.
        let plain = bundle().to_bytes();
        assert!(header_json(&plain).get("channel_info").is_none());
        assert!(Bundle::from_bytes(&plain, "m").unwrap().header.channel_info.is_empty());
        // With metadata the key is there and round-trips, in the same format version.
        let mut b = bundle();
        b.header.channel_info = ChannelTable::new(vec![
            ChannelInfo::new("a", "deg", "steering", ""),
            ChannelInfo::new("c", "", "brakes", ""),
        ]);
        let bytes = b.to_bytes();
        assert_eq!(bytes[8..12], FORMAT_VERSION.to_le_bytes());
        let back = Bundle::from_bytes(&bytes, "m").unwrap();
        assert_eq!(back.header, b.header);
        assert_eq!(back.header.channel_info.subsystem("c"), Some("brakes"));
        // Removing the key (what a bundle from before the field looks like) still loads.
        let mut h = header_json(&bytes);
        h.as_object_mut().unwrap().remove("channel_info");
        let old = Bundle::from_bytes(&with_header(&bytes, &h), "old").unwrap();
        assert!(old.header.channel_info.is_empty());
        assert_eq!(old.to_bytes(), plain);
    }

    #[test]
    fn keys_older_bundles_lack_keep_their_old_behaviour() {
        use crate::config::Midpoint;
        let mut b = bundle();
        b.header.config.score.relative_error_floor = 0.5;
        b.header.config.score.threshold_midpoint = Midpoint::Geometric;
        let bytes = b.to_bytes();
        // Present: kept as written.
        let back = Bundle::from_bytes(&bytes, "m").unwrap();
        assert_eq!(back.header.config.score.relative_error_floor, 0.5);
        assert_eq!(back.header.config.score.threshold_midpoint, Midpoint::Geometric);
        // Absent (a bundle from before the keys): eq. 2 unclamped and the arithmetic midpoint,
        // not today's defaults (1 and geometric).
        let mut h = header_json(&bytes);
        let score = h.pointer_mut("/config/score").unwrap().as_object_mut().unwrap();
        for (key, _) in KEYS_OLDER_BUNDLES_LACK {
            assert!(score.remove(*key).is_some(), "{key} is a [score] key of the bundle");
        }
        let old = Bundle::from_bytes(&with_header(&bytes, &h), "old").unwrap();
        assert_eq!(old.header.config.score.relative_error_floor, 0.0);
        assert_eq!(old.header.config.score.threshold_midpoint, Midpoint::Arithmetic);
        assert_ne!(Config::default().score.relative_error_floor, 0.0);
        assert_ne!(Config::default().score.threshold_midpoint, Midpoint::Arithmetic);
        // A filled-in value is checked like any other: a crafted one out of range is refused.
        let mut h = header_json(&bytes);
        h["config"]["score"]["relative_error_floor"] = serde_json::json!(7.0);
        let e = Bundle::from_bytes(&with_header(&bytes, &h), "bad").unwrap_err().to_string();
        assert!(e.contains("relative_error_floor"), "{e}");
    }

    /// The error of `bytes` with the header edited by `edit` and the checksum recomputed.
    fn crafted(edit: impl FnOnce(&mut serde_json::Value)) -> String {
        let bytes = bundle().to_bytes();
        let mut h = header_json(&bytes);
        edit(&mut h);
        Bundle::from_bytes(&with_header(&bytes, &h), "m.ckp").unwrap_err().to_string()
    }

    #[test]
    fn a_crafted_header_is_an_error_not_an_allocation() {
        let e = crafted(|h| h["model"]["features"] = 1_000_000_000u64.into());
        assert!(e.contains("m.ckp") && e.contains("features must be in 1..=4096"), "{e}");
        let e = crafted(|h| h["model"]["features"] = (1u64 << 62).into());
        assert!(e.contains("features must be in 1..=4096"), "{e}");
        let e = crafted(|h| h["model"]["hidden"] = 4096.into());
        assert!(e.contains("weights section has"), "a shape the weights cannot hold: {e}");
        let e = crafted(|h| h["config"]["model"]["window"] = 0.into());
        assert!(e.contains("model.window must be"), "{e}");
        let e = crafted(|h| h["config"]["model"]["hidden"] = 16.into());
        assert!(e.contains("config.model gives the shape"), "{e}");
        let e = crafted(|h| {
            h["scaler"]["scale"].as_array_mut().unwrap().pop();
        });
        assert!(e.contains("scaler.scale has 2 values for 3 channels"), "{e}");
        let e = crafted(|h| h["scaler"]["scale"][1] = 0.0.into());
        assert!(e.contains("scaler.scale of channel `b`"), "{e}");
        let e = crafted(|h| {
            h["scaler"]["constant"].as_array_mut().unwrap().push(true.into());
        });
        assert!(e.contains("scaler.constant has 4 values"), "{e}");
        let e = crafted(|h| {
            h["calibration"]["s_f"].as_array_mut().unwrap().pop();
        });
        assert!(e.contains("calibration has 3 centres, 5 scores and 6 low-side scores of 2 runs"), "{e}");
        let e = crafted(|h| {
            h["statistics"]["spread"].as_array_mut().unwrap().pop();
        });
        assert!(
            e.contains("statistics of 2 runs has 3 means, 3 scales, 15 centres, 14 spreads, 3 held centres"),
            "{e}"
        );
        let e = crafted(|h| h["statistics"]["held_spread"][2] = 0.0.into());
        assert!(e.contains("held spreads and 30 reference values, not all finite"), "{e}");
        let e = crafted(|h| {
            h["statistics"]["reference"].as_array_mut().unwrap().pop();
        });
        assert!(e.contains("and 29 reference values"), "{e}");
        let e = crafted(|h| h["statistics"]["per_channel"] = 1_000_000_000_000u64.into());
        assert!(e.contains("the statistics say 1000000000000 per channel (4 or 5)"), "{e}");
        let e = crafted(|h| h["statistics"]["scale"][0] = (-1.0).into());
        assert!(e.contains("statistics of 2 runs") && e.contains("scales and spreads > 0"), "{e}");
        let e = crafted(|h| h["sample_rate_hz"] = 0.0.into());
        assert!(e.contains("sample_rate_hz must be finite and > 0"), "{e}");
        let e = crafted(|h| h["channels"][2] = "a".into());
        assert!(e.contains("channel `a` is empty or listed twice"), "{e}");
        let e = crafted(|h| {
            h["channels"].as_array_mut().unwrap().pop();
        });
        assert!(e.contains("model.features is 3, the channel list has 2"), "{e}");
    }

    #[test]
    fn knn_reference_dimensions_must_match_the_model() {
        let mut b = bundle();
        // A reference of latent size 1 in a model of latent size 2.
        b.reference = KnnReference::new(vec![0.1, 0.2], vec![0.5; 6], 1, 3).unwrap();
        let e = Bundle::from_bytes(&b.to_bytes(), "m.ckp").unwrap_err().to_string();
        assert!(e.contains("invalid reference section") && e.contains("expected F32 [N, 2]"), "{e}");
    }

    #[test]
    fn only_a_regular_file_is_read_as_a_bundle() {
        let e = Bundle::load(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(e.contains("/dev/zero: cannot read: not a regular file (a character device)"), "{e}");
        let d = tempfile::tempdir().unwrap();
        let e = Bundle::load(d.path()).unwrap_err().to_string();
        assert!(e.contains("not a regular file (a folder)"), "{e}");
    }

    #[test]
    fn a_failed_write_says_cannot_write() {
        let d = tempfile::tempdir().unwrap();
        let e = bundle().save(&d.path().join("no/such/dir/m.ckp")).unwrap_err().to_string();
        assert!(e.contains("m.ckp: cannot write"), "{e}");
    }

    #[test]
    fn save_and_load_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("m.checkup");
        let b = bundle();
        b.save(&p).unwrap();
        let back = Bundle::load(&p).unwrap();
        assert_eq!(back.to_bytes(), b.to_bytes());
        let e = Bundle::load(&d.path().join("nope")).unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains("cannot read"));
    }
}
