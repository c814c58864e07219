"""The README's tour runs as written: every command of its ``sh`` blocks, in order, in a
fresh folder (with the repository's templates/ and procedures/ beside it, as at the repository
root), each exiting 0. A README example that stops working fails here."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def tour_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    tour = text[text.index("## Tour of the commands"):text.index("\n## ", text.index("## Tour of the commands") + 5)]
    commands = []
    for block in re.findall(r"```sh\n(.*?)```", tour, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"\s+#\s.*$", "", line).strip()   # the trailing comment
            if line:
                commands.append(line)
    return commands


def test_the_tour_has_the_signing_steps():
    cmds = tour_commands()
    assert any(c.startswith("fieldcal keys new --id qa-lee") for c in cmds)
    assert any(c.startswith("fieldcal sign ") and "--campaign" in c for c in cmds)
    assert cmds.index(next(c for c in cmds if c.startswith("fieldcal keys export"))) > \
        cmds.index(next(c for c in cmds if "--id qa-lee" in c))


@pytest.mark.skipif(sys.platform == "win32", reason="the tour is a POSIX shell session")
def test_readme_tour_runs_as_written(tmp_path):
    exe = Path(sys.executable).parent / "fieldcal"
    if not exe.exists() and shutil.which("fieldcal") is None:
        pytest.skip("the fieldcal console script is not installed")
    for name in ("templates", "procedures"):
        (tmp_path / name).symlink_to(ROOT / name)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
           "XDG_CONFIG_HOME": str(tmp_path / "config"), "FIELDCAL_PASSPHRASE": "correct horse battery staple",
           "FIELDCAL_CRASH_DIR": str(tmp_path), "NO_COLOR": "1", "COLUMNS": "80"}
    for cmd in tour_commands():
        p = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, env=env, capture_output=True, text=True,
                           stdin=subprocess.DEVNULL)
        assert p.returncode == 0, (f"README command failed ({p.returncode}): {cmd}\n{p.stdout[-2000:]}\n"
                                   f"{p.stderr[-2000:]}")
        if cmd.startswith("fieldcal verify"):
            assert "NOT VALID" not in p.stdout and ": VALID" in p.stdout
    assert (tmp_path / "hull3.xlsx.sig.json").is_file()
