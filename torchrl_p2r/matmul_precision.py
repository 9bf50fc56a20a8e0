"""``model.matmul_dtype``: the dtype the policies' hidden layers multiply in, where the hardware has it.

bfloat16 products pay only on hardware with bfloat16 units: a CPU with AVX512-BF16 or AMX-BF16, a CUDA device
that supports bfloat16. Elsewhere PyTorch emulates them: on an AVX2 CPU (AMD EPYC, Zen 3, one thread) Pommerman's
first layer, a ``[10, 400, 1641] x [10, 1641, 64]`` batched product, took 392 ms in bfloat16 against 11.9 ms in
float32 (``benchmarks/cpu_numerics.py``). So ``bfloat16`` is a request for those units, resolved once at start the way
``torch.set_float32_matmul_precision("medium")`` is: bfloat16 where they exist, float32 (with a warning that says
so) where they do not.
"""
from __future__ import annotations

import warnings

import torch

MATMUL_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}


def cpu_has_bfloat16_units(capabilities: dict | None = None) -> bool:
    """Whether this CPU multiplies bfloat16 natively (AVX512-BF16 or AMX-BF16), from ``torch.cpu.get_capabilities()``."""
    capabilities = torch.cpu.get_capabilities() if capabilities is None else capabilities
    return bool(capabilities.get("avx512_bf16") or capabilities.get("amx_bf16"))


def resolve_matmul_dtype(name: str, device: str | torch.device = "cpu", capabilities: dict | None = None) -> torch.dtype:
    """The dtype for ``model.matmul_dtype=name`` on ``device``: bfloat16 only where it has bfloat16 units."""
    if name not in MATMUL_DTYPES:
        raise ValueError(f"model.matmul_dtype={name!r} is not allowed; choose one of {', '.join(MATMUL_DTYPES)}")
    dtype = MATMUL_DTYPES[name]
    if dtype != torch.bfloat16:
        return dtype
    device = torch.device(device)
    if device.type == "cuda":
        native, where = torch.cuda.is_bf16_supported(), f"CUDA device {torch.cuda.get_device_name(device)}"
    elif device.type == "cpu":
        caps = torch.cpu.get_capabilities() if capabilities is None else capabilities
        native, where = cpu_has_bfloat16_units(caps), f"CPU {caps.get('cpu_name', '?')!r}"
    else:  # another backend: take the request as given
        return dtype
    if native:
        return dtype
    warnings.warn(f"model.matmul_dtype=bfloat16: the {where} has no bfloat16 units (AVX512-BF16 / AMX-BF16 on a "
                  "CPU), so PyTorch would emulate bfloat16 products, far slower than float32; multiplying in "
                  "float32 instead (model.matmul_dtype=float32 says so explicitly)", stacklevel=2)
    return torch.float32


def cpu_summary() -> str:
    """``"AMD EPYC, AVX2, no bfloat16 units"``: what the benchmarks print of the CPU their figures come from."""
    caps = torch.cpu.get_capabilities()
    units = "bfloat16 units" if cpu_has_bfloat16_units(caps) else "no bfloat16 units"
    return f"{caps.get('cpu_name', '?')}, {torch.backends.cpu.get_cpu_capability()}, {units}"
