"""Steering a live run from standard input: an operator's commands, each an event the run answers.

A command that changes the plant or the plan (``pulse``, ``step``, ``demand``, ``price``,
``replan``) becomes the event a scenario would hold (a :class:`~orchestrator.config.scenario.Disturbance`,
a :class:`~orchestrator.config.scenario.MarketEvent` or a re-plan time) at the simulated time the loop
takes it, so that the run's events file (:class:`~orchestrator.config.scenario.RunEvents`) replays the
session bit for bit (``run SCENARIO --events FILE``).  ``pause``, ``resume`` and ``speed`` act on
the pace at once, from the reading thread; ``help`` lists the commands.  A command that does
not parse gets one line on standard error and the run goes on.
"""

from __future__ import annotations

import collections
import sys
import threading
from dataclasses import dataclass

from ..errors import UserError
from plant_models import SpecError

from ..config.scenario import Disturbance, MarketEvent, RunEvents, check_disturbance_size, check_market_event
from .live import checked_speed

__all__ = ["Command", "Steering", "parse_command", "COMMANDS"]

#: Every command, as typed, and what it does.
COMMANDS = {
    "pulse": ("pulse INPUT SIZE", "a pulse disturbance: the state behind INPUT moves by about SIZE over one step"),
    "step": ("step INPUT SIZE", "INPUT (a disturbance or feed) changes by SIZE from now on"),
    "demand": ("demand PRODUCT RATE", "the product's demand rate becomes RATE (a market event: the plan is redone)"),
    "price": ("price PRODUCT PRICE", "the product's price becomes PRICE (a market event)"),
    "replan": ("replan", "re-plan the rest of the cycle from the measured state"),
    "pause": ("pause", "hold the simulated time (the viewer keeps serving)"),
    "resume": ("resume", "go on after a pause"),
    "speed": ("speed X", "X simulated hours per wall second from now on"),
    "help": ("help", "this list"),
}
#: Commands that act on the pace only (answered in the reading thread; no event for the plant).
PACE_COMMANDS = ("pause", "resume", "speed", "help")


@dataclass(frozen=True)
class Command:
    """One checked command."""

    kind: str
    """A key of :data:`COMMANDS`."""
    target: str | None = None
    """The input or product it names."""
    value: float | None = None
    """Its number."""

    @property
    def text(self) -> str:
        """The command as it would be typed."""
        return " ".join([self.kind] + ([self.target] if self.target else []) + ([f"{self.value:g}"]
                                                                                 if self.value is not None else []))

    def events(self, time_h: float) -> RunEvents:
        """The scenario events this command is at `time_h` (empty for the pace commands)."""
        if self.kind in ("pulse", "step"):
            return RunEvents(disturbances=(Disturbance(self.target, time_h, self.value, kind=self.kind),))
        if self.kind in ("demand", "price"):
            key = "demand_rate" if self.kind == "demand" else "price"
            return RunEvents(market_events=(MarketEvent(time_h, self.target, **{key: self.value}),))
        if self.kind == "replan":
            return RunEvents(replans=(time_h,))
        return RunEvents()


def parse_command(line: str, plant, economics: dict | None = None) -> Command:
    """Check one typed command against the plant spec `plant` (and, for demand and price, the scenario's product
    `economics`: the same ranges as a scenario's, :func:`~orchestrator.config.scenario.check_market_event`).

    Raises
    ------
    UserError
        One line naming what is wrong and what was expected.
    """
    words = line.split()
    if not words:
        raise UserError("empty command; type help")
    kind, arguments = words[0].lower(), words[1:]
    if kind not in COMMANDS:
        raise UserError(f"command {words[0]!r}: unknown; expected one of {', '.join(COMMANDS)}")
    form = COMMANDS[kind][0]
    wanted = len(form.split()) - 1
    if len(arguments) != wanted:
        raise UserError(f"{kind}: expected '{form}', got {len(arguments)} argument(s)")
    if kind in ("pulse", "step"):
        inputs = [d.name for d in plant.disturbances] + [f.name for f in plant.feeds]
        if arguments[0] not in inputs:
            raise UserError(f"{kind}: {arguments[0]!r} is not a disturbance or feed input of plant {plant.name} "
                            f"({', '.join(inputs)})")
        command = Command(kind, arguments[0], _number(kind, arguments[1], nonzero=True))
        _checked(lambda: check_disturbance_size(plant, command.target, command.value, kind))
        return command
    if kind in ("demand", "price"):
        names = [p.name for p in plant.products]
        if arguments[0] not in names:
            raise UserError(f"{kind}: {arguments[0]!r} is not a product of plant {plant.name} ({', '.join(names)})")
        command = Command(kind, arguments[0], _number(kind, arguments[1], nonnegative=True))
        _checked(lambda: check_market_event(command.events(0.0).market_events[0], economics or {}, ""))
        return command
    if kind == "speed":
        return Command(kind, None, checked_speed(arguments[0], kind))
    return Command(kind)


def _number(kind: str, text: str, *, nonzero=False, nonnegative=False) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    wanted = "a number >= 0" if nonnegative else "a number other than 0" if nonzero else "a number"
    if not math.isfinite(value) or (nonnegative and value < 0) or (nonzero and value == 0):
        raise UserError(f"{kind}: expected {wanted}, got {text!r}")
    return value


def _checked(check) -> None:
    """Run a scenario's range check on a typed command, its SpecError as the UserError a command's fault is."""
    try:
        check()
    except SpecError as error:
        raise UserError(str(error)) from None


def _owns_terminal(fd: int) -> bool:
    """Whether `fd` is no terminal, or the terminal whose foreground process group this process is in."""
    import os

    try:
        return not os.isatty(fd) or os.tcgetpgrp(fd) == os.getpgrp()
    except OSError:
        return False


def _lines(fd: int):
    """The lines read from file descriptor `fd` until its end (undecodable bytes replaced)."""
    import os

    pending = b""
    while True:
        try:
            chunk = os.read(fd, 4096)
        except OSError:
            chunk = b""
        if not chunk:
            break
        pending += chunk
        *lines, pending = pending.split(b"\n")
        yield from (line.decode("utf-8", "replace") for line in lines)
    if pending:
        yield pending.decode("utf-8", "replace")


class Steering:
    """Commands read from `stream` by a daemon thread while a live run goes on.

    Pace commands act on `pacer` there and then; every other checked command waits in a queue
    for the loop (:meth:`take`), which applies it at its current simulated time.  Every checked
    command, pace commands included, is also handed to the loop so that it shows in the events.

    Parameters
    ----------
    plant : PlantSpec
        What the commands are checked against.
    pacer : orchestrator.app.live.Pacer or None
        The run's pace (None: unpaced; pause, resume and speed are refused).
    stream : iterable of str, optional
        Where commands come from, a line each (default: standard input, read from its file
        descriptor: a thread blocked in ``sys.stdin`` would hold its lock when the interpreter
        shuts down).
    out, err : file, optional
        Where answers and errors go (default: standard output and error).
    economics : dict, optional
        The scenario's product economics, against which demand and price commands are checked.
    """

    def __init__(self, plant, pacer, stream=None, out=None, err=None, economics: dict | None = None):
        self.plant, self.pacer, self.economics = plant, pacer, economics
        self._stream_is_stdin = stream is None
        self._stream = stream if stream is not None else _lines(0)
        self._out, self._err = out or sys.stdout, err or sys.stderr
        self._queue: collections.deque[Command] = collections.deque()
        self.closed = False
        """Set when the loop no longer takes commands."""
        self._thread = threading.Thread(target=self._read, name="steering", daemon=True)

    def start(self) -> "Steering":
        """Start reading (commands typed before this wait in the stream); not from a terminal this process
        does not own (a background job reading it would be stopped by SIGTTIN)."""
        if self._stream_is_stdin and not _owns_terminal(0):
            print("steering: off (standard input is the terminal of another job: run in the foreground, or pipe "
                  "commands in)", file=self._out, flush=True)
            return self
        print("steering: type commands (help lists them)", file=self._out, flush=True)
        self._thread.start()
        return self

    def __enter__(self) -> "Steering":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.closed = True

    def join(self, timeout: float | None = None) -> None:
        """Wait until the stream has ended (or `timeout` seconds)."""
        if self._thread.is_alive():
            self._thread.join(timeout)

    @property
    def waiting(self) -> bool:
        """Whether commands wait for the loop (cheap: the loop asks every step)."""
        return bool(self._queue)

    def take(self) -> list[Command]:
        """The commands waiting, in the order they were typed."""
        taken = []
        while self._queue:
            taken.append(self._queue.popleft())
        return taken

    def _read(self) -> None:
        for line in self._stream:
            if not line.strip():
                continue
            if self.closed:
                print("steering: the run is over; commands are not taken any more", file=self._err, flush=True)
                continue
            try:
                command = parse_command(line, self.plant, self.economics)
                self._pace(command)
            except UserError as error:
                print(f"error: {error}; the run goes on", file=self._err, flush=True)
                continue
            if command.kind != "help":
                self._queue.append(command)
        self._stream_ended()

    def _stream_ended(self) -> None:
        """Standard input closed: no command can come any more, so a pause would hold the run for good; it is
        resumed, and said so."""
        if self.pacer is not None and self.pacer.paused and not self.closed:
            self.pacer.resume()
            self._queue.append(Command("resume"))
            print("steering: standard input closed while paused; resumed", file=self._out, flush=True)

    def _pace(self, command: Command) -> None:
        """Answer a pace command (UserError when it cannot be)."""
        if command.kind == "help":
            print("commands: " + "; ".join(f"{form}: {what}" for form, what in COMMANDS.values()), file=self._out,
                  flush=True)
        elif command.kind in PACE_COMMANDS:
            if self.pacer is None:
                raise UserError(f"{command.kind}: the run is unpaced (--speed max)")
            {"pause": self.pacer.pause, "resume": self.pacer.resume,
             "speed": lambda: self.pacer.set_speed(command.value)}[command.kind]()
            print(f"steering: {command.text}", file=self._out, flush=True)
