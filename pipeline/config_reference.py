"""The config reference (``docs/config.md``), generated from the config dataclasses themselves.

Every key of every section with its type, default, unit (from the key's suffix) and the field's
docstring, so the reference cannot drift from ``pipeline.config``. Regenerate with

    python -m pipeline.config_reference --write docs/config.md

(``tests/pipeline/test_config.py`` fails when the file is out of date).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import sys
import types
import typing
from pathlib import Path
from typing import Literal, Union

from . import config as C

__all__ = ["config_reference"]

#: Key suffix -> unit.
UNITS = {"_m": "m", "_s": "s", "_kg": "kg", "_pa": "Pa", "_mps": "m/s", "_mps2": "m/s^2", "_deg": "deg",
         "_dps": "deg/s", "_kgpm3": "kg/m^3"}

# (section key, dataclass, note) in the order a config file has them.
SECTIONS = [
    ("avatar", C.AvatarConfig, "the avatar (or each `avatars[i].avatar`)"),
    ("motion", C.MotionConfig, "its motion (or each `avatars[i].motion`)"),
    ("objects[i]", C.ObjectConfig, "each object of the `objects` list"),
    ("sim", C.SimConfig, "the simulation"),
    ("material", C.MaterialConfig, "the avatar's material"),
    ("material.regions.<region>", C.RegionMaterialConfig, "a body region's overrides (unset keys keep the avatar's)"),
    ("render", C.RenderConfig, "rendering"),
    ("render.cameras[i]", C.CameraConfig, "each camera"),
    ("eval", C.EvalConfig, "evaluation"),
    ("(top level)", C.Config, "the file itself"),
]


def _field_docs(cls) -> dict[str, str]:
    """Attribute docstrings (the string right after a field) of a dataclass, from its source."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:] + [None]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr) \
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
            docs[node.target.id] = " ".join(inspect.cleandoc(nxt.value.value).split())
    return docs


def _type(tp) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Literal:
        return " \\| ".join(f"`{a!r}`".replace("'", '"') for a in args)
    if origin in (Union, types.UnionType):
        parts = [_type(a) for a in args if a is not type(None)]
        return " or ".join(parts) + (" or null" if type(None) in args else "")
    if origin in (list, tuple):
        inner = ", ".join(_type(a) for a in args if a is not Ellipsis)
        return f"{origin.__name__}[{inner}]" if inner else origin.__name__
    if origin is dict or tp is dict:
        return "mapping"
    if dataclasses.is_dataclass(tp):
        return "mapping"
    return getattr(tp, "__name__", str(tp))


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return "required"
    if dataclasses.is_dataclass(value) or (isinstance(value, list) and value and dataclasses.is_dataclass(value[0])):
        return "(section)"
    import json

    def plain(v):  # tuples as YAML sequences
        return [plain(x) for x in v] if isinstance(v, (list, tuple)) else {k: plain(x) for k, x in v.items()} if isinstance(v, dict) else v

    return f"`{json.dumps(plain(value))}`"


def _unit(name: str) -> str:
    for suffix in sorted(UNITS, key=len, reverse=True):
        if name.endswith(suffix):
            return UNITS[suffix]
    return ""


def config_reference() -> str:
    """The reference as Markdown (one table per section)."""
    lines = ["# Config reference", "",
             "Generated from `pipeline/config.py` by `python -m pipeline.config_reference --write docs/config.md`;",
             "do not edit by hand. Keys are YAML keys; `--set` takes the same dotted paths (`--set sim.frames=10`,",
             "`--set objects.0.mass_kg=8`). Units come from the key's suffix. Ranges (from the fields' metadata) and",
             "the rules that tie keys together are checked on load (`pipeline.config._validate`), with an error naming",
             "the key.", ""]
    for key, cls, note in SECTIONS:
        hints = typing.get_type_hints(cls)
        docs = _field_docs(cls)
        lines += [f"## `{key}`: {note}", "", "| key | type | default | range | unit | meaning |", "|---|---|---|---|---|---|"]
        for f in dataclasses.fields(cls):
            doc = docs.get(f.name, "").replace("|", "\\|")
            where = [f"`SolverOptions.{f.metadata['solver']}`"] if "solver" in f.metadata else []
            where += ["`SolverOptions.rig_servo`"] if f.metadata.get("servo") else []
            where += ["shapes the prepared scene (cache key)"] if f.metadata.get("scene") else []
            if where:
                doc += f" *({'; '.join(where)})*"
            bounds = C.range_text(f.metadata["range"]) if "range" in f.metadata else ""
            lines.append(f"| `{f.name}` | {_type(hints[f.name])} | {_default(f)} | {bounds} | {_unit(f.name)} | {doc} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.config_reference", description=__doc__.split("\n\n")[0])
    parser.add_argument("--write", type=Path, default=None, help="write the reference here (else print it)")
    args = parser.parse_args(argv)
    text = config_reference()
    if args.write is None:
        sys.stdout.write(text)
        return 0
    from ._io import write_atomic

    args.write.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(args.write, text)
    print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
