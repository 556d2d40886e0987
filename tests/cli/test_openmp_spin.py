"""The `mbrl` command shortens OpenMP's spin-wait before torch loads (two commands on the same
cores otherwise steal each other's time slices: `benchmarks/workers.py --contention`)."""

import os
import subprocess
import sys

PROBE = "import cli.main, os; print(os.environ.get('GOMP_SPINCOUNT'))"


def _probe(**extra):
    env = {k: v for k, v in os.environ.items() if k != "GOMP_SPINCOUNT"}
    env.update(extra)
    return subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    ).stdout.split()


def test_the_cli_sets_a_short_spin_count_unless_the_user_did():
    assert _probe() == ["1000"]
    assert _probe(GOMP_SPINCOUNT="300000") == ["300000"]


def test_no_torch_before_the_spin_count_is_set():
    package = "import sys, cli; print('torch' in sys.modules)"  # the package's __init__ runs first
    assert subprocess.run(
        [sys.executable, "-c", package], capture_output=True, text=True, check=True
    ).stdout.split() == ["False"]
    code = (
        "import sys, importlib.util; spec = importlib.util.find_spec('cli.main'); src = open(spec.origin).read(); "
        "head = src[:src.index('os.environ.setdefault(\"GOMP_SPINCOUNT\"')]; "
        "exec(compile(head, spec.origin, 'exec'), {'__name__': 'probe'}); print('torch' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out == ["False"]
