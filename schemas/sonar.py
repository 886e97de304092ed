"""Sonar messages.

:class:`SonarFrame` follows ``marine_acoustic_msgs/ProjectedSonarImage`` + ``PingInfo``: beam directions
(here as azimuths in the sonar frame, the unit vectors follow from them and the elevation 0), ranges
(a uniform window ``range_min_m..range_max_m`` of ``n_ranges`` samples, sample centres as in paper 001
eq. 1), sound speed, frequency, transmit/receive beam widths, and the image itself.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from .base import Message, NdArray

# Azimuth tables (float64, the field's one dtype) already found strictly increasing, by their bytes. A
# sonar sends the same table with every ping, so the test runs once per table and a frame costs a bytes
# comparison (~0.3 us against ~2.5 us at 96 beams); the whole table is the key, so the memo is exact.
# Bounded: cleared when it holds 64 tables.
_INCREASING_TABLES: dict[bytes, None] = {}
_LAST_TABLE = [b""]


def _strictly_increasing(az: np.ndarray) -> bool:
    """True if every element of the 1-D float64 array exceeds the one before (NaN never does)."""
    key = az.tobytes()
    if key != _LAST_TABLE[0]:  # the same table as the last frame's: not even a hash of the bytes
        if key not in _INCREASING_TABLES:
            n = az.shape[0]
            # exact, and cheaper than (az[1:] > az[:-1]).all()
            if n > 1 and np.count_nonzero(az[1:] > az[:-1]) != n - 1:
                return False
            if len(_INCREASING_TABLES) >= 64:
                _INCREASING_TABLES.clear()
            _INCREASING_TABLES[key] = None
        _LAST_TABLE[0] = key
    return True


class SonarFrame(Message):
    """One ping of a forward-looking sonar: a polar image, rows = range (row 0 nearest), columns = beams."""

    SCHEMA = "flsight.sonar.SonarFrame"
    VERSION = 1
    FRAME_ID = "sonar"

    image: NdArray("u1", "u2", "f4", ndim=2) = Field(
        description="Polar image (n_ranges, n_beams); row 0 = nearest range, column 0 = port-most beam."
    )
    scale: Literal["linear", "log_db", "vendor"] = Field(
        description="Sample scale: linear amplitude, log-compressed dB (see db_range), or vendor gain."
    )
    db_range: float | None = Field(
        None, gt=0, description="For scale=log_db: full-scale span in dB (ARIS: 80)."
    )
    azimuths_rad: NdArray("f8", ndim=1) = Field(
        description="Azimuth of every beam centre in the sonar frame (rad, positive to starboard), increasing"
    )
    range_min_m: float = Field(ge=0, description="Range at the near edge of row 0 (m).")
    range_max_m: float = Field(gt=0, description="Range at the far edge of the last row (m).")
    sound_speed_mps: float = Field(gt=1300, lt=1700, description="Sound speed used to form ranges (m/s).")
    frequency_hz: float = Field(gt=0, description="Centre frequency of the ping (Hz).")
    tx_beamwidth_rad: float = Field(gt=0, description="Vertical (elevation) beam width s of the fan (rad).")
    rx_beamwidth_rad: float = Field(gt=0, description="Horizontal width of one beam (rad).")
    tilt_rad: float | None = Field(
        None, description="Mount tilt of the boresight, positive down (rad), if known."
    )
    near_field_corrupt_rows: int = Field(
        0, ge=0, description="Leading rows known to be corrupt (paper 001: 50)."
    )
    device: str = Field("", description="Sonar model, e.g. 'didson', 'aris3000', 'oculus-m1200d'.")

    @property
    def n_ranges(self) -> int:
        return int(self.image.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.image.shape[1])

    @property
    def ranges_m(self) -> np.ndarray:
        """Sample-centre ranges (paper 001 eq. 1, 0-based)."""
        eps = (self.range_max_m - self.range_min_m) / self.n_ranges
        return self.range_min_m + eps * (np.arange(self.n_ranges) + 0.5)

    @model_validator(mode="after")
    def _geometry_matches_image(self) -> SonarFrame:
        if self.azimuths_rad.shape[0] != self.image.shape[1]:
            raise ValueError(
                f"azimuths_rad has {self.azimuths_rad.shape[0]} beams, image has {self.image.shape[1]}"
            )
        if self.range_max_m <= self.range_min_m:
            raise ValueError(f"range_max_m {self.range_max_m} must exceed range_min_m {self.range_min_m}")
        if not _strictly_increasing(self.azimuths_rad):
            raise ValueError("azimuths_rad must increase (port to starboard)")
        if self.scale == "log_db" and self.db_range is None:
            raise ValueError("scale 'log_db' needs db_range")
        return self
