"""Sensor models and the channel map (docs/protocol.md "Channel map").

Locations are body axes from the c.g. (x forward, y right, z down, m). Each measured
channel has white noise and a constant bias drawn once from the seeded generator; with
``noise=False`` the sensors return the exact values (for tests). SURF, LOADS and AIR are
computed quantities and carry no noise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ..api import ArraySpec, ChannelSpec
from .params import AircraftParams, isa_pressure

__all__ = ["SensorModel", "build_channel_map", "IMU_POSITION_M", "FHP_POSITION_M"]

IMU_POSITION_M = (2.0, 0.0, 0.0)  # "approximately 2 m in front of the centre of gravity"
FHP_POSITION_M = (1.0, 4.0, 0.0)  # boom at the wing leading edge, ~4 m right of centre
_HALF_SPAN = 13.5
_TIP = _HALF_SPAN
_MID = 6.75
_STRAIN_ROOT_PER_N_M = 0.8  # µm/m per N·m at the root gauge (assumption)
_STRAIN_MID_PER_N_M = 2.0  # thinner spar at mid-span
_MID_MOMENT_SHARE = 0.3  # mid-span / root bending moment for the first mode

# name: (unit, location, description, noise sigma, bias sigma)
_FHP = [
    ("fhp.v_tas", "m/s", FHP_POSITION_M, "probe true airspeed", 0.05, 0.03),
    ("fhp.alpha", "deg", FHP_POSITION_M, "probe angle of attack (fuselage datum)", 0.05, 0.05),
    ("fhp.beta", "deg", FHP_POSITION_M, "probe angle of sideslip", 0.05, 0.05),
    ("fhp.p_static", "Pa", FHP_POSITION_M, "static pressure", 2.0, 5.0),
    ("fhp.p_total", "Pa", FHP_POSITION_M, "total pressure", 2.0, 5.0),
]
_SURF = [
    (f"surf.{kind}_{s}", "deg", loc, f"{'commanded' if kind == 'cmd' else 'actual'} {s} "
     "deflection relative to trim", 0.0, 0.0)
    for kind in ("cmd", "act")
    for s, loc in (("stabiliser", (-5.0, 0.0, 0.0)), ("aileron", (0.0, 10.0, 0.0)),
                   ("rudder", (-5.0, 0.0, -0.9)))
]
_STRUCT = [
    ("struct.acc_wing_left_tip_z", "m/s^2", (0.0, -_TIP, 0.0), "wing-tip accelerometer, z", 0.05, 0.02),
    ("struct.acc_wing_right_tip_z", "m/s^2", (0.0, _TIP, 0.0), "wing-tip accelerometer, z", 0.05, 0.02),
    ("struct.acc_wing_left_mid_z", "m/s^2", (0.0, -_MID, 0.0), "mid-span accelerometer, z", 0.05, 0.02),
    ("struct.acc_wing_right_mid_z", "m/s^2", (0.0, _MID, 0.0), "mid-span accelerometer, z", 0.05, 0.02),
    ("struct.acc_wing_left_tip_x", "m/s^2", (0.0, -_TIP, 0.0), "wing-tip accelerometer, x (in-plane)", 0.05, 0.02),
    ("struct.acc_wing_right_tip_x", "m/s^2", (0.0, _TIP, 0.0), "wing-tip accelerometer, x (in-plane)", 0.05, 0.02),
    ("struct.strain_root_left", "um/m", (0.0, -0.5, 0.0), "root bending strain gauge", 2.0, 5.0),
    ("struct.strain_root_right", "um/m", (0.0, 0.5, 0.0), "root bending strain gauge", 2.0, 5.0),
    ("struct.strain_mid_left", "um/m", (0.0, -_MID, 0.0), "mid-span bending strain gauge", 2.0, 5.0),
    ("struct.strain_mid_right", "um/m", (0.0, _MID, 0.0), "mid-span bending strain gauge", 2.0, 5.0),
]
_LOAD_STATIONS = (
    ("root_bending_right", (0.0, 0.5, 0.0), "wing-root bending moment M_x (tip up +)"),
    ("root_bending_left", (0.0, -0.5, 0.0), "wing-root bending moment M_x (tip up +)"),
    ("root_torsion_right", (0.0, 0.5, 0.0), "wing-root torsion M_y (nose up +)"),
    ("root_torsion_left", (0.0, -0.5, 0.0), "wing-root torsion M_y (nose up +)"),
    ("fin_root_bending", (-5.0, 0.0, -0.2), "VTP root bending moment"),
    ("htp_root_bending", (-5.0, 0.0, 0.0), "HTP root bending moment"),
)
_LOADS = [(f"loads.{n}", "N*m", loc, d, 0.0, 0.0) for n, loc, d in _LOAD_STATIONS] + [
    (f"loads.ratio_{n}", "-", loc, f"|load - 1 g load| / target, {n}", 0.0, 0.0)
    for n, loc, _ in _LOAD_STATIONS
] + [("loads.ratio_max", "-", (0.0, 0.0, 0.0), "largest station ratio", 0.0, 0.0)]
_AIR = [
    ("air.nz", "-", (0.0, 0.0, 0.0), "vertical load factor at the c.g. (1 in level flight)", 0.0, 0.0),
    ("air.v_tas", "m/s", (0.0, 0.0, 0.0), "true airspeed at the c.g.", 0.0, 0.0),
    ("air.alpha", "deg", (0.0, 0.0, 0.0), "angle of attack at the c.g. (fuselage datum)", 0.0, 0.0),
    ("air.beta", "deg", (0.0, 0.0, 0.0), "angle of sideslip at the c.g.", 0.0, 0.0),
]
_IMU = [
    ("imu.xacc", "m/s^2", IMU_POSITION_M, "IMU specific force x", 0.02, 0.03),
    ("imu.yacc", "m/s^2", IMU_POSITION_M, "IMU specific force y", 0.02, 0.03),
    ("imu.zacc", "m/s^2", IMU_POSITION_M, "IMU specific force z (-9.81 at 1 g level)", 0.02, 0.03),
    ("imu.xgyro", "rad/s", IMU_POSITION_M, "IMU roll rate", 0.0005, 0.0003),
    ("imu.ygyro", "rad/s", IMU_POSITION_M, "IMU pitch rate", 0.0005, 0.0003),
    ("imu.zgyro", "rad/s", IMU_POSITION_M, "IMU yaw rate", 0.0005, 0.0003),
]
_ARRAYS = ((1, "FHP", _FHP), (2, "SURF", _SURF), (3, "STRUCT", _STRUCT), (4, "LOADS", _LOADS),
           (5, "AIR", _AIR))
_ALL = _FHP + _SURF + _STRUCT + _LOADS + _AIR + _IMU


def build_channel_map() -> tuple[ArraySpec, ...]:
    """The DEBUG_FLOAT_ARRAY arrays (ids 1..5) with their channels, in publication order."""
    return tuple(
        ArraySpec(
            array_id=aid,
            name=name,
            channels=tuple(
                ChannelSpec(index=i, name=c[0], unit=c[1], location_m=c[2], description=c[3])
                for i, c in enumerate(chans)
            ),
        )
        for aid, name, chans in _ARRAYS
    )


def _phi1(y: float) -> float:
    """First symmetric bending shape, tip = 1 (η1 positive = tips up)."""
    e = abs(y) / _HALF_SPAN
    return e * e


def _phi3(y: float) -> float:
    """Second symmetric bending shape, node at 60 % semi-span, tip = 1."""
    e = abs(y) / _HALF_SPAN
    return e * e * (2.5 * e - 1.5)


def _phi2x(y: float) -> float:
    """Asymmetric in-plane (scissor) shape, x-displacement, right tip forward = +1."""
    e = abs(y) / _HALF_SPAN
    return math.copysign(e * e, y)


class SensorModel:
    """Turn the true state into measured channels."""

    def __init__(self, params: AircraftParams, *, seed: int = 0, noise: bool = True) -> None:
        self.params = params
        self.noise = noise
        self._rng = np.random.default_rng([seed, 0x5E45])
        noisy = [c for c in _ALL if c[4] > 0.0 or c[5] > 0.0]
        self._noisy_names = [c[0] for c in noisy]
        self._sigma = np.array([c[4] for c in noisy])
        bias = self._rng.standard_normal(len(noisy)) * np.array([c[5] for c in noisy])
        self._bias = bias if noise else np.zeros(len(noisy))
        self._alt_trim = params.alt_trim_m
        self._rho = params.rho_kg_m3
        self._alpha_trim = math.radians(params.alpha_trim_deg)

    @staticmethod
    def _rigid_acc(fcg, omega, omega_dot, r):
        """Specific force at position ``r`` of a rigid body (m/s², body axes)."""
        p, q, rr = omega
        pd, qd, rd = omega_dot
        x, y, z = r
        # ω̇ × r
        ax = qd * z - rd * y
        ay = rd * x - pd * z
        az = pd * y - qd * x
        # ω × (ω × r) = ω (ω·r) − r |ω|²
        wr = p * x + q * y + rr * z
        w2 = p * p + q * q + rr * rr
        return (
            fcg[0] + ax + p * wr - x * w2,
            fcg[1] + ay + q * wr - y * w2,
            fcg[2] + az + rr * wr - z * w2,
        )

    def exact(
        self,
        x: Sequence[float],
        aux: Sequence[float],
        *,
        cmd_deg: Sequence[float],
        act_deg: Sequence[float],
        loads: Mapping[str, float],
        ratios: Mapping[str, float],
    ) -> dict[str, float]:
        """Noise-free channel values (see the channel map for names and units)."""
        vv, alpha, beta = aux[0], aux[1], aux[2]
        fcg = (aux[4], aux[5], aux[6])
        omega = (x[3], x[4], x[5])
        omega_dot = (aux[7], aux[8], aux[9])
        e1dd, e2dd, e3dd = aux[10], aux[11], aux[12]
        out: dict[str, float] = {}
        # five-hole probe: air velocity at the probe incl. rotation and wing bending
        u_air = vv * math.cos(alpha) * math.cos(beta)
        v_air = vv * math.sin(beta)
        w_air = vv * math.sin(alpha) * math.cos(beta)
        px, py, pz = FHP_POSITION_M
        p, q, r = omega
        up = u_air + q * pz - r * py
        vp = v_air + r * px - p * pz
        wp = w_air + p * py - q * px - _phi1(py) * x[13] - _phi3(py) * x[17]
        vprobe = math.sqrt(up * up + vp * vp + wp * wp)
        alt = self._alt_trim - x[11] - pz
        p_static = isa_pressure(alt)
        out["fhp.v_tas"] = vprobe
        out["fhp.alpha"] = math.degrees(math.atan2(wp, up) + self._alpha_trim)
        out["fhp.beta"] = math.degrees(math.asin(vp / vprobe))
        out["fhp.p_static"] = p_static
        out["fhp.p_total"] = p_static + 0.5 * self._rho * vprobe * vprobe
        for i, s in enumerate(("stabiliser", "aileron", "rudder")):
            out[f"surf.cmd_{s}"] = cmd_deg[i]
            out[f"surf.act_{s}"] = act_deg[i]
        for side, sgn in (("left", -1.0), ("right", 1.0)):
            for where, yy in (("tip", _TIP), ("mid", _MID)):
                a = self._rigid_acc(fcg, omega, omega_dot, (0.0, sgn * yy, 0.0))
                z_el = -_phi1(yy) * e1dd - _phi3(yy) * e3dd
                out[f"struct.acc_wing_{side}_{where}_z"] = a[2] + z_el
            a = self._rigid_acc(fcg, omega, omega_dot, (0.0, sgn * _TIP, 0.0))
            out[f"struct.acc_wing_{side}_tip_x"] = a[0] + _phi2x(sgn * _TIP) * e2dd
            m_root = loads[f"root_bending_{side}"]
            out[f"struct.strain_root_{side}"] = _STRAIN_ROOT_PER_N_M * m_root
            out[f"struct.strain_mid_{side}"] = _STRAIN_MID_PER_N_M * _MID_MOMENT_SHARE * m_root
        for name, val in loads.items():
            out[f"loads.{name}"] = val
        for name, val in ratios.items():
            out[f"loads.ratio_{name}"] = val
        out["loads.ratio_max"] = max(ratios.values())
        out["air.nz"] = -fcg[2] / self.params.g_m_s2
        out["air.v_tas"] = vv
        out["air.alpha"] = math.degrees(alpha + self._alpha_trim)
        out["air.beta"] = math.degrees(beta)
        ai = self._rigid_acc(fcg, omega, omega_dot, IMU_POSITION_M)
        out["imu.xacc"], out["imu.yacc"], out["imu.zacc"] = ai
        out["imu.xgyro"], out["imu.ygyro"], out["imu.zgyro"] = omega
        return out

    def measure(self, exact: dict[str, float]) -> dict[str, float]:
        """Add bias and (if enabled) white noise to the measured channels, in place."""
        if not self.noise:
            return exact
        noise = self._rng.standard_normal(len(self._sigma)) * self._sigma + self._bias
        for name, n in zip(self._noisy_names, noise.tolist()):
            exact[name] += n
        return exact
