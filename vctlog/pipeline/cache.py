"""Content keys and the manifests that record them, under ``OUT/.vctlog/``.

A stage's **content key** is the sha256 of a canonical JSON document holding the stage's name,
the vctlog version, the settings of every section the stage reads and its inputs: the source
recording's sha256 for ``ingest``, the content keys of the stages it reads for the others. Keys
chain, so a changed setting changes the key of its stage and of every stage downstream, and of
no other.

A **manifest** (``OUT/.vctlog/manifests/recordings/<stem>/<stage>.json`` for a recording's
stages, ``OUT/.vctlog/manifests/batch/<stage>.json`` for the batch's) records the key of the
outputs a stage last completed, their sizes, and the stage's small "facts" (e.g. the
recording's engine id) that later stages and the report use. The runner
writes a manifest only after every output of the stage is in place, so a manifest never
vouches for outputs that are not complete; a stage is done when its manifest holds the new key
and its outputs still exist with the recorded sizes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import vctlog
from vctlog.atomic import atomic_path

STATE_DIR = ".vctlog"
"""Bookkeeping folder inside OUT (hidden: it is not part of the contract's layout)."""


def canonical(value: Any) -> Any:
    """``value`` as plain JSON data: dataclasses as dicts, tuples as lists, paths as strings."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def content_key(stage: str, settings: Mapping[str, Any], inputs: Mapping[str, Any]) -> str:
    """The content key (hex sha256) of ``stage`` run with ``settings`` (section → settings
    object) on ``inputs`` (name → source digest or upstream key, or JSON-able data)."""
    doc = {"stage": stage, "vctlog": vctlog.__version__, "settings": canonical(settings),
           "inputs": canonical(inputs)}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class Manifest:
    """What one completed stage left: its key, its outputs (path relative to OUT → bytes), facts."""

    stage: str
    key: str
    outputs: Mapping[str, int]
    facts: Mapping[str, Any]

    def outputs_intact(self, out: Path) -> bool:
        """Every recorded output still exists with its recorded size."""
        for rel, size in self.outputs.items():
            try:
                if (out / rel).stat().st_size != size:
                    return False
            except OSError:
                return False
        return True


class ManifestStore:
    """The manifests of one output folder ``out``."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.root = self.out / STATE_DIR / "manifests"

    def path(self, stage: str, stem: str | None) -> Path:
        """Manifest of ``stage`` for the recording ``stem``, or of the batch stage when None."""
        if stem is None:
            return self.root / "batch" / f"{stage}.json"
        return self.root / "recordings" / stem / f"{stage}.json"

    def load(self, stage: str, stem: str | None) -> Manifest | None:
        """The manifest of ``stage`` (see :meth:`path`), or None when absent or unreadable."""
        try:
            doc = json.loads(self.path(stage, stem).read_text(encoding="utf-8"))
            return Manifest(stage=doc["stage"], key=doc["key"], outputs=dict(doc["outputs"]),
                            facts=doc.get("facts", {}))
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def done(self, stage: str, stem: str | None, key: str, outputs: Iterable[str] = ()) -> Manifest | None:
        """The manifest when ``stage`` is already done with ``key``, its outputs intact and
        among them every one of ``outputs`` (paths relative to OUT: a manifest from a vctlog
        whose stage wrote fewer files does not count), else None."""
        manifest = self.load(stage, stem)
        if (manifest is None or manifest.key != key or not manifest.outputs_intact(self.out)
                or any(o not in manifest.outputs for o in outputs)):
            return None
        return manifest

    def save(self, manifest: Manifest, stem: str | None) -> None:
        doc = {"stage": manifest.stage, "key": manifest.key, "vctlog": vctlog.__version__,
               "outputs": dict(manifest.outputs), "facts": canonical(manifest.facts)}
        with atomic_path(self.path(manifest.stage, stem)) as tmp:
            tmp.write_text(json.dumps(doc, indent=1, sort_keys=True), encoding="utf-8")
