"""Several episodes' frames in one SparseAD forward pass (`SparseADPolicy.act_batch`): batching and un-batching.

Each episode gets the output its own pass would give up to float32 rounding, not bit for bit
(`LOCKSTEP_PLAN_TOLERANCE_M`). The batch changes the float operations in two ways, both measured
on this project's CPU: a linear layer's GEMM gives a row the same bits for calls of 4 rows or 400, but a
call of 1-3 rows (the single pass's ego query is one row) takes another kernel whose sums round
otherwise (up to 1e-5 on unit-scale inputs); and the motion instances are keyed by distance over the
batch's farthest detection (`SparseAD._select_motion_instances`: the same order, other bits). No
element reads another's values: the instance count a batch carries is padded out of every attention.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch
from torch import Tensor

from sparsead.memory import MemoryState

# What `tests/sparsead/test_batched_act.py` holds |batched - alone| to. Measured: 7.6e-6 m on the plans and
# 3.1e-5 m on the predictions over 8 highway-dense episodes x 6 frames in a batch of 8; 1.7e-4 m on the plans
# of `bench/bench_sparsead_act.py`'s synthetic 50-agent frames (agents anywhere within 50 m) in a batch of 8.
LOCKSTEP_PLAN_TOLERANCE_M = 1e-3
LOCKSTEP_PREDICTION_TOLERANCE_M = 1e-3


def concat_states(states: Sequence[MemoryState]) -> MemoryState:
    """Batch-of-one memory states -> one state of their batch (in order)."""
    return MemoryState(**{f.name: torch.cat([getattr(s, f.name) for s in states], 0)
                          for f in dataclasses.fields(MemoryState)})


def batch_element(value, index: int, batch_size: int):
    """Element `index` of a batched output, as a batch of one: every tensor with a leading dim of
    `batch_size` sliced, dataclasses, tuples and lists recursed into, anything else kept."""
    if isinstance(value, Tensor):
        return value[index:index + 1] if value.dim() and value.shape[0] == batch_size else value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.replace(value, **{f.name: batch_element(getattr(value, f.name), index, batch_size)
                                             for f in dataclasses.fields(value) if f.init})
    if isinstance(value, (tuple, list)):
        return type(value)(batch_element(v, index, batch_size) for v in value)
    return value
