"""Optional dependencies: what each extra installs and enables, and the one way a missing one is raised.

The core (``pip install meshlab-motion``) compresses, decompresses, inspects and validates OBJ, PLY and
OFF frame folders and point caches, writes reports with their plots and GIF/PNG images; each extra
below adds a job or a format. The table is the one place that knows them: ``pyproject.toml``'s
``[project.optional-dependencies]`` lists the same packages (``tests/test_extras.py`` compares them),
``meshlab-motion formats`` prints which are installed, and :func:`require` raises
``errors.MissingDependencyError`` naming the extra, before the job's work.

Why these are extras and not core (measured: ``benchmarks/results/dependencies.md``): each weighs tens
to hundreds of MB installed, takes up to seconds to import, and serves one job or one format.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from types import ModuleType

from .errors import MissingDependencyError

__all__ = ["EXTRAS", "Extra", "check", "extra_of", "installed", "require"]


@dataclass(frozen=True)
class Extra:
    """One extra: ``pip install 'meshlab-motion[name]'``.

    Attributes
    ----------
    name : str
    requirements : tuple of str
        Its requirement specifiers, as in ``pyproject.toml``.
    modules : tuple of str
        The top-level modules it provides (what :func:`require` imports), one per requirement.
    enables : str
        What it adds, in a few words (``meshlab-motion formats`` prints it).
    """

    name: str
    requirements: tuple
    modules: tuple
    enables: str

    @property
    def packages(self) -> tuple:
        """The distributions' names (the requirements without their versions)."""
        return tuple(_distribution(r) for r in self.requirements)


def _distribution(requirement: str) -> str:
    for sep in "<>=!~[; ":
        requirement = requirement.split(sep)[0]
    return requirement


EXTRAS: dict[str, Extra] = {
    e.name: e
    for e in (
        Extra("meshlab", ("pymeshlab>=2023.12",), ("pymeshlab",),
              "MeshLab's filters: filters/*.py, MeshSets and .mlp projects, OFF variants (binary, 4OFF)"),
        Extra("render", ("open3d>=0.18,<0.21",), ("open3d",),
              "`view` (open3d window) and `render` (headless images, GIF)"),
        Extra("mp4", ("imageio-ffmpeg>=0.4.9",), ("imageio_ffmpeg",),
              "MP4 output of `render` and of the window"),
        Extra("usd", ("usd-core>=24.0",), ("pxr",), "USD .usd .usda .usdc"),
        Extra("gltf", ("pygltflib>=1.16",), ("pygltflib",), "glTF .glb .gltf"),
        Extra("alembic", ("alembic3d>=1.8.12",), ("alembic3d",), "Alembic .abc"),
        Extra("dask", ("dask[distributed]>=2024.1",), ("distributed",),
              "--scheduler: fragments coded on a Dask cluster"),
        Extra("gui", ("polyscope>=2.3,<3",), ("polyscope",), "`gui`, the interactive window"),
    )
}

#: the package a module is installed by, for the messages (``pxr`` -> ``usd-core``)
_PACKAGE = {
    m: _distribution(r) for e in EXTRAS.values() for m, r in zip(e.modules, e.requirements, strict=True)
}


def extra_of(module: str) -> Extra:
    """The extra that installs ``module`` (a top-level name, or a submodule of one)."""
    top = module.split(".")[0]
    for e in EXTRAS.values():
        if top in e.modules:
            return e
    raise KeyError(f"{module} is not the module of an extra (see extras.EXTRAS)")


def installed(module: str) -> bool:
    """Whether ``module`` can be imported (found on the path; nothing is imported)."""
    try:
        return importlib.util.find_spec(module.split(".")[0]) is not None
    except (ImportError, ValueError):
        return False


def check(module: str, what: str) -> None:
    """:func:`require` without importing: a job checks what it will need before its work (open3d takes
    seconds to import, and the renderer imports it in its own process)."""
    extra = extra_of(module)
    if not installed(module):
        raise MissingDependencyError(what, _PACKAGE[module.split(".")[0]], extra.name)


def require(module: str, what: str, *, hint: str | None = None) -> ModuleType:
    """``module`` imported, or ``MissingDependencyError`` naming the job (``what``), the package and the
    extra that installs it (one line: ``"render needs the optional package open3d: pip install
    'meshlab-motion[render]'"``; ``hint``: another way, said after it). ``module`` must belong to an
    extra of :data:`EXTRAS`."""
    extra = extra_of(module)
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingDependencyError(what, _PACKAGE[module.split(".")[0]], extra.name, hint) from None
