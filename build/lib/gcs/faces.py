"""Lazy package faces (PEP 562): a package's public names load on first use.

``__getattr__ = lazy_face(__name__, {"Name": "package.module", ...})`` in a package's
``__init__`` serves each name from the module that defines it, imported only when the name is
first read (and then kept in the package's namespace); a name that is itself the module
(``{"module": "package.module"}``) is served as the module.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any


def lazy_face(package: str, module_of: Mapping[str, str]) -> Callable[[str], Any]:
    """The module ``__getattr__`` of ``package`` serving the names of ``module_of``."""
    namespace = sys.modules[package].__dict__

    def __getattr__(name: str) -> Any:
        module = module_of.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        loaded = importlib.import_module(module)
        value = loaded if module == f"{package}.{name}" else getattr(loaded, name)
        namespace[name] = value
        return value

    return __getattr__
