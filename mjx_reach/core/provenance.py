"""Which code produced a result: the git commit, whether the tree was clean, and a digest
of the package's own source files (JAX-free, so reading results never needs JAX).

Same spec and seed give bitwise-identical results only under the same code (a change of
XLA fusion alone moves the rounding), so the manifest records the code of every sweep
invocation, every batch records the code it ran with, and ``--resume`` under other code
is refused unless the user asks for the mix (docs/model.md; issue 22).
"""

from __future__ import annotations

import functools
import hashlib
import subprocess
from pathlib import Path, PurePosixPath

PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # mjx_reach/, the room above core/


@functools.cache
def source_digest() -> str:
    """sha256 over the package's Python sources and assets (path and bytes of each), the
    identity of the code that runs, with or without git."""
    files = sorted(
        PurePosixPath(p.relative_to(PACKAGE_ROOT).as_posix())
        for p in PACKAGE_ROOT.rglob("*")
        if p.is_file() and p.suffix in (".py", ".xml") and "__pycache__" not in p.parts
    )
    return _digest_files([(str(p), (PACKAGE_ROOT / p).read_bytes()) for p in files])


def _digest_files(files: list[tuple[str, bytes]]) -> str:
    digest = hashlib.sha256()
    for relative, data in files:
        digest.update(relative.encode() + b"\0")
        digest.update(data + b"\0")
    return digest.hexdigest()


@functools.cache
def commit_source_digest(commit: str, root: str | None = None) -> str | None:
    """:func:`source_digest` of the package as committed at ``commit`` (read from git, not
    the working tree); ``None`` where git or the commit is not there. A sweep whose tree
    was dirty only outside the package (its docs, say) ran this code when its manifest's
    ``source_digest`` equals it."""
    top = Path(root) if root else PACKAGE_ROOT.parent
    name = PACKAGE_ROOT.name

    def git(*args: str) -> bytes:
        done = subprocess.run(["git", "-C", str(top), *args], capture_output=True, timeout=60)
        if done.returncode != 0:
            raise OSError(done.stderr.decode().strip())
        return done.stdout

    try:
        listed = git("ls-tree", "-r", "--name-only", "-z", commit, "--", name).split(b"\0")
        paths = sorted(
            p
            for p in (PurePosixPath(x.decode()) for x in listed if x)
            if p.suffix in (".py", ".xml") and "__pycache__" not in p.parts
        )
        files = [(str(p.relative_to(name)), git("show", f"{commit}:{p}")) for p in paths]
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    return _digest_files(files) if files else None


def package_as_committed(code: dict) -> bool:
    """Whether a :func:`code_version` record (a manifest's ``environment.code``) ran its
    commit's package to the byte: a clean tree, or one changed only outside the package
    (its docs), by the source digest."""
    if code.get("dirty") is False:
        return True
    digest, commit = code.get("source_digest"), code.get("commit")
    return bool(digest and commit) and digest == commit_source_digest(str(commit))


def code_version() -> dict:
    """``{"commit", "dirty", "source_digest"}`` of the running package; ``commit`` and
    ``dirty`` are ``None`` when it does not run from a git checkout of itself."""
    root = PACKAGE_ROOT.parent

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10
        )
        if done.returncode != 0:
            raise OSError(done.stderr.strip())
        return done.stdout.strip()

    out = {"commit": None, "dirty": None, "source_digest": source_digest()}
    try:
        if Path(git("rev-parse", "--show-toplevel")).resolve() != root:
            raise OSError("the package is not at the top of this repository")
        out["commit"] = git("rev-parse", "HEAD")
        out["dirty"] = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def same_code(a: dict | None, b: dict | None) -> bool:
    """Whether two :func:`code_version` records describe the same code: the same source
    digest where both have one, else the same commit and both trees clean."""
    a, b = a or {}, b or {}
    if a.get("source_digest") and b.get("source_digest"):
        return a["source_digest"] == b["source_digest"]
    return (
        a.get("commit") is not None
        and a.get("commit") == b.get("commit")
        and a.get("dirty") is False
        and b.get("dirty") is False
    )


def describe(code: dict | None) -> str:
    """``"6b81cb4e0a1f (clean)"``, ``"6b81cb4e0a1f + local changes (source 3fa2...)"``, or
    ``"unknown code"``: how a one-line message names a version."""
    code = code or {}
    commit = code.get("commit")
    digest = (code.get("source_digest") or "")[:10]
    if commit is None:
        return f"source {digest}" if digest else "unknown code"
    if code.get("dirty"):
        if package_as_committed(code):
            return f"{commit[:12]} (package as committed; other files changed)"
        return f"{commit[:12]} + local changes (source {digest})"
    return f"{commit[:12]} (clean)"
