import json
import os
import subprocess
import sys

import pytest

from fieldcal import __version__
from fieldcal.cli import app, main

HEAVY = ("numpy", "scipy", "openpyxl")


def run_py(code):
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)


@pytest.mark.parametrize("argv", [["--help"], ["--version"]])
def test_help_and_version_do_not_import_heavy_modules(argv):
    code = (
        "import sys\nfrom fieldcal.cli import main\n"
        f"rc = main({argv!r})\n"
        f"print('HEAVY=' + ','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    res = run_py(code)
    assert res.returncode == 0, res.stderr
    assert "HEAVY=\n" in res.stdout or res.stdout.rstrip().endswith("HEAVY=")


def test_core_does_not_load_cli_libraries():
    res = run_py("import sys, fieldcal.core.bestfit, fieldcal.core.frames, fieldcal.core.helmert\n"
                 "print([m for m in ('typer','rich','openpyxl','yaml') if m in sys.modules])")
    assert res.stdout.strip() == "[]", res.stdout + res.stderr


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"fieldcal {__version__}"


def test_every_command_help_ends_with_an_example(capsys):
    def walk(group, prefix):
        for cmd in group.registered_commands:
            yield prefix + [cmd.name or cmd.callback.__name__]
        for sub in group.registered_groups:
            yield from walk(sub.typer_instance, prefix + [sub.name])

    commands = [[]] + list(walk(app, []))
    groups = [[g.name] for g in app.registered_groups]
    commands += groups
    assert ["fit"] in commands and ["demo"] in commands
    for argv in commands:
        assert main(argv + ["--help"]) == 0
        text = capsys.readouterr().out.strip()
        last_paragraph = text.split("\n\n")[-1]
        assert last_paragraph.lstrip().startswith("Example: fieldcal"), argv


def test_usage_error_exit_2(capsys):
    assert main(["no-such-command"]) == 2
    assert main(["fit"]) == 2


def test_internal_error_goes_to_crash_log(monkeypatch, tmp_path, capsys):
    import fieldcal.app.fitting

    def boom(*a, **k):
        raise ZeroDivisionError("synthetic")

    monkeypatch.setattr(fieldcal.app.fitting, "fit_point_tables", boom)
    monkeypatch.setenv("FIELDCAL_CRASH_DIR", str(tmp_path))
    rc = main(["fit", "a.csv", "b.csv"])
    err = capsys.readouterr().err
    assert rc == 3
    assert "internal error: ZeroDivisionError: synthetic" in err and "Traceback" not in err
    logs = list(tmp_path.glob("fieldcal-crash-*.log"))
    assert len(logs) == 1 and "ZeroDivisionError" in logs[0].read_text()
    rc = main(["--debug", "fit", "a.csv", "b.csv"])
    assert rc == 3 and "Traceback" in capsys.readouterr().err


def test_demo_runs_all_five_procedures(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--json", "--seed", "6"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["seed"] == 6 and set(res["uncertainty"]) == set(res["fields"])
    # the seed's fixed round tolerances are stated with their risk beside the auto ones
    assert res["fixed_tolerance_risk"]["external-field:average-out"]["limit_mm"] == 0.05
    assert 0 <= res["risk"]["campaign_false_fail"] < 0.2
    assert res["outcome"] in ("pass", "warn")  # the seed hall: inner ERS lie outside the outer ERS hull
    assert set(res["fields"]) == {"external", "inner/multipoint", "inner/two-point-level", "inner/two-station"}
    assert set(res["consistency"]) == {"multipoint", "two-point-level", "two-station"}
    assert (out / "campaign.yaml").is_file() and (out / "fieldcal.db").is_file()
    # the seed's figures: means within 0.10 mm, all within 0.14 mm (ours must be of that order)
    assert res["summary"]["max_mean_diff_mm"] < 0.10
    assert res["summary"]["max_inconsistency_mm"] < 0.15
    # a second demo into the same folder replaces the previous one
    assert main(["demo", "--out", str(out), "--json", "--seed", "6"]) == 0
    assert json.loads(capsys.readouterr().out)["summary"] == res["summary"]


def test_demo_refuses_a_foreign_folder(tmp_path, capsys):
    (tmp_path / "precious.txt").write_text("keep me")
    assert main(["demo", "--out", str(tmp_path)]) == 2
    assert "not a previous demo" in capsys.readouterr().err
    assert (tmp_path / "precious.txt").read_text() == "keep me"


def test_seed_table7_summary_matches_the_paper_headlines():
    # Yu et al. 2017: means within 0.10 mm, at most 0.14 mm among all measurements (table 7)
    from fieldcal.app.seedhall import SEED_MAX_INCONSISTENCY_MM, SEED_MAX_MEAN_DIFF_MM, seed_method_summary

    s = seed_method_summary()
    assert max(a for a, _ in s.values()) == SEED_MAX_MEAN_DIFF_MM
    assert max(b for _, b in s.values()) == SEED_MAX_INCONSISTENCY_MM
    assert s["multipoint"] == (0.05, 0.09)  # method 1 is the most accurate, as the paper says
