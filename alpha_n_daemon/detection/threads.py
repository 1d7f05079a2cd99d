"""Torch's thread count: the one function in the package that sets it.

The daemon's detector (`live_detector`), the `alpha-n detector` tools and the benchmarks all
call `set_torch_threads`; nothing else calls `torch.set_num_threads` (a test checks). Torch
is imported when it is called, not when this module is.
"""

from __future__ import annotations


def set_torch_threads(intra_op: int) -> None:
    """Set torch's intra-op threads to `intra_op`, and its inter-op pool to one thread.

    Call it before the first torch operation (see DESIGN pitfalls). The inter-op pool can be
    sized only once per process and only before it starts; later calls leave it as it is.
    """
    import torch

    torch.set_num_threads(intra_op)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass  # already set, or parallel work already ran: keep what the process has
