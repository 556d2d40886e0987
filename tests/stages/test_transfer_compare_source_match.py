"""A later transfer-compare sitting matches the comparison's sources by file, not by path
string: the same checkpoint given by another path (a copy on another machine, a committed
file) resumes; another file is refused in one line (stages/transfer_compare/manifest.py)."""

import json
import shutil

import pytest

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages.transfer_compare.config import CompareConfig
from mbrl_tools.stages.transfer_compare.manifest import MANIFEST, _check_out, _manifest


def _study(tmp_path, model, proposal):
    return CompareConfig(
        task="point-mass-reach",
        seeds=(0,),
        steps=100,
        out=str(tmp_path / "cmp"),
        model=str(model),
        proposal=str(proposal),
        rows=("mpo-bc",),
    )


def test_a_copy_of_the_sources_resumes_and_another_file_is_refused(tmp_path):
    first = tmp_path / "machine-a"
    first.mkdir()
    (first / "model.pt").write_bytes(b"model weights")
    (first / "proposal.pt").write_bytes(b"proposal weights")
    config = _study(tmp_path, first / "model.pt", first / "proposal.pt")
    (tmp_path / "cmp").mkdir()
    (tmp_path / "cmp" / MANIFEST).write_text(json.dumps(_manifest(config, [], [])))
    shutil.rmtree(first)  # the first sitting's machine is gone; the same files are elsewhere
    second = tmp_path / "checkout"
    second.mkdir()
    (second / "model.pt").write_bytes(b"model weights")
    (second / "proposal.pt").write_bytes(b"proposal weights")
    assert _check_out(_study(tmp_path, second / "model.pt", second / "proposal.pt"), True) == []
    (second / "other.pt").write_bytes(b"other weights")
    with pytest.raises(MbrlError) as err:
        _check_out(_study(tmp_path, second / "model.pt", second / "other.pt"), True)
    assert "\n" not in str(err.value) and "cannot resume with source" in str(err.value)
