"""``make demo``'s closing lines: commands that work when pasted into the user's shell."""

from __future__ import annotations

import shlex
from pathlib import Path

from vctlog import demo


def _fake_night(out: Path, names: list[str]) -> None:
    for name in names:
        (out / name).mkdir(parents=True)
        (out / name / f"{name}.rrd").touch()
    (out / "report.html").write_text("<html></html>")


def test_the_printed_view_commands_are_quoted_and_runnable(tmp_path, monkeypatch, capsys):
    out = tmp_path / "my out"
    venv = tmp_path / "venv" / "bin"
    venv.mkdir(parents=True)
    (venv / "vctlog").touch()
    # a virtualenv nobody activated: vctlog is not on PATH, but next to the running Python
    monkeypatch.setattr(demo.shutil, "which", lambda name: None)
    monkeypatch.setattr(demo.sys, "executable", str(venv / "python"))
    monkeypatch.setattr(demo, "run_nightly", lambda inbox, o, workers: _fake_night(o, ["it's", "-rf"]) or 0)
    assert demo.main([str(out)]) == 0
    lines = [line.strip() for line in capsys.readouterr().out.splitlines() if " view " in line and "PATH" not in line]
    assert [shlex.split(line) for line in lines] == [
        [str(venv / "vctlog"), "view", str(out / name / f"{name}.rrd")] for name in ("-rf", "it's")]


def test_vctlog_on_path_is_named_plainly(monkeypatch):
    monkeypatch.setattr(demo.shutil, "which", lambda name: "/somewhere/vctlog")
    assert demo.vctlog_command() == "vctlog"
