import os
import sys
import tempfile

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
# Tests run `python -m cli` in child processes, some from a tmp_path: the checkout's root on their path
# (an editable install maps the package only under its installed name, mbrl_tools_cli: pyproject.toml)
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.environ["PYTHONPATH"] = os.pathsep.join(
    [_ROOT] + [p for p in [os.environ.get("PYTHONPATH")] if p]
)
if _ROOT not in sys.path:  # and here, for `from cli...` in tests run by a pytest started elsewhere
    sys.path.insert(0, _ROOT)
# `auto` precision's per-machine cache (mbrl_tools/core/precision.py): the tests' own, never the user's
os.environ["MBRL_TOOLS_CACHE_DIR"] = tempfile.mkdtemp(prefix="mbrl-tools-test-cache-")

try:  # tests run two per core pair (pytest -n 2): one intra-op thread each avoids oversubscription
    import torch

    torch.set_num_threads(1)
except ImportError:
    pass


@pytest.fixture
def mbrl(capsys):
    """Run the `mbrl` CLI in-process: returns (exit_code, stdout, stderr)."""
    from cli.main import main

    def run(*args: str) -> tuple[int, str, str]:
        code = main([str(a) for a in args])
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return run
