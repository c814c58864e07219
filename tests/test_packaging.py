"""procedures/ and templates/ ship inside the wheel and are found by the installed package."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def shipped_files(kind):
    return sorted(p.relative_to(ROOT / kind).as_posix() for p in (ROOT / kind).rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "__pycache__", "*.egg-info",
                                                             ".hypothesis", ".pytest_cache", "build", "dist"))
    wheels = tmp / "wheels"
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(src)],
                         capture_output=True, text=True, timeout=600)
    if res.returncode != 0:
        if "No matching distribution" in res.stderr or "Could not find a version" in res.stderr:
            pytest.skip("hatchling is not reachable to build the wheel: " + res.stderr[-300:])
        pytest.fail(res.stderr)
    (wheel,) = wheels.glob("fieldcal-*.whl")
    target = tmp / "site"
    res = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                          str(wheel)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    return target


def test_wheel_carries_procedures_and_templates(installed, tmp_path):
    code = (
        "import fieldcal, sys\nfrom fieldcal.resources import data_dir\n"
        "print(fieldcal.__file__)\n"
        "for k in ('procedures', 'templates'):\n"
        "    d = data_dir(k)\n"
        "    print(k, d, sorted(p.relative_to(d).as_posix() for p in d.rglob('*') if p.is_file()))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(installed))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith(str(installed))  # the installed copy, not the source tree
    for line, kind in zip(lines[1:], ("procedures", "templates")):
        name, folder, listing = line.split(" ", 2)
        assert folder.startswith(str(installed)) and "_data" in folder
        assert eval(listing) == shipped_files(kind)
    res = subprocess.run([sys.executable, "-m", "fieldcal", "--version"], capture_output=True, text=True, cwd=tmp_path,
                         env=env, timeout=60)
    assert res.returncode == 0 and res.stdout.startswith("fieldcal ")
