"""Training-step and chunk-generation time and peak memory of B0 vs M1 at the paper's size (GPU).

For a GPU session: both experts are built with the paper's architecture (SmolVLM2-500M, first 16
layers, expert width 720, 2 cameras at 512x512) and random weights (nothing is downloaded), run under
bf16 autocast, and timed after warm-up with CUDA synchronisation:

- train step: forward (flow-matching loss) + backward + grad-norm clip + AdamW step, batch --train-batch;
- chunk: `predict_action_chunk` (prefix + 10 Euler steps), batch --infer-batch;
- peak memory: torch.cuda.max_memory_allocated during each phase (models are built one at a time).

--dtypes pretrained (default) reproduces the dtypes lerobot 0.6.1 gets with load_vlm_weights=True:
the VLM *and the action expert* in bfloat16 (the expert's config inherits the loaded VLM's dtype),
Mamba's A_log and D in float32, the projections in float32. --dtypes float32 keeps everything float32.

`--tiny` runs the same code on the tiny test backbone (CPU is fine) to check the script end to end:
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/gpu_experts.py --tiny
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import sys
import time
from contextlib import nullcontext
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from smolmamba_cli import experts as E  # noqa: E402

TASK = "put both the alphabet soup and the tomato sauce in the basket"


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _reset_peak(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()


def _peak_gb(device: str) -> float | None:
    return torch.cuda.max_memory_allocated() / 2**30 if device.startswith("cuda") else None


def _like_pretrained_dtypes(policy) -> None:
    """VLM and expert in bf16 as with load_vlm_weights=True; Mamba's A_log/D stay float32."""
    vwe = policy.model.vlm_with_expert
    vwe.vlm.to(torch.bfloat16)
    for name, p in vwe.lm_expert.named_parameters():
        if not name.endswith(("A_log", ".D")):
            p.data = p.data.to(torch.bfloat16)


def _build(mixer: str, args):
    if args.tiny:
        config = E.make_config(mixer, "tiny", device=args.device)
    else:
        config = E.make_config(mixer, "paper-arch", device=args.device,
                               resize_imgs_with_padding=(args.image_size, args.image_size))
    torch.manual_seed(0)
    policy = E.make_policy(config, device="cpu")
    if args.dtypes == "pretrained":
        _like_pretrained_dtypes(policy)
    policy.to(args.device)
    pre, _ = E.make_processors(config, None)
    return config, policy, pre


def _batch(pre, batch_size: int, cameras: int, with_action: bool):
    g = torch.Generator().manual_seed(0)
    raw = {k: torch.rand(batch_size, 3, 256, 256, generator=g)
           for k in ["observation.images.image", "observation.images.image2"][:cameras]}
    raw["observation.state"] = torch.randn(batch_size, 8, generator=g)
    raw["task"] = [TASK] * batch_size
    if with_action:
        raw["action"] = torch.randn(batch_size, 50, 7, generator=g)
    return pre(raw)


def _timed(fn, device: str, warmup: int, steps: int) -> list[float]:
    for _ in range(warmup):
        fn()
    _sync(device)
    out = []
    for _ in range(steps):
        t = time.perf_counter()
        fn()
        _sync(device)
        out.append(time.perf_counter() - t)
    return out


def bench(label: str, mixer: str, args) -> dict:
    device = args.device
    autocast = (torch.autocast(device_type=device.split(":")[0], dtype=torch.bfloat16)
                if args.autocast else nullcontext())
    _reset_peak(device)
    config, policy, pre = _build(mixer, args)
    counts = E.param_counts(policy)
    res = {"model": label, "trainable": counts["trainable"], "total": counts["total"],
           "weights_gb": _peak_gb(device)}

    # ---- training step
    policy.train()
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=config.optimizer_lr, betas=config.optimizer_betas,
                            eps=config.optimizer_eps, weight_decay=config.optimizer_weight_decay)
    batch = _batch(pre, args.train_batch, args.cameras, with_action=True)

    def train_step():
        with autocast:
            loss, _ = policy.forward(dict(batch))
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, config.optimizer_grad_clip_norm)
        opt.step()
        opt.zero_grad(set_to_none=True)

    _reset_peak(device)
    times = _timed(train_step, device, args.warmup, args.steps)
    res["train_ms"] = 1e3 * statistics.median(times)
    res["train_peak_gb"] = _peak_gb(device)
    opt = batch = None  # free the optimizer state before the chunk's peak is measured
    for p in params:
        p.grad = None
    gc.collect()

    # ---- chunk generation
    policy.eval()
    batch = _batch(pre, args.infer_batch, args.cameras, with_action=False)
    noise = torch.randn(args.infer_batch, 50, config.max_action_dim,
                        generator=torch.Generator().manual_seed(1)).to(device)

    def chunk():
        with torch.inference_mode(), autocast:
            policy.predict_action_chunk(dict(batch), noise=noise)

    _reset_peak(device)
    times = _timed(chunk, device, args.warmup, args.steps)
    res["chunk_ms"] = 1e3 * statistics.median(times)
    res["chunk_peak_gb"] = _peak_gb(device)
    policy = batch = pre = None
    gc.collect()
    _reset_peak(device)
    return res


def _fmt(v, spec):
    return format("-", ">" + spec.split(".")[0]) if v is None else format(v, spec)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="tiny backbone, small batches (CPU check)")
    ap.add_argument("--device", default=None, help="default: cuda if available, else cpu")
    ap.add_argument("--train-batch", type=int, default=None, help="default 32 (tiny: 4)")
    ap.add_argument("--infer-batch", type=int, default=1)
    ap.add_argument("--steps", type=int, default=None, help="timed iterations (default 10, tiny 2)")
    ap.add_argument("--warmup", type=int, default=None, help="default 3 (tiny 1)")
    ap.add_argument("--cameras", type=int, default=2, choices=(1, 2))
    ap.add_argument("--image-size", type=int, default=512, help="resize_imgs_with_padding (paper: 512)")
    ap.add_argument("--dtypes", choices=("pretrained", "float32"), default="pretrained")
    ap.add_argument("--no-autocast", dest="autocast", action="store_false")
    ap.add_argument("--models", default="B0,M1")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)
    args.device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    args.train_batch = args.train_batch or (4 if args.tiny else 32)
    args.steps = args.steps or (2 if args.tiny else 10)
    args.warmup = args.warmup if args.warmup is not None else (1 if args.tiny else 3)
    if args.device.startswith("cuda"):
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
        name = torch.cuda.get_device_name()
    else:
        name = f"CPU ({torch.get_num_threads()} threads)"
    print(f"device {name}; torch {torch.__version__}; {'tiny' if args.tiny else 'paper'} size; "
          f"train batch {args.train_batch}, infer batch {args.infer_batch}, {args.cameras} camera(s) at "
          f"{64 if args.tiny else args.image_size}px; dtypes {args.dtypes}; "
          f"bf16 autocast {'on' if args.autocast else 'off'}; median of {args.steps} after {args.warmup} warm-up")
    try:
        import mamba_ssm  # noqa: F401
        print("mamba_ssm kernels: available (used on CUDA)")
    except ImportError:
        print("mamba_ssm kernels: not installed (plain PyTorch selective scan)")
    mixers = {"B0": "attention", "M1": "mamba"}
    results = []
    for label in [m.strip() for m in args.models.split(",") if m.strip()]:
        results.append(bench(label, mixers[label], args))
    print(f"\n{'model':6}{'trainable':>13}{'train ms':>10}{'train GB':>10}{'chunk ms':>10}{'chunk GB':>10}")
    for r in results:
        print(f"{r['model']:6}{r['trainable']:>13,}{r['train_ms']:10.1f}{_fmt(r['train_peak_gb'], '10.2f')}"
              f"{r['chunk_ms']:10.1f}{_fmt(r['chunk_peak_gb'], '10.2f')}")
    if len(results) == 2:
        a, b = results
        print(f"{b['model']}/{a['model']}: train {b['train_ms'] / a['train_ms']:.2f}x, "
              f"chunk {b['chunk_ms'] / a['chunk_ms']:.2f}x"
              + (f", train memory {b['train_peak_gb'] / a['train_peak_gb']:.2f}x"
                 if a["train_peak_gb"] else ""))
    if args.json:
        args.json.write_text(json.dumps({"device": name, "args": {k: str(v) for k, v in vars(args).items()},
                                         "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
