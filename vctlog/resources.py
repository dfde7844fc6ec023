"""Where the files that ship with vctlog (schemas/, pipelines/) are found.

In a wheel they are copied into the package; in a source checkout (editable install,
tests) they sit at the repository root beside the package.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def resource_dir(name: str) -> Path:
    """The shipped folder ``name`` (``"schemas"`` or ``"pipelines"``)."""
    for candidate in (_PACKAGE / name, _PACKAGE.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"vctlog installation is missing its {name}/ folder")
