"""Keyword arguments to l2d config keys.

Every key of l2d's ``sim``, ``camera`` and ``control`` config sections is a keyword argument
named ``<section>_<key>``, nested keys joined the same way: ``sim_weather="rain"``,
``camera_width=96``, ``control_max_setpoint_kmh=8``, ``sim_dynamics_mass_kg=520``. The
names come from the native module's defaults, so they are always l2d's own keys. A whole
l2d config (``l2d config > my.json``, or a run's ``config.json``) can be given as
``config=PATH`` or ``config=dict``; its other sections are ignored and keyword arguments
override it.
"""

from __future__ import annotations

import difflib
import json
import os
from typing import Any, Dict, Mapping, Optional, Tuple

from . import _native

SECTIONS = ("sim", "camera", "control")


def _flatten(tree: Mapping[str, Any], prefix: str, out: Dict[str, str]) -> None:
    for key, value in tree.items():
        dotted = f"{prefix}.{key}"
        if isinstance(value, dict):
            _flatten(value, dotted, out)
        else:
            out[dotted.replace(".", "_")] = dotted


def _keys() -> Dict[str, str]:
    defaults = json.loads(_native.default_config())
    out: Dict[str, str] = {}
    for section in SECTIONS:
        _flatten(defaults[section], section, out)
    return out


#: Keyword argument name -> dotted l2d config key (``sim_weather`` -> ``sim.weather``).
KEYS: Dict[str, str] = _keys()


def _load_base(config: Any) -> Optional[str]:
    if config is None:
        return None
    if isinstance(config, Mapping):
        return json.dumps(config)
    if isinstance(config, (str, os.PathLike)):
        try:
            with open(config, encoding="utf-8") as f:
                return f.read()
        except OSError as e:
            raise ValueError(f"config={str(config)!r}: cannot read it ({e.strerror})") from None
    raise TypeError(f"config: expected a path or a dict, got {type(config).__name__}")


def compose(config: Any = None, **kwargs: Any) -> Dict[str, Any]:
    """The effective ``{"sim", "camera", "control"}`` config of these arguments.

    An unknown keyword argument, or a value of the wrong type or out of range, raises
    ``TypeError`` / ``ValueError`` naming the argument.
    """
    sets: list[Tuple[str, str]] = []
    names: Dict[str, str] = {}
    for name, value in kwargs.items():
        key = KEYS.get(name)
        if key is None:
            close = difflib.get_close_matches(name, KEYS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise TypeError(
                f"unknown keyword argument {name!r}: l2d/LaneKeeping-v0 takes route, "
                f"config, render_mode and the keys of l2d's sim, camera and control "
                f"sections as <section>_<key> (see l2d_sim.KEYS){hint}"
            )
        try:
            raw = json.dumps(value)
        except (TypeError, ValueError):
            raise TypeError(f"keyword argument {name}={value!r}: not a number, string, bool or None") from None
        sets.append((key, raw))
        names[key] = name
    try:
        effective = _native.compose_config(_load_base(config), sets)
    except ValueError as e:
        msg = str(e)
        # Name the keyword argument, not only the dotted key.
        for key, name in names.items():
            if f"`{key}`" in msg:
                raise ValueError(f"keyword argument {name}={kwargs[name]!r}: {msg}") from None
        raise
    return json.loads(effective)
