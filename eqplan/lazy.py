"""Names of a package imported on first use (PEP 562): ``import eqplan`` and a problem file's loading stay
quick, and the heavy imports (CasADi, toppra and its plotting) happen where they are needed."""

from __future__ import annotations

import importlib


def lazy_exports(package: str, exports: dict[str, str], namespace: dict, submodules: bool = False):
    """``(__getattr__, __dir__)`` for the package ``package`` whose names ``exports`` (``{name: module}``,
    relative to the package) load on first use into ``namespace`` (the package's globals).  With
    ``submodules``, another name is imported as the package's submodule of that name."""

    def __getattr__(name: str):
        if name not in exports:
            if submodules:  # a submodule (eqplan.cli, eqplan.results, ...), as after a full import
                try:
                    return importlib.import_module(f".{name}", package)
                except ModuleNotFoundError as exc:
                    if exc.name != f"{package}.{name}":
                        raise
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(importlib.import_module(exports[name], package), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
