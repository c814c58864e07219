"""Measure-step actions of the guided operator: import an export (read and checked first),
a file from the watch folder, a point typed by hand, undo; and what to say after each."""

from __future__ import annotations

from fieldcal.errors import FieldcalError, FormatError, InputError
from fieldcal.guide import entry
from fieldcal.guide.watch import sha256_of

MEASURE_HELP = ("Give the path of an export file (Tab completes), type a missed point as NAME X Y Z (mm), "
                "or: undo (the last import of this station), status, quit. Files dropped in the watch "
                "folder are imported as they appear.")


def rename_key(procedure: str, station: str) -> str:
    return f"guide/rename/{procedure}/{station}"


def distances_key(procedure: str, station: str) -> str:
    return f"guide/distances/{procedure}/{station}"


class MeasureActions:
    """Mixed into GuidedOperator (uses its store, campaign, prompter, actor and _data)."""

    def _next_export(self, ctx, station) -> str | None:
        from fieldcal.procedure.operator import export_path

        seen = {i.raw_sha256 for i in self.store.imports(procedure=ctx.procedure, station=station,
                                                         include_superseded=True)}
        for rel in self._data(ctx, station).exports:
            sha = sha256_of(export_path(self.campaign.folder, rel))
            if sha is not None and sha not in seen:
                return rel
        return None

    def _act(self, ctx, step, state, text: str, tol):
        if not text:
            raise InputError("give an export file, a point as NAME X Y Z, or: undo, status, help, quit")
        if text.lower() == "undo":
            return self._undo(ctx, step, state)
        path = entry.resolve_file(text, self.campaign.folder)
        if path is not None:
            return self._import(ctx, step, path, tol)
        typed = entry.parse_typed(text, state.points)
        if typed is not None:
            name, xyz = typed
            k = state.round_for(name)
            if k > max(state.columns()):
                raise InputError(f"{name} is already measured in every round", hint="undo an import to replace it")
            iid = entry.store_typed(self.store, ctx.procedure, step["station"], k, name, xyz, self.actor, text)
            return [(f"typed {name} stored in round {k} (import #{iid}, typed by operator {self.actor})", "ok")]
        raise InputError(f"no such file: {text}", hint="give the path of an export file (Tab completes)")

    def _undo(self, ctx, step, state):
        if not state.imports:
            raise InputError(f"nothing to undo: no imports for station {step['station']} in this step")
        last = state.imports[-1]
        self.store.supersede_import(last.id, "undone by the operator", self.actor)
        n = len(self.store.observations(import_id=last.id, include_superseded=True))
        return [(f"undid import #{last.id} ({last.fmt}, {n} observation(s)); its record stays in the store", "note")]

    def _import(self, ctx, step, path, tol):
        from fieldcal.procedure.operator import export_options, store_import

        station, points = step["station"], list(step["points"])
        data = self._data(ctx, station)
        sha = sha256_of(path)
        for imp in self.store.imports(procedure=ctx.procedure, station=station):
            if imp.raw_sha256 == sha:
                raise InputError(f"{path.name} is already imported for station {station} (import #{imp.id})",
                                 hint="undo it first to import it again")
        opts = export_options(self.campaign.folder, data)
        try:
            pv = entry.preview(path, opts, data.rename)
        except FormatError as exc:
            exc.hint = ("is it a tracker export (SA, FARO, Metrolog, CSV, xlsx)? A special layout needs "
                        f"format: (or profile:) for station {station} in campaign.yaml")
            raise
        mapping, how = entry.suggestions(pv.names, points)
        known = [n for n in pv.names if n in points]
        notes = []
        if mapping and (how == "by order" or not known):
            pairs = ", ".join(f"{a} -> {b}" for a, b in mapping.items())
            if self.prompter.yes_no(f"{path.name}: names not in this step; rename {pairs} ({how})?"):
                rename = {**(self.store.meta_get(rename_key(ctx.procedure, station)) or {}), **mapping}
                self.store.meta_set(rename_key(ctx.procedure, station), rename, actor=self.actor)
                data = self._data(ctx, station)
                pv = entry.preview(path, opts, data.rename)
                known = [n for n in pv.names if n in points]
        if not known:
            raise InputError(f"none of the points in {path.name} ({names_text(pv.names)}) belong to this step "
                             f"({names_text(points)}): nothing imported", hint="is it the export of another station?")
        before = entry.station_state(self.store, ctx.procedure, station, points, step["rounds"])
        iid = store_import(self.store, path.name, pv.raw, pv.result, ctx.procedure, station, data.rename, self.actor)
        r = pv.result
        first = max(before.rounds, default=0) + 1
        n_rounds = len(r.round_numbers())
        notes.append((f"read {path.name}: {r.format} ({r.reason}), {r.units}, {len(pv.names)} points, "
                      f"{n_rounds} round(s) -> round(s) {first}-{first + n_rounds - 1}, import #{iid}", "ok"))
        notes += [(f"warning: {w}", "warn") for w in r.warnings]
        unknown = [n for n in pv.names if n not in points]
        if unknown:
            sug, how = entry.suggestions(pv.names, points)
            notes.append(("unknown names (not used): " + ", ".join(
                f"{n}" + (f" -> {sug[n]} ({how})?" if n in sug else "") for n in unknown), "warn"))
        after = entry.station_state(self.store, ctx.procedure, station, points, step["rounds"])
        miss = after.missing()
        notes.append(("still missing: " + "; ".join(f"R{k}: {names_text(v, len(points))}" for k, v in miss.items())
                      if miss else "all rounds complete", "warn" if miss else "ok"))
        rep = after.repeatability()
        if rep is not None:
            o = "" if tol is None else ("fail" if rep[0] > tol else "ok")
            notes.append((f"repeatability so far: {rep[0]:.4f} mm at {rep[1]}"
                          + (f" (tolerance {tol:g} mm)" if tol is not None else ""), o))
        return notes

    def _watched(self, ctx, step, paths, tol):
        notes = []
        for p in paths:
            sha = sha256_of(p)
            try:
                if sha is None:
                    continue
                self.store.get_raw_file(sha)
                notes.append((f"watch: {p.name} is already in the store: skipped", "dim"))
                continue
            except FieldcalError:
                pass
            self.prompter.audit("watch folder", str(p), True, "file appeared")
            try:
                notes += self._import(ctx, step, p, tol)
            except FieldcalError as exc:
                notes.append((f"watch: {p.name}: {exc.message}", "error"))
        return notes


def names_text(names, total: int | None = None) -> str:
    names = list(names)
    if total is not None and len(names) == total:
        return "all"
    return ", ".join(names) if len(names) <= 6 else ", ".join(names[:5]) + f" and {len(names) - 5} more"
