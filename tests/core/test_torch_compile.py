"""`torch_compile`: a first torch.compile in a fresh process raises no warning of torch's own."""

import subprocess
import sys

SCRIPT = """
import warnings
warnings.simplefilter("error", DeprecationWarning)
import torch
from mbrl_tools.core.torch_compile import torch_compile
torch_compile(torch.nn.Linear(2, 2), dynamic=False)
print("compiled")
"""


def test_first_compile_of_a_process_is_quiet():
    """The inductor import inside the first torch.compile warns per `script_method` of
    `torch.utils.mkldnn` (torch 2.13); `torch_compile` keeps those out of run logs. The plain
    torch.compile in the same fresh process is the control: it does raise."""
    quiet = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True)
    assert quiet.returncode == 0 and "compiled" in quiet.stdout, quiet.stderr
    plain = SCRIPT.replace("torch_compile(torch.nn", "torch.compile(torch.nn")
    loud = subprocess.run([sys.executable, "-c", plain], capture_output=True, text=True)
    assert loud.returncode != 0 and "script_method" in loud.stderr
