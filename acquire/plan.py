"""A capture plan is data: a sequence of steps expanded from the session's shot list.

``plan_session`` writes a session from a few arguments (what ``acquire plan`` does);
``expand_plan`` turns a session into steps that one engine (``acquire.engine``) executes for the
simulated and the real rig alike.

Light angles (light-angle sweeps)
---------------------------------
A light angle ``a`` (degrees) is the angle at the sphere between the direction towards the camera
and the direction towards the light, measured in the camera's x-z plane, positive with the light on
the camera's left (towards -x). Camera coordinates are OpenCV's (x right, y down, z forward, the
camera at the origin looking along +z), so the direction from a sphere in front of the camera
towards the camera is ``[0, 0, -1]`` and::

    light_direction(a) = [-sin a, 0, -cos a]        (unit vector sphere -> light)

    a =   0 deg: [ 0, 0, -1]  light beside the camera (frontal)
    a =  30 deg: [-0.5, 0, -0.866]
    a =  90 deg: [-1, 0,  0]  light at the camera's left, the paper's rig and the default [light]
    a = 150 deg: [-0.5, 0, 0.866]  light behind the sphere, still on the left
    a = -90 deg: [ 1, 0,  0]  negative angles put the light on the camera's right

:func:`light_direction_from_angle` and :func:`light_angle_from_direction` are the one place this
convention is written down in code.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from acquire.session import Camera, Light, Session, Shot, SphereSpec, TileSpec

PAPER_RADII_MM = (50.0, 45.0, 40.0, 35.0, 30.0, 25.0, 20.0, 15.0)

#: The actions a step may have, in the order the engine brings the rig into a state.
ACTIONS = ("home_turntable", "home_light_arm", "place_sphere", "set_polarization", "turn_table", "move_light",
           "light", "capture")


def light_direction_from_angle(angle_deg: float) -> tuple[float, float, float]:
    """The unit vector sphere -> light of a light angle (module docstring): ``[-sin a, 0, -cos a]``.

    Components are rounded to 12 decimals so that 30 deg is written ``-0.5``, not ``-0.49999999999999994``.

    >>> light_direction_from_angle(90.0)
    (-1.0, 0.0, 0.0)
    >>> light_direction_from_angle(30.0)
    (-0.5, 0.0, -0.866025403784)
    """
    a = math.radians(float(angle_deg))
    if not math.isfinite(a):
        raise ValueError(f"angle_deg: expected a finite angle, got {angle_deg!r}")
    return (round(-math.sin(a), 12) + 0.0, 0.0, round(-math.cos(a), 12) + 0.0)


def light_angle_from_direction(direction, *, tol: float = 1e-6) -> float | None:
    """The light angle (degrees, -180 < a <= 180) of a direction sphere -> light, or None if it leaves the x-z plane.

    >>> light_angle_from_direction((-0.5, 0.0, -0.8660254037844386))
    30.0
    >>> light_angle_from_direction((0.0, -1.0, 0.0)) is None
    True
    """
    x, y, z = (float(v) for v in direction)
    norm = math.sqrt(x * x + y * y + z * z)
    if not norm > 0 or abs(y) > tol * norm:
        return None
    return round(math.degrees(math.atan2(-x + 0.0, -z)), 9) + 0.0   # + 0.0: no -0.0, so 180 is not -180


@dataclass(frozen=True)
class Step:
    """One step of a plan. ``action`` is one of :data:`ACTIONS`; ``capture`` steps carry the shot.

    State steps and their params: ``home_turntable`` and ``home_light_arm`` (none: home the device
    if the rig has it), ``place_sphere`` (sphere; or sphere None and diffuser True: the flat-field
    diffuser over the lens), ``set_polarization`` (polarization),
    ``turn_table`` (angle_deg), ``move_light`` (light_direction, light_angle_deg: None when the
    direction is not in the x-z plane), ``light`` (on).
    """
    action: str
    params: dict = field(default_factory=dict)
    shot: Shot | None = None

    def describe(self) -> str:
        if self.action == "capture":
            return f"capture {self.shot.file} ({self.shot.exposure_s} s)"
        return f"{self.action} " + " ".join(f"{k}={v}" for k, v in self.params.items())


def shot_light_direction(session: Session, shot: Shot) -> tuple[float, float, float] | None:
    """The light direction in effect for ``shot``: its own, else the session's; None for darks."""
    if shot.kind == "dark":
        return None
    return tuple(shot.light_direction or session.light.direction)


def expand_plan(session: Session) -> list[Step]:
    """The steps that take every shot of ``session`` in order, with the state changes between them.

    A state step is emitted only where the state changes. ``move_light`` steps appear only in
    sessions where some shot has its own ``light_direction`` (a sweep); homing steps come first,
    for the devices the plan uses.
    """
    steps: list[Step] = []
    state: dict = {}
    if any(s.turntable_deg is not None for s in session.shots if s.kind != "dark"):
        steps.append(Step("home_turntable"))
    sweep = any(s.light_direction is not None for s in session.shots if s.kind != "dark")
    if sweep:
        steps.append(Step("home_light_arm"))

    def want(action: str, key: str, value, **more):
        if state.get(action, object()) != value:
            steps.append(Step(action, {key: value, **more}))
            state[action] = value

    for shot in session.shots:
        if shot.kind == "dark":
            want("light", "on", False)
        elif shot.kind == "flat":
            # the flat-field diffuser takes the sample's place (the same placement state, so a resumed
            # run replays whichever came last); the light on, the lens as for every shot
            want("place_sphere", "sphere", None, diffuser=True)
            want("set_polarization", "polarization", shot.polarization)
            want("light", "on", True)
        else:
            if shot.sphere is not None or shot.tile is not None:
                # one placement state for spheres and tiles (ids are unique across both), so a resumed
                # run replays the last placement before its first new shot, whichever sample it was
                want("place_sphere", "sphere", shot.sphere if shot.sphere is not None else shot.tile)
            want("set_polarization", "polarization", shot.polarization)
            if shot.turntable_deg is not None:
                want("turn_table", "angle_deg", shot.turntable_deg)
            if sweep:
                d = shot_light_direction(session, shot)
                want("move_light", "light_direction", d, light_angle_deg=light_angle_from_direction(d))
            want("light", "on", True)
        steps.append(Step("capture", {}, shot))
    return steps


def shot_file_name(sphere: str | None, *, polarization: str, exposure_s: float, turntable_deg: float | None,
                   kind: str = "light", index: int = 0, light_angle_deg: float | None = None) -> str:
    """``raw/<sphere>_<polarization>[_tt<deg>][_la<deg>]_<ms>ms.dng`` (``p`` for the decimal point)."""
    ms = f"{exposure_s * 1000:g}ms".replace(".", "p")
    if kind in ("dark", "flat"):
        return f"raw/{kind}_{ms}_{index:02d}.dng"
    tt = "" if turntable_deg is None else f"_tt{turntable_deg:05.1f}".replace(".", "p")
    la = "" if light_angle_deg is None else f"_la{light_angle_deg:05.1f}".replace(".", "p")
    return f"raw/{sphere}_{polarization}{tt}{la}_{ms}.dng"


#: the theta a default tile plan covers (deg): 10 to 80 in 10, and 85 (theta = 90 is dark, 0 by physics)
TILE_THETA_DEG = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 85.0)
#: the most oblique view of the tile's face a plan takes (deg): beyond, the face is a sliver and V steep
TILE_MAX_PHI_DEG = 80.0


def tile_theta_phi_deg(turntable_deg: float, light_angle_deg: float) -> tuple[float, float]:
    """(theta, phi) of the tile's face normal, degrees, at a turntable angle under a light angle.

    The face looks at the camera at turntable angle 0; the turntable's axis is the camera's y axis and
    a positive angle turns the face towards the camera's left, as light angles count (module
    docstring): the face normal is ``light_direction_from_angle(turntable_deg)``. So in the x-z plane
    theta = |light angle - turntable angle| and phi = |turntable angle| (at the image centre; off
    it the view differs by the pixel's ray, ``calibrate.tile``).

    >>> tile_theta_phi_deg(30.0, 90.0)
    (60.0, 30.0)
    """
    return abs(float(light_angle_deg) - float(turntable_deg)), abs(float(turntable_deg))


def default_tile_shots(light_angles_deg) -> list[tuple[float, float]]:
    """(turntable angle, light angle) pairs, degrees, that see each of :data:`TILE_THETA_DEG` nearest the normal.

    For each theta, of the light angles given (one, or a sweep's) and both turntable angles that give
    it (light angle -/+ theta), the one seen at the smallest phi; pairs beyond
    :data:`TILE_MAX_PHI_DEG` are not taken. With the light at 90 deg: turntable 80, 70, ..., 10, 5 deg
    (theta 10..85, phi = 90 - theta); with a sweep from 30 deg, theta 30, 60, 90... at phi = 0.

    >>> default_tile_shots([90.0])[:3]
    [(80.0, 90.0), (70.0, 90.0), (60.0, 90.0)]
    """
    pairs = []
    for theta in TILE_THETA_DEG:
        best = None
        for la in light_angles_deg:
            for tt in (la - theta, la + theta):
                phi = abs(tt)
                if phi <= TILE_MAX_PHI_DEG and (best is None or phi < abs(best[0]) - 1e-9):
                    best = (round(tt, 6) + 0.0, float(la))
        if best is not None and best not in pairs:
            pairs.append(best)
    return pairs


def plan_tile_shots(tile: TileSpec, *, light_angle_deg: float | None, sweep_angles_deg, tile_angles_deg,
                    polarizations, exposures_s) -> list[Shot]:
    """The tile's shots: each (turntable angle, light angle) pair at every exposure, cross-polarized
    (where ``polarizations`` has it; else at those given).

    ``tile_angles_deg`` None: :func:`default_tile_shots`. Given: each turntable angle under every light
    angle (the session's, or every angle of a sweep), like the spheres; a pair that leaves the face
    unlit (theta >= 90 deg) or seen beyond :data:`TILE_MAX_PHI_DEG` is refused (ValueError).
    ``light_angle_deg``: the session's light angle (None: the light is not in the x-z plane, refused).
    """
    angles = list(sweep_angles_deg) if sweep_angles_deg is not None else [light_angle_deg]
    if any(a is None for a in angles):
        raise ValueError("tile: the light direction leaves the camera's x-z plane; a tile plan needs a light angle "
                         "(use --light-angles)")
    if tile_angles_deg is None:
        pairs = default_tile_shots(angles)
    else:
        pairs = []
        for tt in tile_angles_deg:
            tt = float(tt)
            if not math.isfinite(tt):
                raise ValueError(f"tile_angles_deg: expected finite angles, got {tt!r}")
            for la in angles:
                theta, phi = tile_theta_phi_deg(tt, la)
                if theta >= 90.0:
                    raise ValueError(f"tile_angles_deg: turntable {tt:g} deg with the light at {la:g} deg leaves "
                                     f"the face unlit (theta {theta:g} deg, limit < 90)")
                if phi > TILE_MAX_PHI_DEG:
                    raise ValueError(f"tile_angles_deg: turntable {tt:g} deg shows the face at phi {phi:g} deg "
                                     f"(limit {TILE_MAX_PHI_DEG:g})")
                pairs.append((tt, la))
    sweep = sweep_angles_deg is not None
    shots = []
    # cross only where planned: calibrate reads the tile's cross-polarized shots (a parallel one would check
    # the light on a sphere's highlight; a flat face has none in view)
    pols = ("cross",) if "cross" in polarizations else tuple(polarizations)
    for tt, la in pairs:
        for pol in pols:
            for ex in exposures_s:
                shots.append(Shot(file=shot_file_name(tile.id, polarization=pol, exposure_s=ex, turntable_deg=tt,
                                                      light_angle_deg=la if sweep else None),
                                  tile=tile.id, kind="light", polarization=pol, exposure_s=float(ex),
                                  turntable_deg=float(tt),
                                  light_direction=light_direction_from_angle(la) if sweep else None))
    return shots


def plan_session(folder: str | Path, *, name: str | None = None, material: str = "paraffin wax 135F",
                 radii_mm=PAPER_RADII_MM, exposures_s=(0.25,), turntable_deg=(None,),
                 polarizations=("cross",), darks: int = 0, light_direction=(-1.0, 0.0, 0.0),
                 light_angles_deg=None, camera: Camera | None = None,
                 nominal_distance_mm: float = 300.0, tile_size_mm: float | None = None,
                 tile_thickness_mm: float = 20.0, tile_angles_deg=None, tile_id: str = "tile",
                 flats: int = 0, flat_exposure_s: float | None = None) -> Session:
    """A session with one sphere per radius, each shot at every turntable angle, light angle, polarization and exposure.

    Shot order: sphere, then turntable angle, then light angle, then polarization, then exposure
    (innermost): both polarizations of one light placement are taken without moving the light.

    Parameters
    ----------
    light_angles_deg : sequence of float, optional
        A light-angle sweep (module docstring for the convention): every shot gets its own
        ``light_direction`` and ``[light] direction`` is that of the first angle. Exclusive with
        a ``light_direction`` other than the default.
    flats : int
        Flat-field shots (kind ``flat``: a white diffuser over the lens, lit evenly) after the
        samples, at ``flat_exposure_s`` (default: the first exposure); calibrate divides every shot
        by their mean, normalised (the lens' vignetting, dust on the sensor).
    """
    folder = Path(folder)
    camera = camera or Camera(sensor_width_mm=23.4, sensor_height_mm=16.7, focal_length_mm=34.0)
    spheres = []
    for r in radii_mm:
        sid = f"r{r:g}".replace(".", "p")
        if any(s.id == sid for s in spheres):
            raise ValueError(f"radii_mm: duplicate radius {r}")
        spheres.append(SphereSpec(id=sid, radius_mm=float(r), nominal_distance_mm=nominal_distance_mm))
    if light_angles_deg is not None:
        angles = [float(a) for a in light_angles_deg]
        if not angles:
            raise ValueError("light_angles_deg: expected at least one angle")
        for a in angles:
            if not (math.isfinite(a) and -180.0 <= a <= 180.0):
                raise ValueError(f"light_angles_deg: {a:g} deg is outside -180..180 deg")
        if len({round(a, 1) for a in angles}) != len(angles):
            raise ValueError(f"light_angles_deg: duplicate angle in {', '.join(f'{a:g}' for a in angles)}")
        light_direction = light_direction_from_angle(angles[0])
        sweep = [(a, light_direction_from_angle(a)) for a in angles]
    else:
        sweep = [(None, None)]
    shots = []
    for s in spheres:
        for tt in turntable_deg:
            for la, ld in sweep:
                for pol in polarizations:
                    for ex in exposures_s:
                        shots.append(Shot(file=shot_file_name(s.id, polarization=pol, exposure_s=ex, turntable_deg=tt,
                                                              light_angle_deg=la),
                                          sphere=s.id, kind="light", polarization=pol, exposure_s=float(ex),
                                          turntable_deg=None if tt is None else float(tt), light_direction=ld))
    tiles = ()
    if tile_size_mm is not None:
        for key, v in (("tile_size_mm", tile_size_mm), ("tile_thickness_mm", tile_thickness_mm)):
            if not (math.isfinite(v) and 0 < v <= 1000.0):
                raise ValueError(f"{key}: expected a size in mm, 0 < size <= 1000, got {v:g}")
        if any(s.id == tile_id for s in spheres):
            raise ValueError(f"tile_id: {tile_id!r} is a sphere's id")
        tile = TileSpec(id=tile_id, size_mm=float(tile_size_mm), thickness_mm=float(tile_thickness_mm))
        tiles = (tile,)
        shots += plan_tile_shots(tile, light_angle_deg=light_angle_from_direction(light_direction),
                                 sweep_angles_deg=None if light_angles_deg is None else angles,
                                 tile_angles_deg=tile_angles_deg, polarizations=polarizations,
                                 exposures_s=exposures_s)
    fx = exposures_s[0] if flat_exposure_s is None else flat_exposure_s
    if flats and not (math.isfinite(fx) and fx > 0):
        raise ValueError(f"flat_exposure_s: expected seconds > 0, got {fx:g}")
    for i in range(flats):
        shots.append(Shot(file=shot_file_name(None, polarization="cross", exposure_s=fx, turntable_deg=None,
                                              kind="flat", index=i), kind="flat", exposure_s=float(fx)))
    for i in range(darks):
        ex = exposures_s[0]
        shots.append(Shot(file=shot_file_name(None, polarization="cross", exposure_s=ex, turntable_deg=None,
                                              kind="dark", index=i), kind="dark", exposure_s=float(ex)))
    return Session(folder=folder, name=name or folder.resolve().name, material=material, camera=camera,
                   light=Light(direction=tuple(float(x) for x in light_direction), distance_mm=350.0),
                   spheres=tuple(spheres), shots=tuple(shots), tiles=tiles)
