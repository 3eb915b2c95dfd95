"""The pipeline: config schema and validation, scene preparation, Gaussian deformation, metrics, runs.

Names are imported lazily, so ``import pipeline`` (and loading a prepared scene) needs neither
YAML nor the asset libraries.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Config": "config", "ConfigError": "config", "load_config": "config", "config_from_dict": "config",
    "Scene": "scene", "prepare_scene": "scene", "save_scene": "scene", "load_scene": "scene",
    "GaussianDeformer": "deform", "tracking_metrics": "metrics", "run": "run", "RunResult": "run",
    "benchmark_simulation": "benchmark",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
