"""The duplicate-name checks keep their messages now that they are linear (docs/performance.md)."""

import numpy as np
import pytest

from fieldcal.core.bestfit import fit
from fieldcal.errors import InputError, RecipeError
from fieldcal.procedure.load import check_parameter


class _Spec:
    type = "points"
    choices = None
    min = None


def test_bestfit_names_every_repeated_point_once_sorted():
    a = np.array([[0, 0, 0], [1000, 0, 0], [0, 1000, 0], [0, 0, 1000], [500, 500, 0]], float)
    with pytest.raises(InputError, match=r"^duplicate point names: A, B$"):
        fit(["B", "A", "B", "A", "C"], a, a)


def test_points_parameter_names_every_repeated_point_once_sorted():
    with pytest.raises(RecipeError, match=r"distinct point names \(repeated: ERS1, ERS2\)"):
        check_parameter("outer_ers", _Spec(), ["ERS2", "ERS1", "ERS2", "ERS1", "ERS3"], "r.yaml:3", "parameters")
    big = [f"P{i}" for i in range(20_000)]
    assert check_parameter("outer_ers", _Spec(), big, "r.yaml:3", "parameters") == big
