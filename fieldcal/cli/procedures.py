"""`fieldcal procedures ...`: list, show, validate and the JSON Schema of recipes."""

from __future__ import annotations

import sys
from typing import List

import typer

from fieldcal.errors import FieldcalError

procedures_app = typer.Typer(help="Shipped procedure recipes.\n\nExample: fieldcal procedures list",
                             no_args_is_help=True, rich_markup_mode=None)


def register(app: typer.Typer) -> None:
    app.add_typer(procedures_app, name="procedures")


@procedures_app.command("list")
def list_command(as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout.")) -> None:
    """List the shipped recipes with their version and title.

    Example: fieldcal procedures list
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.procedure.load import load_recipe
    from fieldcal.resources import data_dir

    rows = []
    for p in sorted(data_dir("procedures").glob("*.yaml")):
        r = load_recipe(p)
        rows.append({"name": r.name, "version": r.recipe.version, "title": r.recipe.title,
                     "stations": list(r.recipe.stations), "steps": len(r.recipe.steps), "sha256": r.sha256})
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json({"procedures": rows})
        return
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table

    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import console

    t = Table(title="Shipped procedures")
    for c in ("name", "version", "stations", "steps", "title"):
        t.add_column(c)
    for r in rows:
        t.add_row(r["name"], str(r["version"]), ", ".join(r["stations"]), str(r["steps"]), r["title"])
    console().print(t)


@procedures_app.command("show")
def show_command(
    name: str = typer.Argument(..., help="A shipped recipe name or a path to a recipe file."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Show a recipe's steps as the operator will see them, with its parameters.

    Example: fieldcal procedures show inner-field-two-station
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.procedure.load import (
        load_recipe,
        parameter_values,
        resolve_path,
        resolve_value,
        resolved_steps,
    )

    loaded = load_recipe(resolve_path(name))
    params = parameter_values(loaded)
    steps = resolved_steps(loaded, params)
    rec = loaded.recipe
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json({"name": rec.name, "version": rec.version, "title": rec.title, "sha256": loaded.sha256,
                    "parameters": params,
                    "stations": {k: {"title": s.title, "level": s.level,
                                     "sees": resolve_value(s.sees, params, loaded.path, "sees"),
                                     "instruction": s.instruction} for k, s in rec.stations.items()},
                    "steps": steps})
        return
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.panel import Panel
    from rich.table import Table

    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import console

    out = console()
    out.print(f"[bold]{rec.title}[/bold]  ({rec.name} v{rec.version}, sha256 {loaded.sha256[:12]})")
    if rec.description:
        out.print(rec.description.strip())
    pt = Table(title="Parameters")
    for c in ("name", "default", "unit", "description"):
        pt.add_column(c)
    for k, p in rec.parameters.items():
        pt.add_row(k, str(p.default), p.unit or "", p.description)
    out.print(pt)
    for k, s in rec.stations.items():
        sees = resolve_value(s.sees, params, loaded.path, "sees")
        out.print(Panel(f"{s.instruction.strip()}\n\nmust see: {', '.join(sees)}\nlevel: {s.level}",
                        title=f"station {k}: {s.title}", expand=False))
    for i, s in enumerate(steps, start=1):
        detail = {k: v for k, v in s.items()
                  if k not in ("id", "kind", "title", "instruction") and v not in (None, [], "")}
        body = (s["instruction"].strip() + "\n" if s.get("instruction") else "") + \
            "\n".join(f"{k}: {', '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in detail.items())
        out.print(Panel(body, title=f"{i}. {s['title']}  ({s['kind']} · {s['id']})", expand=False))


@procedures_app.command("validate")
def validate_command(
    files: List[str] = typer.Argument(..., help="Recipe files to check."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Check recipe files: schema, unknown keys, references, points and parameters.

    Exit 2 with file:line: step 'id': key: problem for the first error in a file.

    Example: fieldcal procedures validate my-site-recipe.yaml
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.procedure.load import load_recipe

    results = []
    for f in files:
        try:
            r = load_recipe(f)
            results.append({"file": f, "valid": True, "name": r.name, "problem": None})
        except FieldcalError as exc:
            results.append({"file": f, "valid": False, "name": None, "problem": exc.one_line()})
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json({"valid": all(r["valid"] for r in results), "files": results})
    else:
        for r in results:
            if r["valid"]:
                sys.stdout.write(f"ok: {r['file']} ({r['name']})\n")
            else:
                sys.stderr.write(f"error: {r['problem']}\n")
    if not all(r["valid"] for r in results):
        raise typer.Exit(2)


@procedures_app.command("schema")
def schema_command() -> None:
    """Print the JSON Schema of recipe files (for editors).

    Example: fieldcal procedures schema > recipe.schema.json
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import print_json
    from fieldcal.procedure.schema import json_schema

    print_json(json_schema())
