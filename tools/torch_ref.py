#!/usr/bin/env python3
"""checkup's GRU-VAE written the ordinary PyTorch way, to time against `checkup bench`.

    tools/torch_ref.py bench [--reps 5] [--threads 2] [--precision fp32|bf16]
                             [--only infer_stateless,train_step] [--chunk 0] [--json]

The model is the one README.md describes: encoder GRU (F -> H), per-step linear heads mu and
log sigma^2 (H -> 3), z = mu + sigma * eps (z = mu at inference), decoder GRU (3 -> H), linear
(H -> F); loss = MSE (mean over batch, steps and channels) + beta * KL (summed over the latent
dimensions, averaged over batch and steps). Weights are PyTorch's default initialisation: the
timings do not depend on their values.

The workloads have the names, shapes and labels of `checkup bench` (src/bench.rs), so that
tools/bench_compare.sh can pair them by name:

  infer_stateless_small  every hop-1 window (W = 50, H = 256) of one 25 s, 100 Hz, 34-channel
                         run; each window's last step is evaluated (reconstruction and mu)
  infer_stateless        the same with W = 100, H = 512
  infer_stateful         one pass over the whole run (T = 2500, H = 512) from zero state,
                         every step reconstructed
  train_step             one training step, B = 128 consecutive windows of W = 100, H = 512,
                         sampled z, loss, backward, Adam (lr 1e-4, beta 0.1)

The run is standard-normal noise. Each workload runs once as warm-up, then --reps timed
repetitions (at least 10 for the training step); the median, min and max are reported.
--precision bf16 runs the forward passes (and the training step's loss) under
torch.autocast("cpu", dtype=torch.bfloat16); the backward pass and Adam stay as autocast
leaves them. Output: one header line, then one line per workload in `checkup bench`'s format,
or with --json one object {"engine": header, "results": [{name, label, median_s, min_s,
max_s, reps}]} as `checkup bench --json` prints.

Needs torch and numpy (tools/bench_compare.sh creates a venv with them outside the repository).
"""

import argparse
import contextlib
import json
import statistics
import sys
import time

import numpy as np
import torch
from torch import nn

T, F, LATENT = 2500, 34, 3
WORKLOADS = ("infer_stateless_small", "infer_stateless", "infer_stateful", "train_step")


class GruVae(nn.Module):
    def __init__(self, features: int, hidden: int, latent: int = LATENT):
        super().__init__()
        self.encoder = nn.GRU(features, hidden, batch_first=True)
        self.head_mu = nn.Linear(hidden, latent)
        self.head_logvar = nn.Linear(hidden, latent)
        self.decoder = nn.GRU(latent, hidden, batch_first=True)
        self.output = nn.Linear(hidden, features)

    def encode(self, x):
        h, _ = self.encoder(x)
        return self.head_mu(h), self.head_logvar(h)

    def forward(self, x):
        """Training forward: sampled z; returns (reconstruction, mu, logvar), all [B, W, .]."""
        mu, logvar = self.encode(x)
        z = mu + torch.exp(0.5 * logvar) * torch.randn_like(mu)
        d, _ = self.decoder(z)
        return self.output(d), mu, logvar

    def infer_last(self, x):
        """Inference (z = mu) of windows [N, W, F]: last step's reconstruction [N, F] and mu [N, L]."""
        mu, _ = self.encode(x)
        d, _ = self.decoder(mu)
        return self.output(d[:, -1]), mu[:, -1]

    def infer_all(self, x):
        """Inference (z = mu) of whole sequences [B, T, F]: every step's reconstruction and mu."""
        mu, _ = self.encode(x)
        d, _ = self.decoder(mu)
        return self.output(d), mu


def vae_loss(x, recon, mu, logvar, beta):
    mse = torch.mean((recon - x) ** 2)
    kl = -0.5 * torch.sum(1 + logvar - mu * mu - torch.exp(logvar), dim=-1)
    return mse + beta * kl.mean()


def all_windows(run: torch.Tensor, w: int) -> torch.Tensor:
    """[T, F] -> [T - w + 1, w, F], hop 1."""
    return run.unfold(0, w, 1).transpose(1, 2).contiguous()


def timed(reps: int, fn):
    fn()
    ts = []
    for _ in range(max(reps, 1)):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts), max(ts), len(ts)


def result(name, label, stats):
    med, lo, hi, n = stats
    return {"name": name, "label": label, "median_s": med, "min_s": lo, "max_s": hi, "reps": n}


def line(r):
    if r["name"] == "train_step":
        return f"{r['label']}: median {r['median_s'] * 1e3:.0f} ms (min {r['min_s'] * 1e3:.0f} max {r['max_s'] * 1e3:.0f})"
    return f"{r['label']}: median {r['median_s']:.3f} s (min {r['min_s']:.3f} max {r['max_s']:.3f})"


def bench(args):
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    run = torch.from_numpy(np.random.default_rng(0).standard_normal((T, F), dtype=np.float32))
    bf16 = args.precision == "bf16"

    def autocast():
        return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()

    only = [o for o in args.only.split(",") if o] if args.only else list(WORKLOADS)
    for o in only:
        if o not in WORKLOADS:
            sys.exit(f"unknown workload `{o}` (known: {', '.join(WORKLOADS)})")
    header = (
        f"torch {torch.__version__} threads {torch.get_num_threads()} precision {args.precision} "
        f"cpu {torch.backends.cpu.get_cpu_capability()}"
    )
    results = []

    def report(r):
        results.append(r)
        if not args.json:
            print(line(r), flush=True)

    if not args.json:
        print(header, flush=True)

    for name, w, h in (("infer_stateless_small", 50, 256), ("infer_stateless", 100, 512)):
        if name not in only:
            continue
        model = GruVae(F, h).eval()
        xw = all_windows(run, w)
        chunk = args.chunk or xw.shape[0]

        def infer():
            with torch.inference_mode(), autocast():
                outs = [model.infer_last(xw[s : s + chunk]) for s in range(0, xw.shape[0], chunk)]
            recon = torch.cat([o[0] for o in outs]).float().numpy()
            mu = torch.cat([o[1] for o in outs]).float().numpy()
            return recon, mu

        report(result(name, f"infer_stateless W={w} H={h} windows={xw.shape[0]}", timed(args.reps, infer)))

    if "infer_stateful" in only:
        model = GruVae(F, 512).eval()
        x = run.unsqueeze(0)

        def infer_run():
            with torch.inference_mode(), autocast():
                recon, mu = model.infer_all(x)
            return recon.float().numpy(), mu.float().numpy()

        report(result("infer_stateful", f"infer_stateful T={T} H=512", timed(args.reps, infer_run)))

    if "train_step" in only:
        b, w = 128, 100
        model = GruVae(F, 512).train()
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)
        xw = all_windows(run, w)
        n = xw.shape[0]
        step = 0

        def train_step():
            nonlocal step
            # B consecutive windows from a moving start, as `checkup bench` draws them.
            s = (step * 131) % (n - b)
            step += 1
            xb = xw[s : s + b]
            with autocast():
                recon, mu, logvar = model(xb)
                loss = vae_loss(xb, recon.float(), mu.float(), logvar.float(), 0.1)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            return loss.item()

        report(result("train_step", f"train_step B={b} W={w} H=512", timed(max(args.reps, 10), train_step)))

    if args.json:
        print(json.dumps({"engine": header, "results": results}, indent=2))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("bench", help="time the workloads of `checkup bench`")
    b.add_argument("--reps", type=int, default=5, help="timed repetitions per workload (train_step: at least 10)")
    b.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (default 2)")
    b.add_argument("--precision", choices=("fp32", "bf16"), default="fp32")
    b.add_argument("--only", default="", help="comma-separated workloads: " + ", ".join(WORKLOADS))
    b.add_argument("--chunk", type=int, default=0, help="windows per forward in stateless inference (0 = all at once)")
    b.add_argument("--json", action="store_true", help="print JSON as `checkup bench --json` does")
    args = p.parse_args()
    if args.cmd == "bench":
        bench(args)


if __name__ == "__main__":
    main()
