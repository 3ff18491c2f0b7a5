"""Warp device code for afm: geometry, field, tracer and thrust kernels.

Installed as ``afm.kernels``. Host code in ``afm`` launches these kernels; nothing here
allocates or raises: kernels write status codes that the host turns into messages.
"""
