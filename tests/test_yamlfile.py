"""The one YAML loader: line positions, refusals (aliases, depth, complex and duplicate keys),
garbage never raising anything but FieldcalError, and the per-process cache."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal import yamlfile
from fieldcal.cli import main
from fieldcal.errors import FieldcalError, RecipeError
from fieldcal.resources import data_dir

LOADERS = [yaml.SafeLoader] + ([yaml.CSafeLoader] if hasattr(yaml, "CSafeLoader") else [])


@pytest.fixture(params=LOADERS, ids=lambda c: c.__name__)
def loader(request, monkeypatch):
    """Run the test with libyaml and with the pure-Python fallback."""
    monkeypatch.setattr(yamlfile, "_Loader", request.param)
    yamlfile._cache.clear()
    return request.param


def refusal(text: str) -> str:
    with pytest.raises(RecipeError) as info:
        yamlfile.load_text(text, "f.yaml")
    return info.value.one_line()


def test_values_and_lines_match_pyyaml(loader):
    text = "a: 1\nb:\n  - x\n  - {c: 2.5, d: [yes, null]}\nt: 2024-01-02\n'q': \"s\"\n"
    data, lines = yamlfile.load_text(text, "f.yaml")
    assert data == yaml.safe_load(text)
    assert lines[()] == 1 and lines[("a",)] == 1 and lines[("b",)] == 2
    assert lines[("b", 0)] == 3 and lines[("b", 1)] == 4 and lines[("b", 1, "d", 1)] == 4
    assert lines[("t",)] == 5 and lines[("q",)] == 6
    assert yamlfile.load_text("", "f.yaml") == (None, {})
    assert yamlfile.line_of(lines, ("b", 1, "c", "deeper")) == 4


def test_aliases_are_refused_before_any_expansion(loader):
    # the "billion laughs": nine levels of nine aliases would be 9**9 strings
    bomb = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    prev = "a"
    for k in "bcdefghi":
        bomb += f"{k}: &{k} [" + ",".join([f"*{prev}"] * 9) + "]\n"
        prev = k
    assert refusal(bomb) == "f.yaml:2:8: not valid YAML: aliases (*a) are not allowed: write the value out"
    assert "aliases (*a)" in refusal("&a [*a]\n")  # a cycle
    assert "merge keys" in refusal("x: {a: 1}\ny:\n  <<: {b: 2}\n")


def test_depth_complex_and_duplicate_keys(loader):
    deep = "".join("  " * i + f"k{i}:\n" for i in range(100)) + "  " * 100 + "v\n"
    assert f"nested deeper than {yamlfile.MAX_DEPTH} levels" in refusal(deep)
    assert refusal("[" * 3000 + "]" * 3000).startswith("f.yaml:1:")
    assert refusal("a: 1\n? [a, b]\n: 1\n") == "f.yaml:2:3: not valid YAML: a mapping or list cannot be a key"
    assert "cannot be a key" in refusal("{a: 1}: 2\n")
    assert refusal("a: 1\nb:\n  c: 1\n  c: 2\n") == (
        "f.yaml:4:3: not valid YAML: duplicate key 'c' (first at line 3, again at line 4)")
    assert "more than one document" in refusal("a: 1\n---\nb: 2\n")
    assert "python/object" in refusal("a: !!python/object:os.system x\n")
    # same key in different mappings is fine
    assert yamlfile.load_text("a: {x: 1}\nb: {x: 2}\n", "f")[0] == {"a": {"x": 1}, "b": {"x": 2}}


YAMLISH = st.lists(st.sampled_from(
    ["a", "b", ":", " ", "\n", "  ", "-", "[", "]", "{", "}", ",", "&x", "*x", "?", "!!str", "!!map",
     "'", '"', "#", "|", ">", "---", "...", "1", "1.5", "\t", "%YAML 1.1", "<<", "\\", "\x00", "é"]),
    max_size=40).map("".join)


@settings(max_examples=300, deadline=None)
@given(text=st.one_of(YAMLISH, st.text(max_size=200)))
def test_garbage_only_ever_raises_fieldcal_error(text):
    for cls in LOADERS:
        yamlfile._Loader = cls
        try:
            yamlfile.load_text(text, "g.yaml")
        except FieldcalError as exc:
            assert exc.context.startswith("g.yaml") and "\n" not in exc.message
        finally:
            yamlfile._Loader = LOADERS[-1]


@settings(max_examples=100, deadline=None)
@given(raw=st.binary(max_size=200))
def test_garbage_bytes_only_ever_raise_fieldcal_error(raw):
    try:
        yamlfile.load_bytes(raw, "g.yaml")
    except FieldcalError:
        pass


def test_file_read_once_per_content(tmp_path, monkeypatch):
    calls = []
    real = yamlfile.load_text
    monkeypatch.setattr(yamlfile, "load_text", lambda t, n: calls.append(n) or real(t, n))
    yamlfile._cache.clear()
    recipe = data_dir("procedures") / "external-field.yaml"
    first, lines1 = yamlfile.load(recipe)
    first["steps"].clear()  # a caller changing its copy changes nobody else's
    second, lines2 = yamlfile.load(recipe)
    assert len(calls) == 1 and second["steps"] and lines1 == lines2
    copy = tmp_path / "other.yaml"
    copy.write_bytes(recipe.read_bytes() + b"# changed\n")
    yamlfile.load(copy)
    assert len(calls) == 2


@pytest.mark.parametrize("what", ["recipe", "campaign", "keyring", "template", "profile"])
def test_every_yaml_file_refuses_an_alias_with_exit_2(tmp_path, capsys, what):
    bomb = 'x: &a ["lol","lol"]\ny: [*a, *a]\n'
    p = tmp_path / "f.yaml"
    p.write_text(bomb)
    if what == "recipe":
        argv = ["procedures", "validate", str(p)]
    elif what == "campaign":
        (tmp_path / "campaign.yaml").write_text(bomb)
        argv = ["run", str(tmp_path)]
    elif what == "keyring":
        argv = ["verify", str(p), "--keyring", str(p)]
    elif what == "template":  # the report command loads it through load_branding
        from fieldcal.report.template import load_branding

        with pytest.raises(FieldcalError, match="aliases") as info:
            load_branding(p)
        assert info.value.exit_code == 2 and info.value.context.startswith(f"{p}:2:")
        return
    else:
        (tmp_path / "e.csv").write_text("P1,1,2,3\n")
        argv = ["import", str(tmp_path / "e.csv"), "--profile", str(p)]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "aliases" in err and ":2:" in err and "Traceback" not in err


def test_dump_writes_shared_values_out_so_load_reads_them():
    shared = {"points": ["ERS1", "ERS2"]}
    text = yamlfile.dump({"a": shared, "b": shared, "c": [shared["points"]] * 2}, sort_keys=False)
    assert "&" not in text and "*" not in text
    assert yamlfile.load_text(text, "d.yaml")[0] == {"a": shared, "b": shared, "c": [shared["points"]] * 2}


def test_pyyaml_loads_with_the_first_yaml_read_not_with_an_import():
    code = ("import sys\nimport fieldcal.io.distances, fieldcal.io.profiles, fieldcal.report.keys\n"
            "from fieldcal import yamlfile\nbefore = 'yaml' in sys.modules\n"
            "print(before, yamlfile.load_text('a: [1, 2]', 'f.yaml')[0], 'yaml' in sys.modules)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.stdout.strip() == "False {'a': [1, 2]} True", res.stdout + res.stderr
