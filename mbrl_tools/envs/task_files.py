"""Task option files (the GTTP pose libraries) as artifacts record them, and how two records match.

A task records its options in its spec's config, and every log, model and run carries that
config, so that a `--resume` or a consumer can refuse an artifact made for another task. An
option that is a file is recorded so that the record means the same on any machine:

- a built-in file (the shipped pose libraries, `mbrl_tools/envs/data/<file>`) by its
  package-relative name, `mbrl_tools/envs/data/ant_poses.h5`, never by the absolute path of
  the checkout or install that made the artifact; another tree's copy only while its content
  is the built-in file's (an edited copy is a user's file);
- a user's file by its path as given;
- either with its content's sha256 beside it (`poses_sha256`).

Two configs match (`config_differences`) when their non-file options are equal and their
files have the same content: by the two hashes where both are recorded, else (artifacts
from before the hashes) by the file that the older record names today. An absolute path of
any checkout that ends in `mbrl_tools/envs/data/<file>` names the built-in file, so a run
made in one copy of the tree resumes from another, and a different pose file is refused.
"""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath
from typing import Any, Mapping

from mbrl_tools.core.artifacts import file_sha256

BUILTIN_DIR = Path(__file__).resolve().parent / "data"
BUILTIN_PREFIX = (
    "mbrl_tools/envs/data/"  # the built-in files' recorded names, relative to the package's parent
)
FILE_OPTIONS = ("poses",)  # task options whose file is recorded with its content hash
HASH_SUFFIX = "_sha256"

_HASHES: dict[tuple[str, int, int], str] = {}  # (resolved path, size, mtime_ns) -> sha256


def builtin_name(path: str | os.PathLike) -> str | None:
    """The recorded name of `path` when it is a built-in file, else None.

    Built-in: the file in this install's data folder (by any path that leads to it), or a
    path recorded elsewhere that ends in `mbrl_tools/envs/data/<file>` with <file> one of
    the shipped files (another checkout's copy of the same library)."""
    text = str(path)
    if not text:
        return None
    try:
        resolved = Path(text).resolve()
    except (OSError, RuntimeError):  # a symlink loop
        resolved = None
    if resolved is not None and resolved.parent == BUILTIN_DIR and resolved.is_file():
        return BUILTIN_PREFIX + resolved.name
    parts = PurePosixPath(text.replace(os.sep, "/")).parts
    if (
        tuple(parts[-4:-1]) == ("mbrl_tools", "envs", "data")
        and (BUILTIN_DIR / parts[-1]).is_file()
    ):
        return BUILTIN_PREFIX + parts[-1]
    return None


def resolve(value: str | os.PathLike) -> Path:
    """The file an option value names: the path itself when it exists, else the built-in
    file its recorded name stands for (so a recorded config reads as input anywhere)."""
    path = Path(value)
    if path.exists():
        return path
    name = builtin_name(value)
    return BUILTIN_DIR / name[len(BUILTIN_PREFIX) :] if name is not None else path


def content_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a file's content (memoised per path, size and modification time)."""
    resolved = Path(path).resolve()
    stat = resolved.stat()
    key = (str(resolved), stat.st_size, stat.st_mtime_ns)
    if key not in _HASHES:
        _HASHES[key] = file_sha256(resolved)
    return _HASHES[key]


def record(key: str, path: str | os.PathLike) -> dict[str, str]:
    """The config entries for option `key` naming file `path`: its name and its content hash.

    The built-in name only where the content is the built-in file's: a path that merely looks
    like one (another checkout's edited copy) keeps its own path, so that no record pairs the
    built-in name with another file's hash."""
    sha = content_sha256(resolve(path))
    name = builtin_name(path)
    if name is None or content_sha256(BUILTIN_DIR / name[len(BUILTIN_PREFIX) :]) != sha:
        name = str(path)
    return {key: name, key + HASH_SUFFIX: sha}


def _file_hash(config: Mapping[str, Any], key: str) -> str | None:
    """The recorded hash of option `key`, or (older records) the hash of the file it names today."""
    recorded = config.get(key + HASH_SUFFIX)
    if isinstance(recorded, str):
        return recorded
    value = config.get(key)
    if not isinstance(value, str):
        return None
    path = resolve(value)
    try:
        return content_sha256(path) if path.is_file() else None
    except OSError:
        return None


def _same_file(a: Mapping[str, Any], b: Mapping[str, Any], key: str) -> bool:
    if key not in a and key not in b:
        return True
    if (key in a) != (key in b):
        return False
    if isinstance(a.get(key + HASH_SUFFIX), str) and isinstance(b.get(key + HASH_SUFFIX), str):
        return a[key + HASH_SUFFIX] == b[key + HASH_SUFFIX]
    hash_a, hash_b = _file_hash(a, key), _file_hash(b, key)
    if hash_a is not None and hash_b is not None:
        return hash_a == hash_b
    return _name(a[key]) == _name(b[key])  # a file that cannot be read here: the names decide


def _name(value: Any) -> Any:
    return (builtin_name(value) or value) if isinstance(value, str) else value


def config_differences(
    recorded: Mapping[str, Any] | None, current: Mapping[str, Any] | None
) -> list[str]:
    """The option keys in which two task configs differ (an empty list: they match).

    File options (`FILE_OPTIONS`) compare by content, their hash entries only through
    them; every other option by equality."""
    a, b = dict(recorded or {}), dict(current or {})
    hashes = {k + HASH_SUFFIX for k in FILE_OPTIONS}
    differ = [k for k in FILE_OPTIONS if not _same_file(a, b, k)]
    for key in sorted((set(a) | set(b)) - set(FILE_OPTIONS) - hashes):
        if a.get(key) != b.get(key) or (key in a) != (key in b):
            differ.append(key)
    return differ
