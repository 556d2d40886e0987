"""What the picture and deployment stages share: optional extras, --out checks, sidecars.

Plots, videos and exported policies are files that cannot hold a JSON header of their
own, so each gets a sidecar `F.json` beside `F` (e.g. `curves.png.json`) with the
artifact metadata of `mbrl_tools.core.artifacts.make_metadata`: the command that made it and
its parents with their sha256. `mbrl report` reads these sidecars for its lineage.
"""

from __future__ import annotations

import importlib
import json
import re
from pathlib import Path
from types import ModuleType
from typing import Any

from mbrl_tools.core.artifacts import parent_record
from mbrl_tools.core.errors import MbrlError

EXTRAS = {"plot": "matplotlib", "video": "av and pillow", "export": "onnx and onnxruntime"}


def require(module: str, extra: str, what: str) -> ModuleType:
    """Import `module`, or refuse in one line naming the extra that provides it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MbrlError(f"{what} needs {EXTRAS[extra]}: pip install 'mbrl-tools[{extra}]'") from None


def sidecar_path(path: str | Path) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".json")


def check_out(path: str | Path, force: bool) -> Path:
    """Refuse to overwrite an existing output (or its sidecar) unless --force."""
    path = Path(path)
    for p in (path, sidecar_path(path)):
        if p.exists() and not force:
            raise MbrlError(f"{p} exists; pass --force to overwrite it")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def write_sidecar(path: str | Path, metadata: dict[str, Any]) -> Path:
    side = sidecar_path(path)
    side.write_text(json.dumps(metadata, indent=2, allow_nan=False))
    return side


def read_sidecar(path: str | Path) -> dict[str, Any] | None:
    side = sidecar_path(path)
    if not side.exists():
        return None
    try:
        return json.loads(side.read_text())
    except json.JSONDecodeError:
        raise MbrlError(f"{side}: not valid JSON") from None


def spec_parents(policy_spec: str) -> list[dict[str, Any]]:
    """Parent records of the files a policy spec names (checkpoints, run directories)."""
    parents = []
    for token in re.split(r"[:,=]", policy_spec):
        path = Path(token)
        if token and path.is_file():
            parents.append(parent_record(path, "checkpoint"))
        elif token and path.is_dir() and (path / "policy.pt").is_file():
            parents.append(parent_record(path / "policy.pt", "policy"))
    return parents
