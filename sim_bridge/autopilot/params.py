"""The vehicle's parameters (``HPG_*``, all MAV_PARAM_TYPE_REAL32), see docs/protocol.md."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

__all__ = ["ParamSpec", "ParameterTable", "PARAM_SPECS", "ParameterError"]


class ParameterError(ValueError):
    """An unknown parameter name or a value outside its range."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: name (≤ 16 chars), default, unit, accepted range and meaning."""

    name: str
    default: float
    unit: str
    minimum: float
    maximum: float
    description: str


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("HPG_VS", 6.5, "m/s", 1.0, 30.0, "stall speed V_S (Table 4)"),
    ParamSpec("HPG_VOMIN", 9.1, "m/s", 1.0, 30.0, "V_O,min"),
    ParamSpec("HPG_VOMAX", 11.0, "m/s", 1.0, 30.0, "V_O,max"),
    ParamSpec("HPG_VNE", 14.5, "m/s", 1.0, 40.0, "never-exceed speed"),
    ParamSpec("HPG_OUT_MARG", 0.5, "m/s", 0.0, 5.0, "onboard abort margin from V_S and V_NE"),
    ParamSpec("HPG_GCS_TMO", 3.0, "s", 0.5, 60.0, "GCS heartbeat loss before onboard abort"),
    ParamSpec("HPG_RATE_LIM", 30.0, "deg/s", 1.0, 200.0, "surface rate limit"),
    ParamSpec("HPG_LIM_STAB", 15.0, "deg", 0.0, 45.0, "stabiliser position limit about trim"),
    ParamSpec("HPG_LIM_AIL", 15.0, "deg", 0.0, 45.0, "aileron position limit about trim"),
    ParamSpec("HPG_LIM_RUD", 15.0, "deg", 0.0, 45.0, "rudder position limit about trim"),
    ParamSpec("HPG_TRIM_V", 10.0, "m/s", 1.0, 30.0, "trim V_TAS"),
    ParamSpec("HPG_LOOP_HZ", 100.0, "Hz", 100.0, 100.0, "control-loop / player rate (fixed in the SITL)"),
    ParamSpec("HPG_TBL_MAXB", 1048576.0, "B", 64.0, 8388608.0, "largest table file"),
    ParamSpec("HPG_FREE_S", 0.0, "s", 0.0, 60.0,
              "free response after the last sample: surfaces held at trim, open loop, before HOLD"),
)


class ParameterTable:
    """Current values of :data:`PARAM_SPECS`, in protocol order (the PARAM_VALUE index)."""

    def __init__(self, specs: tuple[ParamSpec, ...] = PARAM_SPECS) -> None:
        self._specs = {s.name: s for s in specs}
        self._order = [s.name for s in specs]
        self._values = {s.name: float(s.default) for s in specs}

    def __len__(self) -> int:
        return len(self._order)

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def index(self, name: str) -> int:
        """Protocol index of ``name``."""
        return self._order.index(name)

    def name_at(self, index: int) -> str:
        """Name of the parameter at protocol ``index`` (IndexError when out of range)."""
        if not 0 <= index < len(self._order):
            raise IndexError(f"parameter index {index} outside 0..{len(self._order) - 1}")
        return self._order[index]

    def spec(self, name: str) -> ParamSpec:
        """The :class:`ParamSpec` of ``name``."""
        try:
            return self._specs[name]
        except KeyError:
            raise ParameterError(f"unknown parameter {name!r}") from None

    def set(self, name: str, value: float) -> float:
        """Set ``name`` to ``value`` within its range; returns the stored value.

        Raises
        ------
        ParameterError
            Unknown name, non-finite value, or value outside ``[minimum, maximum]``.
        """
        spec = self.spec(name)
        if not math.isfinite(value) or not spec.minimum <= value <= spec.maximum:
            raise ParameterError(f"{name}={value} outside [{spec.minimum}, {spec.maximum}] {spec.unit}")
        self._values[name] = float(value)
        return self._values[name]
