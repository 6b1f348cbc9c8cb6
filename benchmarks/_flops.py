"""FLOP counting for the speed benchmarks: torch's counter, plus the CPU attention kernel it leaves out, and the
CPU the floor is measured on (the networks' ratio to it depends on the vector width: docs/findings.md, "The FLOP floor")."""

from __future__ import annotations

import platform

import torch
from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count

from skinfree.model.predictor import native_bf16


def _cpu_attention(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    return sdpa_flop_count(query_shape, key_shape, value_shape)


def flop_counter() -> FlopCounterMode:
    """A silent :class:`FlopCounterMode` that also counts ``scaled_dot_product_attention`` on the CPU, which torch
    counts as zero (its CPU flash kernel has no formula): 4 % of the CPU config's inference FLOPs."""
    cpu_flash = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu
    return FlopCounterMode(display=False, custom_mapping={cpu_flash: _cpu_attention})


def cpu_label() -> str:
    """'<model name> (<torch's vector ISA>, native bf16: yes|no)', e.g. 'AMD EPYC (AVX2, native bf16: no)'."""
    name = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            name = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), name)
    except OSError:
        pass
    bf16 = "yes" if native_bf16("cpu") else "no"
    return f"{name} ({torch.backends.cpu.get_cpu_capability()}, native bf16: {bf16})"
