"""Pool workers get their share of the cores even when torch was imported before them."""

import os
import subprocess
import sys

PROBE = """
import os
import torch  # a spawned worker re-imports the parent's __main__ (the mbrl CLI) first
from mbrl_tools.runners.pool import _init_worker
_init_worker(1, os.getppid())
print(torch.get_num_threads())
"""


def test_worker_initializer_limits_torch_threads_after_torch_is_imported():
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "1"
