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


def test_a_source_rewritten_at_its_recorded_path_is_refused(tmp_path):
    """The same path is not the same source: a model retrained into the file between sittings
    would make the rows compare runs of two models."""
    (tmp_path / "model.pt").write_bytes(b"model weights")
    (tmp_path / "proposal.pt").write_bytes(b"proposal weights")
    config = _study(tmp_path, tmp_path / "model.pt", tmp_path / "proposal.pt")
    (tmp_path / "cmp").mkdir()
    (tmp_path / "cmp" / MANIFEST).write_text(json.dumps(_manifest(config, [], [])))
    assert _check_out(config, True) == []
    (tmp_path / "model.pt").write_bytes(b"retrained weights")
    with pytest.raises(MbrlError) as err:
        _check_out(config, True)
    assert "\n" not in str(err.value) and "cannot resume with source" in str(err.value)


def test_a_run_made_from_another_source_is_not_counted(tmp_path):
    """A finished run copied in from another study (another model or proposal) is refused in one
    line, not tabulated as this comparison's."""
    from mbrl_tools.stages.transfer_compare.rows import ROWS
    from mbrl_tools.stages.transfer_compare.run_state import _check_identity

    row = next(r for r in ROWS if r.name == "finetune+proposal")
    run = tmp_path / "run"
    run.mkdir()
    transfer = {"variant": "mpc-mpo-bc", "mode": "finetune"}
    transfer |= {"model": {"sha256": "a" * 64}, "proposal": {"sha256": "b" * 64}}
    (run / "run.json").write_text(json.dumps({"task": "t", "seed": 0, "transfer": transfer}))
    _check_identity(run, "t", row, 0, {"model": "a" * 64, "proposal": "b" * 64})
    _check_identity(run, "t", row, 0, None)  # a comparison that recorded no hashes
    with pytest.raises(MbrlError) as err:
        _check_identity(run, "t", row, 0, {"model": "c" * 64, "proposal": "b" * 64})
    assert "\n" not in str(err.value)
    assert "source model sha256 aaaaaaaaaaaa..., not the comparison's cccccccccccc..." in str(
        err.value
    )
    finetune = next(r for r in ROWS if r.name == "finetune")  # takes no proposal: not compared
    transfer["proposal"] = None
    (run / "run.json").write_text(json.dumps({"task": "t", "seed": 0, "transfer": transfer}))
    _check_identity(run, "t", finetune, 0, {"model": "a" * 64, "proposal": "d" * 64})


def test_resume_into_a_directory_that_is_not_a_comparison_is_refused(tmp_path):
    """Its table.json / table.md (another tool's) would be rewritten; runs/ and logs/ alone are a
    first sitting cut short before it wrote compare.json, and resume."""
    (tmp_path / "model.pt").write_bytes(b"model weights")
    (tmp_path / "proposal.pt").write_bytes(b"proposal weights")
    config = _study(tmp_path, tmp_path / "model.pt", tmp_path / "proposal.pt")
    out = tmp_path / "cmp"
    (out / "runs").mkdir(parents=True)
    (out / "logs").mkdir()
    assert _check_out(config, True) == []
    (out / "table.md").write_text("a runs-table of something else\n")
    with pytest.raises(MbrlError) as err:
        _check_out(config, True)
    assert "\n" not in str(err.value)
    assert "is not a comparison to resume (no compare.json; it holds table.md)" in str(err.value)
