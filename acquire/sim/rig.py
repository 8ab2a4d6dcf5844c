"""The simulated rig: a camera that renders the current scene, and an operator that sets it up.

The simulation's settings live in ``SESSION/simulation.json`` (kept beside the session so a resumed
run continues the same world); the truth a test recovers goes to ``SESSION/truth.json``.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from core.errors import UserError, did_you_mean
from core.falloff import PAPER_C_DEG
from core.fileio import write_json_atomic
from core.optics import PinholeCamera, conic_to_ellipse, sphere_conic, sphere_half_angle_rad
from core.radiance import Medium, SphereRadiance
from core.render import Specular, render_sphere
from acquire.journal import read_journal
from acquire.rig import Rig
from acquire.session import Session
from acquire.sim.dng import write_dng
from acquire.sim.mccache import CACHE_FOLDER, DEFAULT_PHOTONS, TableSource
from acquire.sim.media import MEDIA
from acquire.sim.render import Sensor, apply_conditions, check_sensor, expose, lens_conditions, sensor_defects
from core.dipole import exitance_profile
from acquire.sim.tile import place_tiles, render_world_tile, tile_truth

SIM_FILE = "simulation.json"
PHYSICS = ("dipole", "mc")
MC_TRUTH_RADII_MM = (12.0, 18.0, 27.0, 60.0, 500.0)    # interpolation and flat-limit rows in truth.json
TRUTH_FILE = "truth.json"

#: ``"sensor": "like-<camera>"``: a sensor laid out as the real camera files in ../shared/realdata are
#: (read with rawpy: raw_pattern, black_level_per_channel, white_level, sizes, the LinearizationTable),
#: its scale set so that the default plan's exposures fill it as they fill the default sensor
#: (dn_per_radiance_s in proportion to white - black) with the same full well (gain_e_per_dn).
SENSOR_PRESETS = {
    # canon_eos60d_mlvapp_img.dng: RGGB, 14 bit, black 2048 on every photosite, white 15000, no
    # masked border left in the DNG (ActiveArea is the whole frame), no table
    "like-canon-eos60d": {"cfa": "RGGB", "black_level_dn": 2048,
                          "white_level_dn": 15000, "dn_per_radiance_s": 240000.0 * 12952 / 15871,
                          "gain_e_per_dn": 1.5 * 15871 / 12952, "read_noise_dn": 2.0},
    # blackmagic_pocket4k_12bit.dng: RGGB, 12-bit codes through a 4096-entry LinearizationTable to
    # 16-bit linear values (0..65472), black 512, white 65535, no masked border (a DefaultCrop only)
    "like-blackmagic-pocket4k": {"cfa": "RGGB", "black_level_dn": 512, "white_level_dn": 65535,
                                 "linearization": "log-stops-12bit", "dn_per_radiance_s": 240000.0 * 64960 / 15871,
                                 "gain_e_per_dn": 1.5 * 15871 / 64960, "read_noise_dn": 8.0},
}


#: settings added after sessions were first simulated: left out of simulation.json at their defaults,
#: so that a default world's files stay byte for byte what they were
_LATER_SENSOR_KEYS = {"masked_px": (0, 0), "linearization": None}
_LATER_KEYS = {"flat_radiance": 0.1}
#: written only on Monte Carlo physics (a dipole world's file stays as it was)
_MC_KEYS = {"mc_photons": DEFAULT_PHOTONS, "mc_smoothing": "theta-pooled"}

#: what ``acquire run --rig sim`` simulates in a new session (no simulation.json, no shot recorded):
#: Monte Carlo light transport in the wax. The dataclass's own default stays the dipole, which every
#: older session (simulation.json without ``physics``) was simulated with, and which the tests and
#: benchmarks of the dipole simulator build on (docs/METHOD.md, "The simulator's physics").
NEW_SESSION_DEFAULTS = {"physics": "mc", "mc_medium": "wax"}


def _default_sensor() -> dict:
    d = asdict(Sensor())
    for k in _LATER_SENSOR_KEYS:
        del d[k]
    return d


def sim_json(config: "SimConfig") -> dict:
    """simulation.json's content: the config, less the later settings at their defaults."""
    d = asdict(config)
    for k, v in _LATER_KEYS.items():
        if d[k] == v:
            del d[k]
    if d["physics"] != "mc":
        for k, v in _MC_KEYS.items():
            if d[k] == v:
                del d[k]
    if isinstance(d["sensor"], dict):
        for k, v in _LATER_SENSOR_KEYS.items():
            if k in d["sensor"] and (d["sensor"][k] is None if v is None else tuple(d["sensor"][k]) == v):
                del d["sensor"][k]
    return d


def resolve_sensor(sensor, where: str = "simulation.json") -> Sensor:
    """The :class:`Sensor` of SimConfig's ``sensor``: a dict of its settings, or a preset's name
    (:data:`SENSOR_PRESETS`); a one-line UserError naming the key and what was expected otherwise."""
    if isinstance(sensor, str):
        if sensor not in SENSOR_PRESETS:
            raise UserError(where, f"sensor: expected a table of sensor settings or one of "
                            f"{', '.join(SENSOR_PRESETS)}, got {sensor!r}", hint=did_you_mean(sensor, SENSOR_PRESETS))
        sensor = SENSOR_PRESETS[sensor]
    if not isinstance(sensor, dict):
        raise UserError(where, f"sensor: expected a table of sensor settings or a preset's name, got {sensor!r}")
    return check_sensor(sensor, where)


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulated world needs beyond the session file (JSON-serialisable)."""
    width_px: int = 640
    seed: int = 1
    transport_mfp_mm: float = 2.0
    diffusion_length_mm: tuple[float, float, float] = (12.0, 9.0, 7.0)
    eta: float = 1.44
    view_model: str = "fresnel"
    view_c_deg: float = PAPER_C_DEG
    single_scatter: bool = True          # add first-order scattering (non-separable in theta, phi)
    phase_g: float = 0.5                 # its Henyey-Greenstein anisotropy
    distance_mm: float = 320.0
    placement_error_mm: float = 3.0
    off_axis_mm: float = 20.0
    sensor: dict | str = field(default_factory=lambda: _default_sensor())   # or a name of SENSOR_PRESETS
    specular: dict = field(default_factory=lambda: asdict(Specular(strength=4.0, width_deg=4.0)))
    ambient: float = 0.0
    dark_current_dn_per_s: float = 4.0
    centres_mm: dict = field(default_factory=dict)   # filled on first use, per sphere id
    physics: str = "dipole"              # "dipole" (dipole + single scattering) or "mc" (Monte Carlo tables)
    mc_medium: str = "wax"               # physics "mc": a medium of acquire.sim.media (its own eta and g)
    mc_tables_dir: str | None = None     # physics "mc": folder of <medium>.npz (default acquire/sim/mc_tables)
    mc_photons: int = DEFAULT_PHOTONS    # physics "mc": photons per channel of a radius made on demand (0: never)
    mc_smoothing: str = "theta-pooled"   # physics "mc": acquire.sim.mccache.SMOOTHINGS ("bin" for older sessions)
    # conditions of a real rig (acquire/sim/render.py), all off by default
    defocus_px: float = 0.0              # thin-lens defocus: circle of confusion's diameter = edge width, px
    background_level: float = 0.0        # radiance behind the sphere (a grey cloth, a visible turntable)
    support_cover: float = 0.0           # fraction of the outline's height a cup in front hides, from below
    support_level: float = 0.0           # the cup's radiance
    vignetting: float = 0.0              # light lost in the frame's corners (fraction)
    hot_pixels: int = 0                  # photosites stuck at the white level
    motion_px: float = 0.0               # motion blur during the exposure: its length, px
    motion_angle_deg: float = 0.0        # and its direction, from the image's x axis towards +y
    dust_spots: int = 0                  # soft dark specks on the sensor, the same in every shot
    flat_radiance: float = 0.1           # the flat-field diffuser's radiance (a shot of kind "flat")

    @classmethod
    def from_json(cls, data: dict) -> "SimConfig":
        known = {f for f in cls.__dataclass_fields__}
        kw = {k: v for k, v in data.items() if k in known}
        kw.setdefault("single_scatter", False)       # sessions simulated before the term existed
        if kw.get("physics") == "mc":
            kw.setdefault("mc_smoothing", "bin")      # Monte Carlo sessions simulated before the key existed
        if "diffusion_length_mm" in kw:
            kw["diffusion_length_mm"] = tuple(kw["diffusion_length_mm"])
        if kw.get("physics", "dipole") not in PHYSICS:
            raise ValueError(f"physics: expected one of {', '.join(PHYSICS)}, got {kw['physics']!r}")
        return cls(**kw)

    def medium(self) -> Medium:
        return Medium.from_lengths(transport_mfp_mm=self.transport_mfp_mm,
                                   diffusion_length_mm=self.diffusion_length_mm, eta=self.eta)


def describe_physics(config: SimConfig) -> str:
    """One line saying what light transport the simulated world renders."""
    if config.physics == "mc":
        return (f"Monte Carlo light transport in {config.mc_medium} (simulation.json physics \"mc\"; "
                f"--physics dipole for the dipole)")
    return "the dipole BSSRDF with single scattering (simulation.json physics \"dipole\")"


def image_size(session: Session, width_px: int) -> tuple[int, int]:
    """(width, height) with the sensor's aspect ratio, both even (whole Bayer quads)."""
    w = int(width_px) // 2 * 2
    h = int(round(w * session.camera.sensor_height_mm / session.camera.sensor_width_mm / 2)) * 2
    return w, h


def sim_camera_model(session: Session, config: SimConfig) -> PinholeCamera:
    w, h = image_size(session, config.width_px)
    return PinholeCamera.from_sensor(width_px=w, height_px=h, sensor_width_mm=session.camera.sensor_width_mm,
                                     focal_length_mm=session.camera.focal_length_mm,
                                     principal_point_px=session.camera.principal_point_px,
                                     distortion=session.camera.distortion)


def place_spheres(session: Session, config: SimConfig) -> SimConfig:
    """Draw each sphere's true centre (placement error and an off-axis offset), unless already placed."""
    rng = np.random.default_rng([config.seed, 7])
    cam = sim_camera_model(session, config)
    centres = dict(config.centres_mm)
    for s in session.spheres:
        if s.id in centres:
            continue
        base = s.nominal_distance_mm if config.distance_mm is None else config.distance_mm
        for _ in range(100):
            z = base + rng.uniform(-1, 1) * config.placement_error_mm
            xy = rng.uniform(-1, 1, size=2) * config.off_axis_mm
            c = np.array([xy[0], xy[1] * 0.6, z])
            (cx, cy), (a, _), _ = conic_to_ellipse(sphere_conic(cam, c, s.radius_mm))
            if a + 4 < cx < cam.width_px - a - 4 and a + 4 < cy < cam.height_px - a - 4:
                break
        else:
            raise UserError(f"sphere {s.id}", f"a {s.radius_mm:g} mm sphere does not fit in the simulated frame",
                            hint="increase distance_mm or reduce off_axis_mm")
        centres[s.id] = [float(v) for v in c]
    if session.tiles:
        centres = place_tiles(session, config, cam, centres)
    return replace(config, centres_mm=centres)


class SimWorld:
    """The simulated scene: which sphere is on the turntable, polarizer, light; renders shots."""

    def __init__(self, session: Session, config: SimConfig, *, note=None):
        self.session = session
        self.config = place_spheres(session, config)
        self.camera_model = sim_camera_model(session, self.config)
        self.medium = self.config.medium()
        self.sensor = resolve_sensor(self.config.sensor, str(session.folder / SIM_FILE))
        self.specular = Specular(**self.config.specular)
        self.state = {"sphere": None, "polarization": "cross", "angle_deg": 0.0, "on": True}
        self._models: dict[str, SphereRadiance] = {}
        if self.config.physics not in PHYSICS:
            raise UserError(SIM_FILE, f"physics {self.config.physics!r}: expected one of {', '.join(PHYSICS)}")
        if self.config.physics == "mc":
            if self.config.mc_medium not in MEDIA:
                raise UserError(SIM_FILE, f"mc_medium {self.config.mc_medium!r} is not in acquire.sim.media",
                                hint=did_you_mean(self.config.mc_medium, MEDIA) or f"one of {', '.join(sorted(MEDIA))}")
            self._tables = TableSource(self.config.mc_medium, tables_dir=self.config.mc_tables_dir,
                                       cache_dir=session.folder / CACHE_FOLDER, photons=self.config.mc_photons,
                                       say=note, where=str(session.folder / SIM_FILE),
                                       smoothing=self.config.mc_smoothing)
        self._mc_models: dict[float, object] = {}

    def describe_physics(self) -> str:
        """One line saying what light transport this world renders."""
        return describe_physics(self.config)

    def model(self, sphere_id: str) -> SphereRadiance:
        if sphere_id not in self._models:
            r = self.session.sphere(sphere_id).radius_mm
            if self.config.physics == "mc":
                self._models[sphere_id] = self._mc_model(r)
                return self._models[sphere_id]
            theta, m = exitance_profile(r, self.medium)
            self._models[sphere_id] = SphereRadiance(
                theta, m, self.medium.eta, self.config.view_model, self.config.view_c_deg,
                medium=self.medium if self.config.single_scatter else None, g=self.config.phase_g)
        return self._models[sphere_id]

    def mc_model(self, radius_mm: float):
        """The Monte Carlo model of a sphere of ``radius_mm`` (physics "mc"): committed, cached or traced."""
        return self._mc_model(radius_mm)

    def _mc_model(self, radius_mm: float):
        r = float(radius_mm)
        if r not in self._mc_models:
            self._mc_models[r] = self._tables.radiance(r)
        return self._mc_models[r]

    def radiance_image(self, light_direction=None, turntable_deg=None) -> np.ndarray:
        cam = self.camera_model
        sid = self.state["sphere"]
        if self.state["on"] and self.state.get("diffuser"):
            # a flat-field shot: a uniformly lit diffuser over the lens, seen through the lens and
            # the sensor's cover glass (vignetting, dust), not the scene's blur or background
            flat = np.full((cam.height_px, cam.width_px, 3), float(self.config.flat_radiance))
            return lens_conditions(flat, self.config, cam)
        if not self.state["on"] or sid is None:
            return np.full((cam.height_px, cam.width_px, 3), self.config.ambient if self.state["on"] else 0.0)
        ld = light_direction if light_direction is not None else self.session.light.direction
        if any(t.id == sid for t in self.session.tiles):
            angle = turntable_deg if turntable_deg is not None else self.state.get("angle_deg", 0.0)
            return render_world_tile(self, sid, angle, ld)
        img = render_sphere(cam, centre_mm=self.config.centres_mm[sid], radius_mm=self.session.sphere(sid).radius_mm,
                            light_dir=ld, model=self.model(sid), specular=self.specular,
                            polarization=self.state["polarization"], ambient=self.config.ambient)
        return apply_conditions(img, self.config, cam, self.config.centres_mm[sid], self.session.sphere(sid).radius_mm)

    def shot_rng(self, dest: Path) -> np.random.Generator:
        """A generator seeded by the session seed and the file name: a retake after a crash is identical."""
        digest = hashlib.sha256(dest.name.encode()).digest()
        return np.random.default_rng([self.config.seed, int.from_bytes(digest[:8], "little")])

    def truth(self) -> dict:
        cam = self.camera_model
        theta_deg = np.linspace(0.0, 180.0, 361)
        spheres = []
        for s in self.session.spheres:
            c = np.array(self.config.centres_mm[s.id])
            (ex, ey), axes, ang = conic_to_ellipse(sphere_conic(cam, c, s.radius_mm))
            prof = self.model(s.id).profile_phi0(np.radians(theta_deg)) * self.sensor.dn_per_radiance_s
            spheres.append({
                "id": s.id, "radius_mm": s.radius_mm, "centre_mm": c.tolist(),
                "distance_mm": float(np.linalg.norm(c)),
                "beta_deg": float(np.degrees(sphere_half_angle_rad(s.radius_mm, float(np.linalg.norm(c))))),
                "ellipse": {"centre_px": [ex, ey], "axes_px": list(axes), "angle_deg": ang},
                "profile_phi0": {"R": prof[:, 0].tolist(), "G": prof[:, 1].tolist(), "B": prof[:, 2].tolist(),
                                 "gray": prof.mean(axis=1).tolist()},
            })
        out = {"format": "cdrf-sim-truth/1", "theta_deg": theta_deg.tolist(),
                "units": "white-balanced DN per second of exposure (green-channel scale) at phi = 0",
                "image_size_px": [cam.width_px, cam.height_px], "focal_px": cam.focal_px,
                "principal_point_px": [cam.cx, cam.cy], "light_direction": list(self.session.light.direction),
                "view_model": self.config.view_model, "view_c_deg": self.config.view_c_deg,
                "eta": self.config.eta, "spheres": spheres}
        if self.config.physics == "mc":
            # the Monte Carlo truth: also the rows between and beyond the measured radii
            out["physics"], out["medium"] = "mc", self.config.mc_medium
            extra = []
            for r in MC_TRUTH_RADII_MM:
                model = self._mc_model(r)
                prof = model.profile_phi0(np.radians(theta_deg)) * self.sensor.dn_per_radiance_s
                extra.append({"radius_mm": r, "profile_phi0": {"R": prof[:, 0].tolist(), "G": prof[:, 1].tolist(),
                                                               "B": prof[:, 2].tolist(),
                                                               "gray": prof.mean(axis=1).tolist()}})
                out["eta"] = model.eta
            out["rows"] = extra
        if self.session.tiles:
            out["tiles"] = tile_truth(self, theta_deg)
        return out


class SimCamera:
    name = "simulated camera"

    def __init__(self, world: SimWorld, shot_lookup: dict[str, object]):
        self.world = world
        self._shots = shot_lookup

    def capture(self, dest: Path, *, exposure_s: float) -> Path:
        shot = self._shots.get(Path(dest).resolve())
        # where the light actually is (an operator or arm moved it), else where the plan says
        ld = self.world.state.get("light_direction") or getattr(shot, "light_direction", None)
        rad = self.world.radiance_image(ld, getattr(shot, "turntable_deg", None))
        mosaic = expose(rad, exposure_s=exposure_s, sensor=self.world.sensor, rng=self.world.shot_rng(Path(dest)),
                        dark_current_dn_per_s=self.world.config.dark_current_dn_per_s)
        mosaic = sensor_defects(mosaic, self.world.config, white_level_dn=self.world.sensor.white_level_dn)
        sensor = self.world.sensor
        return write_dng(dest, mosaic, cfa=sensor.cfa,
                         black_level=sensor.black_level_dn if sensor.black_levels_dn is None else sensor.black_levels_dn,
                         white_level=self.world.sensor.white_level_dn,
                         as_shot_neutral=self.world.sensor.as_shot_neutral, exposure_s=exposure_s, iso=100,
                         masked_px=tuple(sensor.masked_px), linearization=sensor.linearization_table())


class SimOperator:
    """Carries out manual steps instantly by changing the simulated scene."""

    def __init__(self, world: SimWorld):
        self.world = world

    def request(self, action: str, text: str, **params) -> None:
        if action == "place_sphere":             # a sample or the flat-field diffuser, one at a time
            params.setdefault("diffuser", False)
        self.world.state.update(params)


def load_sim_config(folder: Path, *, new_session: dict | None = None, **overrides) -> SimConfig:
    """The simulated world of ``folder``: its simulation.json with ``overrides`` (refused where they
    change a world whose shots are recorded); without one, ``new_session`` (e.g.
    :data:`NEW_SESSION_DEFAULTS`) under ``overrides`` where no shot is recorded yet, the dataclass's
    defaults (the dipole) where shots are, as before that default changed."""
    path = Path(folder) / SIM_FILE
    if path.exists():
        try:
            cfg = SimConfig.from_json(json.loads(path.read_text(encoding="utf-8")))
        except (ValueError, TypeError) as exc:
            raise UserError(str(path), f"not a simulation settings file ({exc})") from None
        changed = {k: v for k, v in overrides.items() if getattr(cfg, k) != v}
        if changed:
            _refuse_change_after_shots(folder, cfg, changed)
            cfg = replace(cfg, **changed)
        return cfg
    if new_session and not read_journal(folder).records:
        return SimConfig(**{**new_session, **overrides})
    return SimConfig(**overrides)


_FLAGS = {"width_px": "--width", "seed": "--seed", "view_model": "--view-model", "physics": "--physics",
          "mc_medium": "--medium"}


def _refuse_change_after_shots(folder: Path, cfg: SimConfig, changed: dict) -> None:
    """Options that shape the simulated images are fixed once a shot is recorded: a resumed session
    with another width or seed would mix images of two worlds and call itself complete."""

    if not read_journal(folder).records:
        return
    key, value = next(iter(changed.items()))
    raise UserError(_FLAGS.get(key, key), f"{value} differs from {getattr(cfg, key)} that the recorded shots of "
                    f"{folder} were simulated with ({SIM_FILE})",
                    hint=f"drop {_FLAGS.get(key, key)} to resume as before, or plan a new session")


def make_sim_rig(session: Session, config: SimConfig, *, note=None) -> Rig:
    """A rig whose camera renders ``session``'s spheres; writes simulation.json and truth.json.

    ``note``: where lines about Monte Carlo tables made on demand go (default stderr)."""
    world = SimWorld(session, config, note=note)
    write_json_atomic(session.folder / SIM_FILE, sim_json(world.config))
    write_json_atomic(session.folder / TRUTH_FILE, world.truth())
    shots = {session.shot_path(s): s for s in session.shots}
    return Rig(camera=SimCamera(world, shots), operator=SimOperator(world))
