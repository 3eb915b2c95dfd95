"""Minimal stand-in for pytest on the GPU machine (no registry there): raises and mark.parametrize only."""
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
    def parametrize(self, *a, **k):
        return lambda f: f

    def skipif(self, *a, **k):
        return lambda f: f

    def __getattr__(self, name):  # mark.slow etc.
        return lambda f: f


def fixture(*a, **k):
    if a and callable(a[0]):
        return a[0]
    return lambda f: f


def skip(reason=""):
    raise RuntimeError(f"skipped: {reason}")


mark = _Mark()
