"""Figures in the style of the paper's Figures 5–8: the input on top, the responses below.

Pure matplotlib (Agg backend) on arrays; no I/O other than writing the PNG asked for.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["PanelSpec", "RESPONSE_PANELS", "plot_response"]


@dataclass(frozen=True)
class PanelSpec:
    """One subplot: which channels it draws, its y label and reference lines.

    ``limits`` maps a label (e.g. ``"V_O,min"``) to a value drawn as a dashed line.
    """

    channels: tuple[str, ...]
    ylabel: str
    limits: Mapping[str, float] | None = None


#: Panels a test engineer reads for each control surface, after Figures 5–8 of the paper.
RESPONSE_PANELS: Mapping[str, Sequence[PanelSpec]] = {
    "stabiliser": (
        PanelSpec(("u_stabiliser_deg",), "i_HTP [deg]"),
        PanelSpec(
            ("v_tas_m_s",),
            "V_TAS [m/s]",
            {"V_S": 6.5, "V_O,min": 9.1, "V_O,max": 11.0, "V_NE": 14.5},
        ),
        PanelSpec(("alpha_deg",), "alpha [deg]"),
        PanelSpec(("q_deg_s",), "q [deg/s]"),
        PanelSpec(("theta_deg",), "Theta [deg]"),
        PanelSpec(("nz",), "n_z [-]", {"n_z min": 0.75, "n_z max": 1.25}),
    ),
    "aileron": (
        PanelSpec(("u_aileron_deg",), "xi [deg]"),
        PanelSpec(("p_deg_s", "r_deg_s"), "p, r [deg/s]"),
        PanelSpec(("phi_deg",), "Phi [deg]", {"+7 deg": 7.0, "-7 deg": -7.0}),
        PanelSpec(("beta_deg",), "beta [deg]"),
        PanelSpec(("v_tas_m_s",), "V_TAS [m/s]", {"V_O,min": 9.1, "V_O,max": 11.0}),
    ),
    "rudder": (
        PanelSpec(("u_rudder_deg",), "zeta [deg]"),
        PanelSpec(("beta_deg",), "beta [deg]"),
        PanelSpec(("r_deg_s", "p_deg_s"), "r, p [deg/s]"),
        PanelSpec(("phi_deg",), "Phi [deg]", {"+7 deg": 7.0, "-7 deg": -7.0}),
        PanelSpec(("load_ratio",), "load / target [-]", {"50 %": 0.5}),
    ),
}


def plot_response(
    t_s: np.ndarray,
    channels: Mapping[str, np.ndarray],
    panels: Sequence[PanelSpec],
    out_path: str | Path,
    *,
    title: str,
) -> Path:
    """Draw ``panels`` of ``channels`` against time and write a PNG.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Time in seconds from the start of the manoeuvre.
    channels : mapping of name → ndarray, shape (n,)
        Signals; a panel's missing channel is skipped (and noted in its legend).
    panels : sequence of PanelSpec
        Subplots from top to bottom; the first is the input.
    out_path : path
        Where the PNG goes; parent folders are created.
    title : str
        Figure title (manoeuvre id and outcome).

    Returns
    -------
    Path
        ``out_path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(8.0, 1.7 * len(panels) + 0.8))
    axes = np.atleast_1d(axes)
    for axis, panel in zip(axes, panels):
        drawn = False
        for name in panel.channels:
            values = channels.get(name)
            if values is None:
                continue
            axis.plot(t_s, values, linewidth=1.2, label=name)
            drawn = True
        for label, value in (panel.limits or {}).items():
            axis.axhline(value, color="tab:red", linestyle="--", linewidth=0.8)
            axis.annotate(label, (1.0, value), xycoords=("axes fraction", "data"), fontsize=7,
                          color="tab:red", ha="right", va="bottom")
        if not drawn:
            axis.text(0.5, 0.5, "not recorded", transform=axis.transAxes, ha="center")
        axis.set_ylabel(panel.ylabel, fontsize=8)
        axis.grid(True, alpha=0.3)
        if len(panel.channels) > 1 and drawn:
            axis.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
