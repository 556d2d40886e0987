import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def mbrl(capsys):
    """Run the `mbrl` CLI in-process: returns (exit_code, stdout, stderr)."""
    from cli.main import main

    def run(*args: str) -> tuple[int, str, str]:
        code = main([str(a) for a in args])
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return run
