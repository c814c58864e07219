"""Loaded recipes are kept per process by path and bytes (docs/performance.md): the same
file gives the same LoadedRecipe; changed bytes are loaded and checked afresh."""

from __future__ import annotations

import pytest

from fieldcal.errors import RecipeError
from fieldcal.procedure.load import load_recipe, resolve_path


def test_same_bytes_same_recipe_changed_bytes_reloaded(tmp_path):
    src = resolve_path("external-field").read_text(encoding="utf-8")
    p = tmp_path / "external-field.yaml"
    p.write_text(src, encoding="utf-8")
    first = load_recipe(p)
    assert load_recipe(p) is first
    assert load_recipe(resolve_path("external-field")).path != first.path  # kept per path
    p.write_text(src.replace("version: 1", "version: 2", 1), encoding="utf-8")
    second = load_recipe(p)
    assert second is not first and second.recipe.version == 2 and second.sha256 != first.sha256
    p.write_text(src.replace("kind: measure", "kind: no-such-kind", 1), encoding="utf-8")
    for _ in range(2):  # an error is raised every time, never kept
        with pytest.raises(RecipeError, match=str(p)):
            load_recipe(p)
    p.write_text(src, encoding="utf-8")
    assert load_recipe(p) is first
