"""Realism: how far the simulated world departs from the ideal one, as three presets of documented knobs.

The stack was tuned in an ideal world (a hard-edged beam, white speckle, perfect sensors, the simulator's
own tilt and sound speed handed to the stack) and broke on real data. A scenario's ``realism`` picks a
preset and may override any knob::

    realism: realistic                      # the default for every scenario that names none
    realism: {preset: harsh, navigation: {heading_bias_deg: 0.2}}

``ideal`` is today's world, kept for exact-geometry unit tests. ``realistic`` is a well-calibrated
survey AUV with a commercial FLS; ``harsh`` is a vehicle whose calibration and sensors are at the edge
of what a team would still fly. Each knob's description says where its realistic value comes from.

Two kinds of knob:

* **amounts** (a speckle correlation length, a latency, an outlier rate) act as written;
* **spreads** (the knobs named ``..._deg``, ``..._percent``, ``..._m`` under ``navigation`` and
  ``calibration`` that describe an *error*): each seed draws one value of that error, uniform in
  ``±spread`` (calibration) or normal with that σ (biases), so each seed is another vehicle on another
  day. :func:`draw_errors` does the drawing, from its own random stream, and the simulator uses the drawn
  (true) values while the stack is handed only the nominal ones (the profile's tilt, lever arm and sound
  speed; the sensors' raw outputs).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "PRESETS",
    "ImagingRealism",
    "NavigationRealism",
    "CalibrationRealism",
    "SeafloorRealism",
    "RealismSpec",
    "Realism",
    "InjectedErrors",
    "resolve_realism",
    "draw_errors",
]

Preset = Literal["ideal", "realistic", "harsh"]


class _Knobs(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ImagingRealism(_Knobs):
    """Image formation (services/sensor_bridge/sim/imaging.py)."""

    beam_support: float = Field(
        1.0,
        ge=1.0,
        le=4.0,
        description="Rays are cast over +-beam_support * s/2 in elevation, weighted by the profile's "
        "pattern beyond its nominal width (main-lobe tails, side lobes). 1 is a hard edge at +-s/2. "
        "Realistic 2.5: a lens sonar's (DIDSON, ARIS) Gaussian main lobe, -6 dB two-way at s/2, is still "
        "-13.5 dB at 1.5 * s/2 and -24 dB at 2 * s/2 before it meets the profile's floor; a line array's "
        "(Reson 8101) first side lobe (-26.5 dB two-way) lies near 3.2 * s/2, inside harsh's 3.5 only.",
    )
    range_blur_cells: float = Field(
        0.0,
        ge=0.0,
        le=10.0,
        description="Sigma of the range point-spread (matched filter / pulse envelope) in range cells. "
        "Realistic 0.6: a pulse of length c*tau/2 about one sample spacing, Gaussian-equivalent sigma of "
        "a rectangle of one cell is 1/sqrt(12) = 0.29 cell, doubled by the receiver's filter.",
    )
    beam_leakage_db: float | None = Field(
        None,
        le=0.0,
        description="Fraction of each beam's intensity that leaks into each neighbouring beam (dB); None "
        "for none. Realistic -18 dB: overlapping lens beams (DIDSON beam spacing 0.3 deg against a 0.3 deg "
        "-3 dB width) cross at about -6 dB one-way; leakage of the integrated pattern is ~-18 dB.",
    )
    speckle_range_cells: float = Field(
        0.0,
        ge=0.0,
        le=8.0,
        description="Correlation length of the speckle in range (cells, 1/e of the intensity "
        "autocorrelation); 0 is white. Realistic 2: an oversampled receiver stores about two samples per "
        "range resolution cell.",
    )
    speckle_beam_cells: float = Field(
        0.0,
        ge=0.0,
        le=8.0,
        description="Correlation length of the speckle across beams (beams); 0 is white. Realistic 1: "
        "adjacent beams of a lens or beamformed sonar overlap at their -3 dB points.",
    )
    speckle_ping_correlation: float = Field(
        0.0,
        ge=0.0,
        le=0.5,
        description="Correlation coefficient of the complex speckle field between consecutive pings (at "
        "most 0.5, so any ping can be rendered alone). Realistic 0.3: a sonar moving 0.1 m per ping over "
        "a resolution cell of a few cm decorrelates most but not all of it.",
    )
    tvg_spreading_error: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Spread of the error of the time-varied gain's spreading exponent (intensity x "
        "(r/1 m)^e, e drawn uniform in +-this per seed). Realistic 0.3: 20 log r against 30-40 log r "
        "laws in vendor TVGs.",
    )
    tvg_absorption_error_db_per_m: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Spread of the absorption left uncompensated (dB per metre two-way, drawn uniform in "
        "+-this per seed). Realistic 0.1: absorption at 1-2 MHz is 0.3-0.6 dB/m and depends on "
        "temperature and salinity the TVG assumes.",
    )
    gain_error_db: float = Field(
        0.0,
        ge=0.0,
        le=20.0,
        description="Sigma of the receiver gain error per seed (dB). Realistic 3: gain is an operator "
        "setting.",
    )
    log_compression: bool = Field(
        False,
        description="Frames stored as the instrument stores them: 8-bit log-compressed dB (scale "
        "log_db with the profile's db_range), quantisation included. False: float32 linear amplitude.",
    )
    water_column_density_per_m3: float = Field(
        0.0,
        ge=0.0,
        le=10.0,
        description="Point scatterers in the water column (fish, particles, bubbles) per cubic metre, "
        "new each ping. Realistic 0.02: a few echoes per frame in coastal water.",
    )
    water_column_strength_db: float = Field(
        -25.0,
        le=20.0,
        description="Echo strength of one water-column scatterer against a square metre of the "
        "seafloor at normal incidence (dB).",
    )
    surface_return: bool = Field(
        False,
        description="The sea surface (depth 0) returns echoes where the beam's tails reach it.",
    )


class SeafloorRealism(_Knobs):
    """Seafloor texture added to the scenario's own seafloor (scene.py); the scenario's ``seafloor`` keeps
    its slope and ripples."""

    roughness_sigma_m: float = Field(
        0.0,
        ge=0.0,
        le=0.2,
        description="Standard deviation of a smooth random relief field (m). Realistic 0.01: sand at the "
        "decimetre scale (Jackson & Richardson 2007, roughness spectra of sandy seafloors).",
    )
    roughness_length_m: float = Field(
        0.5, gt=0.0, le=20.0, description="Correlation length of the relief field (m)."
    )


class NavigationRealism(_Knobs):
    """Navigation sensor errors (navsensors.py); biases are drawn per seed."""

    heading_bias_deg: float = Field(
        0.0,
        ge=0.0,
        le=10.0,
        description="Sigma of a constant heading bias (deg). Realistic 0.3: a magnetic compass after "
        "calibration; fibre-optic gyros do better.",
    )
    heading_random_walk_deg_per_sqrt_s: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Heading random walk (deg/sqrt(s)). Realistic 0.005 (about 0.3 deg/sqrt(h)).",
    )
    attitude_bias_deg: float = Field(
        0.0,
        ge=0.0,
        le=5.0,
        description="Sigma of constant roll and pitch biases (deg). Realistic 0.1: MRU mounting alignment.",
    )
    dvl_scale_error_percent: float = Field(
        0.0,
        ge=0.0,
        le=5.0,
        description="Sigma of the DVL scale factor error (%). Realistic 0.2: sound speed at the "
        "transducer and beam-angle tolerance.",
    )
    dvl_dropout_rate_hz: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Extra rate of random bottom-lock losses (1/s), added to the scenario's. Realistic "
        "0.005.",
    )
    altimeter_outlier_rate: float = Field(
        0.0,
        ge=0.0,
        le=0.5,
        description="Fraction of altimeter samples that are outliers (fish, the second bottom echo). "
        "Realistic 0.01.",
    )
    latency_s: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Delivery latency of every navigation sample (s): stamped when measured, delivered "
        "this much later. Realistic 0.02.",
    )
    clock_offset_s: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Sigma of a constant clock offset of each navigation stream against the sonar's (s). "
        "Realistic 0.005: NTP-disciplined clocks on one vehicle.",
    )
    position_fixes: bool = Field(
        False,
        description="The position sensors the scenario declares speak (navigation.gnss: a fix at the "
        "surface before the dive; navigation.usbl: fixes every interval_s). Off in ideal (dead reckoning "
        "from a known origin, as before fixes existed); on in realistic and harsh.",
    )
    usbl_outlier_rate: float = Field(
        0.0,
        ge=0.0,
        le=0.5,
        description="Fraction of USBL fixes taken off a reflected path (surface, hull): displaced by 5-30 % "
        "of the slant range in a random direction, σ as usual. Realistic 0.02, an assumption.",
    )


class CalibrationRealism(_Knobs):
    """Mount and calibration errors: the simulator uses nominal + a drawn error; the stack only the
    nominal value (the profile's)."""

    tilt_error_deg: float = Field(
        0.0, ge=0.0, le=10.0, description="Spread of the sonar tilt error (deg, uniform). Realistic 1."
    )
    lever_arm_error_m: float = Field(
        0.0,
        ge=0.0,
        le=0.5,
        description="Spread of the error of each sonar lever-arm axis (m, uniform). Realistic 0.05.",
    )
    sound_speed_error_percent: float = Field(
        0.0,
        ge=0.0,
        le=5.0,
        description="Spread of the true sound speed against the nominal one (%, uniform). Realistic 0.5: "
        "a 2 degC or 5 PSU error in a sound-speed estimate.",
    )


_SECTIONS: dict[str, type[_Knobs]] = {
    "imaging": ImagingRealism,
    "seafloor": SeafloorRealism,
    "navigation": NavigationRealism,
    "calibration": CalibrationRealism,
}

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "ideal": {},
    "realistic": {
        "imaging": {
            "beam_support": 2.5,
            "range_blur_cells": 0.6,
            "beam_leakage_db": -18.0,
            "speckle_range_cells": 2.0,
            "speckle_beam_cells": 1.0,
            "speckle_ping_correlation": 0.3,
            "tvg_spreading_error": 0.3,
            "tvg_absorption_error_db_per_m": 0.1,
            "gain_error_db": 3.0,
            "log_compression": True,
            "water_column_density_per_m3": 0.02,
            "surface_return": True,
        },
        "seafloor": {"roughness_sigma_m": 0.01, "roughness_length_m": 0.5},
        "navigation": {
            "heading_bias_deg": 0.3,
            "heading_random_walk_deg_per_sqrt_s": 0.005,
            "attitude_bias_deg": 0.1,
            "dvl_scale_error_percent": 0.2,
            "dvl_dropout_rate_hz": 0.005,
            "altimeter_outlier_rate": 0.01,
            "latency_s": 0.02,
            "clock_offset_s": 0.005,
            "position_fixes": True,
            "usbl_outlier_rate": 0.02,
        },
        "calibration": {"tilt_error_deg": 1.0, "lever_arm_error_m": 0.05, "sound_speed_error_percent": 0.5},
    },
    "harsh": {
        "imaging": {
            "beam_support": 3.5,
            "range_blur_cells": 1.2,
            "beam_leakage_db": -12.0,
            "speckle_range_cells": 3.0,
            "speckle_beam_cells": 1.5,
            "speckle_ping_correlation": 0.5,
            "tvg_spreading_error": 0.6,
            "tvg_absorption_error_db_per_m": 0.3,
            "gain_error_db": 6.0,
            "log_compression": True,
            "water_column_density_per_m3": 0.2,
            "surface_return": True,
        },
        "seafloor": {"roughness_sigma_m": 0.03, "roughness_length_m": 0.4},
        "navigation": {
            "heading_bias_deg": 1.0,
            "heading_random_walk_deg_per_sqrt_s": 0.02,
            "attitude_bias_deg": 0.3,
            "dvl_scale_error_percent": 0.5,
            "dvl_dropout_rate_hz": 0.02,
            "altimeter_outlier_rate": 0.05,
            "latency_s": 0.05,
            "clock_offset_s": 0.02,
            "position_fixes": True,
            "usbl_outlier_rate": 0.1,
        },
        "calibration": {"tilt_error_deg": 2.0, "lever_arm_error_m": 0.1, "sound_speed_error_percent": 1.0},
    },
}


def _partial(cls: type[_Knobs]) -> type[BaseModel]:
    """The same knobs, each optional (None: the preset's value), for a scenario's overrides."""
    from pydantic import create_model

    fields = {
        n: (f.annotation | None, Field(None, description=f.description)) for n, f in cls.model_fields.items()
    }
    return create_model(  # type: ignore[call-overload]
        f"{cls.__name__}Overrides", __config__=ConfigDict(extra="forbid", frozen=True), **fields
    )


_OVERRIDES = {name: _partial(cls) for name, cls in _SECTIONS.items()}
_ImagingOverrides = _OVERRIDES["imaging"]
_SeafloorOverrides = _OVERRIDES["seafloor"]
_NavigationOverrides = _OVERRIDES["navigation"]
_CalibrationOverrides = _OVERRIDES["calibration"]


class RealismSpec(BaseModel):
    """A scenario's ``realism``: a preset and overrides of any of its knobs (a bare string is a preset)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: Preset = Field("realistic", description="ideal | realistic | harsh.")
    imaging: _ImagingOverrides | None = Field(None, description="Image-formation knobs.")
    seafloor: _SeafloorOverrides | None = Field(None, description="Seafloor texture knobs.")
    navigation: _NavigationOverrides | None = Field(None, description="Navigation sensor errors.")
    calibration: _CalibrationOverrides | None = Field(None, description="Mount/calibration errors.")

    @model_validator(mode="before")
    @classmethod
    def _bare_preset(cls, v: Any) -> Any:
        return {"preset": v} if isinstance(v, str) else v


@dataclass(frozen=True)
class Realism:
    """The knobs in force: a preset with a scenario's overrides applied."""

    preset: str
    imaging: ImagingRealism
    seafloor: SeafloorRealism
    navigation: NavigationRealism
    calibration: CalibrationRealism
    overridden: tuple[str, ...] = ()  # "section.knob" the scenario set itself

    @property
    def is_ideal(self) -> bool:
        """True when every knob has its ideal value (whatever the preset was called)."""
        return all(getattr(self, n) == cls() for n, cls in _SECTIONS.items())

    def as_dict(self) -> dict[str, Any]:
        return {
            "preset": self.preset,
            "overridden": list(self.overridden),
            **{n: getattr(self, n).model_dump() for n in _SECTIONS},
        }


def resolve_realism(spec: RealismSpec | str | None) -> Realism:
    """The knobs of ``spec``'s preset with its overrides applied (None: the default, realistic)."""
    spec = RealismSpec() if spec is None else RealismSpec.model_validate(spec)
    preset = PRESETS[spec.preset]
    sections: dict[str, _Knobs] = {}
    overridden: list[str] = []
    for name, cls in _SECTIONS.items():
        values = dict(preset.get(name, {}))
        over = getattr(spec, name)
        if over is not None:
            mine = over.model_dump(exclude_none=True)
            values.update(mine)
            overridden += [f"{name}.{k}" for k in mine]
        sections[name] = cls(**values)
    return Realism(preset=spec.preset, overridden=tuple(overridden), **sections)  # type: ignore[arg-type]


@dataclass(frozen=True)
class InjectedErrors:
    """The errors one seed drew: what the simulator used and the stack was never told."""

    heading_bias_rad: float = 0.0
    roll_bias_rad: float = 0.0
    pitch_bias_rad: float = 0.0
    dvl_scale_factor: float = 1.0  # measured = scale * true
    attitude_clock_offset_s: float = 0.0
    dvl_clock_offset_s: float = 0.0
    altimeter_clock_offset_s: float = 0.0
    depth_clock_offset_s: float = 0.0
    tilt_error_rad: float = 0.0  # true tilt = nominal + this
    lever_arm_error_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # true = nominal + this
    sound_speed_factor: float = 1.0  # true sound speed = nominal * this
    gain_error_db: float = 0.0
    tvg_spreading_error: float = 0.0
    tvg_absorption_error_db_per_m: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        """Human units (deg, %, m, s, dB), rounded: what a report prints."""
        d = asdict(self)
        out: dict[str, Any] = {}
        for k, v in d.items():
            if k.endswith("_rad"):
                out[k[:-4] + "_deg"] = round(math.degrees(v), 4)
            elif k in ("dvl_scale_factor", "sound_speed_factor"):
                out[k.replace("_factor", "_error_percent")] = round(100.0 * (v - 1.0), 4)
            elif isinstance(v, tuple):
                out[k] = [round(float(x), 4) for x in v]
            else:
                out[k] = round(float(v), 5)
        return out


def draw_errors(realism: Realism, rng: np.random.Generator) -> InjectedErrors:
    """One vehicle's errors: biases normal with the knob as sigma, calibration uniform in +-spread.

    Every value is drawn, in a fixed order, whatever the knobs are (a knob at 0 draws and scales to 0), so
    changing one knob never shifts another's draw for the same seed.
    """
    nav, cal, img = realism.navigation, realism.calibration, realism.imaging
    z = rng.standard_normal(8)
    u = rng.uniform(-1.0, 1.0, 8)
    deg = math.radians
    return InjectedErrors(
        heading_bias_rad=deg(nav.heading_bias_deg) * float(z[0]),
        roll_bias_rad=deg(nav.attitude_bias_deg) * float(z[1]),
        pitch_bias_rad=deg(nav.attitude_bias_deg) * float(z[2]),
        dvl_scale_factor=1.0 + 0.01 * nav.dvl_scale_error_percent * float(z[3]),
        attitude_clock_offset_s=nav.clock_offset_s * float(z[4]),
        dvl_clock_offset_s=nav.clock_offset_s * float(z[5]),
        altimeter_clock_offset_s=nav.clock_offset_s * float(z[6]),
        depth_clock_offset_s=nav.clock_offset_s * float(z[7]),
        tilt_error_rad=deg(cal.tilt_error_deg) * float(u[0]),
        lever_arm_error_m=tuple(cal.lever_arm_error_m * float(x) for x in u[1:4]),  # type: ignore[arg-type]
        sound_speed_factor=1.0 + 0.01 * cal.sound_speed_error_percent * float(u[4]),
        gain_error_db=img.gain_error_db * float(u[5]) * math.sqrt(3.0),  # uniform with this sigma
        tvg_spreading_error=img.tvg_spreading_error * float(u[6]),
        tvg_absorption_error_db_per_m=img.tvg_absorption_error_db_per_m * float(u[7]),
    )
