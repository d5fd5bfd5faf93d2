"""A CPU stand-in for CUDA's sync debug mode, shared by the tests of sync-free step code."""

import contextlib

import torch


@contextlib.contextmanager
def forbid_host_sync():
    """Make the usual host-sync entry points raise (a CPU stand-in for CUDA's sync debug mode)."""
    methods = ["__bool__", "item", "tolist", "nonzero", "cpu", "numpy", "__int__", "__float__", "__index__"]
    funcs = ["nonzero", "argwhere", "unique", "masked_select"]
    saved_m = {n: getattr(torch.Tensor, n) for n in methods}
    saved_f = {n: getattr(torch, n) for n in funcs}

    def boom(name):
        def f(*args, **kwargs):
            raise RuntimeError(f"host sync via {name}")

        return f

    try:
        for n in methods:
            setattr(torch.Tensor, n, boom(n))
        for n in funcs:
            setattr(torch, n, boom(n))
        yield
    finally:
        for n, v in saved_m.items():
            setattr(torch.Tensor, n, v)
        for n, v in saved_f.items():
            setattr(torch, n, v)
