"""Instrument models (docs/network.md): formulas, mapping keys, shipped models, unknown names."""

import numpy as np
import pytest

from fieldcal.core.instrument import ARCSEC, SHIPPED_MODELS, InstrumentModel, UnknownInstrument, is_unknown
from fieldcal.errors import FieldcalError


def test_formulas_match_the_model():
    m = InstrumentModel.from_mapping({"sigma_hz_arcsec": 1.0, "sigma_v_arcsec": 2.0, "sigma_transverse_mm": 0.01,
                                      "sigma_d_mm": 0.005, "sigma_d_ppm": 1.0}, "t")
    d = np.array([5000.0, 20000.0])
    v = np.array([np.pi / 2, np.pi / 6])
    s_hz, s_v, s_d = m.sigmas(d, v)
    assert np.allclose(s_hz, np.sqrt(ARCSEC ** 2 + (0.01 / (d * np.sin(v))) ** 2))
    assert np.allclose(s_v, np.sqrt((2 * ARCSEC) ** 2 + (0.01 / d) ** 2))
    assert np.allclose(s_d, np.sqrt(0.005 ** 2 + (1e-6 * d) ** 2))


def test_absent_keys_are_zero_and_explicit_keys_override_a_model():
    m = InstrumentModel.from_mapping({"sigma_d_mm": 0.01}, "t")
    assert m.sigma_hz_rad == 0 and m.sigma_d_ppm == 0 and m.sigma_d_mm == 0.01
    at = InstrumentModel.from_mapping({"model": "leica-at500", "sigma_d_mm": 0.02}, "t")
    base = SHIPPED_MODELS["leica-at500"]
    assert at.sigma_d_mm == 0.02 and at.sigma_hz_rad == base.sigma_hz_rad and at.coverage_k == 2.0
    st = at.overridden({"sigma_hz_arcsec": 3.0}, "station ST1")
    assert st.sigma_hz_rad == pytest.approx(3 * ARCSEC) and st.sigma_d_mm == 0.02


def test_shipped_model_values_are_the_datasheet_mpe_over_k():
    # Leica AT500 manual sec. 2.8: e_ADM 10 um + 0.3 um/m, e_R0 5 um, e_T 15 um + 6 um/m, k = 2
    m = SHIPPED_MODELS["leica-at500"]
    assert m.sigma_transverse_mm == pytest.approx(0.0075)
    assert m.sigma_hz_rad == pytest.approx(3e-6) and m.sigma_v_rad == pytest.approx(3e-6)
    assert m.sigma_d_mm == pytest.approx(np.hypot(10, 5) / 2 * 1e-3)
    assert m.sigma_d_ppm == pytest.approx(0.15)
    for model in SHIPPED_MODELS.values():
        assert model.source and "http" in model.source and model.coverage_k


def test_names_match_case_and_punctuation_insensitively():
    assert InstrumentModel.from_mapping({"model": "Leica AT500"}, "t") == SHIPPED_MODELS["leica-at500"]


def test_unknown_model_without_sigmas_is_a_distinct_result():
    m = InstrumentModel.from_mapping({"model": "Leica AT901", "serial": "392108"}, "campaign.yaml")
    assert isinstance(m, UnknownInstrument) and is_unknown(m) and m.name == "Leica AT901"
    assert not is_unknown(SHIPPED_MODELS["leica-at500"])
    with pytest.raises(FieldcalError):
        m.sigmas([1.0], [1.0])
    own = InstrumentModel.from_mapping({"model": "my tracker", "sigma_d_mm": 0.01}, "t")
    assert own.stated and own.name == "my tracker"


@pytest.mark.parametrize("mapping", [{"sigma_hz": 1}, {"sigma_d_mm": -1}, {"sigma_d_mm": "x"}, [1, 2]])
def test_bad_mappings_name_where_and_key(mapping):
    with pytest.raises(FieldcalError) as e:
        InstrumentModel.from_mapping(mapping, "net.yaml: instrument")
    assert "net.yaml: instrument" in str(e.value)
    if isinstance(mapping, dict) and "sigma_hz" in mapping:
        assert "sigma_hz" in str(e.value) and "leica-at500" in e.value.hint
