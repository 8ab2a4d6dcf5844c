"""Capture sessions: the session format, the rig abstraction, devices and the capture engine.

Stands on :mod:`core`; ``calibrate`` reads its session format. The simulator lives in
``acquire.sim`` and is imported only by the composition of ``acquire run`` (:mod:`app.rigs`),
tests, benchmarks and tools.
"""
from core import SOFTWARE, __version__

__all__ = ["SOFTWARE", "__version__"]
