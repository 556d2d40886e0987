"""README "How to extend": every file and symbol it names exists, so the recipes stay true."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _section() -> str:
    text = (ROOT / "README.md").read_text()
    start = text.index("## How to extend")
    return text[start : text.index("\n## ", start + 1)]


def test_every_named_file_and_symbol_exists():
    named = re.findall(
        r"`((?:mbrl_tools|tests|cli|envs|planners|stages)/[\w/<>.]+|pyproject\.toml)(?::(\w+))?`",
        _section(),
    )
    assert len(named) > 10
    missing = []
    for path, symbol in named:
        if "<" in path:  # a placeholder (<embodiment>, <name>)
            continue
        full = (
            ROOT / path
            if path.split("/")[0] in ("mbrl_tools", "tests", "cli") or path == "pyproject.toml"
            else ROOT / "mbrl_tools" / path
        )
        if not full.exists():
            missing.append(path)
        elif symbol and not re.search(
            rf"^{symbol}\b|^\w.*\b{symbol}\s*[:=]", full.read_text(), re.M
        ):
            missing.append(f"{path}:{symbol}")
    assert not missing, f"README 'How to extend' names what is not there: {missing}"
