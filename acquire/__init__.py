"""Capture sessions: the session format, the rig abstraction, the simulated rig and the capture engine.

This is the lowest layer of the product: ``calibrate``, ``lut`` and ``viewer`` may import from it,
it imports from none of them.
"""
__version__ = "0.1.0"
SOFTWARE = f"cdrf-lab {__version__}"
