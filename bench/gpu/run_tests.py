"""Run test functions of the given test modules with bench/gpu/shim as pytest (a GPU machine without one).

    PYTHONPATH=...:bench/gpu/shim python3 bench/gpu/run_tests.py tests/render/test_gsplat_reference.py

For the trained-PLY case, carry an ignored folder (e.g. .gpuextra/) holding plyfile.py and the PLY, put
it on PYTHONPATH and copy the PLY to ../shared/data/ply/ there (../shared does not travel).
Parametrized tests run with the values of their ``@pytest.mark.parametrize`` lists (one decorator per test).
Test files that read ``$PIAVATAR_TEST_DEVICE`` run on that device (``bench/gpu/render.sh``: ``GPU_TESTS`` on cuda:0).
"""
import importlib.util
import inspect
import sys
import time
import traceback

sys.path.insert(0, "tests")
import pytest  # the shim

failed = 0
for path in sys.argv[1:]:
    spec = importlib.util.spec_from_file_location(path.rsplit("/", 1)[-1][:-3], path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except pytest.Skipped as e:
        print(f"SKIP {path}: {e}")
        continue
    for name, fn in inspect.getmembers(module, inspect.isfunction):
        if not name.startswith("test_") or fn.__module__ != module.__name__:
            continue
        params = getattr(fn, "_params", [()])
        for args in params:
            t = time.time()
            try:
                fn(*args)
                print(f"PASS {name}{list(args) if args else ''} ({time.time() - t:.1f}s)", flush=True)
            except pytest.Skipped as e:
                print(f"SKIP {name}: {e}")
            except Exception:
                failed += 1
                print(f"FAIL {name}{list(args) if args else ''}")
                traceback.print_exc()
sys.exit(1 if failed else 0)
