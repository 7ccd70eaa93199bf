#!/usr/bin/env python3
"""Writes the PyTorch fixtures that checkup's GRU-VAE engine is verified against.

Run by developers (needs torch and safetensors), not by CI; the outputs are committed:
    python3 -m venv ../.venv-ref && ../.venv-ref/bin/pip install torch safetensors numpy
    ../.venv-ref/bin/python tools/torch_fixture.py tests/fixtures

Each fixture holds the model's weights (float32, PyTorch names), the inputs, the noise eps and
the reference outputs, loss and every parameter's gradient. The reference is computed in float64
from the same float32 weights and inputs, so it is the exact answer the float32 engine approximates.

Fixtures:
  stateless.safetensors  one window batch, loss over the window, gradients (1 layer)
  layers2.safetensors    the same with 2-layer GRUs
  tbptt.safetensors      two consecutive windows; the hidden state of window 1 is carried into
                         window 2 *detached*, so window 2's gradients stop at the window boundary;
                         plus two Adam steps (lr 1e-2) on the two losses
"""
import os, sys
import torch, torch.nn as nn
from safetensors.torch import save_file

class GruVae(nn.Module):
    def __init__(self, features, hidden, latent, layers):
        super().__init__()
        self.enc = nn.GRU(features, hidden, num_layers=layers, batch_first=True)
        self.mu, self.logvar = nn.Linear(hidden, latent), nn.Linear(hidden, latent)
        self.dec = nn.GRU(latent, hidden, num_layers=layers, batch_first=True)
        self.out = nn.Linear(hidden, features)

    def forward(self, x, eps, h_enc=None, h_dec=None):
        h, he = self.enc(x, h_enc)
        mu, logvar = self.mu(h), self.logvar(h)
        z = mu + torch.exp(0.5 * logvar) * eps
        d, hd = self.dec(z, h_dec)
        return self.out(d), mu, logvar, he, hd

def loss_fn(x, xr, mu, logvar, beta):
    mse = ((xr - x) ** 2).mean()
    kl = (-0.5 * (1 + logvar - mu ** 2 - logvar.exp())).sum(-1).mean()
    return mse + beta * kl, mse, kl

def make(features, hidden, latent, layers, seed):
    torch.manual_seed(seed)
    m32 = GruVae(features, hidden, latent, layers)
    weights = {k: v.detach().clone().contiguous() for k, v in m32.state_dict().items()}
    m64 = GruVae(features, hidden, latent, layers).double()
    m64.load_state_dict({k: v.double() for k, v in weights.items()})
    return weights, m64

def grads(m, prefix):
    return {f"{prefix}.{k}": p.grad.detach().clone() for k, p in m.named_parameters()}

def stateless(out, name, layers):
    F, H, L, B, W, beta = 5, 16, 3, 4, 7, 0.3
    weights, m = make(F, H, L, layers, 42 + layers)
    g = torch.Generator().manual_seed(7)
    x = torch.randn(B, W, F, generator=g)
    eps = torch.randn(B, W, L, generator=g)
    xr, mu, lv, _, _ = m(x.double(), eps.double())
    loss, mse, kl = loss_fn(x.double(), xr, mu, lv, beta)
    loss.backward()
    t = dict(weights)
    t.update({"in.x": x, "in.eps": eps, "in.beta": torch.tensor([beta], dtype=torch.float64),
              "out.recon": xr.detach(), "out.mu": mu.detach(), "out.logvar": lv.detach(),
              "out.loss": loss.detach().reshape(1), "out.mse": mse.detach().reshape(1), "out.kl": kl.detach().reshape(1)})
    t.update(grads(m, "grad"))
    save_file({k: v.contiguous() for k, v in t.items()}, os.path.join(out, name),
              metadata={"features": str(F), "hidden": str(H), "latent": str(L), "layers": str(layers)})

def tbptt(out):
    F, H, L, B, W, beta, layers, lr = 4, 12, 3, 3, 6, 0.2, 1, 1e-2
    weights, m = make(F, H, L, layers, 5)
    g = torch.Generator().manual_seed(11)
    x = torch.randn(B, 2 * W, F, generator=g)
    eps = torch.randn(B, 2 * W, L, generator=g)
    x1, x2 = x[:, :W].double(), x[:, W:].double()
    e1, e2 = eps[:, :W].double(), eps[:, W:].double()
    t = dict(weights)
    t.update({"in.x1": x[:, :W].contiguous(), "in.x2": x[:, W:].contiguous(), "in.eps1": eps[:, :W].contiguous(),
              "in.eps2": eps[:, W:].contiguous(), "in.beta": torch.tensor([beta], dtype=torch.float64),
              "in.lr": torch.tensor([lr], dtype=torch.float64)})
    # Window 1 from zero state.
    xr, mu, lv, he, hd = m(x1, e1)
    loss1, _, _ = loss_fn(x1, xr, mu, lv, beta)
    loss1.backward()
    t.update(grads(m, "grad1"))
    t["out.loss1"] = loss1.detach().reshape(1)
    t["out.h_enc1"], t["out.h_dec1"] = he.detach(), hd.detach()
    # Window 2 from the detached carried state (same weights: gradients of the second window alone).
    m.zero_grad()
    xr2, mu2, lv2, he2, hd2 = m(x2, e2, he.detach(), hd.detach())
    loss2, _, _ = loss_fn(x2, xr2, mu2, lv2, beta)
    loss2.backward()
    t.update(grads(m, "grad2"))
    t["out.loss2"] = loss2.detach().reshape(1)
    t["out.recon2"] = xr2.detach()
    t["out.h_enc2"], t["out.h_dec2"] = he2.detach(), hd2.detach()
    # Two Adam steps, PyTorch defaults (betas 0.9/0.999, eps 1e-8), on window 1 then window 2
    # with the state carried (detached) between them: what the TBPTT trainer does.
    m2 = GruVae(F, H, L, layers).double()
    m2.load_state_dict({k: v.double() for k, v in weights.items()})
    opt = torch.optim.Adam(m2.parameters(), lr=lr)
    xr, mu, lv, he, hd = m2(x1, e1)
    opt.zero_grad(); loss_fn(x1, xr, mu, lv, beta)[0].backward(); opt.step()
    xr, mu, lv, _, _ = m2(x2, e2, he.detach(), hd.detach())
    opt.zero_grad(); loss_fn(x2, xr, mu, lv, beta)[0].backward(); opt.step()
    t.update({f"adam2.{k}": p.detach().clone() for k, p in m2.named_parameters()})
    save_file({k: v.contiguous() for k, v in t.items()}, os.path.join(out, "tbptt.safetensors"),
              metadata={"features": str(F), "hidden": str(H), "latent": str(L), "layers": str(layers), "window": str(W)})

if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "tests/fixtures"
    os.makedirs(out, exist_ok=True)
    torch.set_num_threads(1)
    stateless(out, "stateless.safetensors", 1)
    stateless(out, "layers2.safetensors", 2)
    tbptt(out)
    print("wrote", sorted(os.listdir(out)))
