"""Describe the machine a benchmark ran on, and measure its peak matmul rate."""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def describe() -> dict:
    """CPU model, logical cores, torch version and threads, GPU if any, load average at the start."""
    import torch

    info = {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "load_average_1m": round(os.getloadavg()[0], 2),
        "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
    return info


def load_after() -> dict:
    """The ``machine_after`` record of a run: the 1-minute load average at its end."""
    return {"load_average_1m": describe()["load_average_1m"]}


def peak_matmul_flops(size: int = 1024, repeats: int = 7, dtype: str = "float32") -> float:
    """Median achieved FLOP/s of a square float32 matmul on the CPU (the practical compute bound)."""
    import torch

    a = torch.randn(size, size, dtype=getattr(torch, dtype))
    b = torch.randn(size, size, dtype=getattr(torch, dtype))
    torch.mm(a, b)  # warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.mm(a, b)
        times.append(time.perf_counter() - t0)
    return 2.0 * size**3 / statistics.median(times)


def markdown_header(info: dict) -> str:
    gpu = f", GPU {info['gpu']}" if info.get("gpu") else ", no GPU"
    return (f"Machine: {info['cpu']}, {info['cores']} logical cores{gpu}; torch {info['torch']} with "
            f"{info['torch_threads']} threads; load average {info['load_average_1m']} at the start "
            "(the machine is shared, figures are medians).")
