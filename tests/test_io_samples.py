"""The real exports in ../shared/samples import without error, with the values in the file.

Values typed from the files themselves (see ../shared/samples/SOURCES.md for their origin).
Skipped when ../shared is absent.
"""

import numpy as np
import pytest

from fieldcal.io import read_alignment_matrix, read_export


def test_faro_cam2_features(shared_dir):
    res = read_export(str(shared_dir / "samples/faro_cam2/M1_6.txt"))
    assert res.format == "faro" and res.units == "mm" and len(res) == 78
    assert res.station_names() == ["Device Position 1"]
    # line 2: Checked  M1_6  1  515.8941  2,236.4933  2,412.1758
    assert res.names[0] == "M1_6:1"
    assert res.xyz[0].tolist() == [515.8941, 2236.4933, 2412.1758]
    # last line: M1_6 78  514.0735  -809.4279  3,973.5940
    assert res.xyz[-1].tolist() == [514.0735, -809.4279, 3973.5940]
    assert res.observations[0].provenance("y").text == "2,236.4933"


def test_faro_alignment_matrix(shared_dir):
    m = read_alignment_matrix(str(shared_dir / "samples/faro_cam2/alignment_matrix_LAT_M1_Surface_20250825.txt"))
    assert m.shape == (4, 4) and m[3].tolist() == [0, 0, 0, 1]
    assert m[0, 3] == 68.34990565639 and m[1, 3] == 4451.71309569528


def test_vstars_bundle(shared_dir):
    res = read_export(str(shared_dir / "samples/vstars/Solat_M2_Set37_2024-08-24_Bundle4.csv"))
    assert res.format == "csv" and "V-STARS" in res.reason and len(res) == 418
    assert res.names[0] == "CODE1" and res.xyz[0].tolist() == [-4517.999, 581.924, 3986.333]
    assert res.sigma[0].tolist() == [0.020, 0.054, 0.030]
    assert res.names[-1] == "TARGET392"


def test_spatialanalyzer_synthetic(shared_dir):
    res = read_export(str(shared_dir / "samples/spatialanalyzer/synthetic_station3_ers.txt"))
    assert res.format == "sa" and res.units == "mm" and res.frame == "Frames::Station 3 (instrument)"
    assert res.round_numbers() == [1, 2] and len(res) == 9
    r2 = res.pointset(2)
    assert r2.names == ("ERS1", "ERS2", "ERS3", "ERS4")
    assert r2.get("ERS1").tolist() == [-3112.392117, -2104.566054, -1520.329981]
    assert res.pointset(1).get("P1 - inner face").tolist() == [-3705.541210, -436.801446, -2156.878550]


@pytest.mark.parametrize("name,first", [("synthetic_decimal_comma.xyz", [-3112.408, -2104.552, -1520.337]),
                                        ("synthetic_decimal_point.xyz", [-148.743, -3153.918, 104.440])])
def test_semicolon_xyz(shared_dir, name, first):
    res = read_export(str(shared_dir / "samples/semicolon_xyz" / name))
    assert res.format == "xyz" and res.units == "mm"
    assert res.xyz[0].tolist() == first
    assert np.isfinite(res.xyz).all()
