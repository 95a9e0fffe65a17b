"""Time one training step of the authors' LSTM (``lstm-paper``) with its true frames run
as one LSTM sequence (the model) against the same model stepped frame by frame.

    python scripts/bench_lstm_paper.py --device cuda --json lstm_paper_step.json

A training step is forward, backward and an Adam update on a batch of the paper
protocol's window (50 burn-in frames, 9 targets, 12 nodes, batch 32)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from smgraph.models import build_model
from smgraph.models.base import ModelConfig, ModelInput
from softsim.machine import cpu_model


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--hidden", type=int, default=256, help="baseline_hidden (paper: 256)")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--steps", type=int, default=9, help="predicted frames")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--tf32", action="store_true")
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    if a.tf32:
        torch.set_float32_matmul_precision("high")
    dev = torch.device(a.device)
    torch.manual_seed(0)
    cfg = ModelConfig(name="lstm-paper", n_nodes=12, n_dims=3, n_actions=4,
                      baseline_hidden=a.hidden, lstm_layers=2, lstm_burn_in=50)  # fmt: skip
    model = build_model(cfg).to(dev).train()
    opt = torch.optim.Adam(model.parameters(), lr=5e-4)
    n, length = 12, 50 + a.steps
    inp = ModelInput(
        positions=torch.randn(a.batch, n, length, 3, device=dev),
        actions=torch.randn(a.batch, length, 4, device=dev),
    )
    target = torch.randn(a.batch, n, a.steps, 3, device=dev)
    ways = {"sequence": lambda: model(inp, a.steps).predictions,
            "frame_by_frame": lambda: model.rollout_frame_by_frame(inp, a.steps)}  # fmt: skip
    out: dict = {
        "device": torch.cuda.get_device_name(dev) if dev.type == "cuda" else cpu_model(),
        "torch": torch.__version__,
        "parameters": sum(p.numel() for p in model.parameters()),
        "batch": a.batch,
        "predicted_frames": a.steps,
        "tf32": a.tf32,
        "seconds_per_step": {},
    }
    for name, fwd in ways.items():
        times = []
        for i in range(a.repeats + 1):
            if dev.type == "cuda":
                torch.cuda.synchronize()
            tic = time.perf_counter()
            opt.zero_grad(set_to_none=True)
            loss = (fwd() - target).square().mean()
            loss.backward()
            opt.step()
            if dev.type == "cuda":
                torch.cuda.synchronize()
            if i:  # the first call warms up
                times.append(time.perf_counter() - tic)
        out["seconds_per_step"][name] = sorted(times)[len(times) // 2]
    s = out["seconds_per_step"]
    out["speedup"] = s["frame_by_frame"] / s["sequence"]
    print(json.dumps(out, indent=1))
    if a.json:
        a.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
