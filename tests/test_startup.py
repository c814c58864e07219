"""Start-up: what a command imports (no timings here; bench/bench_cli_startup.py times them)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

HEAVY = ("numpy", "scipy", "openpyxl", "pydantic")


def loaded_after(argv: list[str], env_extra: dict | None = None, cwd=None, watch=HEAVY) -> dict:
    """rc and the modules of ``watch`` (each with its submodules) loaded by ``fieldcal ARGV``."""
    code = ("import json, os, sys\nfrom fieldcal.cli import main\n"
            f"rc = main({argv!r})\n"
            "print(json.dumps({'rc': rc, 'loaded': [m for m in sys.modules if any(m == w or "
            f"m.startswith(w + '.') for w in {tuple(watch)!r})], "
            "'blas': os.environ.get('OPENBLAS_NUM_THREADS')}))\n")
    env = dict(os.environ)
    env.pop("OPENBLAS_NUM_THREADS", None)
    env.update(env_extra or {})
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=120, cwd=cwd)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def command_paths() -> list[list[str]]:
    import typer

    from fieldcal.cli import app

    out = []

    def walk(c, path):
        for name, sub in sorted(getattr(c, "commands", {}).items()):
            out.append(path + [name])
            walk(sub, path + [name])

    walk(typer.main.get_command(app), [])
    return out


@pytest.mark.parametrize("path", command_paths(), ids=" ".join)
def test_help_of_every_command_imports_no_heavy_module(path):
    out = loaded_after(path + ["--help"])
    assert out["rc"] == 0 and out["loaded"] == []


def test_blas_threads_capped_unless_the_user_chose():
    assert loaded_after(["--version"])["blas"] == "1"
    assert loaded_after(["--version"], {"OPENBLAS_NUM_THREADS": "4"})["blas"] == "4"


def test_small_xlsx_export_is_read_without_openpyxl(tmp_path):
    import openpyxl

    wb = openpyxl.Workbook()
    ws = wb.active
    ws.append(["Point", "X (mm)", "Y (mm)", "Z (mm)"])
    for i in range(4):
        ws.append([f"P{i}", i * 100.0, i * 50.0 + 1, 3.0 * i])
    wb.save(tmp_path / "e.xlsx")
    out = loaded_after(["import", str(tmp_path / "e.xlsx"), "--json", "--profile", "xlsx"])
    # text options need no pydantic either (typer would import it to pass strings through)
    assert out["rc"] == 0 and {m.split(".")[0] for m in out["loaded"]} == {"numpy"}


def test_text_arguments_and_lists_arrive_unchanged(tmp_path, capsys):
    from fieldcal.cli import main

    a, b = tmp_path / "a b.csv", tmp_path / "é.csv"
    a.write_text("name,x,y,z\nP1,1,2,3\nP2,4,5,6\nP3,7,8,10\n")
    b.write_text("name,x,y,z\nP1,1,2,3\nP2,4,5,6\nP3,7,8,10\n")
    assert main(["import", str(a), str(b), "--units", "mm", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [f["file"] for f in out["files"]] == [str(a), str(b)] and out["stations"] == ["a b", "é"]
    assert main(["import", str(a), "--units", "furlong"]) == 2
    assert "unknown length unit 'furlong'" in capsys.readouterr().err


def test_campaign_verify_needs_no_pydantic_numpy_or_step_kinds(tmp_path, capsys):
    # the store is the subject of `campaign verify`: from campaign.yaml it reads only the name
    from fieldcal.cli import main
    from tests.campaign_helpers import make_campaign, seed_site

    folder = make_campaign(tmp_path, seed_site(seed=3))
    assert main(["run", str(folder), "--json"]) == 0
    capsys.readouterr()
    out = loaded_after(["campaign", "verify", str(folder), "--json"])
    assert out["rc"] == 0 and out["loaded"] == []
    # a manifest that no longer validates: `run` says why (exit 2), verify still checks the store
    manifest = folder / "campaign.yaml"
    manifest.write_text(manifest.read_text() + "\nnot_a_key: 1\n")
    assert main(["run", str(folder)]) == 2 and "not_a_key" in capsys.readouterr().err
    assert main(["campaign", "verify", str(folder), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["valid"] and doc["campaign"] == "DEMO-SEED-HALL" and doc["observations"] > 0
    manifest.write_text("site: somewhere\n")
    assert main(["campaign", "verify", str(folder)]) == 2
    assert "no campaign name" in capsys.readouterr().err
    manifest.write_text("- a list\n")
    assert main(["campaign", "verify", str(folder)]) == 2
    assert "must be a mapping" in capsys.readouterr().err


def test_verify_of_a_signed_report_reads_its_signature_sheet_only(tmp_path, capsys):
    # bytes as signed: no digest is needed, so verify reads only the Signature sheet, and
    # without --campaign it opens no store (no sqlite3, no store classes, no heavy module)
    from fieldcal.cli import main
    from fieldcal.report.contents import content_digest, signature_sheet

    demo = tmp_path / "demo"
    # exit 1 when the simulated campaign fails a tolerance: the signed report is written all the same
    assert main(["demo", "--out", str(demo), "--seed", "7"]) in (0, 1)
    capsys.readouterr()
    report, ring = demo / "report.xlsx", demo / "keyring.yaml"
    cut = HEAVY + ("sqlite3", "fieldcal.store.store", "fieldcal.store.rows")
    out = loaded_after(["verify", str(report), "--keyring", str(ring)], watch=cut)
    assert out["rc"] == 0 and out["loaded"] == []
    # what it reads from that sheet is what the full digest reads from it
    full, sheet = content_digest(report), signature_sheet(report)
    assert sheet.signature_fields["Report id"] and len(sheet.signature_rows) == 1
    assert (sheet.signature_fields, sheet.signature_rows) == (full.signature_fields, full.signature_rows)
    # with --campaign it does open the store, and still finds the report valid
    out = loaded_after(["verify", str(report), "--keyring", str(ring), "--campaign", str(demo)],
                       watch=cut)
    assert out["rc"] == 0 and "sqlite3" in out["loaded"] and "fieldcal.store.store" in out["loaded"]
