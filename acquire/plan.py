"""A capture plan is data: a sequence of steps expanded from the session's shot list.

``plan_session`` writes a session from a few arguments (what ``acquire plan`` does);
``expand_plan`` turns a session into steps that one engine (``acquire.engine``) executes for the
simulated and the real rig alike.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from acquire.session import Camera, Light, Session, Shot, SphereSpec

PAPER_RADII_MM = (50.0, 45.0, 40.0, 35.0, 30.0, 25.0, 20.0, 15.0)


@dataclass(frozen=True)
class Step:
    """One step. ``action`` is one of place_sphere, set_polarization, turn_table, light, capture."""
    action: str
    params: dict = field(default_factory=dict)
    shot: Shot | None = None

    def describe(self) -> str:
        if self.action == "capture":
            return f"capture {self.shot.file} ({self.shot.exposure_s} s)"
        return f"{self.action} " + " ".join(f"{k}={v}" for k, v in self.params.items())


def expand_plan(session: Session) -> list[Step]:
    """The steps that take every shot of ``session`` in order, with the state changes between them."""
    steps: list[Step] = []
    state: dict = {}

    def want(action: str, key: str, value):
        if state.get(key, object()) != value:
            steps.append(Step(action, {key: value}))
            state[key] = value

    for shot in session.shots:
        if shot.kind == "dark":
            want("light", "on", False)
        else:
            if shot.sphere is not None:
                want("place_sphere", "sphere", shot.sphere)
            want("set_polarization", "polarization", shot.polarization)
            if shot.turntable_deg is not None:
                want("turn_table", "angle_deg", shot.turntable_deg)
            want("light", "on", True)
        steps.append(Step("capture", {}, shot))
    return steps


def shot_file_name(sphere: str | None, *, polarization: str, exposure_s: float, turntable_deg: float | None,
                   kind: str = "light", index: int = 0) -> str:
    ms = f"{exposure_s * 1000:g}ms".replace(".", "p")
    if kind == "dark":
        return f"raw/dark_{ms}_{index:02d}.dng"
    tt = "" if turntable_deg is None else f"_tt{turntable_deg:05.1f}".replace(".", "p")
    return f"raw/{sphere}_{polarization}{tt}_{ms}.dng"


def plan_session(folder: str | Path, *, name: str | None = None, material: str = "paraffin wax 135F",
                 radii_mm=PAPER_RADII_MM, exposures_s=(0.25,), turntable_deg=(None,),
                 polarizations=("cross",), darks: int = 0, light_direction=(-1.0, 0.0, 0.0),
                 camera: Camera | None = None, nominal_distance_mm: float = 300.0) -> Session:
    """A session with one sphere per radius, each shot at every turntable angle, polarization and exposure."""
    folder = Path(folder)
    camera = camera or Camera(sensor_width_mm=23.4, sensor_height_mm=16.7, focal_length_mm=34.0)
    spheres = []
    for r in radii_mm:
        sid = f"r{r:g}".replace(".", "p")
        if any(s.id == sid for s in spheres):
            raise ValueError(f"radii_mm: duplicate radius {r}")
        spheres.append(SphereSpec(id=sid, radius_mm=float(r), nominal_distance_mm=nominal_distance_mm))
    shots = []
    for s in spheres:
        for tt in turntable_deg:
            for pol in polarizations:
                for ex in exposures_s:
                    shots.append(Shot(file=shot_file_name(s.id, polarization=pol, exposure_s=ex, turntable_deg=tt),
                                      sphere=s.id, kind="light", polarization=pol, exposure_s=float(ex),
                                      turntable_deg=None if tt is None else float(tt)))
    for i in range(darks):
        ex = exposures_s[0]
        shots.append(Shot(file=shot_file_name(None, polarization="cross", exposure_s=ex, turntable_deg=None,
                                              kind="dark", index=i), kind="dark", exposure_s=float(ex)))
    return Session(folder=folder, name=name or folder.resolve().name, material=material, camera=camera,
                   light=Light(direction=tuple(float(x) for x in light_direction), distance_mm=350.0),
                   spheres=tuple(spheres), shots=tuple(shots))
