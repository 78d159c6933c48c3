"""Streaming a run to Rerun: batched series on `step` and `sim_time`, events, the schedule.

Entity layout (every path under the recording root):

- ``states/<name>/plant`` and ``states/<name>/reference``: x and x_ref;
- ``inputs/<name>/plant`` and ``inputs/<name>/reference``: u and u_ref;
- ``pwa/piece``: the active PWA piece; ``schedule/slot`` and ``schedule/product``: the slot and
  the product index being made (both as step-interpolated scalars);
- ``controller/solve_time_us``: the inner loop's solver time;
- ``events``: a text log with levels (reschedules, disturbances, market events);
- ``schedule/plan``: the current schedule as a Markdown document.

Series are buffered and sent with ``send_columns`` in batches (about 1 us a row instead of
~85 us a ``log`` call); a blueprint is sent with the recording so the viewer opens on a useful
layout.  Viz is a sink: nothing here changes a result.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["RunRecorder", "SECONDS_PER_HOUR"]

SECONDS_PER_HOUR = 3600.0


class RunRecorder:
    """Records one run to a ``.rrd`` file (written to a temporary file, renamed on close).

    Parameters
    ----------
    path : path
        The recording to write.
    state_names, input_names : sequence of str
        Names of x and u (entity names).
    app_id : str
        Rerun application id.
    product_names : sequence of str
        Names of the products by index (``schedule/product`` holds the index); stored in the
        recording as the document ``schedule/products``, one name a line.
    batch : int
        Steps buffered before they are sent.
    """

    def __init__(self, path, *, state_names, input_names, product_names=(), app_id: str = "cstr-orchestrator",
                 batch: int = 2000, live: str | None = None):
        import rerun as rr

        self.path = Path(path)
        self.state_names = list(state_names)
        self.input_names = list(input_names)
        self.batch = int(batch)
        handle, temporary = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".partial")
        os.close(handle)
        self._temporary = Path(temporary)
        self.rec = rr.RecordingStream(app_id)
        self._sinks(live)
        nx, nu = len(self.state_names), len(self.input_names)
        self._columns = {"x": slice(0, nx), "x_ref": slice(nx, 2 * nx), "u": slice(2 * nx, 2 * nx + nu),
                         "u_ref": slice(2 * nx + nu, 2 * nx + 2 * nu)}
        base = 2 * nx + 2 * nu
        self._scalar_columns = {"pwa/piece": base, "schedule/slot": base + 1, "schedule/product": base + 2,
                                "controller/solve_time_us": base + 3}
        self._buffer = np.empty((self.batch, base + 4))
        self._steps = np.empty(self.batch, dtype=np.int64)
        self._times = np.empty(self.batch)
        self._count = 0
        self._closed = False
        self.product_names = list(product_names)
        self._last_lane: dict[str, float] = {}
        self._declare_series()
        if product_names:
            self.rec.log("schedule/products", rr.TextDocument("\n".join(product_names)), static=True)
        self.rec.send_blueprint(self.blueprint())

    def _sinks(self, live: str | None) -> None:
        """The file, plus a live viewer: ``"spawn"``, ``"connect:URL"`` or ``"serve:HOST:PORT"``."""
        import rerun as rr

        if live is None:
            self.rec.save(str(self._temporary))
            return
        sinks = [rr.FileSink(str(self._temporary))]
        if live == "spawn":
            rr.spawn(connect=False, recording=self.rec)
            sinks.append(rr.GrpcSink())
        elif live.startswith("connect:"):
            sinks.append(rr.GrpcSink(live.split(":", 1)[1]))
        elif live.startswith("serve:"):
            host, _, port = live.split(":", 1)[1].rpartition(":")
            sinks.append(rr.GrpcServerSink(bind_ip=host or "127.0.0.1", port=int(port)))
        else:
            raise ValueError(f"live: expected 'spawn', 'connect:URL' or 'serve:HOST:PORT', got '{live}'")
        self.rec.set_sinks(*sinks)

    # ------------------------------------------------------------------ layout

    def _declare_series(self) -> None:
        import rerun as rr

        for group, names in (("states", self.state_names), ("inputs", self.input_names)):
            for name in names:
                self.rec.log(f"{group}/{name}/plant", rr.SeriesLines(names=[f"{name}"]), static=True)
                self.rec.log(f"{group}/{name}/reference", rr.SeriesLines(names=[f"{name} reference"]), static=True)
        for path, label in (("pwa/piece", "PWA piece"), ("schedule/slot", "slot"), ("schedule/product", "product"),
                            ("controller/solve_time_us", "solve time (us)")):
            self.rec.log(path, rr.SeriesLines(names=[label]), static=True)

    def blueprint(self):
        """Viewer layout: states with their references, inputs, piece and slot, events and plan."""
        import rerun.blueprint as rrb

        states = [rrb.TimeSeriesView(origin=f"/states/{n}", name=n) for n in self.state_names]
        inputs = [rrb.TimeSeriesView(origin=f"/inputs/{n}", name=n) for n in self.input_names]
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(*states, *inputs, rrb.StateTimelineView(origin="/lanes", name="PWA piece and product"),
                             rrb.TimeSeriesView(origin="/pwa", name="PWA piece"),
                             rrb.TimeSeriesView(origin="/schedule", contents=["/schedule/slot", "/schedule/product"],
                                                name="slot and product")),
                rrb.Vertical(rrb.TextLogView(origin="/events", name="events"),
                             rrb.TextDocumentView(origin="/schedule/plan", name="schedule"),
                             rrb.TimeSeriesView(origin="/controller", name="controller")),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )

    # ------------------------------------------------------------------ logging

    def log_step(self, step: int, time_h: float, x, x_ref, u, u_ref, *, piece: int, slot: int = 0,
                 product: int = 0, solve_time_s: float = 0.0) -> None:
        """Buffer one control step (sent in batches)."""
        i = self._count
        row = self._buffer[i]
        columns = self._columns
        row[columns["x"]] = x
        row[columns["x_ref"]] = x_ref
        row[columns["u"]] = u
        row[columns["u_ref"]] = u_ref
        row[-4:] = (piece, slot, product, solve_time_s * 1e6)
        self._steps[i] = step
        self._times[i] = time_h
        self._count = i + 1
        if self._count == self.batch:
            self.flush()

    def log_event(self, time_h: float, text: str, level: str = "INFO") -> None:
        """An event (reschedule, disturbance, market event) on the sim_time timeline."""
        import rerun as rr

        self.flush()  # keep the series up to the event in the file before it
        self.rec.set_time("sim_time", duration=time_h * SECONDS_PER_HOUR)
        self.rec.log("events", rr.TextLog(text, level=level))

    def log_schedule(self, markdown: str, time_h: float | None = None) -> None:
        """The schedule as a Markdown document (static, or at a time when it is replaced)."""
        import rerun as rr

        document = rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN)
        if time_h is None:
            self.rec.log("schedule/plan", document, static=True)
        else:
            self.rec.set_time("sim_time", duration=time_h * SECONDS_PER_HOUR)
            self.rec.log("schedule/plan", document)

    def flush(self) -> None:
        """Send the buffered steps as columns."""
        n = self._count
        if not n:
            return
        import rerun as rr

        # copies: Rerun may read the arrays after this returns, and the buffers are reused
        indexes = [rr.TimeColumn("step", sequence=self._steps[:n].copy()),
                   rr.TimeColumn("sim_time", duration=self._times[:n] * SECONDS_PER_HOUR)]
        data = self._buffer[:n]
        paths = []
        for group, names, plant, reference in (("states", self.state_names, "x", "x_ref"),
                                               ("inputs", self.input_names, "u", "u_ref")):
            for i, name in enumerate(names):
                paths.append((f"{group}/{name}/plant", self._columns[plant].start + i))
                paths.append((f"{group}/{name}/reference", self._columns[reference].start + i))
        paths.extend(self._scalar_columns.items())
        for path, column in paths:
            self.rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=data[:, column].copy()))
        self._send_lanes(data)
        self._count = 0

    def _send_lanes(self, data: np.ndarray) -> None:
        """The active PWA piece and the product as state lanes, sent only where they change."""
        import rerun as rr

        for path, column, label in (("lanes/pwa_piece", self._scalar_columns["pwa/piece"], self._piece_label),
                                    ("lanes/product", self._scalar_columns["schedule/product"], self._product_label)):
            values = data[:, column]
            previous = self._last_lane.get(path)
            changed = np.flatnonzero(np.r_[previous is None or values[0] != previous, values[1:] != values[:-1]])
            if changed.size:
                self._last_lane[path] = values[-1]
                self.rec.send_columns(path, indexes=[
                    rr.TimeColumn("step", sequence=self._steps[changed].copy()),
                    rr.TimeColumn("sim_time", duration=self._times[changed] * SECONDS_PER_HOUR)],
                    columns=rr.StateChange.columns(state=[label(v) for v in values[changed]]))

    def _piece_label(self, value: float) -> str:
        return f"piece {int(value)}"

    def _product_label(self, value: float) -> str:
        index = int(value)
        return self.product_names[index] if 0 <= index < len(self.product_names) else str(index)

    def close(self) -> Path:
        """Flush, finish the file and move it into place; returns the recording's path."""
        if self._closed:
            return self.path
        self.flush()
        self.rec.flush()
        self.rec.disconnect()
        os.replace(self._temporary, self.path)
        self._closed = True
        return self.path

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
