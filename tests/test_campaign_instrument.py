"""campaign.yaml's instrument: the model keys, a station's override, an unknown model."""

import json

import numpy as np
import yaml

from fieldcal.cli import main
from tests.campaign_helpers import make_campaign, seed_site

SMALL = {"procedures": None}


def external_only(**changes):
    site = seed_site(**changes)
    return site.model_copy(update={"procedures": site.procedures[:1],
                                   "stations": [s for s in site.stations if s.procedure == "external-field"]})


def edit_manifest(folder, fn):
    path = folder / "campaign.yaml"
    data = yaml.safe_load(path.read_text())
    fn(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def run_json(folder, capsys):
    rc = main(["run", str(folder), "--json"])
    return rc, json.loads(capsys.readouterr().out)


def test_unknown_instrument_states_no_uncertainty(tmp_path, capsys):
    folder = make_campaign(tmp_path, external_only())

    def unknown(d):
        d.update(instrument={"model": "Leica AT901", "serial": "392108"})
        d["procedures"][0]["parameters"]["round_tol_mm"] = "auto"
    edit_manifest(folder, unknown)
    assert main(["run", str(folder)]) == 2  # auto needs a model
    assert "auto needs the instrument's uncertainty model" in capsys.readouterr().err
    edit_manifest(folder, lambda d: d["procedures"][0]["parameters"].update(round_tol_mm=0.05))
    rc, out = run_json(folder, capsys)
    assert rc == 0 and "external" in out["fields"] and out["uncertainty"] == {}
    pub = [s for s in out["steps"] if s["kind"] == "publish"][0]
    assert "no uncertainty stated" in pub["message"] and "'Leica AT901'" in pub["message"]


def test_shipped_model_and_station_override(tmp_path, capsys):
    folder = make_campaign(tmp_path, external_only())
    edit_manifest(folder, lambda d: d.update(instrument={"model": "leica-at500", "serial": "1"}))
    rc, out = run_json(folder, capsys)
    base = np.array(out["uncertainty"]["external"]["ERS1"]["sigma"])
    assert rc == 0 and np.all(base > 0)

    def worse(d):
        d["procedures"][0]["stations"]["OUT"]["instrument"] = {"sigma_d_mm": 0.5}
    edit_manifest(folder, worse)
    rc, out = run_json(folder, capsys)
    # the station's own, much worse distance sigma is the one propagated
    assert np.array(out["uncertainty"]["external"]["ERS1"]["sigma"]).max() > 5 * base.max()
    rc = main(["campaign", "status", str(folder), "--json"])
    st = json.loads(capsys.readouterr().out)
    assert st["fields"] == {"external": 4} and set(st["uncertainty"]["external"]) == {"ERS1", "ERS2", "ERS3", "ERS4"}


def test_bad_instrument_key_is_bad_input(tmp_path, capsys):
    folder = make_campaign(tmp_path, external_only())
    edit_manifest(folder, lambda d: d["instrument"].update(sigma_d_mm=-1))
    assert main(["run", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "campaign.yaml" in err and "sigma_d_mm" in err
