"""CPU latency of the same network in ONNX Runtime and tract: peers for the Rust runtime.

Run as `python -m sfp_train.bench_peers [--out FILE.json]`. For each benchmark size (the
sizes of `sfp_train.bench`), the PyTorch reference network is exported to ONNX (opset 17)
and one steady-state evaluation (batch 1) is timed in ONNX Runtime (one intra-op and one
inter-op thread, sequential execution, all graph optimisations) and in tract (its optimised
plan), after a warm-up; the median is reported, with PyTorch eager's for the same call.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .bench import SIZES, median_us
from .config import SfpConfig
from .policy import SfpPolicy
from .schedule import steady_state_tau


def peers_one(down_dims: tuple[int, ...], kernel_size: int, repeats: int, workdir: Path) -> dict[str, Any]:
    import onnxruntime as ort
    import tract

    cfg = SfpConfig(action_dim=2, obs_dim=20, n_obs_steps=2, window=16, down_dims=down_dims,
                    kernel_size=kernel_size, n_groups=8, diffusion_step_embed_dim=32, time_embed_scale=100.0)
    torch.manual_seed(0)
    model = SfpPolicy(cfg).eval().model
    sample = torch.randn(1, cfg.window, cfg.action_dim)
    t = steady_state_tau(cfg.window, sample.dtype).expand(1, cfg.window).contiguous()
    cond = torch.randn(1, cfg.n_obs_steps * cfg.obs_dim)
    path = workdir / f"sfp-{'-'.join(map(str, down_dims))}-k{kernel_size}.onnx"
    torch.onnx.export(model, (sample, t, cond), str(path), input_names=["sample", "timestep", "cond"],
                      output_names=["velocity"], opset_version=17, dynamo=False)
    feeds = {"sample": sample.numpy(), "timestep": t.numpy(), "cond": cond.numpy()}
    with torch.no_grad():
        want = model(sample, t, cond).numpy()

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    got = session.run(None, feeds)[0]
    assert np.allclose(got, want, atol=1e-4), "ONNX Runtime disagrees with PyTorch"
    ort_us = median_us(lambda: session.run(None, feeds), warmup=50, repeats=repeats)

    plan = tract.onnx().load(str(path)).into_model().into_runnable()
    inputs = [feeds["sample"], feeds["timestep"], feeds["cond"]]
    got = plan.run(inputs)[0].to_numpy()
    assert np.allclose(got, want, atol=1e-4), "tract disagrees with PyTorch"
    tract_us = median_us(lambda: plan.run(inputs), warmup=50, repeats=repeats)

    with torch.no_grad():
        torch_us = median_us(lambda: model(sample, t, cond), warmup=50, repeats=repeats)
    return {
        "down_dims": list(down_dims),
        "kernel_size": kernel_size,
        "onnxruntime_us_median": round(ort_us, 1),
        "tract_us_median": round(tract_us, 1),
        "pytorch_eval_us_median": round(torch_us, 1),
        "onnxruntime_version": ort.__version__,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, help="write the results as JSON here")
    parser.add_argument("--repeats", type=int, default=500, help="timed evaluations per size and runtime")
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        results = [peers_one(dd, k, args.repeats, Path(tmp)) for dd, k in SIZES]
    print("one network evaluation, batch 1, one thread (median us)")
    print(f"{'down_dims':<16} {'k':>2} {'onnxruntime':>12} {'tract':>10} {'pytorch':>10}")
    for r in results:
        print(f"{str(r['down_dims']):<16} {r['kernel_size']:>2} {r['onnxruntime_us_median']:>12.1f} "
              f"{r['tract_us_median']:>10.1f} {r['pytorch_eval_us_median']:>10.1f}")
    if args.out:
        args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
