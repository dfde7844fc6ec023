"""Content keys and the manifests that record them, under ``OUT/.vctlog/``.

A stage's **content key** is the sha256 of a canonical JSON document holding the stage's name,
the digest of the code that computes it (:func:`code_digest`), the settings of every section the
stage reads and its inputs: for ``ingest`` the source recording's sha256 and the digests of its
side inputs (a pair's ``meta.json``, …), for the others the content keys of the stages they read.
Keys chain, so a changed setting changes the key of its stage and of every stage downstream, and
of no other; an edited vctlog changes every key.

A **manifest** (``OUT/.vctlog/manifests/recordings/<stem>/<stage>.json`` for a recording's
stages, ``OUT/.vctlog/manifests/batch/<stage>.json`` for the batch's) records the key of the
outputs a stage last completed, each output's size and BLAKE3 digest, and the stage's small
"facts" (e.g. the recording's engine id) that later stages and the report use. The runner
writes a manifest only after every output of the stage is in place, so a manifest never
vouches for outputs that are not complete; a stage is done when its manifest holds the new key
and its outputs still exist with the recorded sizes and digests (a file changed in place, or
swapped for another of the same size, is redone).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import blake3

import vctlog
from vctlog.atomic import atomic_path
from vctlog.resources import SHIPPED, resource_dir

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


def code_files(package: Path) -> dict[str, Path]:
    """The files whose content makes up the code of the vctlog in ``package`` (its folder): every
    ``*.py`` under it and every file of the shipped folders, keyed by a path that does not
    depend on where vctlog is installed (``vctlog/…``, ``schemas/…``, ``pipelines/…``)."""
    files = {f"vctlog/{p.relative_to(package).as_posix()}": p for p in package.rglob("*.py")}
    for name in SHIPPED:
        root = resource_dir(name, package)
        files.update({f"{name}/{p.relative_to(root).as_posix()}": p for p in root.rglob("*") if p.is_file()})
    return files


def tree_digest(files: Mapping[str, Path]) -> str:
    """sha256 (hex) over ``files`` (name → path): each name with the sha256 of its bytes, in
    name order, so that an edit, a new file or a rename each change it."""
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode("utf-8") + b"\0")
        digest.update(hashlib.sha256(files[name].read_bytes()).digest())
    return digest.hexdigest()


@functools.cache
def code_digest() -> str:
    """The digest of this process's vctlog (:func:`code_files`), computed once per process
    (~100 files, a few ms). It replaces the version in the keys: an editable install keeps its
    version through every edit, and an upgrade that changes a stage must redo its outputs."""
    return tree_digest(code_files(Path(vctlog.__file__).resolve().parent))


def content_key(stage: str, settings: Mapping[str, Any], inputs: Mapping[str, Any]) -> str:
    """The content key (hex sha256) of ``stage`` run with ``settings`` (section → settings
    object) on ``inputs`` (name → source digest or upstream key, or JSON-able data)."""
    doc = {"stage": stage, "code": code_digest(), "settings": canonical(settings),
           "inputs": canonical(inputs)}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def file_blake3(path: Path) -> str:
    """BLAKE3 (hex) of the file's bytes. BLAKE3 rather than sha256: outputs run to ~250 MB per
    recorded hour, and checking them all costs a re-run 0.1-0.3 s per recorded hour with BLAKE3
    against 0.4-0.65 s with sha256 (``benchmarks/bench_verify.py``, on 2 shared cores)."""
    return blake3.blake3().update_mmap(path).hexdigest()


@dataclass(frozen=True)
class Output:
    """One output as its stage left it: size in bytes and BLAKE3 digest (hex)."""

    size: int
    blake3: str

    @classmethod
    def of(cls, path: Path) -> Output:
        return cls(path.stat().st_size, file_blake3(path))


@dataclass(frozen=True)
class Verdict:
    """Whether a stage is done: its manifest when it is, and the outputs (relative to OUT) that
    its manifest vouched for but that changed since (to be named when they are redone)."""

    manifest: Manifest | None
    changed: tuple[str, ...] = ()


@dataclass(frozen=True)
class Manifest:
    """What one completed stage left: its key, its outputs (path relative to OUT → what was
    written), facts."""

    stage: str
    key: str
    outputs: Mapping[str, Output]
    facts: Mapping[str, Any]

    def changed(self, out: Path) -> tuple[str, ...]:
        """The recorded outputs that are no longer what was written (another size or digest);
        a missing one is not among them (see :meth:`intact`)."""
        changed = []
        for rel, written in self.outputs.items():
            path = out / rel
            try:
                if path.stat().st_size != written.size or file_blake3(path) != written.blake3:
                    changed.append(rel)
            except OSError:
                if path.exists() or path.is_symlink():
                    changed.append(rel)  # there but unreadable: a folder, say
        return tuple(changed)

    def missing(self, out: Path) -> tuple[str, ...]:
        return tuple(rel for rel in self.outputs if not (out / rel).exists())

    def verdict(self, out: Path) -> Verdict:
        """This manifest when every output is in place as written, else why not."""
        changed = self.changed(out)
        return Verdict(None if changed or self.missing(out) else self, changed)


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

    def stems(self) -> list[str]:
        """Every recording with a manifest folder, sorted."""
        folder = self.root / "recordings"
        return sorted(p.name for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []

    def load(self, stage: str, stem: str | None) -> Manifest | None:
        """The manifest of ``stage`` (see :meth:`path`), or None when absent or unreadable (a
        manifest of a vctlog that recorded sizes only is unreadable: its stage is redone)."""
        try:
            doc = json.loads(self.path(stage, stem).read_text(encoding="utf-8"))
            outputs = {str(rel): Output(int(o["size"]), str(o["blake3"])) for rel, o in doc["outputs"].items()}
            return Manifest(stage=doc["stage"], key=doc["key"], outputs=outputs, facts=doc.get("facts", {}))
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return None

    def verdict(self, stage: str, stem: str | None, key: str, outputs: Iterable[str] = ()) -> Verdict:
        """Whether ``stage`` is already done with ``key``: its outputs in place as written, and
        among them every one of ``outputs`` (paths relative to OUT: a manifest from a vctlog
        whose stage wrote fewer files does not count)."""
        manifest = self.load(stage, stem)
        if manifest is None or manifest.key != key:
            return Verdict(None)
        verdict = manifest.verdict(self.out)
        if any(o not in manifest.outputs for o in outputs):
            return Verdict(None, verdict.changed)
        return verdict

    def save(self, manifest: Manifest, stem: str | None) -> None:
        doc = {"stage": manifest.stage, "key": manifest.key, "vctlog": vctlog.__version__,
               "code": code_digest(), "outputs": canonical(manifest.outputs),
               "facts": canonical(manifest.facts)}
        with atomic_path(self.path(manifest.stage, stem)) as tmp:
            tmp.write_text(json.dumps(doc, indent=1, sort_keys=True), encoding="utf-8")
