"""Writes the synthetic golden files in this folder (numbers invented; layouts as in docs/formats.md).

Each scenario is ``NAME.<ext>`` plus ``NAME.expected.json``: the import options, then either
the expected format/units/observations ``[station, round, point, x, y, z]`` in mm (and
``sigma``) or the exact error line. Expected values are typed here by hand or computed with
the textbook formula, never by running the importer. Run: python tests/data/io/make_fixtures.py
"""

import json
import math
import os

HERE = os.path.dirname(os.path.abspath(__file__))


def put(name, data: bytes, expected: dict) -> None:
    with open(os.path.join(HERE, name), "wb") as fh:
        fh.write(data)
    stem = name.rsplit(".", 1)[0]
    with open(os.path.join(HERE, stem + ".expected.json"), "w", encoding="utf-8") as fh:
        json.dump(expected, fh, indent=1, ensure_ascii=False)
        fh.write("\n")


def crlf(text: str) -> bytes:
    return text.replace("\n", "\r\n").encode("utf-8")


# SpatialAnalyzer, comma + two spaces, Collection/Group/Point, names with spaces, hyphen, '*'
put("sa_cartesian.txt", (
    b"// SpatialAnalyzer SA 2022.2.0624.7 ( x64 )  \n"
    b"// Points Relative to Coordinate Frame 'Frames::Station 1 (instrument)'\n"
    b"// AXES = CARTESIAN: X,  Y,  Z (mm)\n"
    b"// Collection,  Group,  Point,  X,  Y,  Z\n\n"
    b"BAY 2,  ERS round 1,  ERS1,  -1200.500000,  300.250000,  -45.125000\n"
    b"BAY 2,  ERS round 1,  ERS 2 - upper,  1500.000000,  -2200.750000,  12.000000\n"
    b"BAY 2,  ERS round 1,  ERS3*,  0.125000,  4100.000000,  -1300.000000\n"
    b"BAY 2,  ERS round 2,  ERS1,  -1200.510000,  300.240000,  -45.130000\n"
    b"BAY 2,  ERS round 2,  ERS 2 - upper,  1500.010000,  -2200.760000,  12.010000\n"
), {"options": {}, "format": "sa", "units": "mm", "frame": "Frames::Station 1 (instrument)",
            "observations": [
                ["Frames::Station 1 (instrument)", 1, "ERS1", -1200.5, 300.25, -45.125],
                ["Frames::Station 1 (instrument)", 1, "ERS 2 - upper", 1500.0, -2200.75, 12.0],
                ["Frames::Station 1 (instrument)", 1, "ERS3*", 0.125, 4100.0, -1300.0],
                ["Frames::Station 1 (instrument)", 2, "ERS1", -1200.51, 300.24, -45.13],
                ["Frames::Station 1 (instrument)", 2, "ERS 2 - upper", 1500.01, -2200.76, 12.01]]})

# SpatialAnalyzer, space separated, Point only, metres, scientific notation, CRLF
put("sa_space_metres.txt", crlf(
    "// SpatialAnalyzer SA 2022.2.0624.7 ( x64 )\n"
    "// Points Relative to Coordinate Frame 'Frames::World'\n"
    "// AXES = CARTESIAN: X Y Z (m)\n"
    "// Point X Y Z\n\n"
    "A 1 1.25e+00 -2.5E-01 3.0\n"
    "B-2 -4.5e0 0.5 1e-3\n"
    "C 1.0 2.0 3.0\n"), {"options": {}, "format": "sa", "units": "m",
                         "observations": [["Frames::World", 1, "A 1", 1250.0, -250.0, 3000.0],
                                          ["Frames::World", 1, "B-2", -4500.0, 500.0, 1.0],
                                          ["Frames::World", 1, "C", 1000.0, 2000.0, 3000.0]]})

# SpatialAnalyzer cylindrical, Group/Point, degrees
cyl = [("G", "P1", 1000.0, 0.0, 5.0), ("G", "P2", 2000.0, 90.0, -5.0), ("G", "P3", 1500.0, 210.0, 0.0)]
put("sa_cylindrical.txt", (
    "// AXES = CYLINDRICAL: R,  Theta,  Z (mm, deg)\n// Group,  Point,  R,  Theta,  Z\n" +
    "".join(f"{g},  {p},  {r},  {t},  {z}\n" for g, p, r, t, z in cyl)).encode(),
    {"options": {}, "format": "sa", "units": "mm", "tolerance": 1e-9,
     "observations": [["sa_cylindrical", 1, p, r * math.cos(math.radians(t)), r * math.sin(math.radians(t)), z]
                      for _, p, r, t, z in cyl]})

# SpatialAnalyzer spherical with tolerance, time stamp and comment columns
sph = [("S1", 30.0, 60.0, 5000.0), ("S2", -45.0, 100.0, 12000.0), ("S3", 180.0, 10.0, 800.0)]
put("sa_spherical.txt", (
    "// AXES = SPHERICAL: Theta,  Phi,  R (mm, deg)\n"
    "// Collection,  Group,  Point,  Theta,  Phi,  R,  Tolerance,  Time Stamp,  Comment\n" +
    "".join(f"C,  G,  {p},  {t},  {ph},  {r},  0.1,  2024-05-01 10:00:0{i},  note {i}\n"
            for i, (p, t, ph, r) in enumerate(sph))).encode(),
    {"options": {}, "format": "sa", "units": "mm", "tolerance": 1e-9,
     "observations": [["sa_spherical", 1, p,
                       r * math.sin(math.radians(ph)) * math.cos(math.radians(t)),
                       r * math.sin(math.radians(ph)) * math.sin(math.radians(t)),
                       r * math.cos(math.radians(ph))] for p, t, ph, r in sph]})

# SpatialAnalyzer without header comments: units must be given
put("sa_noheader.txt", b"HULL,  outer,  ERS1,  1.5,  2.5,  3.5\nHULL,  outer,  ERS2,  4.5,  5.5,  6.5\n",
    {"options": {"format": "sa"}, "error": "sa_noheader.txt: the file does not state its units"})
put("sa_noheader_mm.txt", b"HULL,  outer,  ERS1,  1.5,  2.5,  3.5\nHULL,  outer,  ERS2,  4.5,  5.5,  6.5\n",
    {"options": {"format": "sa", "units": "mm"}, "format": "sa", "units": "mm",
     "observations": [["sa_noheader_mm", 1, "ERS1", 1.5, 2.5, 3.5], ["sa_noheader_mm", 1, "ERS2", 4.5, 5.5, 6.5]]})

# FARO CAM2: BOM, TAB, CRLF, padded cells, thousands separators, blank i j k, two stations
hdr = ("Enabled\tFeature\tID\tx       \ty         \tz         \ti\tj\tk\tDev From Fit\tDevice Position  "
       "\tProbe\tDevice Name")
rows = [("F1", "1 ", "612.3307", "1,987.0412", "-2,305.6621", "Device Position 1"),
        ("F1", "2 ", "-1,000.0000", "0.5000", "12,345.6789", "Device Position 1"),
        ("F1", "1 ", "612.3400", "1,987.0500", "-2,305.6700", "Device Position 2")]
put("faro_features.txt", b"\xef\xbb\xbf" + crlf(hdr + "\n" + "".join(
    f"Checked\t{f}   \t{i}\t{x}\t{y}\t{z}\t \t \t \t0.1234      \t{d}\t38.1 \tV2000\n" for f, i, x, y, z, d in rows)),
    {"options": {}, "format": "faro", "units": "mm",
     "observations": [["Device Position 1", 1, "F1:1", 612.3307, 1987.0412, -2305.6621],
                      ["Device Position 1", 1, "F1:2", -1000.0, 0.5, 12345.6789],
                      ["Device Position 2", 1, "F1:1", 612.34, 1987.05, -2305.67]]})

# Metrolog .xyz, decimal comma, CRLF, trailing empty fields; and decimal point
put("xyz_comma.xyz", crlf("ERS1;-2871,115;-1988,604;-1402,219;;;;\nERS2;10;954,17;+1,5e2;;;;\n"),
    {"options": {}, "format": "xyz", "units": "mm",
     "observations": [["xyz_comma", 1, "ERS1", -2871.115, -1988.604, -1402.219],
                      ["xyz_comma", 1, "ERS2", 10.0, 954.17, 150.0]]})
put("xyz_point.xyz", crlf("P1;-201.357;-2960.481;88.120;;;;\nP2;1144.902;-2519.300;76.405;;;;\n"),
    {"options": {}, "format": "xyz", "units": "mm",
     "observations": [["xyz_point", 1, "P1", -201.357, -2960.481, 88.12],
                      ["xyz_point", 1, "P2", 1144.902, -2519.3, 76.405]]})

# Generic CSV: Point,X,Y,Z header with units, extra columns, comments, blank lines, CR only
put("csv_header_m.csv", (b"# exported by site tool\r\rPoint,X (m),Y (m),Z (m),Temp,Comment\r"
                         b"% another comment\rT1,1.5,-2.25,0.001,20.1,first\r ;comment\rT2, 3 , 4 ,5,20.2,\r"),
    {"options": {}, "format": "csv", "units": "m",
     "observations": [["csv_header_m", 1, "T1", 1500.0, -2250.0, 1.0],
                      ["csv_header_m", 1, "T2", 3000.0, 4000.0, 5000.0]]})

# TSV with sigma columns -> per-point uncertainties
put("tsv_sigma.tsv",
    b"name\tx\ty\tz\tsigma_x\tsigma_y\tsigma_z\nA\t1\t2\t3\t0.01\t0.02\t0.03\nB\t4\t5\t6\t0.04\t0.05\t0.06\n",
    {"options": {"units": "mm"}, "format": "csv", "units": "mm",
     "observations": [["tsv_sigma", 1, "A", 1, 2, 3], ["tsv_sigma", 1, "B", 4, 5, 6]],
     "sigma": [[0.01, 0.02, 0.03], [0.04, 0.05, 0.06]]})

# Header-less CSV with an explicit column map
put("csv_columnmap.csv", b"1,ERS1,10.5,20.5,30.5\n2,ERS2,11.5,21.5,31.5\n",
    {"options": {"columns": ["skip", "name", "x", "y", "z"], "units": "in"}, "format": "csv", "units": "in",
     "observations": [["csv_columnmap", 1, "ERS1", 266.7, 520.7, 774.7],
                      ["csv_columnmap", 1, "ERS2", 292.1, 546.1, 800.1]], "tolerance": 1e-9})

# Names that look like formulas stay text; repeated names are rounds in file order
put("csv_rounds_formula_names.csv", b"name,x,y,z\n=SUM(A1),1,2,3\n+1,4,5,6\n-2,7,8,9\n@x,1,1,1\n=SUM(A1),1.1,2.1,3.1\n",
    {"options": {"units": "mm"}, "format": "csv", "units": "mm",
     "observations": [["csv_rounds_formula_names", 1, "=SUM(A1)", 1, 2, 3],
                      ["csv_rounds_formula_names", 1, "+1", 4, 5, 6],
                      ["csv_rounds_formula_names", 1, "-2", 7, 8, 9], ["csv_rounds_formula_names", 1, "@x", 1, 1, 1],
                      ["csv_rounds_formula_names", 2, "=SUM(A1)", 1.1, 2.1, 3.1]]})

# V-STARS bundle: name,X,Y,Z,sX,sY,sZ,0 (mm by format)
put("vstars_bundle.csv", crlf("CODE1,-4120.871,633.402,3711.958,0.020,0.054,0.030,0.000\n"
                              "TARGET9,-1.5,2.5,-3.5,0.011,0.012,0.013,0.000\n"),
    {"options": {}, "format": "csv", "units": "mm",
     "observations": [["vstars_bundle", 1, "CODE1", -4120.871, 633.402, 3711.958],
                      ["vstars_bundle", 1, "TARGET9", -1.5, 2.5, -3.5]],
     "sigma": [[0.02, 0.054, 0.03], [0.011, 0.012, 0.013]]})


def sph_xyz(hz, v, d, k, cw=False, elevation=False):
    hz, v = hz * k, v * k
    if cw:
        hz = -hz
    if elevation:
        v = math.pi / 2 - v
    return [d * math.sin(v) * math.cos(hz), d * math.sin(v) * math.sin(hz), d * math.cos(v)]


readings = [("R1", 10.0, 80.0, 5000.0), ("R2", 123.456, 95.0, 12000.5), ("R3", 300.0, 45.0, 2500.0)]
put("spherical_deg_zenith.csv", ("name,Hz,V,D,Face,Temp\n" + "".join(
    f"{n},{h},{v},{d},1,20.0\n" for n, h, v, d in readings)).encode(),
    {"options": {"angles": "deg", "hz": "ccw", "units": "mm", "vertical": "zenith"}, "format": "spherical",
     "units": "mm", "tolerance": 1e-9,
     "observations": [["spherical_deg_zenith", 1, n] + sph_xyz(h, v, d, math.pi / 180) for n, h, v, d in readings]})
put("spherical_gon_el_cw.txt", ("name Hz El D\n" + "".join(
    f"{n} {h} {v - 60} {d / 1000}\n" for n, h, v, d in readings)).encode(),
    {"options": {"angles": "gon", "hz": "cw", "units": "m"}, "format": "spherical", "units": "m", "tolerance": 1e-9,
     "observations": [["spherical_gon_el_cw", 1, n] + sph_xyz(h, v - 60, d, math.pi / 200, cw=True, elevation=True)
                      for n, h, v, d in readings]})
put("spherical_no_angles.csv", b"name,Hz,V,D\nR1,10,80,5000\n",
    {"options": {"units": "mm", "hz": "ccw"},
     "error": "spherical_no_angles.csv: the angle unit of the spherical readings is not stated"})

# Errors: exact one-line messages
put("bad_cell.csv", b"name,x,y,z\nP1,1,2,3\nP2,4,1O.5,6\n",
    {"options": {"units": "mm"}, "error": "bad_cell.csv:3:3: expected a number for 'y', found '1O.5'"})
put("bad_cell_semicolon.txt", b"P1;1;2;3\nP2;4;12,3.4;5\n",
    {"options": {"units": "mm", "format": "csv"},
     "error": "bad_cell_semicolon.txt:2:3: expected a number for 'y', found '12,3.4'"})
put("empty.csv", b"", {"options": {"units": "mm"}, "error": "empty.csv: no points in the file: it is empty"})
put("only_comments.csv", b"# nothing\n\n// here\n", {"options": {"units": "mm", "format": "csv"},
                                                  "error": "only_comments.csv: no points in the file: no data rows"})
put("missing_column.csv", b"name,x,y,z\nP1,1,2,3\nP2,4,5\n",
    {"options": {"units": "mm"},
     "error": "missing_column.csv:3: expected 4 columns (name, x, y, z), found 3: missing z"})
put("no_units.csv", b"name,x,y,z\nP1,1,2,3\n",
    {"options": {}, "error": "no_units.csv: the file does not state its units"})
put("duplicate_in_round.csv", b"name,x,y,z,round\nP1,1,2,3,1\nP1,1,2,3,1\n",
    {"options": {"units": "mm"}, "error": "duplicate_in_round.csv:3: point 'P1' appears twice in round 1"})
put("ambiguous.txt", b"A,  1.0,  2.0,  3.0\nB,  4.0,  5.0,  6.0\n",
    {"options": {"units": "mm"}, "error_start": "ambiguous.txt: the file fits more than one format: sa ("})
