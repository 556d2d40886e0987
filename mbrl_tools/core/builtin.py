"""Built-in checkpoints by name: `builtin:ant-walk`, `builtin:ant-walk/proposal-forward`, ...

The checkpoints shipped with the toolkit (`checkpoints/<set>/<file>.pt` in a checkout,
package data `mbrl_tools/checkpoints/<set>/<file>.pt` in a wheel) are named

    builtin:<set>/<file stem>     every shipped file, e.g. builtin:ant-walk/proposal-forward
    builtin:<set>                 the set's dynamics model, <set>/model.pt (builtin:ant-walk)

so that the quick start's `--model` and `--proposal` work from any directory and from a
wheel install, where the repository's `checkpoints/` folder is not there. The CLI expands
these names in its arguments before any command runs (`expand_args`: an option value, or
a value inside a spec string such as `planner:smc,model=builtin:ant-walk` or
`checkpoint:builtin:ant-walk/proposal-forward`), so every command that takes a checkpoint
path takes a name, and artifacts record the real file with its sha256 (the recorded
command keeps the name). Library callers pass names to `resolve` (`load_checkpoint` does).

This module only touches the file system: no torch, so the CLI can call it at start-up.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from mbrl_tools.core.errors import MbrlError

PREFIX = "builtin:"
_NAME = re.compile(
    r"(?<![\w./-])builtin:([\w.-]*(?:/[\w.-]+)?)"
)  # the name ends at ',', '=' or the end


@dataclass(frozen=True)
class Builtin:
    """One shipped checkpoint: its name (with `builtin:`), its file and its size in bytes."""

    name: str
    path: Path
    size: int


def root() -> Path | None:
    """The folder holding the shipped checkpoint sets, or None when this install has none.

    A wheel install carries them as package data beside the code (`mbrl_tools/checkpoints`);
    a checkout (editable install or source tree) has the repository's `checkpoints/` folder
    next to the package, recognised by the project's pyproject.toml beside it (so an
    unrelated `checkpoints` folder in site-packages is never taken).
    """
    package = Path(__file__).resolve().parents[1]  # .../mbrl_tools
    installed = package / "checkpoints"
    if installed.is_dir():
        return installed
    checkout = package.parent
    if (checkout / "pyproject.toml").is_file() and (checkout / "checkpoints").is_dir():
        return checkout / "checkpoints"
    return None


def available() -> list[Builtin]:
    """Every shipped checkpoint, sets in name order and each set's model first.

    A set's model is listed under the set's own name (`builtin:ant-walk`), the other files
    under `builtin:<set>/<stem>`.
    """
    base = root()
    if base is None:
        return []
    found: list[Builtin] = []
    for folder in sorted(p for p in base.iterdir() if p.is_dir()):
        files = sorted(folder.glob("*.pt"), key=lambda p: (p.stem != "model", p.stem))
        for file in files:
            name = (
                f"{PREFIX}{folder.name}"
                if file.stem == "model"
                else f"{PREFIX}{folder.name}/{file.stem}"
            )
            found.append(Builtin(name, file, file.stat().st_size))
    return found


def is_builtin(text: str | os.PathLike) -> bool:
    """Whether `text` names a built-in checkpoint (starts with `builtin:`)."""
    return str(text).startswith(PREFIX)


def resolve(text: str | os.PathLike) -> str:
    """The file of a `builtin:` name; any other text is returned unchanged.

    `builtin:<set>/model` is accepted for `builtin:<set>`. An unknown name raises one line
    that lists the known ones.
    """
    text = str(text)
    if not is_builtin(text):
        return text
    name = text[: -len("/model")] if text.endswith("/model") else text
    known = available()
    for entry in known:
        if entry.name == name:
            return str(entry.path)
    listed = (
        ", ".join(e.name for e in known) if known else "none (this install ships no checkpoints)"
    )
    raise MbrlError(f"unknown built-in checkpoint {text!r}; known: {listed}")


def expand(text: str) -> str:
    """`text` with every `builtin:` name in it replaced by its file (see the module docstring)."""
    if PREFIX not in text:
        return text
    return _NAME.sub(lambda m: resolve(m.group(0)), text)


def expand_args(args: list[str]) -> list[str]:
    """Command-line arguments with their `builtin:` names expanded (`expand` on each).

    The value of `--out` is left as it is: a shipped file is never a command's output.
    """
    out = []
    for i, arg in enumerate(args):
        is_output = arg.startswith("--out=") or (i > 0 and args[i - 1] == "--out")
        out.append(arg if is_output else expand(arg))
    return out
