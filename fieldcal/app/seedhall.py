"""The seed experiment's hall: reference values typed in from the paper.

Source: Yu, Luo, Li, Fan, Qiao, "Research of establishing method for unified accuracy field
of internal and external regional space", Aeronautical Manufacturing Technology 2017 no. 14
(doi 10.16080/j.issn1671-833x.2017.14.016), tables 1-7. Assembly frame, mm. M, the midpoint of
TB1 and TB2, is assigned (3000, 0, 5000) mm. TB1/TB2 positions are not published; the values
below are a plausible placement on the outer tooling along the direction of motion (x),
chosen for the demo.

The tables are data, in seedhall.yaml beside this module; here they become the constants below
(coordinates as tuples (x, y, z) in mm).
"""

from __future__ import annotations

from pathlib import Path

from fieldcal import yamlfile


def _tuples(v):
    """Lists (YAML's sequences) as tuples, all the way down."""
    if isinstance(v, dict):
        return {k: _tuples(x) for k, x in v.items()}
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


_HALL = _tuples(yamlfile.load(Path(__file__).with_name("seedhall.yaml"))[0])

ORIGIN_M_MM: tuple = _HALL["ORIGIN_M_MM"]
OUTER_ERS_MM: dict = _HALL["OUTER_ERS_MM"]                  # table 1, mean of 3 rounds
OUTER_ERS_MAXDEV_MM: dict = _HALL["OUTER_ERS_MAXDEV_MM"]    # table 1, max |deviation| per axis
INNER_ERS_MM: dict = _HALL["INNER_ERS_MM"]                  # table 2, method 1
INNER_ERS_METHOD2_MM: dict = _HALL["INNER_ERS_METHOD2_MM"]  # table 3
INNER_ERS_METHOD3_MM: dict = _HALL["INNER_ERS_METHOD3_MM"]  # table 4
CHECK_POINTS_MM: dict = _HALL["CHECK_POINTS_MM"]            # table 5
DIRECTION_POINTS_MM: dict = _HALL["DIRECTION_POINTS_MM"]    # TB1, TB2 (not published)
SEED_MAX_INCONSISTENCY_MM: float = _HALL["SEED_MAX_INCONSISTENCY_MM"]
SEED_MAX_MEAN_DIFF_MM: float = _HALL["SEED_MAX_MEAN_DIFF_MM"]
SEED_TABLE7_MM: dict = _HALL["SEED_TABLE7_MM"]              # table 7: {method: {point: (mean, max)}}


def seed_method_summary() -> dict[str, tuple[float, float]]:
    """Per method: (largest |mean difference|, largest mutual difference) of table 7, mm."""
    return {m: (max(max(mean) for mean, _ in pts.values()), max(max(mx) for _, mx in pts.values()))
            for m, pts in SEED_TABLE7_MM.items()}
