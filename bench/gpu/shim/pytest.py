"""Minimal stand-in for pytest on the GPU machine, used only where it has none: raises, approx, mark.parametrize, skip."""
import contextlib, re


@contextlib.contextmanager
def raises(exc, match=None):
    try:
        yield
    except exc as e:
        if match is not None and not re.search(match, str(e)):
            raise AssertionError(f"message {str(e)!r} does not match {match!r}")
        return
    raise AssertionError(f"DID NOT RAISE {exc}")


class _Mark:
    def parametrize(self, names, values, **k):
        def mark(f):
            f._params = [v if isinstance(v, tuple) else (v,) for v in values]
            return f
        return mark

    def skipif(self, *a, **k):
        return lambda f: f

    def __getattr__(self, name):  # mark.slow etc.
        return lambda f: f


def fixture(*a, **k):
    if a and callable(a[0]):
        return a[0]
    return lambda f: f


class Skipped(Exception):
    pass


def skip(reason="", allow_module_level=False):
    raise Skipped(reason)


def importorskip(name, reason=None):
    import importlib
    try:
        return importlib.import_module(name)
    except ImportError:
        raise Skipped(reason or f"{name} is not importable")


mark = _Mark()


class approx:
    """``x == approx(expected, rel=1e-6, abs=1e-12)`` for numbers and array-likes, as pytest's default tolerances."""

    def __init__(self, expected, rel=None, abs=None):
        self.expected, self.rel, self.abs = expected, 1e-6 if rel is None else rel, 1e-12 if abs is None else abs

    def __eq__(self, actual):
        import numpy as np
        a, e = np.asarray(actual, dtype=float), np.asarray(self.expected, dtype=float)
        return bool(np.all(np.abs(a - e) <= np.maximum(self.rel * np.abs(e), self.abs)))

    def __repr__(self):
        return f"approx({self.expected!r}, rel={self.rel}, abs={self.abs})"
