"""How far a calibration is from the simulator's truth: the one metric tests and benchmarks share (core).

The truth is ``SESSION/truth.json`` (written by the simulated rig). A calibration result is read
duck-typed (``spheres`` with ``spec.id``, ``profile.theta_deg``, ``profile.corrected``,
``theta_measured_deg``), so this module needs nothing from ``calibrate``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def load_truth(folder: str | Path) -> dict:
    return json.loads((Path(folder) / "truth.json").read_text(encoding="utf-8"))


def row_errors(truth: dict, result, *, region: str = "measured", channel: str = "gray") -> dict[str, float]:
    """Relative RMS of each recovered phi = 0 row against the truth, after one global scale.

    Parameters
    ----------
    region : {"measured", "significant"}
        ``measured``: each row's measured theta range; ``significant``: every theta where the
        truth is at least 5 % of the row's maximum (filled ends included).
    channel : "gray", "R", "G" or "B"
        The truth's channel; compared with the result's matching column where the result holds
        R, G, B, else with its first (only) channel.

    Returns
    -------
    dict
        sphere id -> sqrt(mean((k e - t)^2) / mean(t^2)), k the least-squares scale over all rows.
    """
    tt = np.asarray(truth["theta_deg"], dtype=np.float64)
    rows = []
    for s in result.spheres:
        col = "RGB".index(channel) if channel in ("R", "G", "B") and s.profile.corrected.shape[1] == 3 else 0
        t = next(x for x in truth["spheres"] if x["id"] == s.spec.id)
        true = np.interp(s.profile.theta_deg, tt, t["profile_phi0"][channel])
        if region == "measured":
            lo, hi = s.theta_measured_deg
            m = (s.profile.theta_deg >= lo) & (s.profile.theta_deg <= hi)
        elif region == "significant":
            m = true >= 0.05 * true.max()
        else:
            raise ValueError(f"region: expected 'measured' or 'significant', got {region!r}")
        rows.append((s.spec.id, true[m], s.profile.corrected[m, col]))
    k = sum(np.dot(t, e) for _, t, e in rows) / sum(np.dot(e, e) for _, _, e in rows)
    return {sid: float(np.sqrt(np.mean((k * e - t) ** 2) / np.mean(t ** 2))) for sid, t, e in rows}
