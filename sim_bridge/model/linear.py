"""The 14-state linear model of the paper's section 6.1, Eq. (9), at 100 m / 10 m/s.

x = [V_TAS, α, β, p, q, r, Φ, Θ, η1, η̇1, η2, η̇2, η3, η̇3], u = [i_HTP, ξ̂, ζ] (rad),
y = [x, a_x, a_y, a_z]. Angles in rad, rates in rad/s, accelerations in m/s², modal
coordinates in m (tip displacement of the normalised mode shape).

The Table 6 entries are placed exactly (from the chosen column); every other non-zero
entry is computed from :class:`~sim_bridge.model.params.AircraftParams` by the relation
recorded next to it (``LinearModel.entries``), which ``docs/model.md`` lists. The outputs
a_x, a_y, a_z are the perturbations of the kinematic acceleration of the c.g. (specific
force plus gravity, body axes) as in the paper's linearisation, where ∂a_x/∂Θ ≈ −g.

Example
-------
>>> lm = linear_model("linear")
>>> lm.A.shape, lm.B.shape, lm.C.shape, lm.D.shape
((14, 14), (14, 3), (17, 14), (17, 3))
>>> float(lm.A[3, 3])  # a_{4,4}, Table 6 "Linear model"
-14.3473
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import CALIBRATION, TABLE6, AircraftParams, default_params

__all__ = ["STATE_NAMES", "INPUT_NAMES", "OUTPUT_NAMES", "Entry", "LinearModel", "linear_model"]

STATE_NAMES = ("V_TAS", "alpha", "beta", "p", "q", "r", "Phi", "Theta",
               "eta1", "eta1_dot", "eta2", "eta2_dot", "eta3", "eta3_dot")
INPUT_NAMES = ("i_HTP", "xi", "zeta")
OUTPUT_NAMES = STATE_NAMES + ("a_x", "a_y", "a_z")


@dataclass(frozen=True)
class Entry:
    """One non-zero matrix entry: ``matrix`` 'A'..'D', 1-based ``row``/``col``."""

    matrix: str
    row: int
    col: int
    value: float
    formula: str
    source: str  # "Table 6 (<column>)", "derived" or "kinematics"


@dataclass(frozen=True, eq=False)
class LinearModel:
    """State-space matrices and the provenance of every non-zero entry."""

    column: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    entries: tuple[Entry, ...]

    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of A (1/s), sorted by real part."""
        ev = np.linalg.eigvals(self.A)
        return ev[np.argsort(ev.real)]


def linear_model(column: str = "sitl", params: AircraftParams | None = None) -> LinearModel:
    """Build A (14x14), B (14x3), C (17x14), D (17x3).

    Parameters
    ----------
    column : {"linear", "estimated", "sitl"}
        Which values the Table 6 entries take: the paper's "Linear model" column (the
        a-priori model for system identification), the "Estimated value" column, or the
        calibrated set the SITL flies (``CALIBRATION`` over the linear column).
    params : AircraftParams, optional
        Physical data and assumptions; default :func:`default_params`. Its own Table 6
        values are replaced by the chosen column.
    """
    base = params if params is not None else default_params()
    p = base.with_column(column)
    t = p.table6
    a = np.zeros((14, 14))
    b = np.zeros((14, 3))
    c = np.zeros((17, 14))
    d = np.zeros((17, 3))
    mats = {"A": a, "B": b, "C": c, "D": d}
    entries: list[Entry] = []
    src6 = f"Table 6 ({column})"

    def put(mat: str, i: int, j: int, value: float, formula: str, source: str = "derived") -> None:
        key = f"{mat.lower()}_{i}_{j}"
        if key in TABLE6:
            lin, est = TABLE6[key]
            value, formula = t[key], f"Table 6 (linear {lin:g}, estimated {est:g})"
            if column == "sitl":
                source = "calibrated" if key in CALIBRATION else "Table 6 (linear)"
            else:
                source = src6
        if value == 0.0:
            return
        mats[mat][i - 1, j - 1] = value
        entries.append(Entry(mat, i, j, float(value), formula, source))

    g, m, v, s = p.g_m_s2, p.mass_kg, p.v_trim_m_s, p.wing_area_m2
    qs = p.qbar_trim_pa * s
    cl0, k_ind, cla = p.cl_trim, p.k_induced, p.cl_alpha
    chi = p.mode1_lift_weight * 0.9
    q_hat = p.chord_m / (2.0 * v)
    # --- row 1: V̇ (wind axes, thrust along x, level trim) ---------------------------------
    row1 = {
        1: ((p.thrust_dv - 2.0 * p.drag_trim_n / v) / m, "(dT/dV − 2 D0/V) / m"),
        2: (g - 2.0 * k_ind * cl0 * cla * qs / m, "g − 2 k C_L0 C_Lα q̄S / m"),
        5: (-2.0 * k_ind * cl0 * p.cl_q * q_hat * qs / m, "−2 k C_L0 C_Lq (c/2V) q̄S / m"),
        8: (-g, "−g cos γ0"),
    }
    for j, (val, f) in row1.items():
        put("A", 1, j, val, f)
    put("B", 1, 1, -2.0 * k_ind * cl0 * p.cl_stab * qs / m, "−2 k C_L0 C_Lδ q̄S / m")
    # --- row 2: α̇ ---------------------------------------------------------------------------
    put("A", 2, 1, -2.0 * g / v**2, "−2 g / V²")
    put("A", 2, 2, -(qs * cla + p.drag_trim_n) / (m * v), "−(q̄S C_Lα + T0) / (mV)")
    put("A", 2, 5, 0.0, "")
    put("A", 2, 10, qs * cla * chi / (m * v * v), "q̄S C_Lα χ / (m V²)")
    put("B", 2, 1, 0.0, "")
    # --- row 3: β̇ ---------------------------------------------------------------------------
    put("A", 3, 3, t["c_16_3"] / v, "(q̄S C_Yβ − D0) / (mV) = c_16_3 / V")
    put("A", 3, 4, 0.0, "")
    put("A", 3, 6, 0.0, "")
    put("A", 3, 7, g / v, "g cos Θ0 / V")
    put("B", 3, 3, p.y_delta_r / v, "τ q̄ S_v a_v / (mV)")
    # --- rows 4-6: primed moment derivatives ------------------------------------------------
    for key in ("a_4_3", "a_4_4", "a_4_6", "a_5_2", "a_6_4", "a_6_6"):
        _, i, j = key.split("_")
        put("A", int(i), int(j), 0.0, "")
    for key in ("b_4_2", "b_4_3", "b_5_1", "b_6_2", "b_6_3"):
        _, i, j = key.split("_")
        put("B", int(i), int(j), 0.0, "")
    put("A", 5, 5, p.m_q, "b_5_1 (l_t / V)(1 + dε/dα)  (M_q + M_α̇, tail dominated)")
    put("A", 6, 3, p.n_beta, "0.85 · (−b_6_3 / τ)  (fin N_β less 15 % wing/fuselage)")
    # --- rows 7-8: kinematics (stability axes, Θ0 = Φ0 = 0) -------------------------------
    put("A", 7, 4, 1.0, "Φ̇ = p + tan Θ0 (…)", "kinematics")
    put("A", 8, 5, 1.0, "Θ̇ = q cos Φ0", "kinematics")
    # --- flexible modes ---------------------------------------------------------------------
    w = [2.0 * math.pi * f for f in p.mode_freq_hz]
    zeta = p.mode_damping
    dnz = {  # ∂n_z/∂x_j and ∂n_z/∂u_1 at trim
        1: (2.0 / v, "2/V"),
        2: (-t["c_17_2"] / g, "(q̄S C_Lα + D0)/(mg)"),
        5: (qs * p.cl_q * q_hat / (m * g), "q̄S C_Lq (c/2V)/(mg)"),
        10: (-qs * cla * chi / (m * v * g), "−q̄S C_Lα χ/(mVg)"),
    }
    dnz_de = qs * p.cl_stab / (m * g)
    for mode, (row, gain, name) in enumerate(((10, p.tip_defl_per_g_m, "d_1g"),
                                              (14, p.mode3_per_g_m, "d_3g"))):
        k = w[2 * mode] ** 2
        cdamp = 2.0 * zeta[2 * mode] * w[2 * mode]
        put("A", row - 1, row, 1.0, "η̇ definition", "kinematics")
        put("A", row, row - 1, -k, "−ω²")
        for j, (val, f) in dnz.items():
            extra = -cdamp if j == row else 0.0
            put("A", row, j, extra + k * gain * val,
                (f"−2Dω + ω² {name} · {f}" if j == row else f"ω² {name} · {f}"))
        if row == 14:
            put("A", 14, 14, -cdamp, "−2Dω")
        put("B", row, 1, k * gain * dnz_de + (p.mode3_stab_m_s2 if row == 14 else 0.0),
            f"ω² {name} q̄S C_Lδ/(mg)" + (" + k_3,stab" if row == 14 else ""))
    k2, c2 = w[1] ** 2, 2.0 * zeta[1] * w[1]
    put("A", 11, 12, 1.0, "η̇ definition", "kinematics")
    put("A", 12, 11, -k2, "−ω²")
    put("A", 12, 12, -c2, "−2Dω")
    for j in (3, 4, 6):
        put("A", 12, j, -p.mode2_yaw_gain_m_s2 * a[5, j - 1], f"−k_2r · a_6_{j}")
    put("B", 12, 2, -p.mode2_yaw_gain_m_s2 * b[5, 1] + p.mode2_aileron_m_s2,
        "−k_2r · b_6_2 + k_2ξ")
    put("B", 12, 3, -p.mode2_yaw_gain_m_s2 * b[5, 2], "−k_2r · b_6_3")
    # --- outputs ----------------------------------------------------------------------------
    for i in range(14):
        put("C", i + 1, i + 1, 1.0, "state output", "kinematics")
    for j in range(14):
        if a[0, j] != 0.0 and j != 7:
            put("C", 15, j + 1, a[0, j], f"= a_1_{j + 1} (a_x = V̇ at level trim)")
    put("C", 15, 8, 0.0, "")
    if b[0, 0] != 0.0:
        put("D", 15, 1, b[0, 0], "= b_1_1")
    put("C", 16, 3, 0.0, "")
    put("C", 16, 4, t["a_3_4"] * v, "q̄S C_Yp (b/2V)/m = a_3_4 V")
    put("C", 16, 6, (t["a_3_6"] + 1.0) * v, "q̄S C_Yr (b/2V)/m = (a_3_6 + 1) V")
    put("C", 16, 7, g, "g cos Θ0 (gravity in a_y)")
    put("D", 16, 3, p.y_delta_r, "τ q̄ S_v a_v / m")
    put("C", 17, 1, 0.0, "")
    put("C", 17, 2, 0.0, "")
    put("C", 17, 5, -qs * p.cl_q * q_hat / m, "−q̄S C_Lq (c/2V)/m")
    put("C", 17, 10, qs * cla * chi / (m * v), "q̄S C_Lα χ / (mV)")
    put("D", 17, 1, -qs * p.cl_stab / m, "−q̄S C_Lδ / m")
    return LinearModel(column, a, b, c, d, tuple(entries))


def entry_table_markdown(column: str = "sitl", params: AircraftParams | None = None) -> str:
    """Markdown table of every non-zero entry (name, meaning, formula, source, value).

    ``docs/model.md`` embeds this table; a test checks it lists every entry.
    """
    lm = linear_model(column, params)
    cols = {"A": STATE_NAMES, "B": INPUT_NAMES, "C": STATE_NAMES, "D": INPUT_NAMES}
    rows = {"A": STATE_NAMES, "B": STATE_NAMES, "C": OUTPUT_NAMES, "D": OUTPUT_NAMES}
    lines = ["| entry | ∂ row / ∂ column | formula | source | value |", "|---|---|---|---|---|"]
    for e in lm.entries:
        name = f"{e.matrix.lower()}_{e.row}_{e.col}"
        out = rows[e.matrix][e.row - 1]
        deriv = f"(d{out}/dt)" if e.matrix in "AB" else out
        meaning = f"∂{deriv}/∂{cols[e.matrix][e.col - 1]}"
        lines.append(f"| {name} | {meaning} | {e.formula} | {e.source} | {e.value:.6g} |")
    return "\n".join(lines)
