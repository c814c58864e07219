"""`fieldcal demo`: the README's main command."""

from __future__ import annotations

from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_command)


def demo_command(
    out: str = typer.Option("fieldcal-demo", "--out",
                            help="Folder for the demo campaign (a previous demo there is replaced)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the simulated tracker noise (default: a new "
                                       "random one, printed, so that a run can be repeated)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Simulate the seed paper's hall, run all five procedures and print the fields and the
    consistency table beside the seed's reported figures; writes the Excel report, signed with
    a throw-away demo key (and says so).

    A Leica AT901-class tracker measures ERS1-ERS8, TB1/TB2 and P1-P4 from seven stations;
    the campaign (exports, campaign.yaml, fieldcal.db) stays in --out for you to inspect.

    Example: fieldcal demo --out /tmp/demo && fieldcal campaign status /tmp/demo
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.demo import fixed_tolerance_risks, run_demo
    from fieldcal.app.seedhall import (
        SEED_MAX_INCONSISTENCY_MM,
        SEED_MAX_MEAN_DIFF_MM,
        seed_method_summary,
    )
    from fieldcal.procedure.run import outcome_exit_code
    from fieldcal.report.writer import demo_sign

    folder, report, used_seed = run_demo(out, seed)
    report_path, sig_path, key_id = demo_sign(folder)
    cons = report.consistency
    max_all = max((max(v["max_diff"]) for m in cons.values() for v in m.values()), default=float("nan"))
    max_mean = max((max(v["abs_mean_diff"]) for m in cons.values() for v in m.values()), default=float("nan"))
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json(dict(report.to_json(), folder=str(folder), seed=used_seed,
                        fixed_tolerance_risk={k: {"limit_mm": lim, "false_fail": p}
                                              for k, lim, p in fixed_tolerance_risks(report)},
                        report={"path": str(report_path), "signature": str(sig_path), "key_id": key_id,
                                "keyring": str(folder / "keyring.yaml"), "demo_key": True},
                        summary={"max_inconsistency_mm": max_all, "max_mean_diff_mm": max_mean,
                                 "per_method_mm": {m: {"max_abs_mean_diff":
                                                           max(max(v["abs_mean_diff"]) for v in p.values()),
                                                       "max_mutual_diff": max(max(v["max_diff"]) for v in p.values())}
                                                   for m, p in cons.items()},
                                 "seed_paper_per_method_mm": {m: {"max_abs_mean_diff": a, "max_mutual_diff": b}
                                                              for m, (a, b) in seed_method_summary().items()},
                                 "seed_paper": {"max_inconsistency_mm": SEED_MAX_INCONSISTENCY_MM,
                                                "max_mean_diff_mm": SEED_MAX_MEAN_DIFF_MM}}))
    else:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import console
        from fieldcal.cli.render import render_run

        out_c = console()
        out_c.print(f"fieldcal demo: the seed hall simulated with a Leica AT901-class tracker (seed {used_seed}), "
                    f"campaign in {folder}")
        render_run(report, out_c)
        fixed = fixed_tolerance_risks(report)
        if fixed:
            out_c.print("round tolerances are auto (instrument model, 1 % false-fail each); the seed's fixed ones "
                        "would fail honest campaigns here: " + ", ".join(
                            f"{k} {lim:g} mm {100 * p:.0f} %" for k, lim, p in fixed))
        _beside_seed(out_c, cons)
        out_c.print(f"largest inconsistency {max_all:.3f} mm (seed paper: {SEED_MAX_INCONSISTENCY_MM:.2f} mm); "
                    f"mean differences within {max_mean:.3f} mm (seed paper: {SEED_MAX_MEAN_DIFF_MM:.2f} mm)")
        out_c.print(f"report: {report_path}, signed 'prepared' with a THROW-AWAY DEMO KEY {key_id} "
                    "(made for this demo and destroyed; not a real signature)")
        out_c.print(f"check it: fieldcal verify {report_path} --keyring {folder / 'keyring.yaml'} --campaign {folder}")
    code = outcome_exit_code(report.outcome)
    if code:
        raise typer.Exit(code)


def _beside_seed(out, cons: dict) -> None:
    """Per method: this simulation's largest differences beside the seed's table 7."""
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table

    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.seedhall import seed_method_summary

    seed = seed_method_summary()
    t = Table(title="Consistency per method beside the seed paper (Yu et al. 2017, table 7), mm")
    for c in ("method", "max |mean diff|", "seed", "max mutual diff", "seed"):
        t.add_column(c, justify="left" if c == "method" else "right")
    for m, pts in cons.items():
        mean = max(max(v["abs_mean_diff"]) for v in pts.values())
        mutual = max(max(v["max_diff"]) for v in pts.values())
        s_mean, s_mut = seed.get(m, (float("nan"), float("nan")))
        t.add_row(m, f"{mean:.3f}", f"{s_mean:.2f}", f"{mutual:.3f}", f"{s_mut:.2f}")
    out.print(t)
