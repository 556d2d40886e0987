"""The README a newcomer reads first, and the docs/ pages it links, kept true: the Python
example runs, the glossary comes before the words it defines, the contents links resolve,
and every `mbrl` command line in a bash block names a real command and real options."""

import io
import math
import re
import shlex
from contextlib import redirect_stdout
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DOCS = sorted((ROOT / "docs").glob("*.md"))


def _section(text: str, heading: str) -> str:
    start = text.index(heading)
    end = text.find("\n## ", start + 1)
    return text[start : end if end >= 0 else len(text)]


def test_the_python_example_runs_and_is_short():
    (block,) = re.findall(r"```python\n(.*?)```", _section(README, "## From Python"), re.S)
    assert len(block.splitlines()) <= 20
    out = io.StringIO()
    with redirect_stdout(out):
        exec(block, {})
    match = re.fullmatch(r"return over 20 steps: (-?[\d.]+)\n", out.getvalue())
    assert match and math.isfinite(float(match.group(1))), out.getvalue()


def test_the_glossary_comes_before_the_words_it_defines():
    glossary = README.index("## Words used here")
    table = _section(README, "## Words used here")
    for word in ("proposal", "τ", "GTTP", "SMC", "MPO", "amortized"):
        assert f"| {word}" in table, word
        assert README.index(word) > glossary, f"{word!r} is used before the glossary"
    for letter in ("S", "H"):  # as the budget's numbers: S 250, H 10
        assert f"| {letter} |" in table
        assert re.search(rf"\b{letter} \d", README).start() > glossary, letter


def _anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_the_contents_links_resolve_and_every_docs_page_is_linked():
    contents = README[README.index("**Contents**") : README.index("## Words used here")]
    anchors = {_anchor(h) for h in re.findall(r"^#{2,3} (.+)$", README, re.M)}
    links = re.findall(r"\]\(([^)]+)\)", contents)
    assert len(links) >= 8
    for link in links:
        if link.startswith("#"):
            assert link[1:] in anchors, link
        else:
            assert (ROOT / link).is_file(), link
    assert DOCS and all(f"(docs/{p.name})" in README for p in DOCS)
    images = re.findall(r"!\[[^\]]+\]\(([^)]+)\)", README)
    assert images and all((ROOT / image).is_file() for image in images), images
    for page in DOCS:  # and each page leads back
        assert "(../README.md)" in page.read_text(), page.name


def _command_lines(text: str) -> list[str]:
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #", 1)[0].strip()
            for part in re.split(r"&&|\|", line):
                part = part.strip()
                if part.startswith(("mbrl ", ".venv/bin/mbrl ")):
                    lines.append(part)
    return lines


def test_every_mbrl_command_line_names_a_real_command_and_its_options():

    from cli.main import COMMANDS, load_command

    checked = 0
    for name, text in [("README.md", README)] + [(f"docs/{p.name}", p.read_text()) for p in DOCS]:
        for line in _command_lines(text):
            words = shlex.split(line)[1:]
            command = load_command(words[0]) if words[0] in COMMANDS else None
            assert command is not None, f"{name}: {line}"
            words = words[1:]
            if hasattr(command, "commands"):  # a group: mbrl data info, mbrl poses build
                command = command.commands.get(words[0]) if words else None
                assert command is not None, f"{name}: {line}"
                words = words[1:]
            if "--" in words:  # transfer-compare passes what follows on to finetune
                words = words[: words.index("--")]
            known = {
                opt for p in command.params for opt in (*p.opts, *getattr(p, "secondary_opts", ()))
            }
            for word in words:
                option = word.split("=", 1)[0]
                if option.startswith("--"):
                    assert option in known, f"{name}: {option} is not an option of `{line}`"
            checked += 1
    assert checked >= 20


def test_the_first_run_is_the_point_mass_against_its_known_optimum(mbrl, tmp_path):
    """The README's minute-long first run, at one episode (its command, --out and --episodes
    replaced), and its optimum line: the planner's return lies below the optimum."""
    import json

    from mbrl_tools.envs.point.reach import known_optimum

    section = README[README.index("A first run in about a minute") : README.index("## From Python")]
    (block,) = re.findall(r"```bash\n(.*?)```", section, re.S)
    plan_eval, optimum = block.strip().splitlines()
    assert "35.90" in section and f"{known_optimum().best_return:.2f}" == "35.90"
    assert optimum.endswith('print(known_optimum().best_return)"')
    words = shlex.split(plan_eval)[1:]
    words[words.index("--out") + 1] = str(tmp_path / "point")
    words[words.index("--episodes") + 1] = "1"
    code, _, err = mbrl(*words)
    assert code == 0, err
    (row,) = json.loads((tmp_path / "point" / "results.json").read_text())["rows"]
    assert 20 < row["return"]["mean"] <= known_optimum().upper_bound
