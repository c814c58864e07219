"""`fieldcal demo`: the README's main command."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_command)


def demo_command(
    seed: int = typer.Option(2017, "--seed", help="Seed of the simulated tracker noise."),
    rounds: int = typer.Option(3, "--rounds", min=1, max=100, help="Rounds of the inner ERS points."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Locate a simulated tracker inside the seed's hall on ERS1-ERS4 and measure ERS5-ERS8.

    Prints the best-fit residual table (RMS, max, tolerance), the containment check and the
    inner ERS points against their true assembly coordinates (the seed's table 2).

    Example: fieldcal demo --seed 7
    """
    from fieldcal.demo import run_demo

    res = run_demo(seed=seed, rounds=rounds)
    if as_json:
        from fieldcal.cli._output import print_json

        print_json(
            {
                "seed": res.seed,
                "noise_model": res.noise.name,
                "fit": {
                    "rms": res.fit.rms,
                    "max": res.fit.max_abs,
                    "dof": res.fit.dof,
                    "outcome": res.fit.outcome,
                    "rule": res.fit.tolerance.rule(),
                    "residuals": {r["point"]: r for r in res.fit.residual_table()},
                },
                "inner_ers": {
                    n: {"measured": res.inner_measured[n].tolist(), "truth": res.inner_truth[n].tolist(),
                        "error": (res.inner_measured[n] - res.inner_truth[n]).tolist()}
                    for n in res.inner_measured
                },
                "containment": {c.point: {"inside": c.inside, "outside_mm": c.outside_mm} for c in res.containment},
            }
        )
    else:
        _render(res)
    if res.fit.outcome == "fail":
        raise typer.Exit(1)


def _render(res) -> None:
    import numpy as np
    from rich.table import Table

    from fieldcal.cli._output import console, outcome_style
    from fieldcal.cli.fit import render_fit  # noqa: F401 (same table style)

    out = console()
    out.print(
        f"fieldcal demo: a {res.noise.name} tracker inside the seed's hall (seed {res.seed}),"
        " located on the outer ERS points ERS1-ERS4 by best fit."
    )
    t = Table(title="Station location: residuals, assembly frame (mm)")
    for col in ("point", "dx", "dy", "dz", "|d|"):
        t.add_column(col, justify="left" if col == "point" else "right")
    for r in res.fit.residual_table():
        t.add_row(r["point"], f"{r['dx']:+.4f}", f"{r['dy']:+.4f}", f"{r['dz']:+.4f}", f"{r['d']:.4f}")
    out.print(t)
    fr = res.fit
    st = outcome_style(fr.outcome)
    out.print(f"[{st}]{fr.outcome.upper()}[/{st}]  RMS {fr.rms:.4f} mm  max {fr.max_abs:.4f} mm  dof {fr.dof}")
    out.print(f"rule: {fr.tolerance.rule()}")
    dt = fr.transform.t - res.truth_T.t
    dang = (fr.transform.inverse() @ res.truth_T).rotation_angle()
    out.print(f"station error vs truth: |dt| {np.linalg.norm(dt):.4f} mm, rotation {dang * 1e6:.2f} urad")
    t2 = Table(title=f"Inner ERS points, mean of {res.rounds} rounds, assembly frame (mm)")
    for col in ("point", "x", "y", "z", "error |d|", "hull"):
        t2.add_column(col, justify="left" if col in ("point", "hull") else "right")
    cont = {c.point: c for c in res.containment}
    for n, p in res.inner_measured.items():
        c = cont[n]
        err = float(np.linalg.norm(p - res.inner_truth[n]))
        t2.add_row(n, f"{p[0]:.3f}", f"{p[1]:.3f}", f"{p[2]:.3f}", f"{err:.4f}",
                   "inside" if c.inside else f"outside by {c.outside_mm:.1f} mm")
    out.print(t2)
    outside = [c for c in res.containment if not c.inside]
    if outside:
        out.print(
            f"[yellow]containment warning[/yellow]: {len(outside)} of {len(res.containment)} targets lie outside "
            "the hull of the fit points (Abbe principle: errors grow with the distance outside)"
        )
