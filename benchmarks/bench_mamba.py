"""Forward+backward time of one Mamba-1 block: ours vs its linear layers alone vs transformers.

    python benchmarks/bench_mamba.py [--device cuda] [--repeats 7]

All candidates share the same weights and inputs and run interleaved, so a
background load on a shared machine hits them alike; the table shows the median
and the best repeat.
"""

import argparse
import statistics
import time

import torch
import transformers

from smolmamba_cli.policies.smolmamba.interchange import transformers_mixer
from smolmamba_cli.policies.smolmamba.mamba import Mamba


def linear_layers_only(m):
    """The block's four linear layers on the same shapes: a floor no scan can beat."""

    def run(u):
        x, z = m.in_proj(u).chunk(2, dim=-1)
        dt, _, _ = m.x_proj(x).split([m.dt_rank, m.d_state, m.d_state], dim=-1)
        return m.out_proj(x * z + m.dt_proj(dt))

    return run


def fwd_bwd_ms(fn, params, u, grad_out, sync):
    for p in params:
        p.grad = None
    u.grad = None
    sync()
    t0 = time.perf_counter()
    fn(u).backward(grad_out)
    sync()
    return 1e3 * (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--d-model", type=int, default=720)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--length", type=int, default=50)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    transformers.logging.set_verbosity_error()  # it warns that its CUDA kernels are missing
    dev = torch.device(args.device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)

    m = Mamba(args.d_model, device=dev)
    mixer = transformers_mixer(m)
    mixer.load_state_dict(m.state_dict())
    candidates = {
        "linear layers alone (floor)": linear_layers_only(m),
        "ours (smolmamba_cli.policies.smolmamba.mamba)": m,
        "transformers MambaMixer slow path": mixer.slow_forward,
    }
    u = torch.randn(args.batch, args.length, args.d_model, device=dev, requires_grad=True)
    grad_out = torch.randn(args.batch, args.length, args.d_model, device=dev)
    params = list(m.parameters()) + list(mixer.parameters())
    times = {name: [] for name in candidates}
    for i in range(args.repeats + 2):  # the first two rounds warm up
        for name, fn in candidates.items():
            t = fwd_bwd_ms(fn, params, u, grad_out, sync)
            if i >= 2:
                times[name].append(t)

    print(
        f"Mamba block fwd+bwd, d_model={args.d_model} B={args.batch} L={args.length} "
        f"device={args.device} threads={args.threads} repeats={args.repeats}"
    )
    print(f"{'':36s}{'median ms':>11s}{'best ms':>10s}")
    med = {}
    for name, ts in times.items():
        med[name] = statistics.median(ts)
        print(f"{name:36s}{med[name]:11.1f}{min(ts):10.1f}")
    floor, ours, hf = med.values()
    print(f"ours / floor        = {ours / floor:.2f}")
    print(f"transformers / ours = {hf / ours:.2f}")


if __name__ == "__main__":
    main()
