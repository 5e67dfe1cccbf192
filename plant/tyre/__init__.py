"""Tyre models: PAC2002 Magic Formula and Dugoff, chosen per run with `make_tyre`.

    tyre = make_tyre("pac2002", load_pac2002())
    fx_n, fy_n = tyre.forces(slip_ratio, slip_angle_rad, fz_n, mu)

Signs follow docs/CONVENTIONS.md (slip ratio > 0 driving, α > 0 → Fy > 0); forces are in
the wheel frame; `mu` is the road friction under the wheel and scales the tyre's friction
(λμx = λμy = mu).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

from dbc.errors import ConfigError
from plant.tyre.base import TyreModel
from plant.tyre.dugoff import DugoffParams, DugoffTyre, load_dugoff
from plant.tyre.pac2002 import Pac2002Params, Pac2002Tyre, load_pac2002

TYRE_KINDS = ("pac2002", "dugoff")

TyreParams = Pac2002Params | DugoffParams


# kind -> (loader of the default/own file, parameter class, model class)
_KINDS: dict[str, tuple[Callable[..., TyreParams], type, Callable[..., TyreModel]]] = {
    "pac2002": (load_pac2002, Pac2002Params, Pac2002Tyre),
    "dugoff": (load_dugoff, DugoffParams, DugoffTyre),
}


def _kind(kind: str) -> tuple[Callable[..., TyreParams], type, Callable[..., TyreModel]]:
    if kind not in _KINDS:
        raise ConfigError(f"tyre kind '{kind}' unknown (expected one of: "
                          f"{', '.join(TYRE_KINDS)})")
    return _KINDS[kind]


def make_tyre(kind: str, params: TyreParams | None = None) -> TyreModel:
    """Build a tyre model of `kind` ('pac2002' or 'dugoff'); params default to the data file."""
    loader, params_type, model = _kind(kind)
    if params is None:
        params = loader()
    if not isinstance(params, params_type):
        raise ConfigError(f"tyre kind '{kind}' needs {params_type.__name__}, got "
                          f"{type(params).__name__}")
    return model(params)


def load_tyre_params(kind: str, path: Path | None = None) -> TyreParams:
    """Load the parameter file for `kind` (default: the nominal file in plant/params)."""
    loader = _kind(kind)[0]
    return loader() if path is None else loader(path)


#: Plausible range of `with_cornering_scale` (worn tyres ~x1.2 stiffer, winter tyres ~x0.8).
CORNERING_SCALE_RANGE = (0.5, 1.5)


def with_cornering_scale(params: TyreParams, scale: float) -> TyreParams:
    """`params` with the linear cornering stiffness multiplied by `scale` (1): PAC2002 via
    its scaling factor LKY (Pacejka 2006 4.3.2: λKy scales K_y and nothing else), Dugoff via
    its cornering stiffness. Friction limits and the longitudinal curve are unchanged."""
    lo, hi = CORNERING_SCALE_RANGE
    if not (math.isfinite(scale) and lo <= scale <= hi):
        raise ConfigError(f"tyre cornering scale {scale!r}: must be in [{lo:g}, {hi:g}]")
    if isinstance(params, Pac2002Params):
        return dataclasses.replace(params, LKY=params.LKY * scale)
    return dataclasses.replace(params, cornering_stiffness=params.cornering_stiffness * scale)


__all__ = ["CORNERING_SCALE_RANGE", "TYRE_KINDS", "DugoffParams", "DugoffTyre",
           "Pac2002Params", "Pac2002Tyre", "TyreModel", "TyreParams", "load_tyre_params",
           "make_tyre", "with_cornering_scale"]
