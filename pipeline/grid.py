"""Parameter grids: ``KEY=V1,V2,...`` specs (``--grid``) -> the combinations to run (sweeps and batches).

Keys are dotted config keys (``sim.dx_m``, list indices included: ``objects.0.mass_kg``) or the short
aliases in ``ALIASES``; values are YAML. Whether a key exists is the config loader's business.
"""

from __future__ import annotations

import itertools
import json
from typing import Any, Sequence

import yaml

__all__ = ["ALIASES", "parse_grid", "expand_grid", "override_string"]


#: Short grid keys and the config keys they stand for.
ALIASES = {
    "dx": "sim.dx_m",
    "substep_safety": "sim.wave_safety",
    "wave_safety": "sim.wave_safety",
    "cfl": "sim.cfl",
    "substeps": "sim.substeps",
    "alpha": "sim.pose_recovery_alpha",
    "fill_spacing": "sim.fill_spacing_m",
    "method": "sim.method",
}

def _split_top_level(text: str) -> list[str]:
    """Split at commas outside brackets and braces (so ``[0,1,0]`` stays one value)."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def _parse_value(text: str) -> Any:
    value = yaml.safe_load(text)
    if isinstance(value, str):  # YAML 1.1 reads "1e5" as a string
        try:
            return float(value)
        except ValueError:
            pass
    return value


def parse_grid(specs: Sequence[str]) -> dict[str, list]:
    """``["dx=0.02,0.01", "substep_safety=0.2,0.4"]`` -> ``{"sim.dx_m": [0.02, 0.01], "sim.wave_safety": [0.2, 0.4]}``.

    Each spec is ``KEY=V1,V2,...``: a dotted config key or an alias of ``ALIASES``, values parsed as
    YAML (commas inside ``[...]`` or ``{...}`` do not split). Order is kept: the last key varies fastest
    in ``expand_grid``. Raises ``ValueError`` naming the spec for a missing ``=``, an empty key or
    value, or a key given twice (also through an alias). Whether a key exists is the config's business
    (``run_sweep`` validates every combination before running any).
    """
    grid: dict[str, list] = {}
    spelled: dict[str, str] = {}
    for spec in specs:
        if "=" not in spec:
            raise ValueError(f"--grid {spec!r}: must look like KEY=V1,V2,... (e.g. dx=0.02,0.01)")
        name, raw = (s.strip() for s in spec.split("=", 1))
        if not name:
            raise ValueError(f"--grid {spec!r}: the key is empty")
        key = ALIASES.get(name, name)
        if key in grid:
            raise ValueError(f"--grid {spec!r}: {key} is already swept (as {spelled[key]!r}); give each key once")
        texts = _split_top_level(raw)
        if any(t == "" for t in texts):
            raise ValueError(f"--grid {spec!r}: empty value; expected comma-separated values like {name}=0.02,0.01")
        values = [_parse_value(t) for t in texts]
        if len({json.dumps(v, sort_keys=True, default=str) for v in values}) != len(values):
            raise ValueError(f"--grid {spec!r}: a value is repeated")
        grid[key] = values
        spelled[key] = name
    return grid


def expand_grid(grid: dict[str, list]) -> list[dict[str, Any]]:
    """The cartesian product of ``grid``: one ``{key: value}`` per combination, the last key varying
    fastest; an empty grid gives one empty setting (the config as it is)."""
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def override_string(key: str, value: Any) -> str:
    """The ``--set`` string that sets ``key`` to ``value``."""
    return f"{key}={json.dumps(value)}"  # JSON is YAML: apply_overrides parses it back to the same value
