"""Controllers: one file per variant, each a `base.Controller` registered by name.

A fifth controller is one new file here that subclasses `Controller` and decorates itself
with `@register("name")`; `load_variants` finds it, `gcs land --controller name` flies it.
"""
from __future__ import annotations

import ast
import importlib
import pkgutil
from pathlib import Path

from .base import REGISTRY


def load_variants() -> dict:
    """Import every module of this package so that each variant registers itself."""
    for m in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{m.name}")
    return REGISTRY


def variant_names() -> list[str]:
    """The variants' names, sorted as the autopilot numbers them (CTRL_VARIANT), read from the
    modules' `@register("name")` decorators without importing the modules: a ground station
    needs the names, not the controllers and their compiled kernels (numba's import and its
    teardown at exit cost a process ~1 s)."""
    names = []
    for m in pkgutil.iter_modules(__path__):
        tree = ast.parse(Path(__path__[0], f"{m.name}.py").read_text())
        for node in ast.walk(tree):
            for dec in getattr(node, "decorator_list", ()):
                if (isinstance(dec, ast.Call) and isinstance(dec.func, ast.Name)
                        and dec.func.id == "register" and dec.args
                        and isinstance(dec.args[0], ast.Constant)):
                    names.append(dec.args[0].value)
    return sorted(names)
