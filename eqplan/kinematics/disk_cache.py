"""Compiled models kept on disk, so that a fresh process on an arm it has seen plans without compiling.

Every compiled model is a shared library built from C code that CasADi generates (see
:mod:`eqplan.kinematics.evaluate`).  Generating the code takes about a millisecond; compiling it takes
0.1-7 s.  The library is stored under a key that is the SHA-256 of everything its machine code
depends on:

* the generated C source itself (so the arm, its segments and joints, the scene's obstacle kinds,
  the kernels' shapes and CasADi's code generator all enter through the code they produce);
* the CasADi version;
* the compiler: its path and the first line of ``cc --version``;
* the compiler flags, and with ``-march=native`` the processor's model name (a library built for
  one processor may not run on another that shares the folder).

The same key therefore always names the same machine code; a different arm, scene or compiler gives
a different key, never a stale library.

Location: ``$EQPLAN_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/eqplan``, else ``~/.cache/eqplan``.
``EQPLAN_CACHE_DIR=off`` (or ``none``, ``0``) switches the cache off: every process compiles
afresh in its own temporary folder, as before.  ``eqplan cache`` shows the folder and its size;
``eqplan cache --clear`` removes it (so does deleting the folder: it is only a cache).

Concurrency: a library is compiled into a temporary file in the cache folder and renamed into place
(``os.replace``, atomic on one file system), so processes that share the folder never load a
half-written library; two that compile the same key at once both succeed and one rename wins.  A
cached library that cannot be loaded (damaged, or from another machine) is logged, removed and
compiled again.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import platform
import shutil
import subprocess
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

ENV = "EQPLAN_CACHE_DIR"
#: Values of ``EQPLAN_CACHE_DIR`` that switch the cache off.
OFF = {"off", "none", "0", "no", "false"}
#: Suffix of the cached libraries (the only files :func:`clear` removes besides temporaries).
SUFFIX = ".so"
#: Prefix of a library being compiled (renamed into place when complete).
TEMPORARY = ".tmp-"


def folder() -> Path | None:
    """The cache folder (not created here), or ``None`` when the cache is switched off."""
    value = os.environ.get(ENV)
    if value is not None:
        if value.strip().lower() in OFF or not value.strip():
            return None
        return Path(value).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "eqplan"


@functools.cache
def _compiler_identity(cc: str) -> str:
    """Path and first line of ``cc --version`` (empty when it cannot be run: the compile will say why)."""
    try:
        out = subprocess.run(
            [cc, "--version"], stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=30
        ).stdout
    except (OSError, subprocess.SubprocessError):
        out = ""
    first = out.splitlines()[0] if out else ""
    return f"{shutil.which(cc) or cc}\n{first}"


@functools.cache
def _processor() -> str:
    """The processor's model name (what ``-march=native`` compiles for)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.startswith("model name") or line.startswith("Processor"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def key(source: str, cc: str, flags: list[str]) -> str:
    """The cache key of the library compiled from ``source`` by ``cc`` with ``flags`` (hex SHA-256)."""
    h = hashlib.sha256()
    for part in (
        ca.__version__,
        platform.machine(),
        _compiler_identity(cc),
        " ".join(flags),
        _processor() if "-march=native" in flags else "",
        source,
    ):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def library(name: str, digest: str) -> Path | None:
    """Where the library of ``name`` under ``digest`` lives in the cache (``None``: cache off)."""
    root = folder()
    return None if root is None else root / f"{name}-{digest[:32]}{SUFFIX}"


def entries() -> list[Path]:
    """The cached libraries (empty when the cache is off or has no folder yet)."""
    root = folder()
    if root is None or not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if _is_model(p))


def _is_model(p: Path) -> bool:
    return p.suffix == SUFFIX and not p.name.startswith(TEMPORARY) and p.is_file()


def size() -> int:
    """Total bytes of the cached libraries."""
    return sum(p.stat().st_size for p in entries())


def clear() -> int:
    """Remove every cached library (and any temporary file left by a killed compile); returns how many
    libraries were removed.  Files in the folder that are not eqplan's are left alone."""
    root = folder()
    if root is None or not root.is_dir():
        return 0
    removed = 0
    for p in root.iterdir():
        model = _is_model(p)
        if model or (p.name.startswith(TEMPORARY) and p.is_file()):
            p.unlink(missing_ok=True)
            removed += model
    return removed
