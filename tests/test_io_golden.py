"""Golden files: one synthetic scenario per file in tests/data/io, expected values beside it."""

import json
from pathlib import Path

import numpy as np
import pytest

from fieldcal.errors import FieldcalError
from fieldcal.io import ImportOptions, read_export

DATA = Path(__file__).parent / "data" / "io"
CASES = sorted(p for p in DATA.iterdir() if p.suffix not in (".json", ".py") and p.with_name(
    p.name.rsplit(".", 1)[0] + ".expected.json").exists())


def _options(spec: dict) -> ImportOptions:
    spec = dict(spec)
    if "columns" in spec:
        spec["columns"] = tuple(spec["columns"])
    return ImportOptions(**spec)


@pytest.mark.parametrize("path", CASES, ids=[p.name for p in CASES])
def test_golden(path):
    expected = json.loads(path.with_name(path.name.rsplit(".", 1)[0] + ".expected.json").read_text("utf-8"))
    opts = _options(expected["options"])
    if "error" in expected or "error_start" in expected:
        with pytest.raises(FieldcalError) as info:
            read_export(str(path), opts)
        line = info.value.one_line().replace(str(DATA) + "/", "")
        if "error" in expected:
            assert line == expected["error"]
        else:
            assert line.startswith(expected["error_start"])
        return
    result = read_export(str(path), opts)
    assert result.format == expected["format"]
    assert result.units == expected["units"]
    if "frame" in expected:
        assert result.frame == expected["frame"]
    got = [[o.station, o.round, o.point] for o in result.observations]
    assert got == [row[:3] for row in expected["observations"]]
    want = np.array([row[3:] for row in expected["observations"]], dtype=float)
    tol = expected.get("tolerance", 0.0)
    if tol:
        np.testing.assert_allclose(result.xyz, want, rtol=0, atol=tol)
    else:
        assert result.xyz.tolist() == want.tolist()
    if "sigma" in expected:
        np.testing.assert_allclose(result.sigma, expected["sigma"], rtol=1e-12)
    assert result.files[0].raw == path.read_bytes()
    for o in result.observations:
        for _name, prov in o.values:
            assert prov.sha256 == result.sha256 and prov.line == o.source.line and prov.text


def test_provenance_names_line_column_and_text():
    result = read_export(str(DATA / "faro_features.txt"))
    obs = result.observations[1]
    prov = obs.provenance("y")
    assert (prov.line, prov.column, prov.text) == (3, 5, "0.5000")
    assert obs.provenance("z").text == "12,345.6789"
    assert obs.source.line == 3 and len(obs.source.sha256) == 64
