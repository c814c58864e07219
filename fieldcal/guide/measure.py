"""Measure-step actions of the guided operator: import an export (read and checked first),
a file from the watch folder, a point typed by hand, undo; and what to say after each.

An export is refused (nothing imported, and the same prompt again) when it does not fit the
step: names the step does not measure that no sensible rename maps, or most of the step's
points missing (unless it completes a partly measured round). It fills the round being
prompted; a typed point goes there too. An export that does not state its units is asked
about once per station and session.

Undo takes back the last import of the station; at a station that has none (and at the
set-up and report prompts) it takes back the last import of this session, even after the
steps that used it computed: the session goes back to that measure step and the steps from
there on run again.
"""

from __future__ import annotations

from fieldcal.campaign.batch_operator import export_options, export_path, store_import
from fieldcal.errors import FieldcalError, FormatError, InputError
from fieldcal.guide import entry
from fieldcal.guide.watch import sha256_of

MEASURE_HELP = ("Give the path of an export file (Tab completes), type a missed point as NAME X Y Z (mm), "
                "or: undo (the last import of this station; at a station with none, the last import of "
                "this session: the steps from its measure step on run again), status, quit. Files dropped "
                "in the watch folder are imported as they appear.")
UNITS = {"mm": "mm", "millimetre": "mm", "millimetres": "mm", "millimeter": "mm", "millimeters": "mm",
         "m": "m", "metre": "m", "metres": "m", "meter": "m", "meters": "m",
         "in": "in", "inch": "in", "inches": "in", '"': "in"}


class Rewind(Exception):
    """The operator took back an import whose step already computed: run again from its step."""

    def __init__(self, message: str, procedure: str, step: str) -> None:
        super().__init__(message)
        self.message, self.procedure, self.step = message, procedure, step


def rename_key(procedure: str, station: str) -> str:
    return f"guide/rename/{procedure}/{station}"


def distances_key(procedure: str, station: str) -> str:
    return f"guide/distances/{procedure}/{station}"


def parse_units(text: str) -> str:
    u = UNITS.get(text.strip().lower())
    if u is None:
        raise InputError(f"{text!r} is not a length unit: answer mm, m or in")
    return u


class MeasureActions:
    """Mixed into GuidedOperator (uses its store, campaign, prompter, actor, _data,
    session_imports [(import id, procedure, station, step id, file)] and session_units)."""

    def _next_export(self, ctx, station, k: int, needed: int) -> str | None:
        """The export to offer for round ``k``: the first listed one never imported, counting from
        after the last listed one imported, and from round k's own file when campaign.yaml lists
        one file per round (so a file given instead of a listed one does not leave the offer
        behind). None when round k's own file was taken back (undo, remeasure)."""

        history = self.store.imports(procedure=ctx.procedure, station=station, include_superseded=True)
        seen = {i.raw_sha256 for i in history}
        current = {i.raw_sha256 for i in history if i.superseded_by is None}
        exports = list(self._data(ctx, station).exports)
        shas = [sha256_of(export_path(self.campaign.folder, rel)) for rel in exports]
        start = max((i + 1 for i, sha in enumerate(shas) if sha in seen), default=0)
        if len(exports) == needed and 0 < k <= needed:
            if shas[k - 1] in seen and shas[k - 1] not in current:
                return None
            start = k - 1
        for i in list(range(start, len(exports))) + list(range(min(start, len(exports)))):
            if shas[i] is not None and shas[i] not in seen:
                return exports[i]
        return None

    def _act(self, ctx, step, state, text: str, tol):
        if not text:
            raise InputError("give an export file, a point as NAME X Y Z, or: undo, status, help, quit")
        if text.lower() == "undo":
            if not state.imports:
                self._undo_session()  # raises Rewind, or InputError when there is nothing to undo
            return self._undo(ctx, step, state)
        path = entry.resolve_file(text, self.campaign.folder)
        if path is not None:
            return self._import(ctx, step, path, tol)
        typed = entry.parse_typed(text, state.points)
        if typed is not None:
            name, xyz = typed
            k = state.round_for(name)
            iid = entry.store_typed(self.store, ctx.procedure, step["station"], k, name, xyz, self.actor, text)
            self.session_imports.append((iid, ctx.procedure, step["station"], step["id"], f"typed {name}"))
            return [(f"typed {name} stored in round {k} (import #{iid}, typed by operator {self.actor})", "ok")]
        raise InputError(f"no such file: {text}", hint="give the path of an export file (Tab completes)")

    def _undo(self, ctx, step, state):
        if not state.imports:
            raise InputError(f"nothing to undo: no imports for station {step['station']} in this step")
        last = state.imports[-1]
        self.store.supersede_import(last.id, "undone by the operator", self.actor)
        n = len(self.store.observations(import_id=last.id, include_superseded=True))
        return [(f"undid import #{last.id} ({last.fmt}, {n} observation(s)); its record stays in the store", "note")]

    def _undo_session(self):
        """Take back the last import of this session that is still current; raise Rewind."""
        for iid, procedure, station, step_id, what in reversed(self.session_imports):
            if any(i.id == iid for i in self.store.imports(procedure=procedure, station=station)):
                self.store.supersede_import(iid, f"undone by the operator (after {step_id} computed)", self.actor)
                raise Rewind(f"undid import #{iid} ({what}) of {procedure}: station {station}; its record stays "
                             f"in the store. Back to {procedure}: {step_id}: the steps from there on run again.",
                             procedure, step_id)
        raise InputError("nothing to undo: no import in this session yet",
                         hint="undo takes back the last import of this session")

    def _read(self, ctx, station, path, opts, data, notes):
        """Preview the export; when it does not state its units, ask (once per station and session)."""
        try:
            return entry.preview(path, opts, data.rename), opts
        except InputError as exc:
            if "does not state its units" not in exc.message:
                if isinstance(exc, FormatError):
                    exc.hint = ("is it a tracker export (SA, FARO, Metrolog, CSV, xlsx)? A special layout needs "
                                f"format: (or profile:) for station {station} in campaign.yaml")
                raise
        key = (ctx.procedure, station)
        units = self.session_units.get(key)
        if units:
            notes.append((f"{path.name} does not state its units: read in {units}, as answered for station "
                          f"{station} earlier in this session", "note"))
        else:
            units = self.prompter.ask(f"Units of {path.name}: mm, m or in?", parse_units,
                                      help="the length unit of the coordinates in this file: mm, m or in "
                                           f"(units: in campaign.yaml for station {station} sets it for good)")
            self.session_units[key] = units
            notes.append((f"{path.name} read in {units}; station {station}'s next files that do not state "
                          f"their units are read in {units} too (this session)", "note"))
        opts = opts.merged(units=units)
        return entry.preview(path, opts, data.rename), opts

    def _names(self, ctx, step, path, pv, opts, data, enough):
        """Refuse a file with names the step does not measure, unless the operator accepts a
        sensible rename (then read again with it); ``enough(names)`` refuses too few points."""
        station, points = step["station"], list(step["points"])
        unknown = [n for n in pv.names if n not in points]
        if not unknown:
            enough(pv.names)
            return pv, data
        known = [n for n in pv.names if n in points]
        mapping, how = entry.suggestions(pv.names, points)
        if mapping and set(mapping) == set(unknown):
            enough(list(dict.fromkeys(mapping.get(n, n) for n in pv.names)))
            pairs = ", ".join(f"{a} -> {b}" for a, b in mapping.items())
            if self.prompter.yes_no(f"{path.name}: names not in this step; rename {pairs} ({how})?"):
                rename = {**(self.store.meta_get(rename_key(ctx.procedure, station)) or {}), **mapping}
                self.store.meta_set(rename_key(ctx.procedure, station), rename, actor=self.actor)
                data = self._data(ctx, station)
                return entry.preview(path, opts, data.rename), data
            raise InputError(f"{path.name}: rename declined: it holds {names_text(unknown)}, which this step "
                             f"does not measure ({names_text(points)}): nothing imported",
                             hint=f"map the names with rename: for station {station} in campaign.yaml, "
                                  "or give the export of this step")
        if not known:
            raise InputError(f"none of the points in {path.name} ({names_text(pv.names)}) belong to this step "
                             f"({names_text(points)}): nothing imported", hint="is it the export of another station?")
        lacks = [p for p in points if p not in pv.names]
        raise InputError(f"{path.name} does not fit this step: it holds {names_text(pv.names)}; this step measures "
                         f"{names_text(points)} ({names_text(unknown)} not measured here"
                         + (f", {names_text(lacks)} missing" if lacks else "") + "): nothing imported",
                         hint="is it the export of another station or procedure? Names of this station "
                              f"spelt otherwise: rename: for station {station} in campaign.yaml")

    def _import(self, ctx, step, path, tol):
        station, points = step["station"], list(step["points"])
        data = self._data(ctx, station)
        sha = sha256_of(path)
        for imp in self.store.imports(procedure=ctx.procedure, station=station):
            if imp.raw_sha256 == sha:
                raise InputError(f"{path.name} is already imported for station {station} (import #{imp.id})",
                                 hint="undo it first to import it again")
        notes: list[tuple[str, str]] = []
        pv, opts = self._read(ctx, station, path, export_options(self.campaign.folder, data), data, notes)
        before = entry.station_state(self.store, ctx.procedure, station, points, step["rounds"])
        k = before.next_round()
        gap = [p for p in points if p not in before.rounds.get(k, {})]
        one_round = len(pv.result.round_numbers()) == 1

        def enough(names):
            fills_gap = bool(before.rounds.get(k)) and one_round and set(names) <= set(gap)
            if 2 * len(names) < len(points) and not fills_gap:
                raise InputError(f"{path.name} holds only {names_text(names)} of the {len(points)} points of "
                                 f"this step ({names_text(points)}): nothing imported",
                                 hint="is it the export of another station? A file that completes a partly "
                                      "measured round is taken")
        pv, data = self._names(ctx, step, path, pv, opts, data, enough)
        by_round: dict[int, set] = {}
        for o in pv.result.observations:
            by_round.setdefault(int(o.round), set()).add(data.rename.get(o.point, o.point))
        if not by_round:
            raise InputError(f"{path.name} holds no points: nothing imported")
        offset = k - min(by_round)
        self._clashes(ctx, station, points, path, by_round, offset)
        iid = store_import(self.store, path.name, pv.raw, pv.result, ctx.procedure, station, data.rename,
                           self.actor, offset=offset)
        self.session_imports.append((iid, ctx.procedure, station, step["id"], path.name))
        r = pv.result
        lo, hi = offset + min(by_round), offset + max(by_round)
        where = f"round {lo}" if lo == hi else f"rounds {lo}-{hi}"
        notes.insert(0, (f"read {path.name}: {r.format} ({r.reason}), {r.units}, {len(pv.names)} points, "
                         f"{len(by_round)} round(s) -> {where}, import #{iid}", "ok"))
        notes += [(f"warning: {w}", "warn") for w in r.warnings]
        after = entry.station_state(self.store, ctx.procedure, station, points, step["rounds"])
        miss = after.missing()
        notes.append(("still missing: " + "; ".join(f"R{k}: {names_text(v, len(points))}" for k, v in miss.items())
                      if miss else "all rounds complete", "warn" if miss else "ok"))
        notes.append(repeatability_note(after, tol))
        return [n for n in notes if n]

    def _clashes(self, ctx, station, points, path, by_round, offset) -> None:
        """Points the export would give a second time in a round. Typed by hand: offer to replace
        them with the export's values (the typed imports are superseded); else refuse."""
        where: dict[tuple[int, str], object] = {}
        for o in self.store.observations(procedure=ctx.procedure, station=station):
            where[(o.round, o.point)] = o.import_id
        twice = [(offset + j, p) for j, names in sorted(by_round.items()) for p in points
                 if p in names and (offset + j, p) in where]
        if not twice:
            return
        rounds = sorted({r for r, _ in twice})
        what = names_text(p for _, p in twice)
        ids = sorted({where[t] for t in twice})
        typed = {i.id for i in self.store.imports(procedure=ctx.procedure, station=station)
                 if i.fmt == entry.TYPED_FORMAT}
        if set(ids) <= typed:
            if self.prompter.yes_no(f"Round {', '.join(map(str, rounds))} already has {what} typed by hand "
                                    f"(import #{', #'.join(map(str, ids))}): replace with {path.name}'s values?"):
                for iid in ids:
                    self.store.supersede_import(iid, f"replaced by the values in {path.name}", self.actor)
                return
            raise InputError(f"{path.name} not imported: round {', '.join(map(str, rounds))} keeps {what} as typed",
                             hint="give an export without them, or undo the typed point")
        raise InputError(f"round {', '.join(map(str, rounds))} already has {what}: {path.name} would give "
                         f"{'it' if len(twice) == 1 else 'them'} twice: nothing imported",
                         hint=f"undo import #{ids[-1]} first, or give an export without them")

    def _watched(self, ctx, step, paths, tol):
        notes = []
        for p in paths:
            sha = sha256_of(p)
            if sha is None:
                continue
            done = [i for i in self.store.imports(include_superseded=True) if i.raw_sha256 == sha]
            current = [i for i in done if i.superseded_by is None]
            if current:
                i = current[-1]
                notes.append((f"watch: {p.name} is already imported ({i.procedure}: station {i.station}, "
                              f"import #{i.id}): skipped", "dim"))
                continue
            if done and self.watcher is not None and self.watcher.at_start(p):
                notes.append((f"watch: {p.name}: its import #{done[-1].id} was taken back "
                              f"({done[-1].supersede_reason}): skipped (drop it again to import it again)", "dim"))
                continue
            if not done and self._raw_in_store(sha):
                notes.append((f"watch: {p.name} is already in the store: skipped", "dim"))
                continue
            if self.watcher is not None and self.watcher.changed_since_reported(p):
                notes.append((f"watch: {p.name} is still being written: read once it is complete", "dim"))
                continue
            self.prompter.audit("watch folder", str(p), None, "file appeared")
            try:
                notes += self._import(ctx, step, p, tol)
            except FieldcalError as exc:
                self.prompter.audit("watch folder", str(p), False, exc.message)
                if self.watcher is not None and self.watcher.changed_since_reported(p):
                    # it grew while it was read: not an error, the watcher reports it again
                    notes.append((f"watch: {p.name} is still being written: read once it is complete", "dim"))
                else:
                    notes.append((f"watch: {p.name}: {exc.message}", "error"))
        return notes

    def _raw_in_store(self, sha: str) -> bool:
        try:
            self.store.get_raw_file(sha)
            return True
        except FieldcalError:
            return False


def repeatability_note(state, tol):
    rep = state.repeatability()
    if rep is None:
        return None
    v, p = rep
    if tol is None:
        return (f"repeatability so far: {v:.4f} mm at {p}", "")
    if v > tol:
        return (f"repeatability so far: {v:.4f} mm at {p} ! over the tolerance {tol:g} mm", "fail")
    return (f"repeatability so far: {v:.4f} mm at {p} (tolerance {tol:g} mm)", "ok")


def names_text(names, total: int | None = None) -> str:
    names = list(names)
    if total is not None and len(names) == total:
        return "all"
    return ", ".join(names) if len(names) <= 6 else ", ".join(names[:5]) + f" and {len(names) - 5} more"
