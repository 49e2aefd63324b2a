"""Physical data, aerodynamic derivatives and assumptions of the HAP-alpha SITL model.

Everything the linear model (:mod:`sim_bridge.model.linear`) and the non-linear SITL
(:mod:`sim_bridge.model.sim`) need is one frozen :class:`AircraftParams`. Paper data
(section 2, Table 4, Table 6) and assumptions are kept apart: every assumption carries a
comment saying why, and ``docs/model.md`` lists each one with its value.

Axes: body axes are the stability axes of the trim point (x along the trim airspeed,
z down), so the trim angle of attack and pitch angle are zero in these axes. The reported
angle of attack and pitch angle add the constant ``alpha_trim_deg`` of the fuselage datum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Mapping

__all__ = [
    "G0",
    "TABLE6",
    "CALIBRATION",
    "AircraftParams",
    "isa_density",
    "isa_pressure",
    "default_params",
]

G0 = 9.80665  # m/s², standard gravity

# Table 6 of the paper: (linear model, estimated value), matrix entries 1-based.
TABLE6: Mapping[str, tuple[float, float]] = MappingProxyType(
    {
        "a_1_8": (-9.8125, -8.1235),
        "a_2_5": (-0.1196, 0.4049),
        "a_3_4": (-0.6784, -0.6415),
        "a_3_6": (-0.6468, -0.6709),
        "a_4_3": (-2.7405, -3.9119),
        "a_4_4": (-14.3473, -21.0412),
        "a_4_6": (3.0767, 4.1437),
        "a_5_2": (-8.7079, -11.9881),
        "a_6_4": (-0.9006, -0.8866),
        "a_6_6": (-0.4891, -0.4787),
        "b_2_1": (-1.1638, -0.4832),
        "b_4_2": (-1.0721, -3.0840),
        "b_4_3": (0.0400, 0.1311),
        "b_5_1": (-14.7876, -13.5980),
        "b_6_2": (-0.0012, 0.0088),
        "b_6_3": (-0.3859, -0.3755),
        "c_15_8": (-9.8114, -9.4833),
        "c_16_3": (-4.4762, -4.3482),
        "c_17_1": (-1.9530, -1.9294),
        "c_17_2": (-100.82, -106.63),
    }
)

# The SITL's own values for the Table 6 entries that section 4 forced us to move away from
# the "Linear model" column (reasons in docs/model.md, "Calibration"). Each lies within the
# range the two columns span.
CALIBRATION: Mapping[str, float] = MappingProxyType(
    {
        # roll: with the linear pair (b_4_2 = -1.07, a_4_4 = -14.3) the 4.5° / 1 Hz sine gives
        # 0.3 °/s and the 121 about 1 °/s; section 4.3 reports ≈1 °/s and ≈2 °/s.
        "b_4_2": -2.6,
        # dihedral effect and roll due to yaw rate: keep the 121 bank at ≈5° (not 6-7°)
        "a_4_3": -3.9119,
        "a_4_6": 4.1437,
        # speed stability M_δ / M_α: 13211 keeps V_TAS within ≈±1 m/s (section 4.2)
        "a_5_2": -11.9881,
        "b_5_1": -13.5980,
    }
)


def isa_density(alt_m: float) -> float:
    """ISA air density (kg/m³) at geopotential altitude ``alt_m`` (troposphere)."""
    return 1.225 * (1.0 - 2.25577e-5 * alt_m) ** 4.2559


def isa_pressure(alt_m: float) -> float:
    """ISA static pressure (Pa) at geopotential altitude ``alt_m`` (troposphere)."""
    return 101325.0 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


@dataclass(frozen=True)
class AircraftParams:
    """HAP-alpha data and model assumptions (SI units unless the name says otherwise).

    ``table6`` holds the values the SITL uses for the Table 6 entries (defaults: the
    "Linear model" column overridden by :data:`CALIBRATION`); use
    :meth:`with_column` to get a parameter set on one paper column.
    """

    # --- paper, section 2 / 6.1 -------------------------------------------------------
    span_m: float = 27.0
    wing_area_m2: float = 36.0
    mass_kg: float = 136.0
    v_trim_m_s: float = 10.0
    alt_trim_m: float = 100.0
    g_m_s2: float = G0
    v_stall_m_s: float = 6.5  # Table 4
    v_ne_m_s: float = 14.5  # Table 4
    # --- assumptions: geometry and mass -----------------------------------------------
    alpha_trim_deg: float = 3.0  # fuselage datum AoA at trim (reporting offset only)
    tail_arm_m: float = 6.5  # HTP aerodynamic centre behind c.g. (sketch, Fig. 1)
    fin_arm_m: float = 5.0  # VTP aerodynamic centre behind c.g.
    fin_height_m: float = 0.9  # VTP centre of pressure above the fuselage axis
    rudder_tau: float = 0.55  # rudder effectiveness dβ/dζ of the fin
    ixx_kg_m2: float = 3000.0  # wing ~50 kg spread over 27 m, engines at ±3 m
    izz_kg_m2: float = 3400.0
    cd0: float = 0.012  # profile drag, L/D ≈ 33 at trim
    oswald_e: float = 0.9
    thrust_lapse: float = 2.0  # dT/dV = -thrust_lapse * T0 / V0 (fixed throttle)
    clmax_margin: float = 1.0  # C_Lmax = clmax_margin * 2 m g / (rho V_S² S)
    cl_drop_post_stall: float = 0.35  # lift lost over 4° beyond the stall angle
    cm_stall: float = -0.08  # pitch break at stall (nose down)
    aileron_tau: float = 0.4  # local AoA change per aileron deflection (outboard section)
    aileron_station_frac: float = 0.75  # spanwise station of the outboard section / semi-span
    outer_dihedral_deg: float = 12.0  # paper 2.1: outer wing sections
    outer_panel_area_m2: float = 6.0  # one outer panel (assumption)
    tip_stall_drop: float = 0.5  # local lift lost when the outboard section stalls
    stab_saturation_deg: float = 6.0  # HTP lift: δ_eff = s tanh(δ / s); 0 = linear
    # --- assumptions: flexible modes (paper gives shapes, not numbers) -----------------
    mode_freq_hz: tuple[float, float, float] = (1.0, 2.4, 3.3)
    mode_damping: tuple[float, float, float] = (0.08, 0.03, 0.05)
    tip_defl_per_g_m: float = 1.2  # η1 change per unit n_z change (static, mode 1)
    mode3_per_g_m: float = -0.12  # η3 change per unit n_z change (static)
    mode1_lift_weight: float = 0.4  # span-weighted mode-1 slope: Δα_w = -χ η̇1 / V
    mode2_yaw_gain_m_s2: float = 6.0  # η2 forcing per unit yaw acceleration (rad/s²)
    mode2_aileron_m_s2: float = 20.0  # η2 forcing per rad of aileron (differential drag)
    mode3_stab_m_s2: float = 3.0  # η3 forcing per rad stabiliser (fuselage bending)
    # --- loads ------------------------------------------------------------------------
    wing_lift_fraction: float = 0.95  # share of lift on the wing (rest on the HTP)
    wing_mass_fraction: float = 0.45  # share of mass on the wing (inertia relief)
    lift_cp_frac: float = 0.424  # spanwise centre of pressure, fraction of semi-span
    torsion_arm_m: float = 0.12  # aerodynamic centre ahead of the elastic axis
    cm_aileron_wing: float = -0.25  # section pitching moment per rad of aileron
    target_root_bending_n_m: float = 1900.0  # ≈ 1 g root moment: sized for n_z = 2
    target_root_torsion_n_m: float = 200.0
    target_fin_bending_n_m: float = 120.0
    target_htp_bending_n_m: float = 250.0
    # --- actuators --------------------------------------------------------------------
    rate_limit_deg_s: float = 30.0
    stab_limit_deg: float = 15.0
    aileron_limit_deg: float = 15.0
    rudder_limit_deg: float = 15.0
    # --- Table 6 entries used by the SITL ---------------------------------------------
    table6: Mapping[str, float] = field(
        default_factory=lambda: MappingProxyType(
            {k: CALIBRATION.get(k, v[0]) for k, v in TABLE6.items()}
        )
    )

    # --- derived quantities -----------------------------------------------------------
    @property
    def chord_m(self) -> float:
        """Mean aerodynamic chord c = S / b (m)."""
        return self.wing_area_m2 / self.span_m

    @property
    def aspect_ratio(self) -> float:
        """Aspect ratio b² / S (–)."""
        return self.span_m**2 / self.wing_area_m2

    @property
    def rho_kg_m3(self) -> float:
        """ISA density at the trim altitude (kg/m³)."""
        return isa_density(self.alt_trim_m)

    @property
    def qbar_trim_pa(self) -> float:
        """Trim dynamic pressure ½ ρ V² (Pa)."""
        return 0.5 * self.rho_kg_m3 * self.v_trim_m_s**2

    @property
    def cl_trim(self) -> float:
        """Trim lift coefficient m g / (q̄ S) (stability axes, thrust along x)."""
        return self.mass_kg * self.g_m_s2 / (self.qbar_trim_pa * self.wing_area_m2)

    @property
    def k_induced(self) -> float:
        """Induced-drag factor 1 / (π e AR)."""
        return 1.0 / (math.pi * self.oswald_e * self.aspect_ratio)

    @property
    def cd_trim(self) -> float:
        """Trim drag coefficient C_D0 + k C_L² (–)."""
        return self.cd0 + self.k_induced * self.cl_trim**2

    @property
    def drag_trim_n(self) -> float:
        """Trim drag = trim thrust (N)."""
        return self.qbar_trim_pa * self.wing_area_m2 * self.cd_trim

    @property
    def qs_over_m(self) -> float:
        """q̄ S / m at trim (m/s² per unit coefficient)."""
        return self.qbar_trim_pa * self.wing_area_m2 / self.mass_kg

    @property
    def cl_alpha(self) -> float:
        """Lift-curve slope from c_17_2 = -(q̄ S C_Lα + D0) / m (1/rad)."""
        return (-self.table6["c_17_2"] * self.mass_kg - self.drag_trim_n) / (
            self.qbar_trim_pa * self.wing_area_m2
        )

    @property
    def cy_beta(self) -> float:
        """Side-force slope from c_16_3 = (q̄ S C_Yβ - D0) / m (1/rad)."""
        return (self.table6["c_16_3"] * self.mass_kg + self.drag_trim_n) / (
            self.qbar_trim_pa * self.wing_area_m2
        )

    @property
    def cl_q(self) -> float:
        """C_Lq from a_2_5 = 1 - q̄ S c C_Lq / (2 m V²) (per unit q c / 2V)."""
        v = self.v_trim_m_s
        return (1.0 - self.table6["a_2_5"]) * 2.0 * self.mass_kg * v * v / (
            self.qbar_trim_pa * self.wing_area_m2 * self.chord_m
        )

    @property
    def cl_stab(self) -> float:
        """C_L per rad stabiliser from b_2_1 = -q̄ S C_Lδ / (m V)."""
        return -self.table6["b_2_1"] * self.mass_kg * self.v_trim_m_s / (
            self.qbar_trim_pa * self.wing_area_m2
        )

    @property
    def cy_p(self) -> float:
        """C_Yp from a_3_4 = q̄ S b C_Yp / (2 m V²) (per unit p b / 2V)."""
        v = self.v_trim_m_s
        return self.table6["a_3_4"] * 2.0 * self.mass_kg * v * v / (
            self.qbar_trim_pa * self.wing_area_m2 * self.span_m
        )

    @property
    def cy_r(self) -> float:
        """C_Yr from a_3_6 = -1 + q̄ S b C_Yr / (2 m V²) (per unit r b / 2V)."""
        v = self.v_trim_m_s
        return (self.table6["a_3_6"] + 1.0) * 2.0 * self.mass_kg * v * v / (
            self.qbar_trim_pa * self.wing_area_m2 * self.span_m
        )

    @property
    def iyy_kg_m2(self) -> float:
        """Pitch inertia from the tail arm: l_t = b_5_1 Iyy / (b_2_1 m V) (kg m²)."""
        t = self.table6
        return self.tail_arm_m * t["b_2_1"] * self.mass_kg * self.v_trim_m_s / t["b_5_1"]

    @property
    def downwash_slope(self) -> float:
        """dε/dα = 2 C_Lα / (π AR) (–)."""
        return 2.0 * self.cl_alpha / (math.pi * self.aspect_ratio)

    @property
    def m_q(self) -> float:
        """Pitch damping M_q + M_α̇ = b_5_1 (l_t / V)(1 + dε/dα) (1/s)."""
        return self.table6["b_5_1"] * self.tail_arm_m / self.v_trim_m_s * (
            1.0 + self.downwash_slope
        )

    @property
    def n_beta_fin(self) -> float:
        """Fin weathercock stiffness N_β = -b_6_3 / τ (1/s²)."""
        return -self.table6["b_6_3"] / self.rudder_tau

    @property
    def n_beta(self) -> float:
        """Total N_β: fin minus fuselage/wing (-15 % of the fin, assumption) (1/s²)."""
        return 0.85 * self.n_beta_fin

    @property
    def fin_force_per_rad_n(self) -> float:
        """q̄ S_v a_v of the fin at trim, from N_β,fin = l_v q̄ S_v a_v / Izz (N/rad)."""
        return self.n_beta_fin * self.izz_kg_m2 / self.fin_arm_m

    @property
    def y_delta_r(self) -> float:
        """Side force per rad rudder / m: Y_ζ = τ q̄ S_v a_v / m (m/s²)."""
        return self.rudder_tau * self.fin_force_per_rad_n / self.mass_kg

    @property
    def thrust_dv(self) -> float:
        """dT/dV at fixed throttle (N per m/s)."""
        return -self.thrust_lapse * self.drag_trim_n / self.v_trim_m_s

    @property
    def cl_max(self) -> float:
        """Maximum lift coefficient from V_S: 2 m g / (ρ V_S² S) (–)."""
        return self.clmax_margin * 2.0 * self.mass_kg * self.g_m_s2 / (
            self.rho_kg_m3 * self.v_stall_m_s**2 * self.wing_area_m2
        )

    @property
    def alpha_stall_rad(self) -> float:
        """Stall angle (stability axes) where the linear C_L reaches C_Lmax (rad)."""
        return (self.cl_max - self.cl_trim) / self.cl_alpha

    @property
    def root_bending_1g_n_m(self) -> float:
        """Right-wing root bending moment in 1 g flight (N·m), lift minus inertia relief."""
        half = 0.5 * self.mass_kg * self.g_m_s2
        arm = self.lift_cp_frac * 0.5 * self.span_m
        return half * (self.wing_lift_fraction - self.wing_mass_fraction) * arm

    def with_column(self, column: str) -> "AircraftParams":
        """Return a copy whose Table 6 entries all come from one column.

        Parameters
        ----------
        column : {"linear", "estimated", "sitl"}
            ``"linear"`` the paper's linearisation, ``"estimated"`` the identified values,
            ``"sitl"`` the calibrated set this SITL flies by default.
        """
        if column == "linear":
            values = {k: v[0] for k, v in TABLE6.items()}
        elif column == "estimated":
            values = {k: v[1] for k, v in TABLE6.items()}
        elif column == "sitl":
            values = {k: CALIBRATION.get(k, v[0]) for k, v in TABLE6.items()}
        else:
            raise ValueError(f"column must be 'linear', 'estimated' or 'sitl', got {column!r}")
        return replace(self, table6=MappingProxyType(values))


def default_params() -> AircraftParams:
    """The SITL's default, calibrated parameter set."""
    return AircraftParams()
