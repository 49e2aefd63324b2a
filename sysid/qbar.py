"""Second-order dynamic-pressure terms: (ΔV/V_ref)·x in chosen moment rows, as measured pseudo-inputs.

Every aerodynamic moment scales with the dynamic pressure q̄ = ½ρV², so about trim the yaw
acceleration of the SITL (and of a real aircraft) is

    ṙ = (1 + 2ΔV/V₀)(n_β β + n_ξ ξ + n_ζ ζ) + (1 + ΔV/V₀)(n_p p + n_r r) + ...

The linear model keeps only the first factor's 1. Where a manoeuvre changes the airspeed
while it moves the lateral states — the 10° aileron 121s raise V by 2.5 % at 6° of sideslip —
the products (ΔV/V₀)·β, ·p, ·r, ·ξ, ·ζ are not small against the elements' uncertainty, and the
free elements of that row absorb them (docs/sysid.md, "Where the deterministic bias comes from").

This module keeps the model linear in its states: each product, formed from the *measured*
airspeed and the measured state (or the input), becomes one more model input with a free B
element in the chosen rows (pseudo-inputs, as in equation-error and output-error practice with
measured regressors). The Table 6 elements keep their meaning, derivatives at trim; the new
elements are named like any other (``b_6_8``: ṙ row, 8th input ``dV*zeta``) and their physical
values are known multiples of the row's own: 2 n_β, n_p, n_r, 2 n_ξ, 2 n_ζ.

Example
-------
>>> from sysid.structure import sitl_structure
>>> terms = DynamicPressureTerms(v_ref_m_s=10.0, rows=("r",))
>>> s = augment_structure(sitl_structure("sitl"), terms)
>>> s.input_names[3:]
('dV*beta', 'dV*p', 'dV*r', 'dV*xi', 'dV*zeta')
>>> term_names(sitl_structure("sitl"), terms)
('b_6_4', 'b_6_5', 'b_6_6', 'b_6_7', 'b_6_8')
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .data import ManoeuvreData
from .errors import DataError, MissingChannelError, SysidError
from .structure import ModelStructure

__all__ = ["DynamicPressureTerms", "augment_structure", "augment_manoeuvres", "term_names", "sitl_terms", "with_terms",
           "PREFIX", "DEFAULT_ROWS", "DEFAULT_FACTORS"]

#: pseudo-input names are ``dV*<factor>``: (V_TAS − V_ref)/V_ref times the factor
PREFIX = "dV*"
#: the yaw-moment row (measured on the card: docs/sysid.md, "Dynamic-pressure terms")
DEFAULT_ROWS = ("r",)
#: the lateral quantities the yaw and roll moments depend on: sideslip, roll and yaw rate, aileron, rudder
DEFAULT_FACTORS = ("beta", "p", "r", "xi", "zeta")
_AIRSPEED = "V_TAS"


@dataclass(frozen=True)
class DynamicPressureTerms:
    """Which products to add.

    Attributes
    ----------
    v_ref_m_s : float
        The trim airspeed of the linear model, m/s (ΔV = V_TAS − v_ref_m_s).
    rows : tuple of str
        States whose derivative gets the terms (``"r"``: ṙ, the yaw moment; ``"p"``: ṗ).
    factors : tuple of str
        Measured outputs or model inputs multiplied by ΔV/V_ref, one pseudo-input each.
    """

    v_ref_m_s: float
    rows: tuple[str, ...] = DEFAULT_ROWS
    factors: tuple[str, ...] = DEFAULT_FACTORS

    def __post_init__(self) -> None:
        if not (isinstance(self.v_ref_m_s, (int, float)) and math.isfinite(self.v_ref_m_s) and self.v_ref_m_s > 0):
            raise SysidError(f"v_ref_m_s must be a finite airspeed > 0 m/s, got {self.v_ref_m_s!r}")
        object.__setattr__(self, "rows", tuple(self.rows))
        object.__setattr__(self, "factors", tuple(self.factors))
        if not self.rows:
            raise SysidError("rows: name at least one state whose derivative gets the terms (e.g. 'r')")
        if not self.factors:
            raise SysidError("factors: name at least one output or input to multiply by dV/V_ref")
        for label, names in (("rows", self.rows), ("factors", self.factors)):
            if len(set(names)) != len(names):
                raise SysidError(f"{label}: a name appears twice in {', '.join(names)}")

    @property
    def input_names(self) -> tuple[str, ...]:
        """The pseudo-inputs' names, ``dV*beta`` ..."""
        return tuple(PREFIX + f for f in self.factors)


def sitl_terms(rows: Sequence[str] = DEFAULT_ROWS, factors: Sequence[str] = DEFAULT_FACTORS) -> DynamicPressureTerms:
    """The terms about the SITL's trim airspeed (``sim_bridge.model.params``, 10 m/s)."""
    from sim_bridge.model.params import AircraftParams

    return DynamicPressureTerms(AircraftParams().v_trim_m_s, tuple(rows), tuple(factors))


def augment_structure(structure: ModelStructure, terms: DynamicPressureTerms) -> ModelStructure:
    """``structure`` with one more input per factor, its B and D columns zero (to be freed).

    Raises
    ------
    SysidError
        A row that is not a state, a factor that is neither a model input nor a model output,
        or a structure that already has these inputs.
    """
    for row in terms.rows:
        if row not in structure.state_names:
            raise SysidError(f"rows: {row!r} is not a state of the model ({', '.join(structure.state_names)})")
    for factor in terms.factors:
        if factor not in structure.input_names and factor not in structure.output_names:
            raise SysidError(f"factors: {factor!r} is neither an input ({', '.join(structure.input_names)}) "
                             f"nor an output of the model")
    clash = [n for n in terms.input_names if n in structure.input_names]
    if clash:
        raise SysidError(f"the model already has the input(s) {', '.join(clash)}")
    if _AIRSPEED not in structure.output_names:
        raise SysidError(f"dynamic-pressure terms need the airspeed output {_AIRSPEED!r} in the model")
    k = len(terms.factors)
    n, p = structure.A.shape[0], structure.C.shape[0]
    return ModelStructure(structure.A, np.column_stack([structure.B, np.zeros((n, k))]), structure.C,
                          np.column_stack([structure.D, np.zeros((p, k))]), structure.state_names,
                          structure.input_names + terms.input_names, structure.output_names)


def term_names(structure: ModelStructure, terms: DynamicPressureTerms) -> tuple[str, ...]:
    """Element names of the new B entries (row-major: every factor of the first row, then the next).

    ``structure`` is the model *before* :func:`augment_structure`; the names are 1-based like
    every other (``b_6_4`` = ṙ row, first pseudo-input of a 3-input model).
    """
    m = len(structure.input_names)
    return tuple(f"b_{structure.state_index(row) + 1}_{m + 1 + j}"
                 for row in terms.rows for j in range(len(terms.factors)))


def augment_manoeuvres(manoeuvres: Sequence[ManoeuvreData], structure: ModelStructure,
                       terms: DynamicPressureTerms) -> list[ManoeuvreData]:
    """Each manoeuvre with the pseudo-input columns (ΔV/V_ref)·factor appended to ``u``.

    ``structure`` is the model before augmentation (it names the input columns). The airspeed
    and the factors that are outputs come from the measurements ``z`` (offsets from trim
    included: a sideslip bias is part of the measured sideslip the moment sees).

    Raises
    ------
    MissingChannelError
        A manoeuvre does not measure V_TAS or an output factor.
    """
    out = []
    for man in manoeuvres:
        if _AIRSPEED not in man.outputs:
            raise MissingChannelError(f"manoeuvre {man.name!r}: dynamic-pressure terms need the measured "
                                      f"airspeed {_AIRSPEED!r}; it measures {', '.join(man.outputs)}")
        if man.u.shape[1] != len(structure.input_names):
            raise DataError(f"manoeuvre {man.name!r}: u has {man.u.shape[1]} columns, the model "
                            f"{len(structure.input_names)} inputs ({', '.join(structure.input_names)})")
        airspeed = man.z[:, man.outputs.index(_AIRSPEED)]
        median = float(np.median(airspeed))
        if not 0.5 * terms.v_ref_m_s <= median <= 1.5 * terms.v_ref_m_s:
            raise DataError(f"manoeuvre {man.name!r}: measured {_AIRSPEED} median {median:.3g} m/s is not within "
                            f"50 % of v_ref {terms.v_ref_m_s:.3g} m/s; the terms need the absolute airspeed "
                            "about the model's trim, not its perturbation")
        dv = (airspeed - terms.v_ref_m_s) / terms.v_ref_m_s
        columns = []
        for factor in terms.factors:
            if factor in structure.input_names:
                columns.append(dv * man.u[:, structure.input_names.index(factor)])
            elif factor in man.outputs:
                columns.append(dv * man.z[:, man.outputs.index(factor)])
            else:
                raise MissingChannelError(f"manoeuvre {man.name!r}: factor {factor!r} is not measured "
                                          f"(outputs {', '.join(man.outputs)})")
        out.append(ManoeuvreData(man.name, man.t_s, np.column_stack([man.u, *columns]), man.z, man.outputs,
                                 man.status, {**man.meta, "dynamic_pressure_terms": terms.input_names}))
    return out


def with_terms(structure: ModelStructure, manoeuvres: Sequence[ManoeuvreData], free: Sequence[str],
               terms: DynamicPressureTerms) -> tuple[ModelStructure, list[ManoeuvreData], list[str]]:
    """The estimation problem with the terms: augmented model and data, ``free`` plus the new elements.

    The new elements start at 0 (the model before the terms) and follow ``free`` in order.
    """
    data = augment_manoeuvres(manoeuvres, structure, terms)
    names = list(free) + [n for n in term_names(structure, terms) if n not in free]
    return augment_structure(structure, terms), data, names
