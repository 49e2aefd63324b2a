"""Tables and figures of an estimate (a shell: text, CSV, Markdown and PNG files).

:func:`table6_rows` lays an :class:`~sysid.estimate.Estimate` out like the paper's Table 6 —
parameter, derivative, linear model, start, estimate, σ, relative error — plus, where known,
the SITL's true value (its linearisation at trim) with the distance to it in σ, and the
paper's own FITLAB estimate and σ beside it. :func:`plot_fits` draws measured against
identified-model responses after the paper's Figures 11 (longitudinal) and 12 (lateral).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .estimate import Estimate
from .paper import PAPER_TABLE6

__all__ = ["table6_rows", "format_table", "write_table", "plot_fits", "sitl_truth", "TABLE_COLUMNS"]

TABLE_COLUMNS = ("parameter", "derivative", "linear_model", "start", "estimate", "std", "std_white",
                 "relative_error_pct", "true_sitl", "distance_sigma", "flag", "paper_estimate", "paper_std",
                 "paper_relative_error_pct")


def sitl_truth() -> dict[str, float]:
    """The SITL's true Table 6 values: its numerical linearisation at trim."""
    from sim_bridge.model.linearise import linearise_sitl

    from .structure import ModelStructure, sitl_structure

    base = sitl_structure("sitl")
    a, b, c, d = linearise_sitl()
    truth = ModelStructure(a, b, c, d, base.state_names, base.input_names, base.output_names)
    from .structure import table6_names

    return {n: truth.value(n) for n in table6_names()}


def _derivative_label(structure, name: str) -> str:
    """``∂r'/∂dV*zeta`` for an element outside Table 6 (B and D only: inputs have names)."""
    matrix, i, j = structure.locate(name)
    if matrix == "B":
        return f"∂{structure.state_names[i]}'/∂{structure.input_names[j]}"
    if matrix == "D":
        return f"∂{structure.output_names[i]}/∂{structure.input_names[j]}"
    return ""


def _flag_text(p) -> str:
    """``ok``, or the flag in capitals with its reason (an element never printed as a confident number)."""
    if p.flag == "ok":
        return "ok"
    return p.flag.upper() + (": " + p.note if p.note else "")


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def table6_rows(est: Estimate, *, truth: Mapping[str, float] | None = None) -> list[dict]:
    """One dict per estimated element with :data:`TABLE_COLUMNS` (None where unknown)."""
    from sim_bridge.model.params import TABLE6

    rows = []
    for p in est.parameters:
        paper = PAPER_TABLE6.get(p.name)
        derivative = paper.derivative if paper else _derivative_label(est.structure, p.name)
        true = truth.get(p.name) if truth else None
        sigma = p.std_reported
        distance = (p.estimate - true) / sigma if true is not None and math.isfinite(sigma) and sigma > 0 else None
        rows.append({
            "parameter": p.name,
            "derivative": derivative,
            "linear_model": TABLE6[p.name][0] if p.name in TABLE6 else None,
            "start": p.start,
            "estimate": p.estimate,
            "std": _num(sigma),
            "std_white": _num(p.std),
            "relative_error_pct": _num(100 * p.relative_error_reported),
            "true_sitl": true,
            "distance_sigma": _num(distance) if distance is not None else None,
            "flag": _flag_text(p),
            "paper_estimate": TABLE6[p.name][1] if p.name in TABLE6 else None,
            "paper_std": paper.std if paper else None,
            "paper_relative_error_pct": paper.relative_error_pct if paper else None,
        })
    return rows


def _fmt(x, spec: str = ".4g") -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    return format(x, spec) if math.isfinite(x) else "inf"


def format_table(rows: Sequence[dict], *, markdown: bool = False, paper: bool = True) -> str:
    """The rows as a fixed-width text table or a Markdown table; a flagged estimate carries ⚑."""
    cols = [("parameter", "param", "s"), ("derivative", "derivative", "s"), ("linear_model", "linear", ".5g"),
            ("start", "start", ".5g"), ("estimate", "estimate", ".5g"), ("std", "σ", ".3g"),
            ("relative_error_pct", "σ/|θ| %", ".2f")]
    if any(r.get("true_sitl") is not None for r in rows):
        cols += [("true_sitl", "SITL true", ".5g"), ("distance_sigma", "Δ/σ", "+.2f")]
    if paper:
        cols += [("paper_estimate", "paper est.", ".5g"), ("paper_std", "paper σ", ".3g"),
                 ("paper_relative_error_pct", "paper %", ".2f")]
    cols += [("flag", "flag", "s")]
    table = [[_fmt(r.get(key), spec) + (" ⚑" if key == "estimate" and r.get("flag", "ok") != "ok" else "")
              for key, _title, spec in cols] for r in rows]
    titles = [title for _k, title, _s in cols]
    if markdown:
        lines = ["| " + " | ".join(titles) + " |", "|" + "---|" * len(titles)]
        lines += ["| " + " | ".join(row) + " |" for row in table]
        return "\n".join(lines)
    widths = [max(len(t), *(len(row[i]) for row in table)) for i, t in enumerate(titles)]
    lines = ["  ".join(t.ljust(w) for t, w in zip(titles, widths))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in table]
    return "\n".join(lines)


def write_table(rows: Sequence[dict], out_dir: str | Path, *, stem: str = "table6") -> tuple[Path, Path]:
    """Write ``<stem>.csv`` and ``<stem>.md`` into ``out_dir``; return both paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out / f"{stem}.csv", out / f"{stem}.md"
    with open(csv_path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(TABLE_COLUMNS))
        writer.writeheader()
        for r in rows:
            writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in TABLE_COLUMNS})
    md_path.write_text(format_table(rows, markdown=True) + "\n")
    return csv_path, md_path


_LONGITUDINAL = (("u0", "i_HTP (deg)"), ("V_TAS", "V_TAS (m/s)"), ("alpha", "α (deg)"), ("q", "q (deg/s)"),
                 ("Theta", "Θ (deg)"), ("a_z", "a_z (m/s²)"))
_LATERAL = (("u1", "ξ̂ (deg)"), ("u2", "ζ (deg)"), ("beta", "β (deg)"), ("p", "p (deg/s)"), ("r", "r (deg/s)"),
            ("Phi", "Φ (deg)"), ("a_y", "a_y (m/s²)"))
_DEGREES = {"alpha", "beta", "p", "q", "r", "Phi", "Theta"}


def plot_fits(est: Estimate, out_dir: str | Path, *, manoeuvres: Sequence[str] | None = None,
              title: str = "") -> list[Path]:
    """Figures 11 and 12 after the paper: measured (blue) against the identified model (red).

    One PNG per axis (longitudinal: stabiliser manoeuvres, lateral: aileron and rudder ones),
    the chosen manoeuvres one after another on a common time axis. Angles in degrees.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fits = [m for m in est.manoeuvres if manoeuvres is None or m.name in manoeuvres]
    groups = (("fig11_longitudinal", _LONGITUDINAL, [m for m in fits if m.name.startswith("stab")]),
              ("fig12_lateral", _LATERAL, [m for m in fits if not m.name.startswith("stab")]))
    paths = []
    for stem, panels, mans in groups:
        if not mans:
            continue
        fig, axes = plt.subplots(len(panels), 1, figsize=(10, 1.7 * len(panels)), sharex=True)
        offset = 0.0
        for man in mans:
            t = man.t_s - man.t_s[0] + offset
            for ax, (key, label) in zip(axes, panels):
                if key.startswith("u"):
                    ax.plot(t, np.degrees(man.u[:, int(key[1])]), color="k", lw=0.8)
                elif key in man.outputs:
                    i = man.outputs.index(key)
                    scale = 180 / math.pi if key in _DEGREES else 1.0
                    bias = man.bias.get(key, 0.0)
                    ax.plot(t, (man.z[:, i] - bias) * scale, color="tab:blue", lw=0.8)
                    ax.plot(t, (man.y[:, i] - bias) * scale, color="tab:red", lw=1.0)
                ax.set_ylabel(label, fontsize=8)
            axes[0].text(offset, 1.02, man.name, transform=axes[0].get_xaxis_transform(), fontsize=7)
            offset = t[-1] + 1.0
        axes[-1].set_xlabel("time (s), manoeuvres one after another")
        fig.suptitle((title + " — " if title else "") + "measured (blue) vs identified model (red)", fontsize=9)
        fig.tight_layout()
        path = out / f"{stem}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths
