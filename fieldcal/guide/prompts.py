"""Validated prompts for the guided session: ask, check, and on a wrong answer say why and ask
the same question again (never a traceback).

Answers come from a terminal (``input()`` with readline: history and Tab completion) or, without
a tty, line by line from standard input so a session can be scripted; the end of the input
stops the session cleanly. While the measurement prompt waits, a watch folder is polled
(SIGALRM on a terminal, ``select`` timeouts on a pipe): a new file ends the wait with
:class:`WatchEvent`; on a terminal the half-typed line is kept and typed back into the next
prompt (GNU readline; with libedit it is lost). Every answer goes to the audit callback before
it is acted on, and a refused answer again with the reason.
"""

from __future__ import annotations

import getpass
import glob
import math
import os
import select
import signal
import sys

from fieldcal.errors import FieldcalError, InputError
from fieldcal.procedure.kinds.level import LEVELLED, TILT_UNITS, up_from_reading

QUIT = ("quit", "q", "exit")


class EndOfInput(Exception):
    """Standard input ended (or the terminal went away)."""


class QuitRequested(Exception):
    """The operator typed quit."""


class ScriptedAnswerError(InputError):
    """An answer read from a pipe (no terminal) was refused: the session stops with exit 2."""


class WatchEvent(Exception):
    """Files appeared in the watch folder while a prompt was waiting."""

    def __init__(self, paths) -> None:
        super().__init__(f"{len(paths)} new file(s)")
        self.paths = list(paths)


class LineSource:
    """One answer line at a time, from a terminal or a pipe."""

    def __init__(self, stdin=None, write=None, tty: bool | None = None, interval: float = 0.5) -> None:
        self.stdin = stdin or sys.stdin
        self.write = write or (lambda s: (sys.stdout.write(s), sys.stdout.flush()))
        self.tty = self.stdin.isatty() if tty is None else tty
        self.interval = interval
        self._buf = b""
        self._eof = False
        self.line_no = 0    # answer lines read from a pipe (the line an error names)
        self._readline = None
        self._partial = ""
        if self.tty:
            try:
                import readline  # imported for line editing on a tty, where the platform has it

                readline.set_completer_delims(" \t\n")
                readline.parse_and_bind("tab: complete")
                self._readline = readline
            except ImportError:  # pragma: no cover - no readline on this platform
                pass

    def read(self, prompt: str, completer=None, poll=None) -> str:
        return self._read_tty(prompt, completer, poll) if self.tty else self._read_pipe(prompt, poll)

    def read_secret(self, prompt: str) -> str:
        if self.tty:

            try:
                return getpass.getpass(prompt)
            except EOFError:
                raise EndOfInput() from None
        echo, self.write = self.write, (lambda s: None)
        try:
            echo(prompt)
            return self._read_pipe("", None)
        finally:
            self.write = echo
            echo("\n")

    def _read_tty(self, prompt, completer, poll) -> str:
        rl = self._readline
        hook = rl is not None and hasattr(rl, "set_pre_input_hook")
        if rl is not None:
            rl.set_completer(completer)
            if hook and self._partial:  # the line half-typed when a watched file came in
                partial, self._partial = self._partial, ""

                def put_back():
                    rl.insert_text(partial)
                    rl.redisplay()
                rl.set_pre_input_hook(put_back)
        # A timer ticks while the prompt waits, also without a watch folder: readline waits in
        # select(), and a Ctrl-C that lands between the prompt being drawn and select() starting
        # (a busy machine) would only be noticed at the next keystroke; each tick interrupts
        # select() so that Python handles the pending SIGINT (KeyboardInterrupt) within one interval.
        def on_alarm(signum, frame):
            paths = poll() if poll is not None else None
            if paths:
                if rl is not None:
                    self._partial = rl.get_line_buffer()
                raise WatchEvent(paths)
        armed = False
        try:
            old = signal.signal(signal.SIGALRM, on_alarm)
            armed = True
            signal.setitimer(signal.ITIMER_REAL, self.interval, self.interval)
        except (ValueError, AttributeError, OSError):  # not the main thread, or no SIGALRM here
            if poll is not None:
                raise
        try:
            return input(prompt)
        except EOFError:
            raise EndOfInput() from None
        except WatchEvent:
            self.write("\n")
            raise
        finally:
            if hook:
                rl.set_pre_input_hook(None)
            if armed:
                signal.setitimer(signal.ITIMER_REAL, 0)
                signal.signal(signal.SIGALRM, old)

    def _read_pipe(self, prompt, poll) -> str:
        self.write(prompt)
        fd = self.stdin.fileno()
        while True:
            if b"\n" in self._buf or (self._eof and self._buf):
                line, _, self._buf = self._buf.partition(b"\n")
                self.line_no += 1
                text = line.decode("utf-8", "replace").rstrip("\r")
                self.write(text + "\n")  # the answer in the log, after its prompt
                return text
            if self._eof:
                self.write("\n")
                raise EndOfInput()
            ready, _, _ = select.select([fd], [], [], self.interval if poll else None)
            if ready:
                data = os.read(fd, 65536)
                self._eof = not data
                self._buf += data
            elif poll is not None:
                paths = poll()
                if paths:
                    self.write("\n")
                    raise WatchEvent(paths)


class Prompter:
    """``ask(question, parse)`` until ``parse`` accepts; quit/status/help work at every prompt."""

    def __init__(self, source: LineSource, say, audit, status=None) -> None:
        self.source = source
        self.say = say          # say(text, style) prints a message line
        self.audit = audit      # audit(question, answer, accepted, message); accepted None: received,
        #                         written before the answer is acted on; False: refused (after it)
        self.status = status    # status() prints the campaign status
        self.poll = None        # the watch folder poll, used where ask(watch=True)

    def ask(self, question: str, parse, default: str | None = None, completer=None, help: str = "",
            watch: bool = False):
        shown = f"{question} [{default}]: " if default else f"{question}: "
        while True:
            line = self.source.read(shown, completer, self.poll if watch else None)
            text = line.strip()
            word = text.lower()
            if word in QUIT:
                self.audit(question, line, True, "quit")
                raise QuitRequested()
            if word == "status" and self.status is not None:
                self.audit(question, line, True, "status shown")
                self.status()
                continue
            if word in ("help", "?"):
                self.audit(question, line, True, "help shown")
                self.say(help or "answer the question, or: status, quit", "dim")
                continue
            if not text and default is not None:
                text = default
            # audited before parse acts on it (an import, an undo): the trail keeps the order
            self.audit(question, line, None, f"default: {default}" if default and not line.strip() else "")
            try:
                return parse(text)
            except (ValueError, FieldcalError) as exc:
                msg = exc.one_line() if isinstance(exc, FieldcalError) else str(exc)
                hint = getattr(exc, "hint", "")
                self.audit(question, line, False, msg)
                if not getattr(self.source, "tty", True):
                    # answers from a script: asking again would feed it the next answer, meant
                    # for another question; stop here (exit 2), naming the line
                    raise ScriptedAnswerError(f"standard input line {self.source.line_no}: {line.strip()!r} "
                                              f"is not an answer to '{question}': {msg}",
                                              hint=hint or "fix that line of the answers (a session resumes "
                                                           "where it stopped)") from None
                self.say(f"{msg}" + (f" ({hint})" if hint else ""), "error")

    def secret(self, question: str) -> str:
        """A passphrase: not echoed, not audited (the audit says that it was asked)."""
        self.audit(question, "(not recorded)", True, "secret asked")
        return self.source.read_secret(question)

    def yes_no(self, question: str, default: bool = True) -> bool:
        return self.ask(question + (" (Y/n)" if default else " (y/N)"), parse_yes_no, default="y" if default else "n")


# ----------------------------------------------------------------------------- parsers

def parse_yes_no(text: str) -> bool:
    t = text.strip().lower()
    if t in ("y", "yes", "j", "ja", "o", "oui"):
        return True
    if t in ("n", "no", "nein", "non"):
        return False
    raise InputError(f"answer y or n, not {text!r}")


def parse_reason(text: str) -> str:
    if len(text.strip()) < 3:
        raise InputError("a reason is needed (a few words: it goes into the audit trail and the report)")
    return text.strip()


def parse_choice(options: dict):
    """A parser for one letter (or word) out of ``options`` {key: value}."""
    def parse(text: str):
        t = text.strip().lower()
        for key, value in options.items():
            if t and (t == key or t == str(value).lower() or str(value).lower().startswith(t)):
                return value
        raise InputError(f"{text!r} is not one of: {', '.join(f'{k} ({v})' for k, v in options.items())}")
    return parse


def parse_number(text: str, what: str = "a number") -> float:
    try:
        v = float(text.replace(",", "."))
    except ValueError:
        raise InputError(f"{text!r} is not a number: expected {what}") from None
    if not math.isfinite(v):
        raise InputError(f"{text!r} is not a finite number: expected {what}")
    return v


def parse_level(text: str):
    """A level reading: 'levelled', two tilt angles with their unit 'TX TY UNIT' or 'up UX UY UZ'.

    Returns (up, source) with the same wording as campaign.yaml's level entries.
    """

    t = text.strip().lower().split()
    if t in (["levelled"], ["leveled"], ["level"], ["0"], ["0", "0"]):
        return [0.0, 0.0, 1.0], LEVELLED
    if t and t[0] == "up":
        if len(t) != 4:
            raise InputError("an up vector is 'up UX UY UZ' (three numbers)")
        up = [parse_number(v, "a component of the up vector") for v in t[1:]]
        n = math.sqrt(sum(v * v for v in up))
        if n < 1e-9:
            raise InputError("the up vector must not be zero")
        if up[2] / n < math.cos(math.radians(5)):
            raise InputError("the up vector is more than 5 degrees from the tracker's z axis: is it the level reading?")
        return up, "up vector"
    if len(t) == 2:
        parse_number(t[0], "a tilt angle"), parse_number(t[1], "a tilt angle")
        raise InputError(f"the tilts {t[0]} {t[1]} have no unit: type it after them, e.g. '{t[0]} {t[1]} mrad' "
                         f"({', '.join(TILT_UNITS)}); a tilt's unit is never assumed")
    if len(t) != 3:
        raise InputError("give two tilt angles and their unit 'TX TY UNIT', 'levelled', or 'up UX UY UZ'")
    unit = t[2]
    if unit not in TILT_UNITS:
        raise InputError(f"unknown angle unit {t[2]!r}", hint=f"use {', '.join(TILT_UNITS)}")
    tx, ty = (parse_number(v, "a tilt angle") for v in t[:2])
    try:
        return up_from_reading(tx, ty, unit)
    except ValueError as exc:
        raise InputError(str(exc)) from None


def path_completer(words=(), base=None):
    """A readline completer for file paths (relative to the cwd, or to ``base``) and words."""
    def complete(text: str, state: int):
        if state == 0:
            expanded = os.path.expanduser(text)
            found = [m + ("/" if os.path.isdir(m) else "") for m in sorted(glob.glob(expanded + "*"))]
            if base is not None and not os.path.isabs(expanded):
                found += [os.path.relpath(m, base) + ("/" if os.path.isdir(m) else "")
                          for m in sorted(glob.glob(os.path.join(str(base), expanded) + "*"))
                          if os.path.relpath(m, base) not in found]
            found += [w for w in words if w.startswith(text)]
            complete.matches = found
        m = getattr(complete, "matches", [])
        return m[state] if state < len(m) else None
    return complete
