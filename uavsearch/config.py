"""Scenario configuration: every parameter of ``shared/reference/env_model.md`` §1, validated.

``ScenarioConfig`` is a frozen pydantic model. Units are in the field names (``_m``, ``_s``,
``_w``, ``_hz``, ``_j``) or the field docstrings. Two presets:

- ``paper`` (default): altitude-independent sensing (S0), Rayleigh fading drawn per slot and not
  observed, with floor ``fading_floor`` ("blind", env_model A12), 105-value local observation.
- ``extended``: block fading observed by the agents ("block_csi"), altitude-aware sensing S1 with
  ``altitude_accuracy_loss = 0.1``, and the measured interference per GBS in the observation.

Bad values raise :class:`uavsearch.errors.UserInputError` naming the field and the allowed range.

env_model ambiguity resolutions fixed here: A6/A11 (105-value observation by default; the
jammer's position is never observed, its measured interference only with
``observe_interference``), A12 (``fading`` modes), A13 (``altitude_min_m > gbs_height_m``),
A21 (``pairs`` 1..6 with the start cells below), A22 (one task size per visit), A23 (cell
(x, y) has its centre at ((x - 0.5) L_c, (y - 0.5) L_c)), A24 (GV antenna at 0 m, no GV energy).
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from uavsearch.errors import UserInputError, from_pydantic, value_error_field

#: The largest seed of a run or an episode, the same for every command (a signed 32-bit integer:
#: what the Parquet ``seed`` column holds and every generator accepts).
SEED_MAX = 2**31 - 1
#: Largest grid side: 10,000 cells, 100x the paper's, whose uncertainty maps (one float per cell
#: and episode row) still fit in memory at any batch the framework runs.
MAX_CELLS_PER_SIDE = 100

PRESETS = ("paper", "extended")

#: Start cells (1-based x, y) for the first K pairs on a 10x10 grid (env_model §1). The first four
#: are the corners of the paper; the last two are left/right edge midpoints (OWN).
START_CELLS_10x10: tuple[tuple[int, int], ...] = (
    (1, 1),
    (10, 10),
    (1, 10),
    (10, 1),
    (1, 6),
    (10, 5),
)


def start_cells(cells_per_side: int) -> tuple[tuple[int, int], ...]:
    """The defined start cells (1-based) for an N x N grid; equals ``START_CELLS_10x10`` at N=10."""
    n = cells_per_side
    return ((1, 1), (n, n), (1, n), (n, 1), (1, n // 2 + 1), (n, n // 2))


#: Transmit powers [W] and their documented range [0, MAX_POWER_W]: 100 W (50 dBm) is far above
#: any UAV, GV or portable jammer; beyond it float64 SINRs lose meaning (1e308 W gave NaN slots).
POWER_FIELDS = ("jammer_power_w", "uav_tx_power_w", "gv_tx_power_w")
MAX_POWER_W = 100.0


def _flat_floats(value: Any) -> list[float]:
    """Every float inside a (nested) tuple; [] for anything else."""
    if isinstance(value, float):
        return [value]
    if isinstance(value, tuple | list):
        return [v for item in value for v in _flat_floats(item)]
    return []


class ScenarioConfig(BaseModel):
    """One simulator scenario. Defaults are env_model §1; see the module docstring for presets."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    # --- sweep axes -------------------------------------------------------------------------
    pairs: int = Field(default=4, description="Number K of UAV-GV pairs (agents), 1..6.")
    detection_accuracy: float = Field(default=0.6, description="Detection accuracy rho, in (0, 1).")
    jammer_power_w: float = Field(
        default=0.15, description="Jammer transmit power P_J [W], in [0, 100]."
    )

    # --- area, time ---------------------------------------------------------------------------
    area_side_m: float = Field(default=200.0, description="Side of the square search area [m].")
    cells_per_side: int = Field(default=10, description="Grid cells per side (L_x = L_y).")
    mission_time_s: float = Field(default=240.0, description="Mission time T [s].")
    max_slots: int = Field(default=180, description="Cap N_max on slots per episode.")

    # --- motion -----------------------------------------------------------------------------
    horizontal_speed_mps: float = Field(
        default=15.0, description="Pair horizontal speed V^h [m/s]."
    )
    max_vertical_speed_mps: float = Field(
        default=10.0, description="UAV max vertical speed V^z_max [m/s]."
    )
    altitude_min_m: float = Field(default=50.0, description="UAV minimum altitude H_min [m].")
    altitude_max_m: float = Field(default=100.0, description="UAV maximum altitude H_max [m].")
    initial_altitude_m: float = Field(default=75.0, description="UAV altitude at reset H_0 [m].")

    # --- base stations and jammer -----------------------------------------------------------
    gbs_positions_m: tuple[tuple[float, float], ...] = Field(
        default=((90.0, 10.0), (110.0, 190.0)),
        description="Ground positions (x, y) of the GBSs [m].",
    )
    gbs_height_m: float = Field(default=25.0, description="GBS antenna height H_b [m].")
    jammer: Literal["greedy", "static", "off"] = Field(
        default="greedy", description="Jammer behaviour: greedy (§4), static at its start, or off."
    )
    jammer_start_m: tuple[float, float] = Field(
        default=(0.0, 0.0), description="Jammer start (x, y) [m]."
    )
    jammer_speed_mps: float = Field(default=10.0, description="Jammer speed v_J [m/s].")

    # --- channels (eqs. 1-2) ----------------------------------------------------------------
    los_a1: float = Field(default=9.61, description="Al-Hourani LoS constant a_1 (urban).")
    los_a2: float = Field(default=0.16, description="Al-Hourani LoS constant a_2 [1/deg] (urban).")
    eta_los_db: float = Field(default=1.0, description="Mean excess loss of LoS links [dB].")
    eta_nlos_db: float = Field(default=20.0, description="Mean excess loss of NLoS links [dB].")
    carrier_frequency_hz: float = Field(default=2e9, description="Carrier frequency f [Hz].")
    speed_of_light_mps: float = Field(default=3e8, description="Speed of light c [m/s].")
    bandwidth_hz: float = Field(default=1e6, description="Total bandwidth W per GBS [Hz].")
    noise_power_w: float = Field(
        default=1e-14, description="Noise power sigma^2 [W] (not scaled by W)."
    )
    reference_gain_1m: float = Field(default=1e-6, description="Channel power gain beta_0 at 1 m.")
    pathloss_exponent_gv: float = Field(
        default=3.0, description="Path-loss exponent alpha^V (GV->GBS)."
    )
    pathloss_exponent_jammer: float = Field(default=3.0, description="Path-loss exponent alpha^J.")
    fading: Literal["blind", "block_csi", "mean"] = Field(
        default="blind",
        description="Rayleigh fading: blind (per slot, not observed), block_csi (per slot, "
        "observed before acting) or mean (g = 1).",
    )
    fading_floor: float = Field(
        default=0.01, description="Floor g_min on the GV fading gain, in (0, 1)."
    )

    # --- devices and computation (eqs. 3-4) -------------------------------------------------
    uav_tx_power_w: float = Field(
        default=0.1, description="UAV transmit power P_U [W], in [0, 100]."
    )
    gv_tx_power_w: float = Field(default=0.2, description="GV transmit power P_V [W], in [0, 100].")
    cycles_per_bit: float = Field(default=1000.0, description="CPU cycles per bit C.")
    uav_cpu_hz: float = Field(default=1e9, description="UAV local CPU frequency f_U [Hz].")
    gv_cpu_hz: float = Field(default=2e9, description="GV local CPU frequency f_V [Hz].")
    uav_task_bits: float = Field(default=3e6, description="Top-view task per cell visit D^U [bit].")
    gv_task_bits: float = Field(default=1e6, description="Side-view task per cell visit D^V [bit].")
    cpu_energy_coefficient: float = Field(
        default=1e-27, description="CPU energy kappa [J/(cycle Hz^2)]."
    )
    min_offload_fraction: float = Field(
        default=1e-3, description="lambda_min: a device with offloading <= this computes locally."
    )

    # --- UAV energy (Zeng et al. 2019 rotary wing) ------------------------------------------
    profile_drag_coefficient: float = Field(
        default=0.012, description="Profile drag coefficient delta."
    )
    blade_angular_speed_rad_s: float = Field(
        default=300.0, description="Blade angular speed [rad/s]."
    )
    rotor_radius_m: float = Field(default=0.4, description="Rotor radius [m].")
    induced_power_correction: float = Field(default=0.1, description="Induced power correction k.")
    uav_weight_n: float = Field(default=20.0, description="UAV weight W_U [N].")
    air_density_kg_m3: float = Field(default=1.225, description="Air density [kg/m^3].")
    rotor_solidity: float = Field(default=0.05, description="Rotor solidity s.")
    rotor_disc_area_m2: float = Field(default=0.503, description="Rotor disc area A [m^2].")
    fuselage_drag_ratio: float = Field(default=0.6, description="Fuselage drag ratio d_0.")
    battery_j: float = Field(default=3.2e4, description="UAV battery E_b [J].")

    # --- search and reward (eqs. 5, 7) ------------------------------------------------------
    delay_weight: float = Field(default=0.05, description="lambda_1 of reward (7) [1/s].")
    sensing: Literal["S0", "S1"] = Field(
        default="S0",
        description="S0: accuracy independent of altitude; S1: UAV accuracy drops with H.",
    )
    altitude_accuracy_loss: float = Field(
        default=0.1,
        description="xi of S1: relative UAV accuracy loss from H_min to H_max, in [0, 1].",
    )

    # --- observation switches ---------------------------------------------------------------
    observe_interference: bool = Field(
        default=False, description="Add last-slot interference-plus-noise per GBS (dB, normalised)."
    )
    observe_other_pairs: bool = Field(default=False, description="Add the other pairs' positions.")

    @model_validator(mode="after")
    def _check_ranges(self) -> ScenarioConfig:  # noqa: C901 - one check per field
        def bad(field: str, message: str) -> None:
            raise ValueError(f"{field}: {message}")

        for name, value in self:  # NaN / inf in any number poisons every slot duration
            numbers = [value] if isinstance(value, float) else _flat_floats(value)
            if not all(math.isfinite(v) for v in numbers):
                bad(name, f"must be finite, got {value}")
        for name in POWER_FIELDS:
            if not 0.0 <= getattr(self, name) <= MAX_POWER_W:
                bad(name, f"must be >= 0 and <= {MAX_POWER_W:g} W, got {getattr(self, name)}")

        if not 0.0 < self.detection_accuracy < 1.0:
            bad("detection_accuracy", f"must be in (0, 1), got {self.detection_accuracy}")
        if not 2 <= self.cells_per_side <= MAX_CELLS_PER_SIDE:
            bad(
                "cells_per_side",
                f"must be in 2..{MAX_CELLS_PER_SIDE}, got {self.cells_per_side}",
            )
        n_cells = self.cells_per_side**2
        n_start = len(start_cells(self.cells_per_side))
        if not 1 <= self.pairs <= min(n_cells, n_start):
            bad(
                "pairs",
                f"must be in 1..{min(n_cells, n_start)} (<= number of cells and <= the "
                f"{n_start} defined start cells), got {self.pairs}",
            )
        for name in (
            "jammer_power_w",
            "uav_tx_power_w",
            "gv_tx_power_w",
            "cpu_energy_coefficient",
            "delay_weight",
        ):
            if getattr(self, name) < 0:
                bad(name, f"must be >= 0, got {getattr(self, name)}")
        for name in (
            "area_side_m",
            "mission_time_s",
            "horizontal_speed_mps",
            "max_vertical_speed_mps",
            "carrier_frequency_hz",
            "speed_of_light_mps",
            "bandwidth_hz",
            "noise_power_w",
            "reference_gain_1m",
            "pathloss_exponent_gv",
            "pathloss_exponent_jammer",
            "cycles_per_bit",
            "uav_cpu_hz",
            "gv_cpu_hz",
            "uav_task_bits",
            "gv_task_bits",
            "blade_angular_speed_rad_s",
            "rotor_radius_m",
            "uav_weight_n",
            "air_density_kg_m3",
            "rotor_solidity",
            "rotor_disc_area_m2",
            "battery_j",
            "los_a2",
        ):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                bad(name, f"must be a finite number > 0, got {value}")
        for name in ("jammer_speed_mps", "profile_drag_coefficient", "induced_power_correction"):
            if getattr(self, name) < 0:
                bad(name, f"must be >= 0, got {getattr(self, name)}")
        if self.max_slots < 1:
            bad("max_slots", f"must be >= 1, got {self.max_slots}")
        if self.gbs_height_m < 0:
            bad("gbs_height_m", f"must be >= 0, got {self.gbs_height_m}")
        if not self.altitude_min_m < self.altitude_max_m:
            bad(
                "altitude_min_m",
                f"must be < altitude_max_m ({self.altitude_max_m}), got {self.altitude_min_m}",
            )
        if not self.altitude_min_m > self.gbs_height_m:
            bad(
                "altitude_min_m",
                f"must be > gbs_height_m ({self.gbs_height_m}) so the elevation angle is "
                f"positive (env_model A13), got {self.altitude_min_m}",
            )
        if not self.altitude_min_m <= self.initial_altitude_m <= self.altitude_max_m:
            bad(
                "initial_altitude_m",
                f"must be in [{self.altitude_min_m}, {self.altitude_max_m}], "
                f"got {self.initial_altitude_m}",
            )
        if len(self.gbs_positions_m) < 1:
            bad("gbs_positions_m", "needs at least one GBS")
        for x, y in (*self.gbs_positions_m, self.jammer_start_m):
            if not (0 <= x <= self.area_side_m and 0 <= y <= self.area_side_m):
                bad(
                    "gbs_positions_m" if (x, y) != self.jammer_start_m else "jammer_start_m",
                    f"positions must lie in [0, {self.area_side_m}]^2, got ({x}, {y})",
                )
        if not 0 < self.fading_floor < 1:
            bad("fading_floor", f"must be in (0, 1), got {self.fading_floor}")
        if not 0 <= self.altitude_accuracy_loss <= 1:
            bad("altitude_accuracy_loss", f"must be in [0, 1], got {self.altitude_accuracy_loss}")
        if not 0 <= self.min_offload_fraction < 1:
            bad("min_offload_fraction", f"must be in [0, 1), got {self.min_offload_fraction}")
        if self.eta_nlos_db < 0 or self.eta_los_db < 0:
            bad("eta_los_db", "excess losses must be >= 0 dB")
        return self

    # --- derived quantities -----------------------------------------------------------------
    @property
    def cells(self) -> int:
        """Number of grid cells (L_x * L_y)."""
        return self.cells_per_side**2

    @property
    def cell_side_m(self) -> float:
        """Cell side L_c [m]."""
        return self.area_side_m / self.cells_per_side

    @property
    def gbs_count(self) -> int:
        """Number M of GBSs."""
        return len(self.gbs_positions_m)

    @property
    def start_cells(self) -> tuple[tuple[int, int], ...]:
        """1-based start cells of the K pairs (env_model §1)."""
        return start_cells(self.cells_per_side)[: self.pairs]

    # --- serialisation ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists)."""
        return json.loads(self.model_dump_json())

    def config_hash(self) -> str:
        """Stable 16-hex sha256 of the canonical JSON of all fields."""
        canonical = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()[:16]

    @classmethod
    def from_preset(cls, preset: str = "paper", **overrides: Any) -> ScenarioConfig:
        """Build a preset (``paper`` or ``extended``) with field overrides; bad input raises
        :class:`UserInputError`."""
        if preset not in PRESETS:
            raise UserInputError("preset", f"must be one of {', '.join(PRESETS)}, got {preset!r}")
        base: dict[str, Any] = {}
        if preset == "extended":
            base = {
                "fading": "block_csi",
                "sensing": "S1",
                "altitude_accuracy_loss": 0.1,
                "observe_interference": True,
            }
        base.update(overrides)
        try:
            return cls(**base)
        except ValidationError as exc:
            raise _scenario_error(exc) from None

    def revalidated(self) -> ScenarioConfig:
        """This scenario checked again, as a new one: ``model_copy(update=...)`` and
        ``model_construct`` skip pydantic's checks. Errors name the field as ``from_preset``'s."""
        try:
            return type(self).model_validate(self.model_dump(warnings=False))
        except ValidationError as exc:
            raise _scenario_error(exc) from None


def _scenario_error(exc: ValidationError) -> UserInputError:
    """Our range checks carry ``field: message``; pydantic's own errors go via from_pydantic."""
    named = value_error_field(exc.errors()[0])
    if named is not None:
        return UserInputError(*named)
    return from_pydantic(exc, allowed=ScenarioConfig.model_fields)
