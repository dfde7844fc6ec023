"""Where the files that ship with vctlog (schemas/, pipelines/) are found.

In a wheel they are copied into the package; in a source checkout (editable install,
tests) they sit at the repository root beside the package.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent

SHIPPED = ("schemas", "pipelines")
"""The folders that ship with the package."""


def resource_dir(name: str, package: Path = _PACKAGE) -> Path:
    """The shipped folder ``name`` (one of :data:`SHIPPED`) of the vctlog in ``package`` (its
    folder; this one by default)."""
    for candidate in (package / name, package.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"vctlog installation is missing its {name}/ folder")
