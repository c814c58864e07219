"""Broken recipes and manifests give file:line errors and exit 2 (docs/architecture.md, Errors and exit codes)."""

import json

from fieldcal.cli import main
from fieldcal.resources import data_dir
from tests.campaign_helpers import make_campaign, seed_site

GOOD = (data_dir("procedures") / "external-field.yaml").read_text()


def write(tmp_path, text, name="r.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def validate(path, capsys):
    rc = main(["procedures", "validate", path])
    return rc, capsys.readouterr().err


def test_shipped_recipes_validate(capsys):
    files = sorted(str(p) for p in data_dir("procedures").glob("*.yaml"))
    assert len(files) == 7
    assert main(["procedures", "validate", *files, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["valid"] is True


def line_of(text, needle):
    return next(i for i, ln in enumerate(text.splitlines(), 1) if needle in ln)


def test_unknown_key_names_line_and_step(tmp_path, capsys):
    text = GOOD.replace("    points: [$direction_points, $outer_ers]\n",
                        "    points: [$direction_points, $outer_ers]\n    colour: red\n")
    rc, err = validate(write(tmp_path, text), capsys)
    assert rc == 2
    assert f"r.yaml:{line_of(text, 'colour: red')}: step 'measure-out': colour: unknown key" in err


def test_duplicate_id(tmp_path, capsys):
    text = GOOD.replace("  - id: frame-out", "  - id: measure-out")
    rc, err = validate(write(tmp_path, text), capsys)
    assert rc == 2 and "duplicate id" in err and "step 'measure-out'" in err


def test_forward_reference_is_a_cycle(tmp_path, capsys):
    text = GOOD.replace("    transforms: frame-out", "    transforms: average-out")
    rc, err = validate(write(tmp_path, text), capsys)
    assert rc == 2 and "later in the recipe" in err or "forward reference" in err


def test_point_nothing_produced(tmp_path, capsys):
    text = GOOD.replace("    points: $outer_ers\n    round_tol", "    points: [ERS1, ERS9]\n    round_tol")
    rc, err = validate(write(tmp_path, text), capsys)
    assert rc == 2 and "ERS9 are not measured by measure-out" in err
    assert f"r.yaml:{line_of(text, '[ERS1, ERS9]')}" in err


def test_unknown_parameter_and_kind(tmp_path, capsys):
    rc, err = validate(write(tmp_path, GOOD.replace("round_tol: $round_tol_mm", "round_tol: $nope")), capsys)
    assert rc == 2 and "no parameter named 'nope'" in err
    rc, err = validate(write(tmp_path, GOOD.replace("kind: frame", "kind: teleport")), capsys)
    assert rc == 2 and "step 'frame-out'" in err


def test_yaml_syntax_error(tmp_path, capsys):
    rc, err = validate(write(tmp_path, "name: x\nsteps: [\n"), capsys)
    assert rc == 2 and "r.yaml:" in err and "not valid YAML" in err


def test_manifest_errors(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    manifest = folder / "campaign.yaml"
    text = manifest.read_text()
    manifest.write_text(text.replace("site: ", "sight: "))
    assert main(["run", str(folder)]) == 2
    err = capsys.readouterr().err
    assert f"campaign.yaml:{line_of(manifest.read_text(), 'sight:')}" in err and "unknown key" in err
    manifest.write_text(text.replace("    OUT:\n", "    OUTSIDE:\n", 1))
    assert main(["run", str(folder)]) == 2
    assert "station 'OUTSIDE' is not a station of external-field" in capsys.readouterr().err
    manifest.write_text(text.replace("exports/external-field-out-r2.txt", "exports/missing.txt"))
    assert main(["run", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "export not found" in err and "campaign.yaml:" in err and "Traceback" not in err
    manifest.write_text(text.replace("parameters:\n    origin:", "parameters:\n    origon:"))
    assert main(["run", str(folder)]) == 2
    assert "'origon' is not a parameter of external-field" in capsys.readouterr().err


def test_field_used_before_published(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    manifest = folder / "campaign.yaml"
    import yaml

    data = yaml.safe_load(manifest.read_text())
    data["procedures"] = data["procedures"][1:]  # no external-field
    manifest.write_text(yaml.safe_dump(data))
    assert main(["run", str(folder)]) == 2
    assert "'external' is not published by an earlier procedure" in capsys.readouterr().err


def test_procedures_list_show_schema(capsys):
    assert main(["procedures", "list", "--json"]) == 0
    names = {p["name"] for p in json.loads(capsys.readouterr().out)["procedures"]}
    assert names == {"external-field", "inner-field-multipoint", "inner-field-two-point-level",
                     "inner-field-two-station", "consistency-check", "station-self-calibration",
                     "network-adjustment"}
    assert main(["procedures", "show", "inner-field-two-station", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert set(shown["stations"]) == {"A", "B"} and shown["stations"]["B"]["level"] == "required"
    assert shown["stations"]["A"]["sees"] == ["ERS5", "ERS6", "ERS7", "ERS8", "TB1"]
    assert main(["procedures", "show", "external-field"]) == 0
    assert "Measure TB1, TB2" in capsys.readouterr().out
    assert main(["procedures", "schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["title"] == "fieldcal procedure recipe" and "steps" in schema["properties"]
    assert main(["procedures", "show", "nope"]) == 2


def test_parameter_types_are_checked_with_the_manifest_line(tmp_path, capsys):
    import yaml

    folder = make_campaign(tmp_path, seed_site(seed=6))
    manifest = folder / "campaign.yaml"
    base = yaml.safe_load(manifest.read_text())
    cases = [
        ({"rounds": "three"}, "rounds: expected a whole number"),
        ({"rounds": 2}, "rounds: expected a whole number >= 3"),
        ({"origin": [3000, "zero", 5000]}, "origin: expected a number"),
        ({"outer_ers": "ERS1"}, "outer_ers: expected a list of point names"),
        ({"round_tol_mm": -1}, "round_tol_mm: expected a length > 0 mm"),
    ]
    for params, expect in cases:
        data = yaml.safe_load(yaml.safe_dump(base))
        data["procedures"][0]["parameters"].update(params)
        manifest.write_text(yaml.safe_dump(data, sort_keys=False))
        assert main(["run", str(folder)]) == 2, params
        err = capsys.readouterr().err
        assert expect in err and "campaign.yaml:" in err and "Traceback" not in err, (params, err)


def test_level_readings_are_sanity_checked(tmp_path, capsys):
    import yaml

    folder = make_campaign(tmp_path, seed_site(seed=6))
    manifest = folder / "campaign.yaml"
    base = yaml.safe_load(manifest.read_text())
    for level, expect in (({"up": [1, 0, 0]}, "not a level reading"), ({"up": [0, 0, 0]}, "non-zero"),
                          ({"tilt_x": 300, "tilt_y": 0, "unit": "mrad"}, "not a plausible level")):
        data = yaml.safe_load(yaml.safe_dump(base))
        st = data["procedures"][0]["stations"]["OUT"]
        st.pop("levelled", None)
        st["level"] = level
        manifest.write_text(yaml.safe_dump(data, sort_keys=False))
        assert main(["run", str(folder)]) == 2
        err = capsys.readouterr().err
        assert expect in err and "campaign.yaml:" in err, err


def test_unquoted_serial_is_text(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    manifest = folder / "campaign.yaml"
    manifest.write_text(manifest.read_text().replace("serial: SIM-0001", "serial: 392108"))
    assert main(["campaign", "status", str(folder)]) == 0
