"""Non-linear equations of motion of the flexible HAP (pure Python floats, no numpy per call).

State vector (18 floats)::

    0 u, 1 v, 2 w        ground velocity in body axes (m/s)
    3 p, 4 q, 5 r        body rates (rad/s)
    6 phi, 7 theta, 8 psi Euler angles (rad), stability axes of the trim point
    9 north, 10 east, 11 down  position from the start point (m)
    12 eta1, 13 eta1_dot, 14 eta2, 15 eta2_dot, 16 eta3, 17 eta3_dot  modal coordinates

Forces: lift, drag and side force from coefficients that scale with the dynamic pressure
q̄ = ½ ρ V²; rate terms use the non-dimensional rates (p b / 2V ...). Moments: the primed
dimensional derivatives of the linear model at trim, scaled with q̄ / q̄0 (static and
control terms) and q̄ / q̄0 · V0 / V (rate terms), plus the gyroscopic terms. Gravity is
projected with the full Euler angles; stall above ``alpha_stall`` (lift break, drag rise,
pitch break). Every coefficient is documented in ``docs/model.md``.
"""

from __future__ import annotations

import math

from .params import AircraftParams

__all__ = ["Dynamics", "N_STATES"]

N_STATES = 18
_STALL_WIDTH_RAD = math.radians(4.0)


class Dynamics:
    """Right-hand side of the equations of motion for one :class:`AircraftParams`."""

    def __init__(self, params: AircraftParams) -> None:
        p = params
        t = p.table6
        self.params = p
        self.m = p.mass_kg
        self.g = p.g_m_s2
        self.s = p.wing_area_m2
        self.b = p.span_m
        self.c = p.chord_m
        self.rho = p.rho_kg_m3
        self.v0 = p.v_trim_m_s
        self.qbar0 = p.qbar_trim_pa
        self.cl_trim = p.cl_trim
        self.cl_a = p.cl_alpha
        self.cl_q = p.cl_q
        self.cl_de = p.cl_stab
        self.cl_max = p.cl_max
        self.alpha_stall = p.alpha_stall_rad
        self.cl_drop = p.cl_drop_post_stall
        self.cd0 = p.cd0
        self.k_ind = p.k_induced
        self.cy_b = p.cy_beta
        self.cy_p = p.cy_p
        self.cy_r = p.cy_r
        self.cy_dr = p.y_delta_r * p.mass_kg / (p.qbar_trim_pa * p.wing_area_m2)
        self.t0 = p.drag_trim_n
        self.t_v = p.thrust_dv
        self.l_b, self.l_p, self.l_r = t["a_4_3"], t["a_4_4"], t["a_4_6"]
        self.l_da, self.l_dr = t["b_4_2"], t["b_4_3"]
        self.m_a, self.m_q, self.m_de = t["a_5_2"], p.m_q, t["b_5_1"]
        self.m_stall = p.cm_stall * p.qbar_trim_pa * p.wing_area_m2 * p.chord_m / p.iyy_kg_m2
        self.n_b, self.n_p, self.n_r = p.n_beta, t["a_6_4"], t["a_6_6"]
        self.n_da, self.n_dr = t["b_6_2"], t["b_6_3"]
        ixx, iyy, izz = p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2
        self.gyro_p = (iyy - izz) / ixx
        self.gyro_q = (izz - ixx) / iyy
        self.gyro_r = (ixx - iyy) / izz
        w1, w2, w3 = (2.0 * math.pi * f for f in p.mode_freq_hz)
        d1, d2, d3 = p.mode_damping
        self.k1, self.c1 = w1 * w1, 2.0 * d1 * w1
        self.k2, self.c2 = w2 * w2, 2.0 * d2 * w2
        self.k3, self.c3 = w3 * w3, 2.0 * d3 * w3
        self.f1_n = self.k1 * p.tip_defl_per_g_m
        self.f3_n = self.k3 * p.mode3_per_g_m
        self.f3_de = p.mode3_stab_m_s2
        self.f2_rdot = p.mode2_yaw_gain_m_s2
        self.f2_da = p.mode2_aileron_m_s2
        self.chi1 = p.mode1_lift_weight * 0.9  # wing share of the lift-curve slope
        self.de_sat = math.radians(p.stab_saturation_deg)
        # outboard (aileron) sections: local stall of one wing in rolling/turning flight
        self.y_a = p.aileron_station_frac * 0.5 * p.span_m
        self.tau_a = p.aileron_tau
        self.sin_gamma = math.sin(math.radians(p.outer_dihedral_deg))
        self.tip_drop = p.tip_stall_drop
        self.tip_cl_share = p.outer_panel_area_m2 / p.wing_area_m2
        self.tip_roll = (p.qbar_trim_pa * p.outer_panel_area_m2 * self.y_a / p.ixx_kg_m2)
        # Filled by deriv(): auxiliary outputs at the last evaluated point.
        self.aux: tuple[float, ...] = ()

    def deriv(
        self,
        x: list[float],
        de: float,
        da: float,
        dr: float,
        ug: float = 0.0,
        vg: float = 0.0,
        wg: float = 0.0,
    ) -> list[float]:
        """Return dx/dt at state ``x`` for actual deflections (rad) and gusts (m/s, body).

        Side effect: ``self.aux`` = (V, alpha, beta, qbar, fx, fy, fz, pdot, qdot, rdot,
        eta1_dd, eta2_dd, eta3_dd, stalled, cl_wing_increment, roll_moment_aero/Ixx) where
        ``f*`` are the specific forces at the c.g. (m/s², body axes).
        """
        if self.de_sat > 0.0:  # HTP lift rounds off at large deflections (low Re)
            de = self.de_sat * math.tanh(de / self.de_sat)
        u, v, w, p, q, r, phi, theta, _psi = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
        e1, e1d, e2, e2d, e3, e3d = x[12], x[13], x[14], x[15], x[16], x[17]
        ua, va, wa = u - ug, v - vg, w - wg
        vv = math.sqrt(ua * ua + va * va + wa * wa)
        if vv < 1.0:
            vv = 1.0
        alpha = math.atan2(wa, ua)
        beta = math.asin(max(-1.0, min(1.0, va / vv)))
        qbar = 0.5 * self.rho * vv * vv
        kq = qbar / self.qbar0
        kqv = kq * self.v0 / vv
        inv2v = 0.5 / vv

        # --- lift with stall ---------------------------------------------------------
        excess = alpha - self.alpha_stall
        if excess > 0.0:
            frac = excess / _STALL_WIDTH_RAD
            if frac > 1.0:
                frac = 1.0
            cl_alpha_part = self.cl_a * self.alpha_stall - self.cl_drop * frac
            if excess > _STALL_WIDTH_RAD:  # deep stall: lift fades towards zero at 90°
                fade = math.cos(min(excess - _STALL_WIDTH_RAD, 1.5707963))
                cl_alpha_part = (self.cl_trim + cl_alpha_part) * fade - self.cl_trim
            sx = math.sin(min(excess, 1.5707963))
            cd_stall = 0.3 * frac + 1.0 * sx * sx
            stalled = 1.0
        else:
            frac = 0.0
            cl_alpha_part = self.cl_a * alpha
            cd_stall = 0.0
            stalled = 0.0
        # outboard sections: roll rate, aileron and dihedral × sideslip change the local AoA
        d_local = p * self.y_a / vv + self.tau_a * da + beta * self.sin_gamma
        ex_r = alpha + d_local - self.alpha_stall
        ex_l = alpha - d_local - self.alpha_stall
        tip_r = min(ex_r / _STALL_WIDTH_RAD, 1.0) if ex_r > 0.0 else 0.0
        tip_l = min(ex_l / _STALL_WIDTH_RAD, 1.0) if ex_l > 0.0 else 0.0
        if tip_r > 0.0 or tip_l > 0.0:
            stalled = 1.0
            cl_tip = -self.tip_drop * self.tip_cl_share * (tip_r + tip_l)
            roll_tip = kq * self.tip_roll * self.tip_drop * (tip_r - tip_l)  # wing drop
        else:
            cl_tip = 0.0
            roll_tip = 0.0
        cl_flex = -self.cl_a * self.chi1 * e1d / vv + cl_tip
        cl_rest = self.cl_q * q * self.c * inv2v + self.cl_de * de
        cl = self.cl_trim + cl_alpha_part + cl_rest + cl_flex
        cl_lin = self.cl_trim + self.cl_a * alpha + cl_rest
        cd = self.cd0 + self.k_ind * cl_lin * cl_lin + cd_stall
        cy = (
            self.cy_b * beta
            + (self.cy_p * p + self.cy_r * r) * self.b * inv2v
            + self.cy_dr * dr
        )
        qs = qbar * self.s
        lift, drag, side = qs * cl, qs * cd, qs * cy
        thrust = self.t0 + self.t_v * (vv - self.v0)
        ca, sa = math.cos(alpha), math.sin(alpha)
        cb, sb = math.cos(beta), math.sin(beta)
        m = self.m
        fx = (-drag * ca * cb + lift * sa + thrust) / m
        fy = (side - drag * sb) / m
        fz = (-drag * sa * cb - lift * ca) / m
        cphi, sphi = math.cos(phi), math.sin(phi)
        cth, sth = math.cos(theta), math.sin(theta)
        if -1e-6 < cth < 1e-6:  # Euler-angle singularity at Θ = ±90°: keep stepping
            cth = 1e-6 if cth >= 0.0 else -1e-6
        g = self.g
        udot = r * v - q * w + fx - g * sth
        vdot = p * w - r * u + fy + g * cth * sphi
        wdot = q * u - p * v + fz + g * cth * cphi

        # --- moments (primed dimensional derivatives, q̄-scaled) ----------------------
        roll_aero = kq * (self.l_b * beta + self.l_da * da + self.l_dr * dr) + kqv * (
            self.l_p * p + self.l_r * r
        )
        pdot = roll_aero + roll_tip + self.gyro_p * q * r
        qdot = (
            kq * (self.m_a * alpha + self.m_de * de + self.m_stall * frac)
            + kqv * self.m_q * q
            + self.gyro_q * p * r
        )
        rdot = (
            kq * (self.n_b * beta + self.n_da * da + self.n_dr * dr)
            + kqv * (self.n_p * p + self.n_r * r)
            + self.gyro_r * p * q
        )

        # --- flexible modes about the current flight shape ---------------------------
        dnz = -fz / g - 1.0
        e1dd = -self.c1 * e1d - self.k1 * e1 + self.f1_n * dnz
        e2dd = -self.c2 * e2d - self.k2 * e2 - self.f2_rdot * rdot + kq * self.f2_da * da
        e3dd = -self.c3 * e3d - self.k3 * e3 + self.f3_n * dnz + kq * self.f3_de * de

        # --- kinematics ----------------------------------------------------------------
        tth = sth / cth
        phidot = p + tth * (q * sphi + r * cphi)
        thetadot = q * cphi - r * sphi
        psidot = (q * sphi + r * cphi) / cth
        cpsi, spsi = math.cos(x[8]), math.sin(x[8])
        # ned_from_body rows
        n_dot = (
            cth * cpsi * u
            + (sphi * sth * cpsi - cphi * spsi) * v
            + (cphi * sth * cpsi + sphi * spsi) * w
        )
        e_dot = (
            cth * spsi * u
            + (sphi * sth * spsi + cphi * cpsi) * v
            + (cphi * sth * spsi - sphi * cpsi) * w
        )
        d_dot = -sth * u + sphi * cth * v + cphi * cth * w
        self.aux = (
            vv, alpha, beta, qbar, fx, fy, fz, pdot, qdot, rdot,
            e1dd, e2dd, e3dd, stalled, cl - self.cl_trim, roll_aero,
        )
        return [
            udot, vdot, wdot, pdot, qdot, rdot, phidot, thetadot, psidot,
            n_dot, e_dot, d_dot, e1d, e1dd, e2d, e2dd, e3d, e3dd,
        ]

    def trim_state(self) -> list[float]:
        """The trim state: level flight at V0, wings level, heading north, modes at rest."""
        x = [0.0] * N_STATES
        x[0] = self.v0
        return x
