"""Helpers shared by the benchmarks."""

from __future__ import annotations

import os
from pathlib import Path

#: The environment variables that limit the instruction sets torch, oneDNN and numba use.
ISA_LIMITS = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES")


def cpu_model() -> str:
    """The CPU's ``model name`` (/proc/cpuinfo), else the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown CPU"


def cpu_description() -> str:
    """One line: the CPU model, its vector extensions, the ISA torch dispatches to and the limits in force."""
    import torch

    flags = ""
    try:
        text = Path("/proc/cpuinfo").read_text()
        present = set(next(line for line in text.splitlines() if line.startswith("flags")).split(":", 1)[1].split())
        flags = " ".join(flag for flag in ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_bf16")
                         if flag in present)
    except (OSError, StopIteration):
        pass
    limits = [f"{name}={os.environ[name]}" for name in ISA_LIMITS if os.environ.get(name)]
    return (f"cpu {cpu_model()} ({os.cpu_count()} cpus; {flags or 'flags unknown'}), torch {torch.__version__} "
            f"capability {torch.backends.cpu.get_cpu_capability()}, ISA limits: {', '.join(limits) or 'none (native)'}")
