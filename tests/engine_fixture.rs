//! The GRU-VAE engine against PyTorch: outputs, loss and every parameter's gradient of fixtures
//! written by `tools/torch_fixture.py` (float64 reference from float32 weights), for a stateless
//! window batch, a 2-layer model, and a two-window TBPTT step with the state carried detached;
//! plus two Adam steps.

use checkup::model::vae::{Block, Engine, Packs, Workspace};
use checkup::model::{GruVae, GruVaeConfig};
use checkup::train::adam::Adam;
use safetensors::SafeTensors;

struct Fixture {
    bytes: Vec<u8>,
}

impl Fixture {
    fn open(name: &str) -> Fixture {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name);
        Fixture { bytes: std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())) }
    }
    fn st(&self) -> SafeTensors<'_> {
        SafeTensors::deserialize(&self.bytes).unwrap()
    }
    fn meta(&self, key: &str) -> usize {
        let (_, m) = SafeTensors::read_metadata(&self.bytes).unwrap();
        m.metadata().as_ref().unwrap()[key].parse().unwrap()
    }
    /// Any tensor as f64 (F32 or F64 storage).
    fn get(&self, name: &str) -> Vec<f64> {
        let st = self.st();
        let t = st.tensor(name).unwrap_or_else(|_| panic!("fixture lacks {name}"));
        match t.dtype() {
            safetensors::Dtype::F32 => {
                t.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect()
            }
            safetensors::Dtype::F64 => {
                t.data().chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
            }
            d => panic!("{name}: dtype {d:?}"),
        }
    }
    fn get32(&self, name: &str) -> Vec<f32> {
        self.get(name).into_iter().map(|v| v as f32).collect()
    }
    fn config(&self) -> GruVaeConfig {
        GruVaeConfig {
            features: self.meta("features"),
            hidden: self.meta("hidden"),
            latent: self.meta("latent"),
            layers: self.meta("layers"),
        }
    }
    /// The model with the fixture's weights (names as PyTorch's state_dict).
    fn model(&self) -> GruVae {
        let mut m = GruVae::new(self.config(), 0).unwrap();
        for t in m.layout.tensors.clone() {
            let v = self.get32(&t.name);
            assert_eq!(v.len(), t.len(), "{}", t.name);
            m.params[t.range()].copy_from_slice(&v);
        }
        m
    }
}

/// Max abs difference relative to the reference's max magnitude: the tensor-wise relative error.
fn rel_err(got: &[f32], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0f64, |a, &b| a.max(b.abs())).max(1e-30);
    got.iter().zip(want).map(|(&g, &w)| (g as f64 - w).abs()).fold(0.0, f64::max) / scale
}

fn assert_close(what: &str, got: &[f32], want: &[f64], tol: f64) {
    let e = rel_err(got, want);
    if std::env::var_os("CHECKUP_PRINT_ERRORS").is_some() {
        eprintln!("{what}: {e:.2e}");
    }
    assert!(e <= tol, "{what}: relative error {e:e} > {tol:e}");
}

const TOL: f64 = 1e-5;

fn check_grads(m: &GruVae, grads: &[f32], fx: &Fixture, prefix: &str) {
    for t in &m.layout.tensors {
        assert_close(&format!("{prefix}.{}", t.name), &grads[t.range()], &fx.get(&format!("{prefix}.{}", t.name)), TOL);
    }
}

fn stateless_case(file: &str) {
    let fx = Fixture::open(file);
    let m = fx.model();
    let c = m.config;
    let x = fx.get32("in.x");
    let eps = fx.get32("in.eps");
    let beta = fx.get("in.beta")[0];
    let b = 4;
    let w = x.len() / (b * c.features);
    // Outputs through a single workspace.
    let mut ws = Workspace::new();
    let blk = Block { x: &x, b, w, eps: Some(&eps), h0: None };
    let sums = ws.forward(&m, &Packs::new(&m), &blk);
    assert_close("recon", &ws.recon(b, w, c.features), &fx.get("out.recon"), TOL);
    let (mu, lv) = ws.mu_logvar(b, w, c.latent);
    assert_close("mu", &mu, &fx.get("out.mu"), TOL);
    assert_close("logvar", &lv, &fx.get("out.logvar"), TOL);
    // Loss and gradients, on one thread and split over three (rows 2 + 1 + 1).
    for threads in [1, 3] {
        let mut eng = Engine::new(threads);
        let r = eng.step(&m, &x, b, w, Some(&eps), None, beta, true);
        let grads = eng.grads.clone();
        let norm = checkup::model::vae::Norm::new(b, w, c.features, beta);
        assert!((norm.loss(&r.sums) - fx.get("out.loss")[0]).abs() < 1e-6 * fx.get("out.loss")[0].abs());
        assert!((norm.mse(&sums) - fx.get("out.mse")[0]).abs() < 1e-6);
        assert!((norm.kl(&sums) - fx.get("out.kl")[0]).abs() < 1e-5 * fx.get("out.kl")[0].abs().max(1.0));
        check_grads(&m, &grads, &fx, "grad");
    }
}

#[test]
fn stateless_matches_pytorch() {
    stateless_case("stateless.safetensors");
}

#[test]
fn two_layers_match_pytorch() {
    stateless_case("layers2.safetensors");
}

#[test]
fn tbptt_two_windows_and_adam_match_pytorch() {
    let fx = Fixture::open("tbptt.safetensors");
    let mut m = fx.model();
    let c = m.config;
    let (b, w) = (3, fx.meta("window"));
    let beta = fx.get("in.beta")[0];
    let (x1, x2) = (fx.get32("in.x1"), fx.get32("in.x2"));
    let (e1, e2) = (fx.get32("in.eps1"), fx.get32("in.eps2"));
    let mut eng = Engine::new(2);
    let norm = checkup::model::vae::Norm::new(b, w, c.features, beta);
    let r1 = eng.step(&m, &x1, b, w, Some(&e1), None, beta, true);
    assert!((norm.loss(&r1.sums) - fx.get("out.loss1")[0]).abs() < 1e-5);
    check_grads(&m, &eng.grads, &fx, "grad1");
    let hh = b * c.hidden;
    assert_close("h_enc1", &r1.h_final[..hh], &fx.get("out.h_enc1"), TOL);
    assert_close("h_dec1", &r1.h_final[hh..], &fx.get("out.h_dec1"), TOL);
    // Window 2 starts from the carried state; its gradient is truncated at the boundary.
    let r2 = eng.step(&m, &x2, b, w, Some(&e2), Some(&r1.h_final), beta, true);
    assert!((norm.loss(&r2.sums) - fx.get("out.loss2")[0]).abs() < 1e-5);
    check_grads(&m, &eng.grads, &fx, "grad2");
    assert_close("h_enc2", &r2.h_final[..hh], &fx.get("out.h_enc2"), TOL);
    assert_close("h_dec2", &r2.h_final[hh..], &fx.get("out.h_dec2"), TOL);
    // Two Adam steps with the carried state, as the TBPTT trainer does them.
    let lr = fx.get("in.lr")[0];
    let mut opt = Adam::new(m.n_params(), lr);
    let r = eng.step(&m, &x1, b, w, Some(&e1), None, beta, true);
    opt.step(&mut m.params, &eng.grads);
    eng.step(&m, &x2, b, w, Some(&e2), Some(&r.h_final), beta, true);
    opt.step(&mut m.params, &eng.grads);
    for t in &m.layout.tensors {
        assert_close(&format!("adam2.{}", t.name), &m.params[t.range()], &fx.get(&format!("adam2.{}", t.name)), TOL);
    }
}
