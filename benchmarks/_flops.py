"""FLOP counting for the speed benchmarks: torch's counter, plus the CPU attention kernel it leaves out."""

from __future__ import annotations

import torch
from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count


def _cpu_attention(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    return sdpa_flop_count(query_shape, key_shape, value_shape)


def flop_counter() -> FlopCounterMode:
    """A silent :class:`FlopCounterMode` that also counts ``scaled_dot_product_attention`` on the CPU, which torch
    counts as zero (its CPU flash kernel has no formula): 4 % of the CPU config's inference FLOPs."""
    cpu_flash = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu
    return FlopCounterMode(display=False, custom_mapping={cpu_flash: _cpu_attention})
