"""The guided operator: the Operator protocol answered by a person at the tracker.

It runs through the same engine as ``fieldcal run`` (``run_campaign``): the engine asks for a
station, a level, measurements or a distance table, and this operator shows the step, prompts,
and stores what it gets (imports of export files, typed points, levels) before it answers.
A finished step is not asked again: on a rerun the store already has its data.
"""

from __future__ import annotations

from fieldcal.campaign.batch_operator import export_path, rounds_from_store
from fieldcal.campaign.manifest import StationData
from fieldcal.errors import InputError
from fieldcal.guide import entry
from fieldcal.guide.measure import (
    MEASURE_HELP,
    MeasureActions,
    distances_key,
    rename_key,
)
from fieldcal.guide.prompts import (
    WatchEvent,
    parse_choice,
    parse_level,
    parse_reason,
    parse_yes_no,
    path_completer,
)
from fieldcal.io.distances import read_distances
from fieldcal.procedure.decisions import exclude_key, exclusions, measurement_steps
from fieldcal.procedure.kinds.level import level_of

WHY = {
    "check": "the rounds from one station disagree: the tracker, its stand or a target moved, or a target "
             "was measured badly; a mean over such rounds hides the error.",
    "locate": "the station cannot be placed on the field within tolerance: a reference point moved, or was "
              "measured or named wrongly; everything measured from this station inherits the error.",
    "transfer": "station A cannot be placed in station B within tolerance: the carried points would bring "
                "that error into the assembly frame.",
    "average": "the rounds of a point disagree in the assembly frame beyond tolerance: its published "
               "nominal would be uncertain by that much.",
    "consistency": "inside and outside disagree: an inner field does not match the external field, so parts "
                   "positioned with it would be off.",
    "selfcal": "the distance residuals are too large: a distance was mis-measured or a station moved; the "
               "station coordinates cannot be trusted.",
}
# The tilt sign convention at the level prompt (docs/operator.md, Tilt signs): two lines in
# the step panel, the diagram under help.
TILT_PANEL = ["tilts with a unit, right-hand about the station's x and y axes (help: diagram)",
              "+tilt_x: +Y side up, z tips to -Y    +tilt_y: +X side down, z tips to +X"]
TILT_HELP = ("two tilt angles from the electronic level with their unit, e.g. '0.012 -0.004 mrad' (mrad, urad, "
             "arcsec, deg or mm/m; never assumed; beyond 3 mrad is refused: relevel), 'levelled' when the tracker "
             "levelled itself, or an up vector 'up UX UY UZ'. Signs, looking along the axis (into the page):\n"
             "   tilt_y > 0:   z  z'          tilt_x > 0:   z  z'\n"
             "                 | /                         | /\n"
             "             ----+----> x             y <----+----\n"
             "   +X side down, z' to +X        +Y side up, z' to -Y")
SETUP_HELP = ("Enter when the tracker is set up as described; or: undo (take back the last import of this "
              "session, even after its step computed: the session goes back to that measure step and the "
              "steps from there on run again), status, quit")


class GuidedOperator(MeasureActions):
    def __init__(self, campaign, store, screen, prompter, watcher=None, plans=()) -> None:
        self.campaign, self.store, self.screen, self.prompter = campaign, store, screen, prompter
        self.actor = campaign.manifest.operator.id
        self.steps_of = {loaded.name: steps for loaded, _, steps in plans}
        flat = [(loaded.name, s["id"]) for loaded, _, steps in plans for s in steps]
        self.positions = {key: (i + 1, len(flat)) for i, key in enumerate(flat)}
        self.watcher = watcher
        prompter.poll = watcher.poll if watcher is not None else None
        self.where = {}
        self.session_imports: list[tuple] = []   # (import id, procedure, station, step id, what)
        self.session_units: dict[tuple[str, str], str] = {}  # (procedure, station) -> units answered
        self._accepting: tuple | None = None

    # -- helpers ---------------------------------------------------------------------------
    def _pos(self, ctx, step) -> str:
        n, total = self.positions.get((ctx.procedure, step["id"]), (0, 0))
        return f"[{n}/{total}]"

    def _enter(self, ctx, step) -> None:
        self.where.clear()
        self.where.update(procedure=ctx.procedure, step=step["id"])

    def _done(self, ctx, step) -> bool:
        latest = self.store.latest_step(ctx.procedure, step["id"])
        return latest is not None and latest.outcome != "error"

    def _data(self, ctx, station: str):
        data = self.campaign.manifest.procedures[ctx.index].stations.get(station) or StationData()
        extra = self.store.meta_get(rename_key(ctx.procedure, station)) or {}
        return data.model_copy(update={"rename": {**data.rename, **extra}}) if extra else data

    def _ask(self, question, parse, **kw):
        return self.prompter.ask(question, parse, **kw)

    # -- Operator protocol -------------------------------------------------------------------
    def station(self, ctx, step) -> dict:
        if self._done(ctx, step):
            return {}
        self._enter(ctx, step)
        self.screen.step_panel(self._pos(ctx, step), ctx, step)
        self._ask("Set up? Press Enter when ready", self._parse_setup, default="", help=SETUP_HELP)
        return {}

    def _parse_setup(self, text: str) -> str:
        if not text:
            return ""
        if text.lower() == "undo":
            self._undo_session()  # raises Rewind (back to the measure step), or InputError
        raise InputError(f"{text!r} is not an answer here: press Enter when the tracker is set up",
                         hint="or: undo, status, help, quit")

    def level(self, ctx, step) -> dict:
        station = step["station"]
        key = f"guide/level/{ctx.procedure}/{station}"
        given = self.store.meta_get(key)
        if given:  # exactly the reading given before (so a resumed run reuses the step)
            return given
        known = level_of(self._data(ctx, station))
        if known and self._done(ctx, step):  # computed by fieldcal run from campaign.yaml: not asked again
            return {"up": known[0], "source": known[1]}
        self._enter(ctx, step)
        extra = [f"campaign.yaml gives: {known[1]} (Enter to use it)"] if known else []
        extra += TILT_PANEL
        self.screen.step_panel(self._pos(ctx, step), ctx, step, extra)
        up, source = self._ask(
            "Level reading: TX TY UNIT, levelled or up UX UY UZ",
            lambda t: known if (known and t == "campaign.yaml") else parse_level(t),
            default="campaign.yaml" if known else None,
            help=TILT_HELP)
        reading = {"up": [float(v) for v in up], "source": source}
        self.store.meta_set(key, reading, actor=self.actor)
        latest = self.store.levels(ctx.procedure, station)
        if latest is None or list(latest.up) != reading["up"] or latest.source != source:
            self.store.add_level(ctx.procedure, station, reading["up"], source, actor=self.actor)
        return reading

    def measurements(self, ctx, step, points, rounds) -> dict:
        station = step["station"]
        where = self.campaign.where("procedures", ctx.index, "stations", station)
        tol = entry.round_tolerance(self.steps_of.get(ctx.procedure, []), step["id"])
        notes: list[tuple[str, str]] = []
        changed = False
        while True:
            state = entry.station_state(self.store, ctx.procedure, station, points, rounds)
            if state.complete:
                if changed:  # the summary of the import that completed the step, then compute
                    self.screen.rounds_table(state, tol)
                    for text, style in notes:
                        self.screen.say(text, style)
                    if self._offer_round_remeasure(ctx, step, state, tol):
                        notes = []
                        continue
                return rounds_from_store(self.store, ctx.procedure, station, points, rounds, where)
            self._enter(ctx, step)
            k = state.next_round()
            have = f"{len(state.complete_rounds)} of {rounds} rounds complete, {len(state.imports)} import(s)"
            if not changed:
                self.screen.step_panel(self._pos(ctx, step), ctx, step, [have])
            else:
                self.screen.say(f"{self._pos(ctx, step)} {step['id']} at station {station}: {have}", "note")
            self.screen.rounds_table(state, tol)
            for text, style in notes:
                self.screen.say(text, style)
            notes = []
            default = self._next_export(ctx, station, k, rounds)
            try:
                notes = self._ask(f"Round {k}: export file, NAME X Y Z, undo",
                                  lambda t, state=state: self._act(ctx, step, state, t, tol), default=default,
                                  watch=True,
                                  completer=path_completer(("undo", "status", "quit", "help"), self.campaign.folder),
                                  help=MEASURE_HELP)
            except WatchEvent as ev:
                notes = self._watched(ctx, step, ev.paths, tol)
            changed = True

    def _offer_round_remeasure(self, ctx, step, state, tol) -> bool:
        """Rounds complete but a round deviates beyond the tolerance: offer to measure that round
        again while the tracker is still at the station. True when its import(s) were taken back."""

        dev = state.deviations()
        if tol is None or not dev:
            return False
        (point, k), d = max(dev.items(), key=lambda kv: kv[1])
        if d <= tol:
            return False
        station = step["station"]
        if not self._ask(f"Round {k} is over the tolerance at {point}: remeasure it now, at station {station}? "
                         "(Y/n)", parse_yes_no, default="y",
                         help="y takes back the import(s) of that round (kept in the store) and asks for the round "
                              "again; n computes with these rounds (the check then fails and you decide)"):
            return False
        ids = sorted({o.import_id for o in self.store.observations(procedure=ctx.procedure, station=station)
                      if o.round == k})
        for iid in ids:
            self.store.supersede_import(iid, f"remeasure round {k}: {point} {d:.4f} mm over {tol:g} mm", self.actor)
        other = sorted({o.round for o in self.store.observations(include_superseded=True, procedure=ctx.procedure,
                                                                 station=station) if o.import_id in ids} - {k})
        self.screen.say(f"took back import(s) {', '.join(f'#{i}' for i in ids)} of round {k}"
                        + (f" (they also held round(s) {', '.join(map(str, other))}: measure those again too)"
                           if other else "") + "; their records stay in the store", "note")
        return True

    def distances(self, ctx, step) -> dict:
        station = step["station"]
        key = distances_key(ctx.procedure, station)
        rel = self.store.meta_get(key)
        if not rel:
            self._enter(ctx, step)
            data = self._data(ctx, station)
            default = data.distances or (data.exports[0] if data.exports else None)
            self.screen.step_panel(self._pos(ctx, step), ctx, step, ["a table from,to,distance[,sigma] in mm"])

            def parse(t):
                if not export_path(self.campaign.folder, t).is_file():
                    raise InputError(f"no such file: {t}")
                read_distances(str(export_path(self.campaign.folder, t)))
                return t
            rel = self._ask("Distance table", parse, default=default,
                            completer=path_completer((), self.campaign.folder))
            self.store.meta_set(key, rel, actor=self.actor)
        path = export_path(self.campaign.folder, rel)
        sha = self.store.add_raw_file(path.name, path.read_bytes(), actor=self.actor)
        return {"records": [list(r) for r in read_distances(str(path))], "file": str(rel), "sha256": sha}

    def show(self, ctx, step, report) -> None:
        self.screen.result(self._pos(ctx, step), step, report, ctx.values.get(step["id"], {}))

    def after_step(self, ctx, step, report) -> None:
        """The engine's on_step hook: confirm an accepted deviation once it is recorded."""
        dev = ctx.values.get(step["id"], {}).get("deviation") or {}
        if dev.get("carried_from") and report.outcome == "fail" and not report.reused:
            self.screen.say(f"CARRIED: {step['id']} fails because it uses {dev['carried_from']}, whose deviation "
                            f"was accepted: no new decision (recorded)", "warn")
        if self._accepting == (ctx.procedure, step["id"]):
            self._accepting = None
            dev = ctx.values.get(step["id"], {}).get("deviation") or {}
            self.screen.say(f"ACCEPTED as a deviation: {step['id']}: {dev.get('reason', '')} (recorded by "
                            f"{dev.get('actor', self.actor)}; in the audit trail and the report)", "warn")

    # -- decisions ---------------------------------------------------------------------------
    def on_failure(self, ctx, step, report):
        self._enter(ctx, step)
        steps = self.steps_of.get(ctx.procedure, [])
        options = {"s": "stop", "a": "accept"}
        behind = measurement_steps(steps, step)
        if behind:
            options["r"] = "remeasure"
        fit_points = list(step.get(exclude_key(step) or "", []) or [])
        excl = exclusions(self.store, ctx.procedure, step["id"])
        if fit_points and len(fit_points) - len(excl) > 3:
            options["e"] = "exclude"
        evidence = self._evidence(ctx, steps, step, behind)
        at = self._remeasure_station(ctx, behind, evidence)
        labels = {"r": f"[r]emeasure at station {at['station']} (new rounds there; other stations kept)"
                       if at else "[r]emeasure (new rounds)",
                  "e": "[e]xclude a point with a reason",
                  "a": "[a]ccept with a reason (a recorded deviation, carried by the steps that use it)",
                  "s": "[s]top"}
        lines = [f"Evidence: {e['text']}" for e in evidence[:1]]
        self.screen.failure(step, report, WHY.get(step["kind"], "the result is outside its tolerance."),
                            [labels[k] for k in ("r", "e", "a", "s") if k in options], lines)
        action = self._ask("Decision (" + "/".join(k for k in ("r", "e", "a", "s") if k in options) + ")",
                           parse_choice(options))
        if action == "stop":
            return {"action": "stop", "reason": "stopped by the operator after a failed tolerance"}
        if action == "remeasure":
            return self._ask_remeasure(ctx, steps, step, behind, at)
        if action == "exclude":
            left = [p for p in fit_points if p not in excl]
            worst = next((e for e in evidence if e["point"] in left), None)
            if worst is not None:
                self.screen.say(f"suggested: {worst['point']}, because {worst['text']}", "note")

            def parse_point(t):
                if t not in fit_points or t in excl:
                    raise InputError(f"{t!r} is not a fit point of this step; choose one of {', '.join(left)}")
                return t
            point = self._ask("Point to exclude", parse_point, default=worst["point"] if worst else None)
            reason = self._ask(f"Reason for excluding {point}", parse_reason)
            return {"action": "exclude", "point": point, "reason": reason}
        reason = self._ask("Reason for accepting (recorded as a deviation)", parse_reason,
                           help="the reason goes into the audit trail and the report; the verdict then reads "
                                "PASS (or WARN) with N accepted deviation(s), and the later steps that fail only "
                                "because they use this result carry the deviation without asking again")
        self._accepting = (ctx.procedure, step["id"])
        return {"action": "accept", "reason": reason}

    def _evidence(self, ctx, steps, step, behind) -> list[dict]:
        """What names a point, largest first relative to its tolerance: the round deviations of
        the stations behind the step (round tolerance) and the step's fit residuals (max
        tolerance). [{point, station, ratio, text}]"""
        out = []
        for m in behind:
            if m["kind"] != "measure":
                continue
            tol = entry.round_tolerance(steps, m["id"])
            state = entry.station_state(self.store, ctx.procedure, m["station"], list(m["points"]), int(m["rounds"]))
            for (p, k), d in state.deviations().items():
                ratio = d / tol if tol else d
                out.append({"point": p, "station": m["station"], "step": m["id"], "ratio": ratio, "value": d,
                            "text": f"round {k} of {p} at station {m['station']} deviates {d:.4f} mm from its mean"
                                    + (f" (round tolerance {tol:g} mm)" if tol else "")})
        max_tol = step.get("max_tol")
        values = ctx.values.get(step["id"], {})
        fits = values.get("fits") or [f for mv in values.get("methods", {}).values() for f in mv.get("fits", [])]
        for n, f in enumerate(fits, start=1):
            for p, r in (f.get("residuals") or {}).items():
                d = sum(v * v for v in r) ** 0.5
                ratio = d / float(max_tol) if max_tol else d
                out.append({"point": p, "station": None, "step": step["id"], "ratio": ratio, "value": d,
                            "text": f"{p} has a residual of {d:.4f} mm in the fit of round {n}"
                                    + (f" (max tolerance {float(max_tol):g} mm)" if max_tol else "")})
        out.sort(key=lambda e: -e["ratio"])
        seen, best = set(), []
        for e in out:  # one line per point: its strongest evidence
            if e["point"] not in seen:
                seen.add(e["point"])
                best.append(e)
        return best

    def _remeasure_station(self, ctx, behind, evidence):
        """The measure step to remeasure: the station whose rounds the evidence names; else the
        last one measured (where the tracker stands now)."""
        measures = [m for m in behind if m["kind"] == "measure"]
        if not measures:
            return None
        named = next((e for e in evidence if e["station"] is not None and e["ratio"] > 1.0), None)
        if named is not None:
            return next(m for m in measures if m["id"] == named["step"])
        return measures[-1]

    def _ask_remeasure(self, ctx, steps, step, behind, at):
        decision = {"action": "remeasure"}
        measures = [m for m in behind if m["kind"] == "measure"]
        if at is not None and len(measures) > 1:
            by_station = {m["station"].lower(): m for m in measures}
            chosen = self._ask(f"Remeasure at which station ({'/'.join(m['station'] for m in measures)})",
                               lambda t: by_station.get(t.strip().lower()) or _no_station(t, measures),
                               default=at["station"])
            decision["steps"] = [chosen["id"]]
            redo = [chosen]
        else:
            redo = behind
        ids = {m["id"] for m in redo}
        keep = []
        for s in steps:  # exclusions the new data make moot: ask again
            if exclude_key(s) is None or not ids & {m["id"] for m in measurement_steps(steps, s)}:
                continue
            for p, why in exclusions(self.store, ctx.procedure, s["id"]).items():
                self.screen.say(f"{p} is excluded from {s['id']} ({why}): the new rounds may make that moot", "note")
                if self._ask(f"Keep {p} excluded from {s['id']}? (y/N)", parse_yes_no, default="n",
                             help="n (the default) takes the exclusion back: the step uses the point again and, "
                                  "if it fails with the new data, you are asked again; y keeps it excluded"):
                    keep.append(f"{s['id']}:{p}")
        decision["keep_exclusions"] = keep
        decision["reason"] = self._ask("Reason for remeasuring", lambda t: t.strip() or f"{step['id']} failed",
                                       default="")
        return decision

    def reset(self, ctx, step) -> None:
        if step["kind"] == "distances":
            self.store.meta_set(distances_key(ctx.procedure, step["station"]), None, actor=self.actor)


def _no_station(text: str, measures) -> None:
    raise InputError(f"{text!r} is not a station of this step; choose one of "
                     f"{', '.join(m['station'] for m in measures)}")
