"""Monitoring-station loads from modal coordinates and rigid-body loads.

Stations (names are the keys of ``AircraftState.load_ratio`` and the ``loads.*`` channels):

``root_bending_right`` / ``root_bending_left``
    Wing-root bending moment M_x (N·m, tip-up positive). 1 g value: half the wing lift
    minus half the wing weight at the spanwise centre of pressure. Increment: the 1 g value
    times η1 / (η1 per g) (the first bending mode carries the symmetric load), plus the
    antisymmetric aerodynamic rolling moment not relieved by the wing's roll inertia.
``root_torsion_right`` / ``root_torsion_left``
    Wing-root torsion M_y (N·m, nose-up positive): half-wing lift increment at the offset
    between aerodynamic centre and elastic axis, plus the aileron's section pitching moment.
``fin_root_bending``
    VTP root bending (N·m): fin side force from rudder, sideslip and yaw rate at the fin
    centre of pressure. Rudder against an established sideslip is the critical case (4.4).
``htp_root_bending``
    HTP root bending (N·m): half tail-lift increment at the tail's spanwise centre of pressure.

The ratio of each station is |load − 1 g load| / target (targets from
:class:`~sim_bridge.model.params.AircraftParams`).
"""

from __future__ import annotations

from .params import AircraftParams

__all__ = ["LoadModel", "STATIONS"]

STATIONS = (
    "root_bending_right",
    "root_bending_left",
    "root_torsion_right",
    "root_torsion_left",
    "fin_root_bending",
    "htp_root_bending",
)

_WING_ROLL_INERTIA_SHARE = 0.85  # share of Ixx in the wing: relieves the rolling moment
_HTP_ARM_M = 1.05  # spanwise c.p. of a 5 m HTP half


class LoadModel:
    """Compute the station loads (N·m) and their ratios for one parameter set."""

    def __init__(self, params: AircraftParams) -> None:
        p = params
        self.m1g = p.root_bending_1g_n_m
        self.d1 = p.tip_defl_per_g_m
        self.d3 = p.mode3_per_g_m
        self.half_lift_1g = 0.5 * p.wing_lift_fraction * p.mass_kg * p.g_m_s2
        self.y_cp = p.lift_cp_frac * 0.5 * p.span_m
        self.ixx = p.ixx_kg_m2
        self.arm_t = p.torsion_arm_m
        self.qsc_half = 0.5 * p.wing_area_m2 * p.chord_m
        self.cm_ail = p.cm_aileron_wing
        self.qs_wing = p.wing_lift_fraction * p.wing_area_m2
        self.fin_force = p.fin_force_per_rad_n
        self.tau = p.rudder_tau
        self.fin_arm = p.fin_arm_m
        self.fin_h = p.fin_height_m
        self.v0 = p.v_trim_m_s
        self.qbar0 = p.qbar_trim_pa
        self.tail_lift = p.cl_stab * p.qbar_trim_pa * p.wing_area_m2  # N/rad at trim
        self.tail_arm = p.tail_arm_m
        self.eps_a = p.downwash_slope
        self.targets = {
            "root_bending_right": p.target_root_bending_n_m,
            "root_bending_left": p.target_root_bending_n_m,
            "root_torsion_right": p.target_root_torsion_n_m,
            "root_torsion_left": p.target_root_torsion_n_m,
            "fin_root_bending": p.target_fin_bending_n_m,
            "htp_root_bending": p.target_htp_bending_n_m,
        }
        self.loads_1g = {
            "root_bending_right": self.m1g,
            "root_bending_left": self.m1g,
            "root_torsion_right": self.arm_t * self.half_lift_1g,
            "root_torsion_left": self.arm_t * self.half_lift_1g,
            "fin_root_bending": 0.0,
            "htp_root_bending": 0.0,
        }

    def loads(
        self,
        x: list[float],
        aux: tuple[float, ...],
        de: float,
        da: float,
        dr: float,
    ) -> dict[str, float]:
        """Station loads (N·m) for state ``x``, auxiliary outputs ``aux`` and deflections (rad)."""
        vv, alpha, beta, qbar = aux[0], aux[1], aux[2], aux[3]
        pdot, roll_aero = aux[7], aux[15]
        kq = qbar / self.qbar0
        e1, e3 = x[12], x[16]
        sym = self.m1g * (e1 / self.d1 + 0.25 * e3 / self.d3)
        # antisymmetric: aero rolling moment minus the wing's inertial share (N·m)
        roll_net = self.ixx * (roll_aero - _WING_ROLL_INERTIA_SHARE * pdot)
        anti_bend = -0.5 * roll_net
        # half-wing lift increments (N): symmetric part from C_L, antisymmetric from roll
        dl_sym = 0.5 * qbar * self.qs_wing * aux[14] + 0.5 * (kq - 1.0) * 2.0 * self.half_lift_1g
        dl_anti = -0.5 * self.ixx * roll_aero / self.y_cp
        t1g = self.loads_1g["root_torsion_right"]
        ail = qbar * self.qsc_half * self.cm_ail * da
        tors_r = t1g + self.arm_t * (dl_sym + dl_anti) + ail
        tors_l = t1g + self.arm_t * (dl_sym - dl_anti) - ail
        r = x[5]
        fin = kq * self.fin_force * (self.tau * dr - beta + r * self.fin_arm / vv)
        htp = kq * self.tail_lift * (
            de + alpha * (1.0 - self.eps_a) + x[4] * self.tail_arm / vv
        )
        return {
            "root_bending_right": self.m1g + sym + anti_bend,
            "root_bending_left": self.m1g + sym - anti_bend,
            "root_torsion_right": tors_r,
            "root_torsion_left": tors_l,
            "fin_root_bending": fin * self.fin_h,
            "htp_root_bending": 0.5 * htp * _HTP_ARM_M,
        }

    def ratios(self, loads: dict[str, float]) -> dict[str, float]:
        """|load − 1 g load| / target for every station (–)."""
        l1 = self.loads_1g
        tg = self.targets
        return {k: abs(val - l1[k]) / tg[k] for k, val in loads.items()}
