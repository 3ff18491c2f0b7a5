"""Module options shared by afm's Warp modules.

``PLAIN``: no adjoints (forward-only kernels compile faster) and no grid-stride loop: a
launch has a thread per index, each taking one (Warp 1.20's lean launch path: the loop's
64-bit index arithmetic held registers across the whole body, e.g. the stepped tracer's
revolution solves 122 → 94 per thread on sm_90; Warp before 1.20 ignores the key).
``FAST``: the same with fast math (the field's and the tracer's kernels). ``own_module(...)``:
the keywords of a kernel in a module of its own with these options.
"""

PLAIN = {"enable_backward": False, "default_grid_stride": False}
FAST = {**PLAIN, "fast_math": True}


def own_module(fast: bool = True, **kw) -> dict:
    """``@wp.kernel`` keywords of a kernel in a module of its own ("unique") with FAST (or
    PLAIN) options; ``kw`` adds others (``cuda_max_registers=...``)."""
    return dict(module="unique", module_options=dict(FAST if fast else PLAIN), **kw)
